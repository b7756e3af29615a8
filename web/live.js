// live.js - the Live view (#/live): streams a stored or freshly simulated trace to
// /v1/stream over a WebSocket at its sampling rate (or a multiple), as an instrument would,
// and plots what comes back: the last 2 s raw vs compensated, the running variance and the
// running Allan deviation with its intervals as error bars, with summary cards; the job
// picker names each job's trace, model and result. The method is the Kalman filter or the
// drift model ("kalman": {"method": "drift"}), whose output is the samples minus their
// filtered drift: then the trace plot also draws that drift (raw minus reply, per sample)
// and a card shows the last `stats` value of it with its standard deviation.
//
// Contract: the protocol of /v1/stream (docs/service.md): a `start` text frame, then binary
// f32 little-endian sample frames; the server answers `ready`, binary frames of compensated
// samples, periodic `stats` and a final `summary`, or an `error`. Sending pauses while more
// than 4 MiB are buffered, so a slow link is never flooded. The cards carry
// data-stats-count (how many `stats` arrived) for the browser test.
// Cost: the trace is held in memory as f32; drawing (at most every 200 ms) is linear in the
// plot width plus the 2 s window.

import { api, ApiProblem } from './api.js';
import { beforeAfter, card, num } from './cards.js';
import { $, h } from './dom.js';
import { fig } from './figures.js';
import { arr, fmtBytes, fmtDuration, fmtInt, fmtNum, fmtSeconds, get, isNum, shortId } from './format.js';
import { COLORS } from './plot.js';
import { jobResult, jobTraceName } from './jobs.js';
import { modelName } from './report.js';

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

/** Fills the source and model choices and draws the empty plots. */
export async function prepareLive(params) {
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
      ts.appendChild(h('option', { value: t.id, text: `${t.name || shortId(t.id)} \u00b7 ${fmtInt(t.samples)} samples \u00b7 ${fmtInt(t.rate_hz)} Hz` }));
    }
    if (!traces.items.length) ts.appendChild(h('option', { value: '', text: '(none stored yet)' }));
    const names = new Map(traces.items.map((t) => [t.id, t.name || `trace ${shortId(t.id)}`]));
    for (const j of jobs.items) {
      const parts = [jobTraceName(j, names), j.summary ? j.summary.model : null, ...jobResult(j), `${fmtInt(j.samples)} samples`, `job ${shortId(j.id)}`];
      js.appendChild(h('option', { value: j.id, text: parts.filter(Boolean).join(' \u00b7 ') }));
    }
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
  fig('fig-live-trace', { xlabel: 'time (s)', ylabel: 'position (nm)', height: 300, emptyText: 'press Start stream' });
  fig('fig-live-var', { xlabel: 'stream time (s)', ylabel: 'variance (nm\u00b2)', height: 280, emptyText: 'no statistics yet',
    readout: { x: (v) => `t = ${fmtNum(v)} s`, yunit: 'nm\u00b2' } });
  fig('fig-live-allan', { xscale: 'log', yscale: 'log', xlabel: '\u03c4 (s)', ylabel: 'Allan deviation (nm)', height: 280, emptyText: 'no statistics yet',
    readout: { x: (v) => `\u03c4 = ${fmtDuration(v)}`, yunit: 'nm' } });
  for (const id of ['fig-live-trace', 'fig-live-var', 'fig-live-allan']) if (!fig(id).svg) fig(id).setData([]);
}

function liveCards() {
  const s = live.lastStats || {};
  const box = $('#live-cards');
  box.textContent = '';
  box.dataset.statsCount = String(live.statsCount);
  const ratio = isNum(s.variance_in_nm2) && isNum(s.variance_out_nm2) && s.variance_out_nm2 > 0 ? s.variance_in_nm2 / s.variance_out_nm2 : null;
  box.appendChild(card('Samples streamed', h('div', { class: 'big' }, num(s.samples_in, 'stats.samples_in', '', fmtInt)),
    h('div', { class: 'sub', text: `${fmtInt(s.samples_out)} returned \u00b7 ${fmtSeconds(s.elapsed_s)}` })));
  box.appendChild(card('Variance raw \u2192 compensated', beforeAfter(s.variance_in_nm2, s.variance_out_nm2, 'stats.variance_in_nm2', 'stats.variance_out_nm2', 'nm\u00b2'),
    h('div', { class: 'sub', text: ratio ? `ratio ${fmtNum(ratio)}` : '' })));
  const r = live.ready;
  box.appendChild(card('Model', h('div', { class: 'big', text: r ? r.model_name || modelName(r.model) : 'waiting for the warm-up' }),
    h('div', { class: 'sub', text: r ? `${r.model_source || ''}${r.warmup_samples ? ` on ${fmtInt(r.warmup_samples)} samples` : ''}` : '' })));
  if (r && r.method === 'drift') {
    box.appendChild(card('Filtered drift', h('div', { class: 'big' }, num(s.drift_nm, 'stats.drift_nm'), ' nm'),
      h('div', { class: 'sub', 'data-field': 'live-drift-sd', text: isNum(s.drift_sd_nm) ? `\u00b1 ${fmtNum(s.drift_sd_nm)} nm (1 sd) \u00b7 ${r.drift ? r.model_name : ''}` : 'no sample filtered yet' })));
  }
  const at1 = arr(s.allan).reduce((best, p) => (!best || Math.abs(Math.log(p.tau_s)) < Math.abs(Math.log(best.tau_s)) ? p : best), null);
  const exact = at1 && Math.abs(at1.tau_s - 1) <= 1e-9;
  box.appendChild(card('Allan deviation at \u03c4 = 1 s',
    beforeAfter(at1 && at1.deviation_in_nm, at1 && at1.deviation_out_nm, 'stats.allan.in', 'stats.allan.out', 'nm'),
    h('div', { class: 'sub', 'data-field': 'live-tau', text: !at1 ? 'no \u03c4 computed yet' : exact ? '' : `at \u03c4 = ${fmtNum(at1.tau_s)} s, the nearest computed so far` })));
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
    const drift = live.ready && live.ready.method === 'drift';
    const dmean = [];
    for (let b = start; b < end; b += per) {
      const e = Math.min(end, b + per);
      let a0 = Infinity;
      let a1 = -Infinity;
      let c0 = Infinity;
      let c1 = -Infinity;
      let dsum = 0;
      for (let i = b; i < e; i++) {
        const r = live.data[i] - live.offset;
        const c = live.ring[i % W];
        if (r < a0) a0 = r;
        if (r > a1) a1 = r;
        if (c < c0) c0 = c;
        if (c > c1) c1 = c;
        // The reply is y - drift, so the drift (offset removed) is raw - reply.
        dsum += r - c;
      }
      if (drift) dmean.push(dsum / (e - b));
      x.push((b + (e - b) / 2) / live.rate);
      rlo.push(a0);
      rhi.push(a1);
      clo.push(c0);
      chi.push(c1);
    }
    fig('fig-live-trace').setData([
      { kind: 'envelope', x, lo: rlo, hi: rhi, color: COLORS.before, label: 'raw (offset removed)', opacity: 0.35 },
      { kind: 'envelope', x, lo: clo, hi: chi, color: COLORS.after, label: 'compensated', opacity: 0.85 },
      ...(drift ? [{ kind: 'line', x, y: dmean, color: COLORS.third, label: 'filtered drift' }] : []),
    ], [Math.max(0, end / live.rate - WINDOW_S), Math.max(WINDOW_S, end / live.rate)]);
  }
  const hs = live.history;
  if (hs.length) {
    fig('fig-live-var').setData([
      { kind: 'line', x: hs.map((p) => p.t), y: hs.map((p) => p.vin), color: COLORS.before, label: 'raw' },
      { kind: 'line', x: hs.map((p) => p.t), y: hs.map((p) => p.vout), color: COLORS.after, label: 'compensated' },
    ]);
  }
  const al = arr(get(live.lastStats, 'allan')).filter((p) => p && isNum(p.tau_s));
  if (al.length) {
    const x = al.map((p) => p.tau_s);
    // The stream's 68.3 % intervals (white-noise EDF, docs/stream.md) as error bars, as on
    // the results page.
    const side = (dev, lo, hi, color, label) => {
      const y = al.map((p) => p[dev]);
      const l = al.map((p) => (isNum(p[lo]) ? p[lo] : NaN));
      const u = al.map((p) => (isNum(p[hi]) ? p[hi] : NaN));
      return [
        { kind: 'errorbars', x, lo: l, hi: u, color },
        { kind: 'line', x, y, color },
        { kind: 'markers', x, y, lo: l, hi: u, color, label },
      ];
    };
    fig('fig-live-allan').setData([
      ...side('deviation_in_nm', 'lower_in_nm', 'upper_in_nm', COLORS.before, 'raw'),
      ...side('deviation_out_nm', 'lower_out_nm', 'upper_out_nm', COLORS.after, 'compensated'),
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
      $('#live-stored').textContent = `The simulated trace is stored (${fmtBytes(t.bytes)}) so it can be replayed; delete it under Jobs \u2192 Traces when done.`;
    } else {
      $('#live-stored').textContent = '';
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
    if ($('#live-method').value === 'drift') start.kalman = { method: 'drift' };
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
      const waiting = start.model === 'auto' ? `warming up: identifying the model on the first ${fmtInt(start.warmup_samples)} samples\u2026` : 'starting\u2026';
      liveStatus(waiting);
      for (const id of ['fig-live-trace', 'fig-live-var', 'fig-live-allan']) {
        fig(id).opts.emptyText = waiting;
        if (fig(id).container.dataset.rendered !== 'data') fig(id).setData([]);
      }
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

export function setupLive() {
  $('#live-form').addEventListener('submit', startLive);
  $('#live-stop').addEventListener('click', () => stopLive(false));
}
