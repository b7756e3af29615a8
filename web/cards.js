// cards.js - the building blocks of the summary cards shared by the results and live views:
// a card, a number the browser test can compare with the report, a before -> after pair and
// a verdict badge.
//
// Contract: num() writes the exact value it shows into data-value and the report field it
// comes from into data-field, so a test can check every number against the API's answer at
// the precision on screen; a missing value shows as a dash with an empty data-value.
// Cost: constant per element.

import { h } from './dom.js';
import { fmtNum, isNum } from './format.js';

/** A number element: data-field + data-value carry its source and exact value. */
export function num(value, field, cls, format) {
  return h('span', {
    class: `n ${cls || ''}`.trim(),
    'data-field': field,
    'data-value': isNum(value) ? String(value) : '',
    text: (format || fmtNum)(value),
  });
}

export function card(title, ...body) {
  return h('div', { class: 'card' }, h('h3', { text: title }), ...body);
}

/** "before -> after unit", coloured as the plots colour the two series. */
export function beforeAfter(before, after, fb, fa, unit) {
  return h('div', { class: 'big' },
    num(before, fb, 'before'), h('span', { class: 'arrow', 'aria-label': 'to', text: '\u2192' }), num(after, fa, 'after'),
    unit ? h('span', { class: 'sub', text: ` ${unit}` }) : null);
}

/** A verdict {ok, text} as a green or red badge; a grey dash when there is none. */
export function badge(v, label) {
  if (!v) return h('span', { class: 'badge unknown', text: `${label}: \u2014` });
  return h('span', { class: `badge ${v.ok ? 'good' : 'bad'}`, text: `${label}: ${v.text}` });
}
