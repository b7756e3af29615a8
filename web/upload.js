// upload.js - the Analyze view: the upload form, its checks, the upload and analysis
// progress, Cancel, and the "Try it" demo; a finished analysis opens its results.
//
// Contract: one upload or simulation plus its job at a time (the form is locked and Cancel
// enabled meanwhile); every error, the API's own detail included, is shown under the form;
// Cancel aborts the upload or deletes the job being waited for. Jobs are created with the
// default (paper) options.
// Cost: one upload, then one job poll every 250 ms until the job ends.

import { api, ApiProblem } from './api.js';
import { $, show } from './dom.js';
import { fmtBytes, fmtInt, fmtNum, fmtSeconds, get, isNum } from './format.js';

const up = {
  upload: null,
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

/** The form's label for each API parameter, as the messages should name them. */
const LABELS = [
  [/`column`|\bcolumn=/g, '\u201cColumn\u201d'],
  [/\brate_hz\b/g, '\u201cSampling rate (Hz)\u201d'],
  [/\bscale_nm_per_v\b/g, '\u201cCalibration (nm/V)\u201d'],
  [/a form field format=csv\|f32\|f64\|npy\|json/g, 'a \u201cFormat\u201d'],
];

/** An API message in the form's words: its labels instead of parameter names, and a text
 * file called a text file (the API names the parser: "the csv trace"). */
function inFormWords(detail, fileName) {
  let t = String(detail || '');
  for (const [re, label] of LABELS) t = t.replace(re, label);
  if (fileName && !/\.csv$/i.test(fileName)) t = t.replace(/^the csv trace\b/, `the text file ${fileName}`);
  return t;
}

/** The form field an API problem is about: from its `reason` (the trace reader's error
 * kind), else from the parameter its message names; the file itself otherwise. */
function fieldOf(problem, detail) {
  const reason = (problem && problem.reason) || '';
  if (/^(missing-rate|rate-conflict)$/.test(reason)) return '#f-rate';
  if (/^(unknown-column|ambiguous-column|column-clash)$/.test(reason)) return '#f-column';
  if (/^(mixed-rates|length-mismatch)$/.test(reason)) return '#f-reference';
  if (reason === 'missing-scale') return '#f-scale';
  if (reason === 'unknown-format') return '#f-format';
  if (reason) return '#file';
  if (/\brate_hz\b/.test(detail)) return '#f-rate';
  if (/\bscale_nm_per_v\b/.test(detail)) return '#f-scale';
  if (/`column`|'column'/.test(detail)) return '#f-column';
  if (/format=|'format'/.test(detail)) return '#f-format';
  return '#file';
}

/** Shows an error under the form, clears the progress it makes stale and moves the focus
 * to the field at fault (marked aria-invalid). */
function failAt(field, text) {
  uploadError(text);
  $('#progress-block').hidden = true;
  for (const f of ['#file', '#f-rate', '#f-scale', '#f-column', '#f-reference', '#f-format']) $(f).removeAttribute('aria-invalid');
  if (!field) return;
  const e = $(field);
  e.setAttribute('aria-invalid', 'true');
  e.setAttribute('aria-errormessage', 'upload-error');
  e.focus();
}

/** Text formats are checked before sending: a trace has at least one row of numbers in
 * its first 64 KiB (cells split at commas, semicolons or tabs, else at spaces); a file
 * without one (notes, a log) is no trace, whatever digits its words contain. */
const TEXT = /\.(csv|tsv|txt|dat)$/i;
const NUMBER = /^[-+]?(\d+([.,]\d*)?|[.,]\d+)([eE][-+]?\d+)?$/;
async function hasNumberRow(file) {
  const head = await file.slice(0, 65536).text();
  return head.split(/\r?\n/).some((line) => {
    const t = line.trim();
    if (!t || t.startsWith('#')) return false;
    const cells = /[,;\t]/.test(t) ? t.split(/[,;\t]/) : t.split(/\s+/);
    return cells.every((c) => NUMBER.test(c.trim()));
  });
}

/** Where this trace's rate came from, for the results (kept in this tab). */
function rememberRateSource(traceId, source) {
  try {
    const m = JSON.parse(sessionStorage.getItem('driftlab-rate-source') || '{}');
    m[traceId] = source;
    sessionStorage.setItem('driftlab-rate-source', JSON.stringify(m));
  } catch (_) {
    /* storage full or off: the results just do not say */
  }
}

/** Client-side checks before a byte is sent: [field, message] of the first problem, or
 * null; the API's own messages cover the rest. */
async function checkUploadForm() {
  const file = $('#file').files[0];
  if (!file) return ['#file', 'Choose a trace file first (or drop one on the box).'];
  const rate = $('#f-rate').value.trim();
  if (rate !== '' && !(Number(rate) > 0)) {
    return ['#f-rate', 'The sampling rate must be a positive number of Hz (or empty if the file carries it).'];
  }
  if ($('#f-unit').value === 'v') {
    const s = Number($('#f-scale').value);
    if (!(Number.isFinite(s) && s !== 0)) return ['#f-scale', 'A volt trace needs its calibration in nm/V.'];
  }
  const fmt = $('#f-format').value;
  if ((fmt === 'csv' || (!fmt && TEXT.test(file.name))) && !(await hasNumberRow(file))) {
    return ['#file', `No numbers found in ${file.name}: a trace file is a column of numbers (CSV/TSV text, raw float, .npy or JSON).`];
  }
  return null;
}

/** POST /v1/traces as a multipart form, with the upload's progress shown. */
async function uploadTrace(file) {
  const form = new FormData();
  const fmt = $('#f-format').value;
  if (fmt) form.append('format', fmt);
  const rate = $('#f-rate').value.trim();
  if (rate) form.append('rate_hz', rate);
  form.append('unit', $('#f-unit').value);
  if ($('#f-unit').value === 'v') form.append('scale_nm_per_v', $('#f-scale').value);
  const col = $('#f-column').value.trim();
  if (col) form.append('column', col);
  const reference = $('#f-reference').value.trim();
  if (reference) form.append('reference_column', reference);
  form.append('file', file, file.name);
  up.upload = api.upload('/v1/traces', form, {
    onProgress: (loaded, total) => {
      if (total !== null) setUploadProgress(loaded / total, `${fmtBytes(loaded)} of ${fmtBytes(total)}`);
      else setUploadProgress(null, `${fmtBytes(loaded)} sent`);
    },
    onSent: () => setUploadProgress(1, 'sent; the server is reading the trace\u2026'),
  });
  try {
    return await up.upload.done;
  } finally {
    up.upload = null;
  }
}

/** Follows a job with the progress bar; resolves with its final state. */
async function followJob(jobId) {
  up.jobId = jobId;
  const job = await api.pollJob(jobId, (j) => {
    if (j.status === 'queued') setJobProgress(0, 'queued');
    else if (j.status === 'running') {
      const f = get(j, 'progress.fraction');
      const stage = get(j, 'progress.stage') || 'starting';
      setJobProgress(isNum(f) ? f : null, `${stage}${isNum(f) ? ` \u00b7 ${Math.round(f * 100)} %` : ''}`);
    }
  });
  up.jobId = null;
  if (job.status === 'done') setJobProgress(1, `done in ${fmtSeconds(job.run_s)}`);
  else setJobProgress(0, `${job.status}${job.error ? ': ' + job.error : ''}`);
  return job;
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

/** Runs one upload/simulation + analysis with the form locked and Cancel enabled; an error
 * (or the cancel) is shown under the form. */
async function busyRun(work, fileName) {
  uploadError('');
  setBusy(true);
  up.cancelled = false;
  try {
    await work();
  } catch (e) {
    const refused = e.status >= 400 && e.status < 500;
    if (up.cancelled) uploadError('Cancelled.');
    else if (refused) failAt(fieldOf(e.problem, e.message), inFormWords(e.message, fileName));
    else failAt(null, e.message);
  } finally {
    setBusy(false);
    up.jobId = null;
  }
}

async function onUpload(ev) {
  ev.preventDefault();
  uploadError('');
  const problem = await checkUploadForm();
  if (problem) {
    failAt(...problem);
    return;
  }
  failAt(null, '');
  const file = $('#file').files[0];
  const typedRate = $('#f-rate').value.trim() !== '';
  await busyRun(async () => {
    setUploadProgress(0, 'starting');
    setJobProgress(0, 'waiting for the upload');
    const trace = await uploadTrace(file);
    rememberRateSource(trace.id, typedRate ? 'rate as entered in the form'
      : trace.format === 'json' ? 'rate from the file\u2019s rate_hz' : trace.format === 'csv' ? 'rate from the file\u2019s time column' : 'rate from the file');
    setUploadProgress(1, `stored: ${fmtInt(trace.samples)} samples at ${fmtInt(trace.rate_hz)} Hz`);
    await analyze(trace.id);
  }, file.name);
}

async function onCancel() {
  up.cancelled = true;
  if (up.upload) up.upload.abort();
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
    rememberRateSource(trace.id, 'rate of the simulation');
    setUploadProgress(1, `simulated: ${fmtInt(trace.samples)} samples at ${fmtNum(trace.rate_hz)} Hz`);
    await analyze(trace.id);
  });
}

/** Analyses a stored trace from another view, with this view's progress and Cancel. */
export async function analyzeStored(traceId, label) {
  show('upload');
  history.replaceState(null, '', '#/');
  await busyRun(async () => {
    setUploadProgress(1, `stored trace ${label}`);
    await analyze(traceId);
  });
}

export function setupUpload() {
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
