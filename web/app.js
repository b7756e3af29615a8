// app.js - the driftlab dashboard's entry point: the router and the API token bar.
//
// Plain ES modules, no framework, no third-party code, nothing loaded from another origin;
// the page talks only to this origin's REST API (/v1/...) and WebSocket (/v1/stream).
// The modules, one job each: api.js (the API client), format.js (values for display),
// dom.js (DOM helpers, view switching), cards.js and figures.js (summary cards, plots with
// exports, on plot.js), report.js (reading a report), upload.js (the Analyze view),
// results.js, jobs.js and live.js (the other views).
// Contract: the view is chosen by the URL hash: #/ (upload), #/results/<job>, #/jobs,
// #/live[?trace=<id>&job=<id>]; a hash change re-routes, and errors of a view go to a toast.
// Cost: constant per navigation besides the view's own loading.

import { api } from './api.js';
import { $, show, toast } from './dom.js';
import { loadJobs, setupJobs } from './jobs.js';
import { prepareLive, setupLive } from './live.js';
import { loadResults, setupResults } from './results.js';
import { setupUpload } from './upload.js';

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

function setupToken() {
  api.onUnauthorized = () => {
    $('#token-bar').hidden = false;
    $('#token').focus();
  };
  $('#token-bar').addEventListener('submit', (ev) => {
    ev.preventDefault();
    api.setToken($('#token').value.trim());
    $('#token-bar').hidden = true;
    route();
  });
}

setupToken();
setupUpload();
setupResults();
setupJobs();
setupLive();
window.addEventListener('hashchange', () => {
  route().catch((e) => toast(e.message));
});
route().catch((e) => toast(e.message));
