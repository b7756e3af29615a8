// calibration.js - the trap calibration of a finished job (report section `calibration`): a
// card with kappa, fc, D, Rd and Rf (with standard errors), a card with the three
// stiffnesses (power spectrum, Allan-variance fit, equipartition) and their consistency
// verdict, and two plots: the blocked power spectrum with the fitted model, and the fit's
// residuals sqrt(n_b) (P/P_model - 1).
//
// Contract: renderCalibration(report) shows #calibration only when the report has the
// section, and hides it otherwise; every number goes through num() (data-field is the
// report path, data-value the exact value); a missing field shows as a dash.
// Cost: linear in the blocked spectrum's points.

import { card, num } from './cards.js';
import { $, h } from './dom.js';
import { fig } from './figures.js';
import { arr, fmtNum, get, isNum } from './format.js';
import { COLORS } from './plot.js';

const METHOD = { spectrum: 'power spectrum', allan: 'Allan variance', equipartition: 'equipartition' };

/** "value +- error unit" with both numbers traceable to the report. */
function withError(value, error, field, errorField, unit) {
  return h('div', { class: 'sub' },
    num(value, field), ' \u00b1 ', num(error, errorField), unit ? ` ${unit}` : '');
}

function fitCard(c) {
  const s = c.sensitivity;
  const volts = c.signal_unit === 'V';
  const dUnit = volts ? 'V\u00b2/s' : 'nm\u00b2/s';
  return card('Trap calibration',
    h('div', { class: 'big' }, num(get(c, 'physics.kappa_pn_per_nm'), 'calibration.physics.kappa_pn_per_nm'),
      h('span', { class: 'sub', text: ' pN/nm' })),
    h('div', { class: 'sub' }, '\u03ba \u00b1 ', num(get(c, 'physics.kappa_std_error'), 'calibration.physics.kappa_std_error'), ' pN/nm'),
    h('div', { class: 'sub' }, 'f', h('sub', { text: 'c' }), ' ',
      num(c.fc_hz, 'calibration.fc_hz'), ' \u00b1 ', num(c.fc_std_error, 'calibration.fc_std_error'), ' Hz'),
    h('div', { class: 'sub' }, 'D ', num(c.diffusion, 'calibration.diffusion'), ' \u00b1 ',
      num(c.diffusion_std_error, 'calibration.diffusion_std_error'), ` ${dUnit}`),
    s ? h('div', { class: 'sub' }, 'R', h('sub', { text: 'd' }), ' ', num(s.rd_um_per_v, 'calibration.sensitivity.rd_um_per_v'),
      ' \u00b1 ', num(s.rd_std_error, 'calibration.sensitivity.rd_std_error'), ' \u00b5m/V') : null,
    s ? h('div', { class: 'sub' }, 'R', h('sub', { text: 'f' }), ' ', num(s.rf_pn_per_v, 'calibration.sensitivity.rf_pn_per_v'),
      ' \u00b1 ', num(s.rf_std_error, 'calibration.sensitivity.rf_std_error'), ' pN/V') : null,
    isNum(c.f_diode_hz) ? h('div', { class: 'sub' }, 'diode f ', num(c.f_diode_hz, 'calibration.f_diode_hz'), ' Hz, \u03b1 ',
      num(c.alpha, 'calibration.alpha')) : null,
    h('div', { class: 'sub' }, '\u03c7\u00b2/dof ', num(c.chi2_per_dof, 'calibration.chi2_per_dof'), ', support ',
      num(isNum(c.support) ? c.support * 100 : null, 'calibration.support_pct'), ' %'),
    h('div', { class: 'sub', 'data-scale-source': c.scale_source || '', text: scaleSentence(c.scale_source) }));
}

function scaleSentence(source) {
  if (source === 'calibration') return 'nm scale of the analysis: this calibration\u2019s Rd';
  if (source === 'trace') return 'nm scale of the analysis: the recorded scale_nm_per_v';
  if (source === 'nm') return 'recorded in length units';
  return '';
}

function stiffnessCard(c) {
  const v = c.consistency;
  const rows = arr(get(v, 'kappa')).map((e, i) => h('div', { class: 'sub', 'data-method': e.method },
    `${METHOD[e.method] || e.method}: `, num(e.value, `calibration.consistency.kappa.${i}.value`), ' \u00b1 ',
    num(e.std_error, `calibration.consistency.kappa.${i}.std_error`), ' pN/nm'));
  const worst = arr(get(v, 'comparisons')).reduce((a, b) => (a && a.z >= b.z ? a : b), null);
  const verdict = v
    ? h('span', { class: `badge ${v.consistent ? 'good' : 'bad'}`, 'data-consistent': String(v.consistent),
      text: v.consistent ? 'consistent' : 'inconsistent' })
    : h('span', { class: 'badge unknown', text: 'no Allan-variance fit' });
  return card('Three stiffnesses',
    h('div', { class: 'badges' }, verdict),
    ...rows,
    worst ? h('div', { class: 'sub' }, `largest difference: ${worst.quantity} ${METHOD[worst.first] || worst.first} vs ${METHOD[worst.second] || worst.second}, `,
      num(worst.z, 'calibration.consistency.max_z'), ' combined standard errors') : null,
    v ? h('div', { class: 'sub', text: `rule: ${v.rule}` }) : null);
}

function drawSpectrum(c) {
  const s = c.spectrum || {};
  const f = arr(s.frequency_hz);
  const unit = c.signal_unit === 'V' ? 'V\u00b2/Hz' : 'nm\u00b2/Hz';
  fig('fig-calibration', {
    xscale: 'log', yscale: 'log', xlabel: 'frequency (Hz)', ylabel: `power (${unit})`, height: 320,
    readout: { x: (v) => `f = ${fmtNum(v)} Hz`, yunit: unit },
  }).setData(f.length ? [
    { kind: 'markers', x: f, y: arr(s.power), color: COLORS.before, label: `blocked spectrum (${s.points_per_block} points per block)`, radius: 2 },
    { kind: 'line', x: f, y: arr(s.model), color: COLORS.after, label: 'fitted model' },
  ] : []);
  fig('fig-calibration-residual', {
    xscale: 'log', xlabel: 'frequency (Hz)', ylabel: '\u221an_b (P/P_model \u2212 1)', height: 200,
    readout: { x: (v) => `f = ${fmtNum(v)} Hz` },
  }).setData(f.length ? [
    { kind: 'hband', x: f, value: 2, color: COLORS.band, label: '\u00b12' },
    { kind: 'markers', x: f, y: arr(s.residual), color: COLORS.third, label: 'residual', radius: 2 },
  ] : []);
}

/** Shows the report's calibration section, or hides the calibration part of the page. */
export function renderCalibration(report) {
  const box = $('#calibration');
  const c = get(report, 'calibration');
  const cards = $('#calibration-cards');
  cards.textContent = '';
  box.hidden = !c;
  if (!c) return;
  cards.appendChild(fitCard(c));
  cards.appendChild(stiffnessCard(c));
  drawSpectrum(c);
}
