// app.js - the driftlab dashboard: upload, results, jobs, live view, demo.
//
// Plain ES module, no framework, no third-party code; talks only to this origin's REST API
// (/v1/...) and WebSocket (/v1/stream). Every card and plot reads the report through get()
// and shows a dash or "no data" when a field is missing, so a partial report never breaks
// the page. Views are chosen by the URL hash: #/ (upload), #/results/<job>, #/jobs, #/live.

import { Figure, COLORS, download } from './plot.js';

const $ = (sel, root = document) => root.querySelector(sel);
const $$ = (sel, root = document) => Array.from(root.querySelectorAll(sel));

// ---------------------------------------------------------------- small helpers

/** Reads a dotted path ("a.b.c") from an object; undefined when any step is missing. */
export function get(obj, path) {
  let v = obj;
  for (const k of path.split('.')) {
    if (v === null || v === undefined || typeof v !== 'object') return undefined;
    v = v[k];
  }
  return v;
}
const isNum = (v) => typeof v === 'number' && Number.isFinite(v);
const arr = (v) => (Array.isArray(v) ? v : []);

/** A number for display: 4 significant digits, exponent form for extremes. */
export function fmtNum(v, digits = 4) {
  if (!isNum(v)) return '\u2014';
  if (v === 0) return '0';
  const a = Math.abs(v);
  if (a >= 1e6 || a < 1e-3) return v.toExponential(digits - 1).replace('e+', 'e');
  if (Number.isInteger(v) && a < 1e6) return String(v);
  return v.toPrecision(digits);
}
/** A large value whose differences matter (AIC, log-likelihood): fixed with one decimal. */
function fmtFixed(v) {
  if (!isNum(v)) return '\u2014';
  if (Math.abs(v) >= 1e12) return v.toExponential(6);
  const [i, f] = v.toFixed(1).split('.');
  return `${i.replace(/\B(?=(\d{3})+(?!\d))/g, '\u2009')}.${f}`;
}
/** An integer with thin-space thousands separators. */
function fmtInt(v) {
  if (!isNum(v)) return '\u2014';
  return Math.round(v).toString().replace(/\B(?=(\d{3})+(?!\d))/g, '\u2009');
}
function fmtBytes(n) {
  if (!isNum(n)) return '\u2014';
  const u = ['B', 'KiB', 'MiB', 'GiB', 'TiB'];
  let i = 0;
  while (n >= 1024 && i < u.length - 1) {
    n /= 1024;
    i++;
  }
  return `${i ? n.toFixed(1) : n} ${u[i]}`;
}
function fmtSeconds(s) {
  if (!isNum(s)) return '\u2014';
  if (s < 1) return `${(s * 1000).toFixed(0)} ms`;
  if (s < 120) return `${s.toFixed(s < 10 ? 2 : 1)} s`;
  return `${(s / 60).toFixed(1)} min`;
}
function fmtTime(iso) {
  if (!iso) return '\u2014';
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? iso : d.toLocaleString();
}
function h(tag, attrs, ...children) {
  const e = document.createElement(tag);
  if (attrs) {
    for (const [k, v] of Object.entries(attrs)) {
      if (v === undefined || v === null || v === false) continue;
      if (k === 'class') e.className = v;
      else if (k === 'text') e.textContent = v;
      else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
      else e.setAttribute(k, v === true ? '' : String(v));
    }
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    e.appendChild(typeof c === 'string' ? document.createTextNode(c) : c);
  }
  return e;
}
/** A number element the browser test can compare with the report: data-field + data-value. */
function num(value, field, cls, format) {
  return h('span', {
    class: `n ${cls || ''}`.trim(),
    'data-field': field,
    'data-value': isNum(value) ? String(value) : '',
    text: (format || fmtNum)(value),
  });
}
const SUB = '\u2080\u2081\u2082\u2083\u2084\u2085\u2086\u2087\u2088\u2089';
const subscript = (i) => String(i).split('').map((d) => SUB[Number(d)]).join('');
let toastTimer = 0;
function toast(text) {
  const t = $('#toast');
  t.textContent = text;
  t.hidden = false;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => {
    t.hidden = true;
  }, 4000);
}
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const shortId = (id) => (id ? String(id).slice(-8) : '');

// ---------------------------------------------------------------- API client

/** An error answer of the API (RFC 9457 problem+json) or of the network. */
class ApiProblem extends Error {
  constructor(status, detail, problem) {
    super(detail);
    this.status = status;
    this.problem = problem || null;
  }
}

const api = {
  token: sessionStorage.getItem('driftlab-token') || '',
  headers(extra) {
    const hd = Object.assign({}, extra || {});
    if (this.token) hd.Authorization = `Bearer ${this.token}`;
    return hd;
  },
  async problemOf(res) {
    const type = res.headers.get('content-type') || '';
    let problem = null;
    let detail = `${res.status} ${res.statusText}`;
    try {
      if (type.includes('json')) {
        problem = await res.json();
        if (problem && problem.detail) detail = problem.detail;
      } else {
        const text = await res.text();
        if (text) detail = text;
      }
    } catch (_) {
      /* keep the status line */
    }
    if (res.status === 401) needToken();
    return new ApiProblem(res.status, detail, problem);
  },
  async request(method, url, body) {
    const init = { method, headers: this.headers() };
    if (body !== undefined) {
      init.headers['Content-Type'] = 'application/json';
      init.body = JSON.stringify(body);
    }
    let res;
    try {
      res = await fetch(url, init);
    } catch (e) {
      throw new ApiProblem(0, `the server did not answer (${e.message}); is driftlab still running?`);
    }
    if (!res.ok) throw await this.problemOf(res);
    if (res.status === 204) return null;
    const type = res.headers.get('content-type') || '';
    return type.includes('json') ? res.json() : res.arrayBuffer();
  },
  get(url) {
    return this.request('GET', url);
  },
  post(url, body) {
    return this.request('POST', url, body);
  },
  del(url) {
    return this.request('DELETE', url);
  },
};

function needToken() {
  const bar = $('#token-bar');
  bar.hidden = false;
  $('#token').focus();
}

// ---------------------------------------------------------------- figures

const figures = {};
/** The Figure of a <figure id=...> element (created on first use). */
function fig(id, opts) {
  if (!figures[id]) {
    const box = document.getElementById(id);
    figures[id] = new Figure($('.fig-body', box), Object.assign({ name: box.dataset.name }, opts));
    for (const b of $$('[data-export]', box)) {
      b.addEventListener('click', async () => {
        const f = figures[id];
        const stem = `driftlab-${box.dataset.name}${state.jobId ? '-' + shortId(state.jobId) : ''}`;
        try {
          if (b.dataset.export === 'svg') f.exportSVG(`${stem}.svg`);
          else await f.exportPNG(`${stem}.png`);
        } catch (e) {
          toast(`Export failed: ${e.message}`);
        }
      });
    }
  }
  return figures[id];
}

// ---------------------------------------------------------------- routing

const state = {
  view: 'upload',
  jobId: null,
  report: null,
  job: null,
  preview: null,
  range: null,
  busy: null,
};

function show(view) {
  state.view = view;
  for (const s of $$('.view')) s.hidden = s.id !== `view-${view}`;
  for (const a of $$('[data-nav]')) {
    if (a.dataset.nav === view) a.setAttribute('aria-current', 'page');
    else a.removeAttribute('aria-current');
  }
}

async function route() {
  const hash = location.hash.replace(/^#\/?/, '');
  const [path, query] = hash.split('?');
  const [name, arg] = path.split('/');
  if (name === 'results' && arg) {
    show('results');
    await loadResults(arg);
  } else if (name === 'jobs') {
    show('jobs');
    await loadJobs(true);
  } else if (name === 'live') {
    show('live');
    await prepareLive(new URLSearchParams(query || ''));
  } else {
    show('upload');
  }
}

// ---------------------------------------------------------------- upload + job progress

const up = {
  xhr: null,
  jobId: null,
  cancelled: false,
};

function setUploadProgress(fraction, text) {
  $('#progress-block').hidden = false;
  const p = $('#upload-progress');
  if (fraction === null) p.removeAttribute('value');
  else p.value = fraction;
  $('#upload-text').textContent = text;
}
function setJobProgress(fraction, text) {
  $('#progress-block').hidden = false;
  const p = $('#job-progress');
  if (fraction === null) p.removeAttribute('value');
  else p.value = fraction;
  $('#job-text').textContent = text;
}
function setBusy(busy) {
  $('#upload-submit').disabled = busy;
  $('#demo').disabled = busy;
  $('#upload-cancel').disabled = !busy;
}
function uploadError(text) {
  $('#upload-error').textContent = text || '';
}

/** Client-side checks before a byte is sent; the API's own messages cover the rest. */
function checkUploadForm() {
  const file = $('#file').files[0];
  if (!file) return 'Choose a trace file first (or drop one on the box).';
  const rate = $('#f-rate').value.trim();
  if (rate !== '' && !(Number(rate) > 0)) {
    $('#f-rate').setAttribute('aria-invalid', 'true');
    return 'The sampling rate must be a positive number of Hz (or empty if the file carries it).';
  }
  $('#f-rate').removeAttribute('aria-invalid');
  if ($('#f-unit').value === 'v') {
    const s = Number($('#f-scale').value);
    if (!(Number.isFinite(s) && s !== 0)) {
      $('#f-scale').setAttribute('aria-invalid', 'true');
      return 'A volt trace needs its calibration in nm/V.';
    }
  }
  $('#f-scale').removeAttribute('aria-invalid');
  return null;
}

/** POST /v1/traces as a multipart form with upload progress (XMLHttpRequest). */
function uploadTrace(file) {
  const form = new FormData();
  const fmt = $('#f-format').value;
  if (fmt) form.append('format', fmt);
  const rate = $('#f-rate').value.trim();
  if (rate) form.append('rate_hz', rate);
  form.append('unit', $('#f-unit').value);
  if ($('#f-unit').value === 'v') form.append('scale_nm_per_v', $('#f-scale').value);
  const col = $('#f-column').value.trim();
  if (col) form.append('column', col);
  form.append('file', file, file.name);
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    up.xhr = xhr;
    xhr.open('POST', '/v1/traces');
    for (const [k, v] of Object.entries(api.headers())) xhr.setRequestHeader(k, v);
    xhr.responseType = 'json';
    xhr.upload.onprogress = (ev) => {
      if (ev.lengthComputable) {
        setUploadProgress(ev.loaded / ev.total, `${fmtBytes(ev.loaded)} of ${fmtBytes(ev.total)}`);
      } else {
        setUploadProgress(null, `${fmtBytes(ev.loaded)} sent`);
      }
    };
    xhr.upload.onload = () => setUploadProgress(1, 'sent; the server is reading the trace\u2026');
    xhr.onload = () => {
      up.xhr = null;
      const body = xhr.response;
      if (xhr.status === 201) resolve(body);
      else {
        if (xhr.status === 401) needToken();
        reject(new ApiProblem(xhr.status, (body && body.detail) || `${xhr.status} ${xhr.statusText}`, body));
      }
    };
    xhr.onerror = () => {
      up.xhr = null;
      reject(new ApiProblem(0, 'the upload failed: the server did not answer'));
    };
    xhr.onabort = () => {
      up.xhr = null;
      reject(new ApiProblem(0, 'upload cancelled'));
    };
    xhr.send(form);
  });
}

/** Polls a job until it ends; resolves with its final state. */
async function followJob(jobId) {
  up.jobId = jobId;
  for (;;) {
    const job = await api.get(`/v1/jobs/${jobId}`);
    if (job.status === 'queued') setJobProgress(0, 'queued');
    else if (job.status === 'running') {
      const f = get(job, 'progress.fraction');
      const stage = get(job, 'progress.stage') || 'starting';
      setJobProgress(isNum(f) ? f : null, `${stage}${isNum(f) ? ` \u00b7 ${Math.round(f * 100)} %` : ''}`);
    } else {
      up.jobId = null;
      if (job.status === 'done') setJobProgress(1, `done in ${fmtSeconds(job.run_s)}`);
      else setJobProgress(0, `${job.status}${job.error ? ': ' + job.error : ''}`);
      return job;
    }
    await sleep(250);
  }
}

/** Creates a job with the default (paper) options for a stored trace and opens its results. */
async function analyze(traceId) {
  if (up.cancelled) throw new ApiProblem(0, 'cancelled');
  setJobProgress(null, 'submitting');
  const job = await api.post('/v1/jobs', { trace_id: traceId });
  // Cancel pressed while the job was being created: it has no id on the page yet.
  if (up.cancelled) {
    await api.del(`/v1/jobs/${job.id}`).catch(() => {});
    throw new ApiProblem(0, 'cancelled');
  }
  const end = await followJob(job.id);
  if (end.status === 'done') location.hash = `#/results/${end.id}`;
  else if (end.status === 'failed') throw new ApiProblem(0, `The analysis failed: ${end.error || end.error_kind || 'no reason given'}`);
  else throw new ApiProblem(0, `The job was ${end.status}.`);
}

async function onUpload(ev) {
  ev.preventDefault();
  uploadError('');
  const problem = checkUploadForm();
  if (problem) {
    uploadError(problem);
    return;
  }
  const file = $('#file').files[0];
  await busyRun(async () => {
    setUploadProgress(0, 'starting');
    setJobProgress(0, 'waiting for the upload');
    const trace = await uploadTrace(file);
    setUploadProgress(1, `stored: ${fmtInt(trace.samples)} samples at ${fmtNum(trace.rate_hz)} Hz`);
    await analyze(trace.id);
  });
}

/** Runs one upload/simulation + analysis with the form locked and Cancel enabled; an error
 * (or the cancel) is shown under the form. */
async function busyRun(work) {
  uploadError('');
  setBusy(true);
  up.cancelled = false;
  try {
    await work();
  } catch (e) {
    uploadError(up.cancelled ? 'Cancelled.' : e.message);
  } finally {
    setBusy(false);
    up.jobId = null;
  }
}

async function onCancel() {
  up.cancelled = true;
  if (up.xhr) up.xhr.abort();
  if (up.jobId) {
    try {
      await api.del(`/v1/jobs/${up.jobId}`);
      setJobProgress(0, 'cancelling\u2026');
    } catch (e) {
      uploadError(e.message);
    }
  }
}

/** The demo: simulate the paper preset (10^6 samples) on the server, analyse, open. */
async function onDemo() {
  show('upload');
  if (location.hash !== '' && location.hash !== '#/') history.replaceState(null, '', '#/');
  await busyRun(async () => {
    setUploadProgress(null, 'simulating 10\u2076 samples of the paper preset on the server\u2026');
    setJobProgress(0, 'waiting for the simulation');
    const trace = await api.post('/v1/simulate', { preset: 'paper', samples: 1000000, seed: 2014 });
    setUploadProgress(1, `simulated: ${fmtInt(trace.samples)} samples at ${fmtNum(trace.rate_hz)} Hz`);
    await analyze(trace.id);
  });
}

function setupUpload() {
  const drop = $('#drop');
  const input = $('#file');
  const showName = () => {
    const f = input.files[0];
    $('#file-name').textContent = f ? `${f.name} (${fmtBytes(f.size)})` : 'No file chosen.';
    if (f) {
      const ext = f.name.split('.').pop().toLowerCase();
      if (ext === 'json' || ext === 'npy') $('#f-rate-hint').textContent = 'A JSON file may carry rate_hz; leave empty then.';
    }
  };
  input.addEventListener('change', showName);
  for (const t of ['dragenter', 'dragover']) {
    drop.addEventListener(t, (ev) => {
      ev.preventDefault();
      drop.classList.add('over');
    });
  }
  for (const t of ['dragleave', 'drop']) {
    drop.addEventListener(t, (ev) => {
      ev.preventDefault();
      drop.classList.remove('over');
    });
  }
  drop.addEventListener('drop', (ev) => {
    const files = ev.dataTransfer && ev.dataTransfer.files;
    if (files && files.length) {
      input.files = files;
      showName();
    }
  });
  // A file dropped outside the box must not navigate away from the page.
  window.addEventListener('dragover', (ev) => ev.preventDefault());
  window.addEventListener('drop', (ev) => ev.preventDefault());
  $('#f-unit').addEventListener('change', () => {
    const v = $('#f-unit').value === 'v';
    $('#f-scale').disabled = !v;
    $('#f-scale').required = v;
  });
  $('#upload-form').addEventListener('submit', onUpload);
  $('#upload-cancel').addEventListener('click', onCancel);
  $('#demo').addEventListener('click', onDemo);
}

// ---------------------------------------------------------------- results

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
function badge(v, label) {
  if (!v) return h('span', { class: 'badge unknown', text: `${label}: \u2014` });
  return h('span', { class: `badge ${v.ok ? 'good' : 'bad'}`, text: `${label}: ${v.text}` });
}

/** The object that holds candidates, selected, criterion and reason: the identification
 * itself, or a `selection` inside it. */
function selectionOf(report) {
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
function modelName(m, fallback) {
  if (!m) return fallback || '\u2014';
  if (m.name) return m.name;
  const p = arr(m.phi).length;
  const q = arr(m.theta).length;
  return q ? `ARMA(${p},${q})` : `AR(${p})`;
}
function paramList(symbol, values, field) {
  return arr(values).map((v, i) => h('span', { class: 'param' }, `${symbol}${subscript(i + 1)} = `, num(v, `${field}.${i}`), ' '));
}

function card(title, ...body) {
  return h('div', { class: 'card' }, h('h3', { text: title }), ...body);
}
function beforeAfter(before, after, fb, fa, unit) {
  return h('div', { class: 'big' },
    num(before, fb, 'before'), h('span', { class: 'arrow', 'aria-label': 'to', text: '\u2192' }), num(after, fa, 'after'),
    unit ? h('span', { class: 'sub', text: ` ${unit}` }) : null);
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

function renderCards(report, job) {
  const box = $('#cards');
  box.textContent = '';
  const t = get(report, 'trace') || {};
  box.appendChild(card('Samples',
    h('div', { class: 'big' }, num(t.samples, 'trace.samples', '', fmtInt)),
    h('div', { class: 'sub' }, 'at ', num(t.rate_hz, 'trace.rate_hz', '', fmtInt), ' Hz')));
  box.appendChild(card('Duration',
    h('div', { class: 'big' }, num(t.duration_s, 'trace.duration_s'), h('span', { class: 'sub', text: ' s' })),
    h('div', { class: 'sub', text: job && isNum(job.run_s) ? `analysed in ${fmtSeconds(job.run_s)}` : '' })));
  const c = get(report, 'compensation') || {};
  box.appendChild(card('Variance before \u2192 after',
    beforeAfter(c.variance_before_nm2, c.variance_after_nm2, 'compensation.variance_before_nm2', 'compensation.variance_after_nm2', 'nm\u00b2'),
    h('div', { class: 'sub' }, 'reduction ratio ', num(c.reduction_ratio, 'compensation.reduction_ratio'))));
  const { cand, name } = selectedCandidate(report);
  const model = get(report, 'compensation.model');
  const mfield = model ? 'compensation.model' : null;
  const m = model || cand;
  const sigma2 = model ? model.sigma2 : cand && cand.sigma2_nm2;
  box.appendChild(card('Selected model',
    h('div', { class: 'big', 'data-field': 'model-name', text: name || modelName(cand, modelName(model)) }),
    h('div', { class: 'sub' },
      m ? paramList('\u03c6', m.phi, mfield ? `${mfield}.phi` : 'candidate.phi') : null,
      m ? paramList('\u03b8', m.theta, mfield ? `${mfield}.theta` : 'candidate.theta') : null,
      m ? h('span', null, '\u03c3\u00b2 = ', num(sigma2, model ? 'compensation.model.sigma2' : 'candidate.sigma2_nm2'), ' nm\u00b2') : null),
    h('div', { class: 'sub', text: selectionOf(report).criterion ? `selected by ${String(selectionOf(report).criterion).toUpperCase()}` : '' })));
  const a = get(report, 'allan') || {};
  box.appendChild(card('Allan deviation at 1 s',
    beforeAfter(a.at_1s_before_nm, a.at_1s_after_nm, 'allan.at_1s_before_nm', 'allan.at_1s_after_nm', 'nm'),
    minimumLine('before', a.minimum_before, 'allan.minimum_before'),
    minimumLine('after', a.minimum_after, 'allan.minimum_after')));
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
      isNum(get(p, 'normality.jarque_bera_p')) ? h('span', null, ', Jarque\u2013Bera p = ', num(p.normality.jarque_bera_p, 'preprocessing.normality.jarque_bera_p')) : null)));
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
    fig(id, { xlabel: 'lag', ylabel: title, height: 280 }).setData([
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
    { kind: 'markers', x, y: p.map((q) => q.deviation), color, label, radius: 3 },
  ];
}

function renderAllan(report) {
  const a = get(report, 'allan') || {};
  const before = get(a, 'before.points') || (Array.isArray(a.before) ? a.before : []);
  const after = get(a, 'after.points') || (Array.isArray(a.after) ? a.after : []);
  fig('fig-allan', { xscale: 'log', yscale: 'log', xlabel: '\u03c4 (s)', ylabel: 'Allan deviation (nm)', height: 320 }).setData([
    ...allanLayers(before, COLORS.before, 'before compensation'),
    ...allanLayers(after, COLORS.after, 'after compensation'),
  ]);
}

function renderPsd(report) {
  const { cand } = selectedCandidate(report);
  const psd = (cand && cand.residual_psd) || {};
  const f = arr(psd.frequency_hz);
  const d = arr(psd.density_nm2_per_hz);
  fig('fig-psd', { xscale: 'log', yscale: 'log', xlabel: 'frequency (Hz)', ylabel: 'PSD (nm\u00b2/Hz)', height: 320 }).setData(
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
    const lb = arr(c.ljung_box).map((t) => `p(${t.lag}) = ${fmtNum(t.p_value, 3)}`).join('; ') || '\u2014';
    const sel = i === index;
    tbody.appendChild(h('tr', { class: sel ? 'selected' : '', 'aria-selected': sel ? 'true' : 'false', 'data-candidate': c.name },
      h('td', null, c.name || `#${i + 1}`, sel ? h('span', { class: 'visually-hidden', text: ' (selected)' }) : null),
      h('td', { text: list(c.phi) }), h('td', { text: list(c.theta) }),
      h('td', { class: 'num', text: fmtNum(c.sigma2_nm2) }), h('td', { class: 'num', text: fmtFixed(c.loglik) }),
      h('td', { class: 'num', text: fmtFixed(c.aic) }), h('td', { class: 'num', text: fmtFixed(c.bic) }),
      h('td', { text: lb }), h('td', { text: c.error ? String(c.error) : '' })));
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
    zoom: {
      onZoom: (t0, t1) => zoomTo(t0, t1),
      onReset: () => loadTrace(null),
    },
  });
  const n = get(state.job, 'samples') || get(state.report, 'trace.samples');
  const rate = get(state.job, 'rate_hz') || get(state.report, 'trace.rate_hz');
  const points = Math.min(4000, Math.max(200, Math.floor(f.width())));
  const q = new URLSearchParams({ points: String(points) });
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
  const layer = (env, color, label) => {
    if (!env || !Array.isArray(env.min_nm)) return null;
    const off = demean && isNum(env.mean_nm) ? env.mean_nm : 0;
    const x = env.min_nm.map((_, i) => (pv.start + (i + 0.5) * per) / rate);
    return { kind: 'envelope', x, lo: env.min_nm.map((v) => v - off), hi: env.max_nm.map((v) => v - off), color, label, opacity: 0.5 };
  };
  fig('fig-trace').setData([
    layer(pv.raw, COLORS.before, 'raw'),
    layer(pv.compensated, COLORS.after, 'compensated'),
  ], [pv.start / rate, pv.end / rate]);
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

async function loadResults(jobId) {
  const t0 = performance.now();
  state.jobId = jobId;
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
      job = await followJob(jobId);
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
  $('#result-meta').textContent = `job ${shortId(jobId)} \u00b7 trace ${shortId(job.trace_id)} \u00b7 finished ${fmtTime(job.finished_at)}` +
    (report.software_version ? ` \u00b7 driftlab ${report.software_version}` : '');
  setLink('dl-report', `/v1/jobs/${jobId}/result`, `report-${jobId}.json`);
  setLink('dl-csv', `/v1/jobs/${jobId}/corrected?format=csv`, `corrected-${jobId}.csv`);
  setLink('dl-f64', `/v1/jobs/${jobId}/corrected?format=f64`, `corrected-${jobId}.f64`);
  setLink('dl-npy', `/v1/jobs/${jobId}/corrected?format=npy`, `corrected-${jobId}.npy`);
  const render = [renderCards, renderAllan, renderCorrelogram, renderPsd, renderCandidates];
  for (const r of render) {
    try {
      r(report, job);
    } catch (e) {
      // A malformed part of a report must not take the rest of the page with it.
      $('#results-error').textContent = `Part of the report could not be shown: ${e.message}`;
    }
  }
  await loadTrace(null);
  if (state.jobId !== jobId) return;
  const ms = performance.now() - t0;
  document.body.dataset.resultsReady = jobId;
  document.body.dataset.resultsMs = String(Math.round(ms));
  document.body.dataset.resultsAt = String(Math.round(performance.now()));
}

/** Downloads through fetch when a token must be sent (links cannot carry the header). */
function setupDownloads() {
  for (const id of ['dl-report', 'dl-csv', 'dl-f64', 'dl-npy']) {
    const a = document.getElementById(id);
    a.addEventListener('click', async (ev) => {
      if (!api.token || !a.href) return;
      ev.preventDefault();
      try {
        const res = await fetch(a.href, { headers: api.headers() });
        if (!res.ok) throw await api.problemOf(res);
        download(await res.blob(), a.getAttribute('download'));
      } catch (e) {
        toast(`Download failed: ${e.message}`);
      }
    });
  }
  $('#trace-demean').addEventListener('change', drawTrace);
  for (const b of $$('[data-zoom]')) b.addEventListener('click', () => zoomButton(b.dataset.zoom));
  $('#live-from-job').addEventListener('click', () => {
    if (state.job) location.hash = `#/live?trace=${state.job.trace_id}&job=${state.job.id}`;
  });
}

// ---------------------------------------------------------------- jobs and traces

const lists = { jobsBefore: null, tracesBefore: null, timer: 0 };

function jobRow(j) {
  const waited = j.started_at ? (new Date(j.started_at) - new Date(j.created_at)) / 1000 : null;
  const st = h('span', { class: `state ${j.status}`, text: j.status });
  const stateCell = h('td', null, st);
  if (j.status === 'running' && j.progress) {
    stateCell.appendChild(h('div', { class: 'sub' },
      h('progress', { class: 'mini', max: 1, value: isNum(j.progress.fraction) ? j.progress.fraction : 0, 'aria-label': 'progress' }),
      ` ${j.progress.stage || ''}`));
  }
  if (j.error) stateCell.appendChild(h('div', { class: 'sub', text: j.error }));
  const actions = h('td', { class: 'actions-cell' });
  if (j.status === 'done') actions.appendChild(h('a', { class: 'button', href: `#/results/${j.id}`, text: 'Open results' }));
  if (j.status === 'queued' || j.status === 'running') {
    actions.appendChild(h('button', {
      type: 'button', class: 'danger', text: 'Cancel',
      onclick: async () => {
        try {
          await api.del(`/v1/jobs/${j.id}`);
          toast(`Job ${shortId(j.id)}: cancel requested.`);
        } catch (e) {
          toast(e.message);
        }
        loadJobs(true);
      },
    }));
  }
  if (j.status === 'done') actions.appendChild(h('a', { class: 'button', href: `#/live?trace=${j.trace_id}&job=${j.id}`, text: 'Live replay' }));
  if (j.status === 'done' || j.status === 'failed' || j.status === 'cancelled') {
    actions.appendChild(h('button', {
      type: 'button', class: 'danger', text: 'Delete', 'aria-label': `Delete job ${j.id}`,
      onclick: async () => {
        if (!window.confirm(`Delete job ${shortId(j.id)} with its report and compensated trace? The trace stays.`)) return;
        try {
          await api.del(`/v1/jobs/${j.id}?purge=true`);
          toast('Job deleted.');
        } catch (e) {
          toast(e.message);
        }
        loadJobs(true);
      },
    }));
  }
  return h('tr', { 'data-job': j.id },
    h('td', { text: fmtTime(j.created_at) }), h('td', null, h('code', { text: shortId(j.id), title: j.id })), stateCell,
    h('td', { class: 'num', text: fmtInt(j.samples) }), h('td', { class: 'num', text: fmtBytes(j.samples * 8) }),
    h('td', { class: 'num', text: fmtSeconds(waited) }), h('td', { class: 'num', text: fmtSeconds(j.run_s) }), actions);
}

function traceRow(t) {
  return h('tr', { 'data-trace': t.id },
    h('td', { text: fmtTime(t.created_at) }), h('td', { text: t.name || shortId(t.id) }),
    h('td', { class: 'num', text: fmtInt(t.samples) }), h('td', { class: 'num', text: `${fmtNum(t.rate_hz)} Hz` }),
    h('td', { class: 'num', text: fmtSeconds(t.duration_s) }), h('td', { class: 'num', text: fmtBytes(t.bytes) }),
    h('td', { class: 'actions-cell' },
      h('button', {
        type: 'button', text: 'Analyze',
        onclick: async () => {
          show('upload');
          history.replaceState(null, '', '#/');
          await busyRun(async () => {
            setUploadProgress(1, `stored trace ${t.name || shortId(t.id)}`);
            await analyze(t.id);
          });
        },
      }),
      h('a', { class: 'button', href: `#/live?trace=${t.id}`, text: 'Live replay' }),
      h('button', {
        type: 'button', class: 'danger', text: 'Delete', 'aria-label': `Delete trace ${t.name || t.id}`,
        onclick: async () => {
          if (!window.confirm(`Delete trace ${t.name || t.id} and its samples? Finished jobs keep their reports.`)) return;
          try {
            await api.del(`/v1/traces/${t.id}`);
            toast('Trace deleted.');
          } catch (e) {
            toast(e.message);
          }
          loadJobs(true);
        },
      })));
}

async function loadJobs(fresh) {
  clearTimeout(lists.timer);
  $('#jobs-error').textContent = '';
  try {
    const q = fresh || !lists.jobsBefore ? '' : `&before=${lists.jobsBefore}`;
    const jobs = await api.get(`/v1/jobs?limit=50${q}`);
    const tq = fresh || !lists.tracesBefore ? '' : `&before=${lists.tracesBefore}`;
    const traces = await api.get(`/v1/traces?limit=50${tq}`);
    const jb = $('#jobs-table tbody');
    const tb = $('#traces-table tbody');
    if (fresh) {
      jb.textContent = '';
      tb.textContent = '';
    }
    for (const j of jobs.items) jb.appendChild(jobRow(j));
    for (const t of traces.items) tb.appendChild(traceRow(t));
    if (!jb.children.length) jb.appendChild(h('tr', null, h('td', { colspan: 8, class: 'meta', text: 'No jobs yet.' })));
    if (!tb.children.length) tb.appendChild(h('tr', null, h('td', { colspan: 7, class: 'meta', text: 'No traces yet.' })));
    lists.jobsBefore = jobs.next_before;
    lists.tracesBefore = traces.next_before;
    $('#jobs-more').hidden = !jobs.next_before;
    $('#traces-more').hidden = !traces.next_before;
    // While something runs, refresh the first page.
    if (fresh && jobs.items.some((j) => j.status === 'queued' || j.status === 'running')) {
      lists.timer = setTimeout(() => {
        if (state.view === 'jobs') loadJobs(true);
      }, 1500);
    }
  } catch (e) {
    $('#jobs-error').textContent = e.message;
  }
}

function setupJobs() {
  $('#jobs-refresh').addEventListener('click', () => loadJobs(true));
  $('#jobs-more').addEventListener('click', () => loadJobs(false));
  $('#traces-more').addEventListener('click', () => loadJobs(false));
}

// ---------------------------------------------------------------- live view

const WINDOW_S = 2;
const live = {
  ws: null,
  data: null,
  rate: 0,
  sent: 0,
  received: 0,
  ring: null,
  timer: 0,
  t0: 0,
  speed: 1,
  offset: 0,
  history: [],
  lastStats: null,
  statsCount: 0,
  drawPending: false,
  lastDraw: 0,
  ready: null,
};

function liveStatus(text) {
  $('#live-status').textContent = text;
}

async function prepareLive(params) {
  // Fill the source and model choices from the stored traces and finished jobs.
  try {
    const [traces, jobs] = await Promise.all([api.get('/v1/traces?limit=100'), api.get('/v1/jobs?limit=100&status=done')]);
    const ts = $('#live-trace');
    const js = $('#live-job');
    const keepT = params.get('trace') || ts.value;
    const keepJ = params.get('job') || js.value;
    ts.textContent = '';
    js.textContent = '';
    for (const t of traces.items) {
      ts.appendChild(h('option', { value: t.id, text: `${t.name || shortId(t.id)} \u00b7 ${fmtInt(t.samples)} samples \u00b7 ${fmtNum(t.rate_hz)} Hz` }));
    }
    if (!traces.items.length) ts.appendChild(h('option', { value: '', text: '(none stored yet)' }));
    for (const j of jobs.items) js.appendChild(h('option', { value: j.id, text: `job ${shortId(j.id)} (trace ${shortId(j.trace_id)})` }));
    if (!jobs.items.length) js.appendChild(h('option', { value: '', text: '(no finished job)' }));
    if (keepT) {
      ts.value = keepT;
      if (params.get('trace')) $('input[name=live-source][value=trace]').checked = true;
    }
    if (keepJ) {
      js.value = keepJ;
      if (params.get('job')) $('input[name=live-model][value=job]').checked = true;
    }
  } catch (e) {
    $('#live-error').textContent = e.message;
  }
  fig('fig-live-trace', { xlabel: 'time (s)', ylabel: 'position (nm)', height: 300, emptyText: 'start a stream' });
  fig('fig-live-var', { xlabel: 'stream time (s)', ylabel: 'variance (nm\u00b2)', height: 280, emptyText: 'no stats yet', legendLeft: true });
  fig('fig-live-allan', { xscale: 'log', yscale: 'log', xlabel: '\u03c4 (s)', ylabel: 'Allan deviation (nm)', height: 280, emptyText: 'no stats yet' });
  for (const id of ['fig-live-trace', 'fig-live-var', 'fig-live-allan']) if (!figures[id].svg) figures[id].setData([]);
}

function liveCards() {
  const s = live.lastStats || {};
  const box = $('#live-cards');
  box.textContent = '';
  box.dataset.statsCount = String(live.statsCount);
  const ratio = isNum(s.variance_in_nm2) && isNum(s.variance_out_nm2) && s.variance_out_nm2 > 0 ? s.variance_in_nm2 / s.variance_out_nm2 : null;
  box.appendChild(card('Samples streamed', h('div', { class: 'big' }, num(s.samples_in, 'stats.samples_in', '', fmtInt)),
    h('div', { class: 'sub', text: `${fmtInt(s.samples_out)} returned \u00b7 ${fmtSeconds(s.elapsed_s)}` })));
  box.appendChild(card('Variance in \u2192 out', beforeAfter(s.variance_in_nm2, s.variance_out_nm2, 'stats.variance_in_nm2', 'stats.variance_out_nm2', 'nm\u00b2'),
    h('div', { class: 'sub', text: ratio ? `ratio ${fmtNum(ratio)}` : '' })));
  const r = live.ready;
  box.appendChild(card('Model', h('div', { class: 'big', text: r ? r.model_name || modelName(r.model) : 'waiting for warm-up' }),
    h('div', { class: 'sub', text: r ? `${r.model_source || ''}${r.warmup_samples ? ` on ${fmtInt(r.warmup_samples)} samples` : ''}` : '' })));
  const at1 = arr(s.allan).reduce((best, p) => (!best || Math.abs(Math.log(p.tau_s)) < Math.abs(Math.log(best.tau_s)) ? p : best), null);
  box.appendChild(card(`Allan deviation at ${at1 ? fmtNum(at1.tau_s) : '\u2014'} s`,
    beforeAfter(at1 && at1.deviation_in_nm, at1 && at1.deviation_out_nm, 'stats.allan.in', 'stats.allan.out', 'nm')));
}

function drawLive(force) {
  const now = performance.now();
  if (!force && now - live.lastDraw < 200) {
    if (!live.drawPending) {
      live.drawPending = true;
      setTimeout(() => {
        live.drawPending = false;
        drawLive(true);
      }, 200);
    }
    return;
  }
  live.lastDraw = now;
  const W = live.ring ? live.ring.length : 0;
  const end = live.received;
  if (W && end > 0 && live.data) {
    const n = Math.min(W, end);
    const start = end - n;
    const buckets = Math.min(800, n);
    const per = Math.ceil(n / buckets);
    const x = [];
    const rlo = [];
    const rhi = [];
    const clo = [];
    const chi = [];
    for (let b = start; b < end; b += per) {
      const e = Math.min(end, b + per);
      let a0 = Infinity;
      let a1 = -Infinity;
      let c0 = Infinity;
      let c1 = -Infinity;
      for (let i = b; i < e; i++) {
        const r = live.data[i] - live.offset;
        const c = live.ring[i % W];
        if (r < a0) a0 = r;
        if (r > a1) a1 = r;
        if (c < c0) c0 = c;
        if (c > c1) c1 = c;
      }
      x.push((b + (e - b) / 2) / live.rate);
      rlo.push(a0);
      rhi.push(a1);
      clo.push(c0);
      chi.push(c1);
    }
    figures['fig-live-trace'].setData([
      { kind: 'envelope', x, lo: rlo, hi: rhi, color: COLORS.before, label: 'raw (offset removed)', opacity: 0.5 },
      { kind: 'envelope', x, lo: clo, hi: chi, color: COLORS.after, label: 'compensated', opacity: 0.5 },
    ], [Math.max(0, end / live.rate - WINDOW_S), Math.max(WINDOW_S, end / live.rate)]);
  }
  const hs = live.history;
  if (hs.length) {
    figures['fig-live-var'].setData([
      { kind: 'line', x: hs.map((p) => p.t), y: hs.map((p) => p.vin), color: COLORS.before, label: 'in' },
      { kind: 'line', x: hs.map((p) => p.t), y: hs.map((p) => p.vout), color: COLORS.after, label: 'out' },
    ]);
  }
  const al = arr(get(live.lastStats, 'allan')).filter((p) => p && isNum(p.tau_s));
  if (al.length) {
    const x = al.map((p) => p.tau_s);
    figures['fig-live-allan'].setData([
      { kind: 'line', x, y: al.map((p) => p.deviation_in_nm), color: COLORS.before },
      { kind: 'markers', x, y: al.map((p) => p.deviation_in_nm), color: COLORS.before, label: 'in' },
      { kind: 'line', x, y: al.map((p) => p.deviation_out_nm), color: COLORS.after },
      { kind: 'markers', x, y: al.map((p) => p.deviation_out_nm), color: COLORS.after, label: 'out' },
    ]);
  }
}

function onLiveMessage(ev) {
  if (typeof ev.data !== 'string') {
    const out = new Float32Array(ev.data);
    const W = live.ring.length;
    for (let i = 0; i < out.length; i++) live.ring[(live.received + i) % W] = out[i];
    live.received += out.length;
    drawLive(false);
    return;
  }
  let msg;
  try {
    msg = JSON.parse(ev.data);
  } catch (_) {
    return;
  }
  if (msg.type === 'ready') {
    live.ready = msg;
    if (isNum(msg.offset_nm) && !msg.restore_offset) live.offset = msg.offset_nm;
    liveStatus(`streaming with ${msg.model_name || 'the model'}`);
    liveCards();
  } else if (msg.type === 'stats') {
    live.lastStats = msg;
    live.statsCount += 1;
    if (isNum(msg.elapsed_s)) live.history.push({ t: msg.elapsed_s, vin: msg.variance_in_nm2, vout: msg.variance_out_nm2 });
    liveCards();
    drawLive(false);
  } else if (msg.type === 'summary') {
    if (msg.stats) live.lastStats = msg.stats;
    liveCards();
    drawLive(true);
    liveStatus(`finished: ${fmtInt(get(msg, 'stats.samples_in'))} samples`);
  } else if (msg.type === 'error') {
    $('#live-error').textContent = `The stream was refused: ${msg.message || msg.code}`;
  }
}

function stopPump() {
  clearInterval(live.timer);
  live.timer = 0;
}

function pump() {
  const ws = live.ws;
  if (!ws || ws.readyState !== WebSocket.OPEN) return;
  const due = Math.min(live.data.length, Math.floor(((performance.now() - live.t0) / 1000) * live.rate * live.speed));
  // A slow link pushes back: stop adding frames while a few MB are still buffered.
  while (live.sent < due && ws.bufferedAmount < 4 << 20) {
    const n = Math.min(due - live.sent, 8192);
    ws.send(live.data.subarray(live.sent, live.sent + n));
    live.sent += n;
  }
  if (live.sent >= live.data.length) {
    stopPump();
    ws.send(JSON.stringify({ type: 'stop' }));
    liveStatus('all samples sent; waiting for the summary');
  }
}

async function startLive(ev) {
  ev.preventDefault();
  $('#live-error').textContent = '';
  stopLive(true);
  const source = $('input[name=live-source]:checked').value;
  const useJob = $('input[name=live-model]:checked').value === 'job';
  $('#live-start').disabled = true;
  try {
    let traceId = $('#live-trace').value;
    if (source === 'sim') {
      const n = Math.round(Number($('#live-samples').value));
      if (!(n >= 10000 && n <= 10000000)) throw new ApiProblem(0, 'The simulated source takes 10,000 to 10,000,000 samples.');
      liveStatus('simulating on the server\u2026');
      const t = await api.post('/v1/simulate', { preset: 'paper', samples: n, seed: Math.floor(Math.random() * 1e9) });
      traceId = t.id;
    }
    if (!traceId) throw new ApiProblem(0, 'Choose a stored trace (or the simulated source).');
    const info = await api.get(`/v1/traces/${traceId}`);
    liveStatus(`loading ${fmtInt(info.samples)} samples\u2026`);
    const buf = await api.get(`/v1/traces/${traceId}/samples?format=f32`);
    live.data = new Float32Array(buf);
    live.rate = info.rate_hz;
    live.speed = Number($('#live-speed').value) || 1;
    live.ring = new Float32Array(Math.max(1, Math.round(WINDOW_S * live.rate)));
    live.sent = 0;
    live.received = 0;
    live.history = [];
    live.lastStats = null;
    live.statsCount = 0;
    live.ready = null;
    live.offset = 0;
    const start = { type: 'start', rate_hz: live.rate, unit: 'nm', sample_format: 'f32le' };
    if (useJob) {
      const j = $('#live-job').value;
      if (!j) throw new ApiProblem(0, 'Choose a finished job for its model (or identify on the warm-up).');
      start.model = { from_job: j };
    } else {
      start.model = 'auto';
      const w = Math.round(Number($('#live-warmup').value));
      if (!(w >= 1000)) throw new ApiProblem(0, 'The warm-up needs at least 1000 samples.');
      start.warmup_samples = Math.min(w, live.data.length);
    }
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    const ws = new WebSocket(`${proto}//${location.host}/v1/stream`);
    ws.binaryType = 'arraybuffer';
    live.ws = ws;
    ws.onopen = () => {
      ws.send(JSON.stringify(start));
      live.t0 = performance.now();
      live.timer = setInterval(pump, 40);
      liveStatus(start.model === 'auto' ? `warming up on ${fmtInt(start.warmup_samples)} samples` : 'starting');
      $('#live-stop').disabled = false;
    };
    ws.onmessage = onLiveMessage;
    ws.onerror = () => {
      $('#live-error').textContent = 'The WebSocket to /v1/stream failed (is the stream endpoint available on this server?).';
    };
    ws.onclose = (e) => {
      stopPump();
      if (live.ws === ws) live.ws = null;
      $('#live-stop').disabled = true;
      $('#live-start').disabled = false;
      if (e.code !== 1000 && e.code !== 1005) liveStatus(`closed (${e.code}${e.reason ? ': ' + e.reason : ''})`);
      else if (!/finished/.test($('#live-status').textContent)) liveStatus('closed');
    };
    liveCards();
  } catch (e) {
    $('#live-error').textContent = e.message;
    liveStatus('idle');
    $('#live-start').disabled = false;
  }
}

function stopLive(silent) {
  stopPump();
  if (live.ws && live.ws.readyState === WebSocket.OPEN) {
    live.ws.send(JSON.stringify({ type: 'stop' }));
    if (!silent) liveStatus('stopping\u2026');
  } else if (live.ws) {
    live.ws.close();
  }
}

function setupLive() {
  $('#live-form').addEventListener('submit', startLive);
  $('#live-stop').addEventListener('click', () => stopLive(false));
}

// ---------------------------------------------------------------- start

function setupToken() {
  $('#token-bar').addEventListener('submit', (ev) => {
    ev.preventDefault();
    api.token = $('#token').value.trim();
    sessionStorage.setItem('driftlab-token', api.token);
    $('#token-bar').hidden = true;
    route();
  });
}

setupUpload();
setupDownloads();
setupJobs();
setupLive();
setupToken();
window.addEventListener('hashchange', () => {
  route().catch((e) => toast(e.message));
});
route().catch((e) => toast(e.message));
