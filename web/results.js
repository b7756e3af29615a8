// results.js - the results view of one finished job (#/results/<job>): the summary cards,
// the Allan deviation, ACF/PACF and residual PSD plots, the candidate table, the zoomable
// raw vs compensated trace and the downloads.
//
// Contract: everything shown comes from GET /v1/jobs/{id}, /result and /preview; every card
// and plot reads the report through get() and shows a dash or "no data" when a field is
// missing, so a partial report never breaks the page, and a part that throws is reported
// under the title while the rest is still drawn. When everything is drawn, body carries
// data-results-ready=<job id> (the browser test waits on it).
// A report of several channels (its `channels` sections) gets a channel switcher: the cards,
// plots, trace and downloads then show the chosen channel's section (position i, sent as
// `channel=i` to /preview and /corrected); one channel shows no switcher.
// Cost: three requests per job, one more per zoom step of the trace or channel switch;
// drawing is linear in the report's points and the plot width.

import { api } from './api.js';
import { badge, beforeAfter, card, num } from './cards.js';
import { renderCalibration } from './calibration.js';
import { $, $$, h, toast } from './dom.js';
import { fig, setExportTag } from './figures.js';
import { arr, fmtDuration, fmtFixed, fmtInt, fmtNum, fmtSeconds, fmtTime, get, isNum, shortId, subscript } from './format.js';
import { COLORS, download } from './plot.js';
import { modelName, selectedCandidate, selectionOf, verdictOf } from './report.js';

const state = {
  jobId: null,
  report: null,
  job: null,
  preview: null,
  range: null,
  // Position of the shown channel among the report's `channels` sections (0: the top level).
  channel: 0,
};

/** The report of the shown channel: its section's, or the whole report's for one channel. */
function shownReport() {
  const sections = arr(get(state.report, 'channels'));
  return sections.length ? get(sections[state.channel], 'report') || state.report : state.report;
}

function paramList(symbol, values, field) {
  // The space between two parameters is outside them: a line may break there.
  return arr(values).flatMap((v, i) => [h('span', { class: 'param' }, `${symbol}${subscript(i + 1)} = `, num(v, `${field}.${i}`)), ' ']);
}

/** "minimum after 0.19 nm at 0.3 s" from {tau_s, deviation_nm} (or a bare number). */
function minimumLine(which, m, field) {
  if (m === null || m === undefined) return null;
  const key = isNum(m) ? null : ['deviation_nm', 'deviation'].find((k) => isNum(m[k]));
  const value = isNum(m) ? m : key ? m[key] : undefined;
  return h('div', { class: 'sub' }, `minimum ${which} `, num(value, key ? `${field}.${key}` : field), ' nm',
    isNum(get(m, 'tau_s')) ? ` at \u03c4 = ${fmtNum(m.tau_s)} s` : '');
}

/** "runs 17, accepted in (11, 24]" of a runs test, when the report has the counts. */
function runsLine(label, t, field) {
  if (!t || !isNum(t.runs)) return null;
  return h('div', { class: 'sub' }, `runs (${label}) `, num(t.runs, `${field}.runs`),
    isNum(t.accept_lower) && isNum(t.accept_upper) ? `, random if in (${t.accept_lower}, ${t.accept_upper}]` : '');
}

/** The Ljung-Box test that decides whiteness (the longest lag with a p-value, as the
 * selection's own reason uses) and whether it fails at the 5 % level. */
export function whiteness(cand) {
  const lb = arr(get(cand, 'ljung_box')).filter((t) => t && isNum(t.p_value));
  if (!lb.length) return null;
  const t = lb[lb.length - 1];
  return { lag: t.lag, p: t.p_value, white: t.p_value >= 0.05 };
}

/** One sentence on what the compensation did to the variance. */
export function varianceSentence(before, after) {
  if (!isNum(before) || !isNum(after) || before <= 0) return null;
  const change = (1 - after / before) * 100;
  const pct = Math.abs(change) < 10 ? Math.abs(change).toFixed(1) : Math.abs(change).toFixed(0);
  if (Math.abs(change) < 2) return { warn: true, text: `variance changed by ${pct} %: the filter removed almost nothing` };
  if (change > 0) return { warn: false, text: `variance reduced by ${pct} %: the filter removed that share of the fluctuation` };
  return { warn: true, text: `variance grew by ${pct} %: the compensated trace fluctuates more than the raw one` };
}

/** Where the rate of a trace came from, as this page recorded it at upload; '' if unknown. */
function rateSource(traceId) {
  try {
    const m = JSON.parse(sessionStorage.getItem('driftlab-rate-source') || '{}');
    return m[traceId] || '';
  } catch (_) {
    return '';
  }
}

function note(text, warn, tag) {
  if (!text) return null;
  return h('div', { class: `note${warn ? ' warn' : ''}`, 'data-warning': warn ? tag : null, text });
}

function renderCards(report, job) {
  const box = $('#cards');
  box.textContent = '';
  const t = get(report, 'trace') || {};
  const source = job ? rateSource(job.trace_id) : '';
  box.appendChild(card('Samples',
    h('div', { class: 'big' }, num(t.samples, 'trace.samples', '', fmtInt)),
    h('div', { class: 'sub' }, 'at ', num(t.rate_hz, 'trace.rate_hz', '', fmtInt), ' Hz',
      source ? h('span', { 'data-rate-source': '', text: ` (${source})` }) : null)));
  box.appendChild(card('Duration',
    h('div', { class: 'big' }, num(t.duration_s, 'trace.duration_s'), h('span', { class: 'sub', text: ' s' })),
    h('div', { class: 'sub', text: job && isNum(job.run_s) ? `analysed in ${fmtSeconds(job.run_s)}` : '' })));
  // The Kalman method reports under `compensation`, the drift method under `drift`.
  const drift = get(report, 'drift');
  const section = get(report, 'compensation') ? 'compensation' : (drift ? 'drift' : 'compensation');
  const c = get(report, section) || {};
  const vs = varianceSentence(c.variance_before_nm2, c.variance_after_nm2);
  box.appendChild(card('Variance raw \u2192 compensated',
    beforeAfter(c.variance_before_nm2, c.variance_after_nm2, `${section}.variance_before_nm2`, `${section}.variance_after_nm2`, 'nm\u00b2'),
    section === 'compensation' ? note(vs && vs.text, vs && vs.warn, 'negligible-reduction') : null,
    section === 'compensation'
      ? h('div', { class: 'sub' }, 'reduction ratio (raw/compensated) ', num(c.reduction_ratio, 'compensation.reduction_ratio'))
      : h('div', { class: 'sub', text: 'the drift estimated by the structural model, subtracted; the bead\u2019s own motion stays' })));
  if (drift) {
    box.appendChild(card('Drift',
      h('div', { class: 'big' }, num(drift.diffusion_nm_per_sqrt_s, 'drift.diffusion_nm_per_sqrt_s'), h('span', { class: 'sub', text: ' nm/\u221as' })),
      h('div', { class: 'sub' }, 'diffusion ', num(drift.diffusion_nm2_per_s, 'drift.diffusion_nm2_per_s'), ' nm\u00b2/s; ',
        num(isNum(drift.drift_variance_share) ? drift.drift_variance_share * 100 : null, 'drift.drift_variance_share_pct'), ' % of the variance'),
      isNum(drift.slope_nm_per_s) ? h('div', { class: 'sub' }, 'slope ', num(drift.slope_nm_per_s, 'drift.slope_nm_per_s'), ' nm/s') : null,
      isNum(drift.drift_dominates_from_s)
        ? h('div', { class: 'sub' }, 'drift dominates averages longer than ', num(drift.drift_dominates_from_s, 'drift.drift_dominates_from_s'), ' s')
        : null,
      note(drift.verdict, !drift.drift_detected, 'no-drift')));
  }
  const { cand, name } = selectedCandidate(report);
  const model = get(report, 'compensation.model');
  const mfield = model ? 'compensation.model' : null;
  const m = model || cand;
  const sigma2 = model ? model.sigma2 : cand && cand.sigma2_nm2;
  const w = whiteness(cand);
  box.appendChild(card('Selected model',
    h('div', { class: 'big', 'data-field': 'model-name', text: name || modelName(cand, modelName(model)) }),
    h('div', { class: 'sub' },
      m ? paramList('\u03c6', m.phi, mfield ? `${mfield}.phi` : 'candidate.phi') : null,
      m ? paramList('\u03b8', m.theta, mfield ? `${mfield}.theta` : 'candidate.theta') : null,
      m ? h('span', null, '\u03c3\u00b2 = ', num(sigma2, model ? 'compensation.model.sigma2' : 'candidate.sigma2_nm2'), ' nm\u00b2') : null),
    h('div', { class: 'sub', text: selectionOf(report).criterion ? `the drift model the filter uses, selected by ${String(selectionOf(report).criterion).toUpperCase()}` : '' }),
    w ? note(w.white
      ? `residuals white: Ljung\u2013Box p = ${fmtNum(w.p, 3)} at lag ${w.lag}`
      : `residuals not white: Ljung\u2013Box p = ${fmtNum(w.p, 3)} at lag ${w.lag} (below 0.05); the model leaves correlated drift unexplained`,
    !w.white, 'residuals-not-white') : null));
  const a = get(report, 'allan') || {};
  const taus = arr(get(a, 'before.points')).map((q) => q && q.tau_s).filter(isNum);
  const maxTau = taus.length ? Math.max(...taus) : null;
  const missing = !isNum(a.at_1s_before_nm) || !isNum(a.at_1s_after_nm);
  box.appendChild(card('Allan deviation at \u03c4 = 1 s',
    beforeAfter(a.at_1s_before_nm, a.at_1s_after_nm, 'allan.at_1s_before_nm', 'allan.at_1s_after_nm', 'nm'),
    missing
      ? note(`not available: the longest \u03c4 computed is ${maxTau ? fmtDuration(maxTau) : 'none'}${isNum(t.duration_s) ? ` for this ${fmtDuration(t.duration_s)} trace` : ''}; \u03c4 = 1 s needs a longer record`, true, 'no-tau-1s')
      : h('div', { class: 'sub', text: 'how far the mean position wanders over 1 s (lower is steadier)' }),
    minimumLine('raw', a.minimum_before, 'allan.minimum_before'),
    minimumLine('compensated', a.minimum_after, 'allan.minimum_after')));
  const p = get(report, 'preprocessing') || {};
  box.appendChild(card('Stationarity and normality',
    h('div', null,
      badge(verdictOf(p.runs_mean, 'stationary', 'not stationary'), 'runs test, mean'),
      badge(verdictOf(p.runs_mean_square, 'stationary', 'not stationary'), 'runs test, mean square'),
      badge(verdictOf(p.normality, 'normal', 'not normal'), 'normality')),
    runsLine('mean', p.runs_mean, 'preprocessing.runs_mean'),
    runsLine('mean square', p.runs_mean_square, 'preprocessing.runs_mean_square'),
    h('div', { class: 'sub' }, 'skewness ', num(get(p, 'moments.skewness'), 'preprocessing.moments.skewness'),
      ', kurtosis ', num(get(p, 'moments.kurtosis'), 'preprocessing.moments.kurtosis'),
      isNum(get(p, 'normality.jarque_bera_p')) ? h('span', null, ', Jarque\u2013Bera p = ', num(p.normality.jarque_bera_p, 'preprocessing.normality.jarque_bera_p')) : null),
    h('div', { class: 'sub', text: 'the ARMA model assumes a stationary trace' })));
}

function lagsFor(values, maxLag, first) {
  // ACF usually starts at lag 0 (length max_lag + 1), PACF at lag 1 (length max_lag).
  const n = values.length;
  let start = first;
  if (isNum(maxLag)) start = n === maxLag + 1 ? 0 : n === maxLag ? 1 : first;
  return values.map((_, i) => i + start);
}

function renderCorrelogram(report) {
  const cg = get(report, 'identification.correlogram') || {};
  const band = cg.band;
  for (const [id, key, title, first] of [['fig-acf', 'acf', 'ACF', 0], ['fig-pacf', 'pacf', 'PACF', 1]]) {
    const ys = arr(cg[key]);
    const lags = lagsFor(ys, cg.max_lag, first);
    const bandVal = Array.isArray(band) ? (band.length === ys.length ? band : band.slice(-ys.length)) : band;
    const rate = get(report, 'trace.rate_hz');
    const dt = isNum(rate) && rate > 0 ? 1 / rate : null;
    fig(id, {
      xlabel: dt ? `lag (samples; 1 sample = ${fmtDuration(dt)})` : 'lag (samples)', ylabel: title, height: 280,
      readout: { x: (v) => `lag ${fmtInt(v)} samples${dt ? ` = ${fmtDuration(v * dt)}` : ''}` },
    });
    fig(id).setData([
      isNum(bandVal) || Array.isArray(bandVal) ? { kind: 'hband', x: lags, value: bandVal, color: COLORS.band, label: '\u00b1 confidence band' } : null,
      ys.length ? { kind: 'stems', x: lags, y: ys, color: COLORS.after, label: title, radius: 2.5 } : null,
    ]);
  }
}

function allanLayers(points, color, label, dash) {
  const p = arr(points).filter((q) => q && isNum(q.tau_s) && isNum(q.deviation));
  if (!p.length) return [];
  const x = p.map((q) => q.tau_s);
  return [
    { kind: 'errorbars', x, lo: p.map((q) => q.lower), hi: p.map((q) => q.upper), color },
    { kind: 'line', x, y: p.map((q) => q.deviation), color, dash },
    { kind: 'markers', x, y: p.map((q) => q.deviation), lo: p.map((q) => q.lower), hi: p.map((q) => q.upper), color, label, radius: 3 },
  ];
}

/** The deviations a report may carry (`allan.family`, beside ADEV's before/after). */
const DEVIATIONS = {
  adev: { title: 'Allan deviation', axis: 'Allan deviation (nm)', unit: 'nm', note: 'Overlapping Allan deviation' },
  mdev: { title: 'Modified Allan deviation', axis: 'modified Allan deviation (nm)', unit: 'nm', note: 'Modified Allan deviation' },
  hdev: { title: 'Hadamard deviation', axis: 'Hadamard deviation (nm)', unit: 'nm', note: 'Overlapping Hadamard deviation (blind to a linear drift)' },
  tdev: { title: 'Time deviation', axis: 'time deviation (nm s)', unit: 'nm s', note: 'Time deviation, \u03c4 MDEV / \u221a3,' },
  totdev: { title: 'Total deviation', axis: 'total deviation (nm)', unit: 'nm', note: 'Total deviation' },
};
let allanChoice = 'adev';

function renderAllan(report) {
  const a = get(report, 'allan') || {};
  const family = arr(a.family).filter((f) => f && DEVIATIONS[f.deviation]);
  const names = ['adev', ...family.map((f) => f.deviation)];
  if (!names.includes(allanChoice)) allanChoice = 'adev';
  const select = $('#allan-deviation');
  if (select) {
    select.replaceChildren(...names.map((n) => h('option', { value: n, text: n.toUpperCase() })));
    select.value = allanChoice;
    select.hidden = names.length < 2;
    select.onchange = () => {
      allanChoice = select.value;
      renderAllan(report);
    };
  }
  const chosen = family.find((f) => f.deviation === allanChoice);
  const side = (k) => (chosen ? get(chosen, `${k}.points`) : get(a, `${k}.points`) || (Array.isArray(a[k]) ? a[k] : [])) || [];
  const d = DEVIATIONS[allanChoice];
  const title = $('#fig-allan .fig-title');
  if (title) title.textContent = d.title;
  const note = $('#allan-note');
  if (note) note.textContent = `${d.note} with confidence intervals (error bars).`;
  const guides = $('#allan-guides');
  if (guides) guides.onchange = () => renderAllan(report);
  const before = allanLayers(side('before'), COLORS.before, 'raw');
  fig('fig-allan', {
    xscale: 'log', yscale: 'log', xlabel: '\u03c4 (s)', ylabel: d.axis, height: 320,
    readout: { x: (v) => `\u03c4 = ${fmtDuration(v)}`, yunit: d.unit },
  }).setData([
    ...(guides && !guides.checked ? [] : slopeGuides(before)),
    ...before,
    ...allanLayers(side('after'), COLORS.after, 'compensated'),
  ]);
}

/** The noise slopes of an Allan plot (frequency-data convention: positions), each through
 * the middle point of the raw curve (in the order of tau), so that every line crosses the
 * data and stays in view on both sides of it. */
export const SLOPES = [
  [-1, '\u03c4\u207b\u00b9'], [-0.5, '\u03c4\u207b\u00bd'], [0, '\u03c4\u2070'], [0.5, '\u03c4\u207a\u00bd'], [1, '\u03c4\u207a\u00b9'],
];

function slopeGuides(layers) {
  const m = layers.find((L) => L.kind === 'markers');
  if (!m) return [];
  const drawn = m.x.map((x, k) => k).filter((k) => m.x[k] > 0 && m.y[k] > 0);
  if (!drawn.length) return [];
  const i = drawn[Math.floor(drawn.length / 2)];
  return SLOPES.map(([slope, label]) => ({ kind: 'guide', slope, at: [m.x[i], m.y[i]], label }));
}

function renderPsd(report) {
  const { cand } = selectedCandidate(report);
  const psd = (cand && cand.residual_psd) || {};
  const f = arr(psd.frequency_hz);
  const d = arr(psd.density_nm2_per_hz);
  fig('fig-psd', {
    xscale: 'log', yscale: 'log', xlabel: 'frequency (Hz)', ylabel: 'PSD (nm\u00b2/Hz)', height: 320,
    readout: { x: (v) => `f = ${fmtNum(v)} Hz`, yunit: 'nm\u00b2/Hz' },
  }).setData(
    f.length && d.length ? [{ kind: 'line', x: f, y: d, color: COLORS.third, label: `residual of ${modelName(cand)}` }] : [],
  );
  const welch = isNum(psd.segments) && isNum(psd.segment_len)
    ? ` Welch: ${psd.segments} ${psd.overlap === 'half' ? 'half-overlapping' : 'disjoint'} Hann segments of ${psd.segment_len} samples.`
    : '';
  $('#psd-note').textContent = (isNum(psd.flatness)
    ? `Spectral flatness ${fmtNum(psd.flatness)} (1 = perfectly white).`
    : 'A white residual has a flat spectrum.') + welch;
}

function renderCandidates(report) {
  const tbody = $('#candidates tbody');
  tbody.textContent = '';
  const cands = arr(selectionOf(report).candidates);
  const { index } = selectedCandidate(report);
  const list = (xs) => (arr(xs).length ? arr(xs).map((v) => fmtNum(v)).join(', ') : '\u2014');
  cands.forEach((c, i) => {
    if (!c) return;
    const lbs = arr(c.ljung_box).map((t) => h('span', { class: 'nowrap', text: `p(${t.lag}) = ${fmtNum(t.p_value, 3)}` }));
    const lb = lbs.length ? lbs.flatMap((e, j) => (j ? ['; ', e] : [e])) : ['\u2014'];
    const sel = i === index;
    tbody.appendChild(h('tr', { class: sel ? 'selected' : '', 'aria-selected': sel ? 'true' : 'false', 'data-candidate': c.name },
      h('td', null, c.name || `#${i + 1}`, sel ? h('span', { class: 'visually-hidden', text: ' (selected)' }) : null),
      h('td', { text: list(c.phi) }), h('td', { text: list(c.theta) }),
      h('td', { class: 'num', text: fmtNum(c.sigma2_nm2) }), h('td', { class: 'num', text: fmtFixed(c.loglik) }),
      h('td', { class: 'num', text: fmtFixed(c.aic) }), h('td', { class: 'num', text: fmtFixed(c.bic) }),
      h('td', null, ...lb), h('td', { text: c.error ? String(c.error) : '' })));
  });
  if (!cands.length) tbody.appendChild(h('tr', null, h('td', { colspan: 9, class: 'meta', text: 'No candidate models in this report.' })));
  const sel = selectionOf(report);
  const reason = sel.reason ? String(sel.reason) : '';
  $('#selection-reason').textContent = [sel.criterion ? `Selected by ${String(sel.criterion).toUpperCase()}.` : '',
    reason ? reason.charAt(0).toUpperCase() + reason.slice(1) + (/[.!]$/.test(reason) ? '' : '.') : ''].join(' ').trim();
}

// The trace plot: min/max envelopes from /v1/jobs/{id}/preview, refetched for each zoom.
async function loadTrace(range) {
  const jobId = state.jobId;
  const f = fig('fig-trace', {
    xlabel: 'time (s)', ylabel: 'position (nm)', height: 320,
    readout: { x: (v) => `t = ${fmtNum(v, 6)} s`, yunit: 'nm' },
    zoom: {
      onZoom: (t0, t1) => zoomTo(t0, t1),
      onReset: () => loadTrace(null),
    },
  });
  const n = get(state.job, 'samples') || get(state.report, 'trace.samples');
  const rate = get(state.job, 'rate_hz') || get(state.report, 'trace.rate_hz');
  const points = Math.min(4000, Math.max(200, Math.floor(f.width())));
  const q = new URLSearchParams({ points: String(points) });
  if (state.channel) q.set('channel', String(state.channel));
  if (range) {
    q.set('start', String(range[0]));
    q.set('end', String(range[1]));
  }
  let pv;
  try {
    pv = await api.get(`/v1/jobs/${jobId}/preview?${q}`);
  } catch (e) {
    $('#trace-note').textContent = `The trace could not be loaded: ${e.message}`;
    f.setData([]);
    return;
  }
  if (state.jobId !== jobId) return;
  state.preview = pv;
  state.range = [pv.start, pv.end];
  drawTrace();
  const fr = pv.rate_hz || rate;
  $('#trace-note').textContent = `${fmtInt(pv.end - pv.start)} of ${fmtInt(pv.samples || n)} samples shown (${fmtNum(pv.start / fr)} to ${fmtNum(pv.end / fr)} s), ` +
    (pv.bucket_samples > 1 ? `min/max of every ${fmtInt(pv.bucket_samples)} samples. ` : 'every sample. ') +
    'Drag across the plot to zoom in, double-click to reset.';
}

function drawTrace() {
  const pv = state.preview;
  if (!pv) return;
  const rate = pv.rate_hz;
  const per = pv.bucket_samples || 1;
  const demean = $('#trace-demean').checked;
  const layer = (env, color, label, opacity) => {
    if (!env || !Array.isArray(env.min_nm)) return null;
    const off = demean && isNum(env.mean_nm) ? env.mean_nm : 0;
    const x = env.min_nm.map((_, i) => (pv.start + (i + 0.5) * per) / rate);
    return { kind: 'envelope', x, lo: env.min_nm.map((v) => v - off), hi: env.max_nm.map((v) => v - off), color, label, opacity };
  };
  // The compensated band is drawn opaque over a light raw band, so the two never mix into
  // one grey.
  // The drift method's removed drift, on the raw trace's scale, as a line over both bands.
  const drift = pv.drift && Array.isArray(pv.drift.min_nm) ? pv.drift : null;
  const driftOff = demean && isNum(get(pv, 'raw.mean_nm')) ? pv.raw.mean_nm : 0;
  fig('fig-trace').setData([
    layer(pv.raw, COLORS.before, demean ? 'raw (mean subtracted)' : 'raw', 0.35),
    layer(pv.compensated, COLORS.after, demean ? 'compensated (mean subtracted)' : 'compensated', 0.85),
    drift ? {
      kind: 'line',
      x: drift.min_nm.map((_, i) => (pv.start + (i + 0.5) * per) / rate),
      y: drift.min_nm.map((v, i) => (v + drift.max_nm[i]) / 2 - driftOff),
      color: COLORS.third,
      label: 'drift removed',
    } : null,
  ], [pv.start / rate, pv.end / rate]);
  const offset = $('#trace-offset');
  const rm = get(pv, 'raw.mean_nm');
  const cm = get(pv, 'compensated.mean_nm');
  const removed = get(shownReport(), 'preprocessing.mean_removed_nm');
  offset.textContent = !demean && isNum(rm) && isNum(cm)
    ? `Means kept: the raw trace sits at ${fmtNum(rm)} nm and the compensated one at ${fmtNum(cm)} nm, because the analysis removes the trace's mean` +
      `${isNum(removed) ? ` (${fmtNum(removed)} nm)` : ''} before filtering; tick “subtract means” to overlay them.`
    : '';
}

function zoomTo(t0, t1) {
  const pv = state.preview;
  if (!pv) return;
  const n = pv.samples;
  let a = Math.max(0, Math.floor(t0 * pv.rate_hz));
  let b = Math.min(n, Math.ceil(t1 * pv.rate_hz));
  if (b - a < 20) {
    const c = Math.floor((a + b) / 2);
    a = Math.max(0, c - 10);
    b = Math.min(n, a + 20);
  }
  loadTrace([a, b]);
}

function zoomButton(kind) {
  const pv = state.preview;
  if (!pv) return;
  if (kind === 'reset') {
    loadTrace(null);
    return;
  }
  const [a, b] = state.range || [0, pv.samples];
  const len = b - a;
  const c = (a + b) / 2;
  let na = a;
  let nb = b;
  if (kind === 'in') {
    na = c - len / 8;
    nb = c + len / 8;
  } else if (kind === 'out') {
    na = c - len * 2;
    nb = c + len * 2;
  } else if (kind === 'left') {
    na = a - len / 2;
    nb = b - len / 2;
  } else if (kind === 'right') {
    na = a + len / 2;
    nb = b + len / 2;
  }
  const width = Math.min(pv.samples, Math.max(20, nb - na));
  na = Math.max(0, Math.min(pv.samples - width, Math.round(na)));
  loadTrace([na, Math.round(na + width)]);
}

function setLink(id, url, name) {
  const a = document.getElementById(id);
  if (url) {
    a.href = url;
    a.setAttribute('download', name);
    a.removeAttribute('aria-disabled');
  } else {
    a.removeAttribute('href');
    a.setAttribute('aria-disabled', 'true');
  }
}

/** Loads and draws the results of a job. */
export async function loadResults(jobId) {
  const t0 = performance.now();
  state.jobId = jobId;
  setExportTag(shortId(jobId));
  state.report = null;
  state.preview = null;
  delete document.body.dataset.resultsReady;
  $('#results-error').textContent = '';
  $('#result-meta').textContent = `job ${jobId}`;
  let job;
  try {
    job = await api.get(`/v1/jobs/${jobId}`);
    if (job.status === 'queued' || job.status === 'running') {
      $('#results-error').textContent = `This job is ${job.status}; the results appear when it is done.`;
      job = await api.pollJob(jobId);
      $('#results-error').textContent = '';
    }
    if (job.status !== 'done') {
      $('#results-error').textContent = `This job ${job.status === 'failed' ? 'failed' : 'was ' + job.status}: ${job.error || 'no reason recorded'}.`;
      return;
    }
  } catch (e) {
    $('#results-error').textContent = e.message;
    return;
  }
  if (state.jobId !== jobId) return;
  state.job = job;
  let report;
  try {
    report = await api.get(`/v1/jobs/${jobId}/result`);
  } catch (e) {
    $('#results-error').textContent = e.message;
    return;
  }
  if (state.jobId !== jobId) return;
  state.report = report;
  state.channel = 0;
  $('#result-meta').textContent = `job ${shortId(jobId)} \u00b7 trace ${shortId(job.trace_id)} \u00b7 finished ${fmtTime(job.finished_at)}` +
    (report.software_version ? ` \u00b7 driftlab ${report.software_version}` : '');
  setLink('dl-report', `/v1/jobs/${jobId}/result`, `report-${jobId}.json`);
  const sections = arr(report.channels);
  const pick = $('#result-channel');
  pick.replaceChildren(...sections.map((c, i) => h('option', { value: String(i) }, String(get(c, 'name') ?? `channel ${i}`))));
  $('#channel-pick').hidden = sections.length < 2;
  await showChannel(0);
  if (state.jobId !== jobId) return;
  const ms = performance.now() - t0;
  document.body.dataset.resultsReady = jobId;
  document.body.dataset.resultsMs = String(Math.round(ms));
  document.body.dataset.resultsAt = String(Math.round(performance.now()));
}


/** Draws the cards, plots, trace and download links of analysed channel `i`. */
async function showChannel(i) {
  const jobId = state.jobId;
  state.channel = i;
  const ch = i ? `&channel=${i}` : '';
  setLink('dl-csv', `/v1/jobs/${jobId}/corrected?format=csv${ch}`, `corrected-${jobId}${i ? '-' + i : ''}.csv`);
  setLink('dl-f64', `/v1/jobs/${jobId}/corrected?format=f64${ch}`, `corrected-${jobId}${i ? '-' + i : ''}.f64`);
  setLink('dl-npy', `/v1/jobs/${jobId}/corrected?format=npy${ch}`, `corrected-${jobId}${i ? '-' + i : ''}.npy`);
  const report = shownReport();
  const render = [renderCards, renderCalibration, renderAllan, renderCorrelogram, renderPsd, renderCandidates];
  for (const r of render) {
    try {
      r(report, state.job);
    } catch (e) {
      // A malformed part of a report must not take the rest of the page with it.
      $('#results-error').textContent = `Part of the report could not be shown: ${e.message}`;
    }
  }
  await loadTrace(null);
}

/** Downloads through fetch when a token must be sent (links cannot carry the header). */
export function setupResults() {
  for (const id of ['dl-report', 'dl-csv', 'dl-f64', 'dl-npy']) {
    const a = document.getElementById(id);
    a.addEventListener('click', async (ev) => {
      if (!api.token || !a.href) return;
      ev.preventDefault();
      try {
        download(await api.blob(a.href), a.getAttribute('download'));
      } catch (e) {
        toast(`Download failed: ${e.message}`);
      }
    });
  }
  $('#trace-demean').addEventListener('change', drawTrace);
  $('#result-channel').addEventListener('change', (ev) => showChannel(Number(ev.target.value) || 0));
  for (const b of $$('[data-zoom]')) b.addEventListener('click', () => zoomButton(b.dataset.zoom));
  $('#live-from-job').addEventListener('click', () => {
    if (state.job) location.hash = `#/live?trace=${state.job.trace_id}&job=${state.job.id}`;
  });
}
