// report.js - reading an analysis report (GET /v1/jobs/{id}/result) for display: the model
// selection, the selected candidate, model names and test verdicts.
//
// Contract: tolerant of the report's shape (an identification with or without a nested
// `selection`; `selected` as an index, a name or an object; verdicts as booleans, strings or
// objects), and never throws: a missing part gives null, -1 or an empty object.
// Cost: linear in the number of candidate models.

import { arr, get, isNum } from './format.js';

/** What a statistical test concluded, from whichever field the report uses. */
export function verdictOf(t, yesWord, noWord) {
  if (t === null || t === undefined) return null;
  if (typeof t === 'boolean') return { ok: t, text: t ? yesWord : noWord };
  if (typeof t === 'string') return { ok: !/not|non|reject|fail/i.test(t), text: t.replace(/_/g, ' ') };
  if (typeof t !== 'object') return null;
  if (typeof t.verdict === 'string' || typeof t.verdict === 'boolean') return verdictOf(t.verdict, yesWord, noWord);
  for (const k of ['stationary', 'is_stationary', 'normal', 'is_normal', 'random', 'passed', 'pass', 'accepted', 'white']) {
    if (typeof t[k] === 'boolean') return { ok: t[k], text: t[k] ? yesWord : noWord };
  }
  for (const k of ['reject', 'rejected', 'rejects_null']) {
    if (typeof t[k] === 'boolean') return { ok: !t[k], text: t[k] ? noWord : yesWord };
  }
  return null;
}

/** The object that holds candidates, selected, criterion and reason: the identification
 * itself, or a `selection` inside it. */
export function selectionOf(report) {
  const id = get(report, 'identification');
  if (id && typeof id === 'object' && id.selection && typeof id.selection === 'object') return id.selection;
  return id && typeof id === 'object' ? id : {};
}

/** The selected candidate (selected may be an index, a name or an object). */
export function selectedCandidate(report) {
  const sel = selectionOf(report);
  const cands = arr(get(sel, 'candidates'));
  const s = get(sel, 'selected');
  if (isNum(s)) return { index: s, cand: cands[s] || null };
  const name = typeof s === 'string' ? s : get(s, 'name');
  if (name !== undefined) {
    const i = cands.findIndex((c) => c && c.name === name);
    return { index: i, cand: i >= 0 ? cands[i] : (typeof s === 'object' ? s : null), name };
  }
  return { index: -1, cand: null };
}

/** "ARMA(p,q)" or "AR(p)" of a model {name?, phi, theta}. */
export function modelName(m, fallback) {
  if (!m) return fallback || '\u2014';
  if (m.name) return m.name;
  const p = arr(m.phi).length;
  const q = arr(m.theta).length;
  return q ? `ARMA(${p},${q})` : `AR(${p})`;
}
