// jobs.js - the Jobs view (#/jobs): the jobs and the stored traces, newest first, with their
// actions (open results, live replay, analyse, cancel, delete). A job shows its trace's name
// and channel, the model it selected and its headline result (the job summary of the API).
//
// Contract: pages of 50 through the API's `before` cursor ("Load more"); while a job of the
// first page is queued or running, the first page is refreshed every 1.5 s as long as this
// view is shown. Deletions ask for confirmation first.
// Cost: two list requests per refresh.

import { api } from './api.js';
import { $, currentView, h, toast } from './dom.js';
import { fmtBytes, fmtInt, fmtNum, fmtSeconds, fmtTime, isNum, shortId } from './format.js';
import { analyzeStored } from './upload.js';

const lists = { jobsBefore: null, tracesBefore: null, timer: 0, names: new Map() };

/** "ref_series.csv · z_nm": the trace's name (from the job, else the trace list) and the
 * analysed channel. */
export function jobTraceName(j, names) {
  const name = j.trace_name || (names && names.get(j.trace_id)) || `trace ${shortId(j.trace_id)}`;
  return j.channel ? `${name} · ${j.channel}` : name;
}

/** The headline of a finished job: "variance ratio 1.006" and "ADEV(1 s) 0.52 → 0.31 nm"
 * where the trace reaches 1 s; [] without a summary. */
export function jobResult(j) {
  const s = j.summary;
  if (!s) return [];
  const out = [];
  if (isNum(s.variance_ratio)) out.push(`variance ratio ${fmtNum(s.variance_ratio)}`);
  if (isNum(s.allan_1s_before_nm) && isNum(s.allan_1s_after_nm)) {
    out.push(`ADEV(1 s) ${fmtNum(s.allan_1s_before_nm)} → ${fmtNum(s.allan_1s_after_nm)} nm`);
  }
  return out;
}

function jobRow(j, names) {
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
  const result = jobResult(j);
  return h('tr', { 'data-job': j.id },
    h('td', { text: fmtTime(j.created_at) }), h('td', { text: jobTraceName(j, names), 'data-cell': 'trace' }),
    h('td', null, h('code', { text: shortId(j.id), title: j.id })), stateCell,
    h('td', { 'data-cell': 'model', text: j.summary ? j.summary.model : '—' }),
    h('td', { 'data-cell': 'result' }, ...(result.length ? result.map((t) => h('div', { class: 'nowrap', text: t })) : ['—'])),
    h('td', { class: 'num', text: fmtInt(j.samples) }), h('td', { class: 'num', text: isNum(j.rate_hz) ? `${fmtInt(j.rate_hz)} Hz` : '—' }),
    h('td', { class: 'num', text: fmtBytes(j.samples * 8) }),
    h('td', { class: 'num', text: fmtSeconds(waited) }), h('td', { class: 'num', text: fmtSeconds(j.run_s) }), actions);
}

function traceRow(t) {
  return h('tr', { 'data-trace': t.id },
    h('td', { text: fmtTime(t.created_at) }), h('td', { text: t.name || shortId(t.id) }),
    h('td', { class: 'num', text: fmtInt(t.samples) }), h('td', { class: 'num', text: `${fmtInt(t.rate_hz)} Hz` }),
    h('td', { class: 'num', text: fmtSeconds(t.duration_s) }), h('td', { class: 'num', text: fmtBytes(t.bytes) }),
    h('td', { class: 'actions-cell' },
      h('button', {
        type: 'button', text: 'Analyze',
        onclick: () => analyzeStored(t.id, t.name || shortId(t.id)),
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

/** Loads the first page (fresh) or the next one. */
export async function loadJobs(fresh) {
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
    for (const t of traces.items) lists.names.set(t.id, t.name || `trace ${shortId(t.id)}`);
    for (const j of jobs.items) jb.appendChild(jobRow(j, lists.names));
    for (const t of traces.items) tb.appendChild(traceRow(t));
    if (!jb.children.length) jb.appendChild(h('tr', null, h('td', { colspan: 12, class: 'meta', text: 'No jobs yet.' })));
    if (!tb.children.length) tb.appendChild(h('tr', null, h('td', { colspan: 7, class: 'meta', text: 'No traces yet.' })));
    lists.jobsBefore = jobs.next_before;
    lists.tracesBefore = traces.next_before;
    $('#jobs-more').hidden = !jobs.next_before;
    $('#traces-more').hidden = !traces.next_before;
    // While something runs, refresh the first page.
    if (fresh && jobs.items.some((j) => j.status === 'queued' || j.status === 'running')) {
      lists.timer = setTimeout(() => {
        if (currentView() === 'jobs') loadJobs(true);
      }, 1500);
    }
  } catch (e) {
    $('#jobs-error').textContent = e.message;
  }
}

export function setupJobs() {
  $('#jobs-refresh').addEventListener('click', () => loadJobs(true));
  $('#jobs-more').addEventListener('click', () => loadJobs(false));
  $('#traces-more').addEventListener('click', () => loadJobs(false));
}
