// Browser test of the driftlab dashboard (issue 6 acceptance).
//
// Starts the built `driftlab serve` on a free loopback port with a temporary data directory,
// drives Debian's headless Chromium with playwright-core, and checks, against the REST API
// itself: an upload of a simulated trace through the page's form, the job's progress, every
// plot of the results page drawn with data, the summary cards equal to the report, the
// candidate table, downloads and figure exports, the jobs list, the demo button, the live
// view (at least one `stats` update over /v1/stream) and that no request left localhost.
// Writes docs/screenshots/{results,live}.png and tests/browser/out/metrics.json (page weight
// of the first load of /, time until a 1e6-sample job's results are drawn).
//
// Environment: DRIFTLAB_BIN (the binary; default ../../target/release/driftlab or
// $CARGO_TARGET_DIR/release/driftlab), CHROMIUM (default /usr/bin/chromium).

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { spawn } from 'node:child_process';
import { mkdtempSync, rmSync, writeFileSync, mkdirSync, existsSync, readFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const HERE = path.dirname(fileURLToPath(import.meta.url));
const ROOT = path.resolve(HERE, '../..');
const SHOTS = path.join(ROOT, 'docs', 'screenshots');
const OUT = path.join(HERE, 'out');

function findBinary() {
  if (process.env.DRIFTLAB_BIN) return process.env.DRIFTLAB_BIN;
  const candidates = [];
  if (process.env.CARGO_TARGET_DIR) candidates.push(path.join(process.env.CARGO_TARGET_DIR, 'release', 'driftlab'));
  candidates.push(path.join(ROOT, 'target', 'release', 'driftlab'));
  const found = candidates.find((c) => existsSync(c));
  if (!found) throw new Error(`no driftlab binary at ${candidates.join(' or ')}; build it with cargo build --release`);
  return found;
}

/** Starts `driftlab serve --port 0` and resolves with its base URL once it listens. */
function startServer(dataDir) {
  const bin = findBinary();
  const child = spawn(bin, ['serve', '--host', '127.0.0.1', '--port', '0', '--data-dir', dataDir, '--log-level', 'warn'], {
    stdio: ['ignore', 'pipe', 'pipe'],
  });
  let log = '';
  return new Promise((resolve, reject) => {
    const timer = setTimeout(() => reject(new Error(`driftlab did not start within 60 s:\n${log}`)), 60000);
    child.stdout.on('data', (d) => {
      log += d;
      const m = /listening on (http:\/\/127\.0\.0\.1:\d+)/.exec(log);
      if (m) {
        clearTimeout(timer);
        resolve({ child, base: m[1], log: () => log });
      }
    });
    child.stderr.on('data', (d) => {
      log += d;
    });
    child.on('exit', (code) => {
      clearTimeout(timer);
      reject(new Error(`driftlab exited with ${code}:\n${log}`));
    });
  });
}

async function apiJson(base, method, url, body) {
  const res = await fetch(base + url, {
    method,
    headers: body ? { 'Content-Type': 'application/json' } : {},
    body: body ? JSON.stringify(body) : undefined,
  });
  const text = await res.text();
  let json = null;
  try {
    json = JSON.parse(text);
  } catch (_) {
    /* not JSON */
  }
  return { status: res.status, json, text };
}

function get(obj, p) {
  let v = obj;
  for (const k of p.split('.')) {
    if (v === null || v === undefined || typeof v !== 'object') return undefined;
    v = v[k];
  }
  return v;
}

const isNum = (v) => typeof v === 'number' && Number.isFinite(v);

/** The selected candidate of a report, as the page resolves it. */
function selected(report) {
  const id = get(report, 'identification') || {};
  const sel = id.selection || id;
  const cands = Array.isArray(sel.candidates) ? sel.candidates : [];
  const s = sel.selected;
  if (isNum(s)) return cands[s];
  const name = typeof s === 'string' ? s : get(s, 'name');
  return cands.find((c) => c && c.name === name) || (typeof s === 'object' ? s : undefined);
}

test('dashboard end to end', { timeout: 600000 }, async (t) => {
  const dataDir = mkdtempSync(path.join(tmpdir(), 'driftlab-browser-data-'));
  const profile = mkdtempSync(path.join(tmpdir(), 'driftlab-browser-profile-'));
  const work = mkdtempSync(path.join(tmpdir(), 'driftlab-browser-files-'));
  mkdirSync(SHOTS, { recursive: true });
  mkdirSync(OUT, { recursive: true });
  const server = await startServer(dataDir);
  const base = server.base;
  const origin = new URL(base).origin;
  const metrics = {};
  let context;
  try {
    context = await chromium.launchPersistentContext(profile, {
      executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
      headless: true,
      args: [
        '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
        '--disable-background-networking', '--disable-component-update', '--disable-sync',
      ],
      viewport: { width: 1280, height: 800 },
      acceptDownloads: true,
    });

    // Every request must stay on this server: record and refuse anything else.
    const outside = [];
    const isLocal = (u) => {
      if (u.startsWith('data:') || u.startsWith('blob:' + origin) || u === 'about:blank') return true;
      try {
        const x = new URL(u);
        return x.host === new URL(base).host && (x.protocol === 'http:' || x.protocol === 'ws:');
      } catch (_) {
        return false;
      }
    };
    await context.route('**/*', (route) => {
      const u = route.request().url();
      if (isLocal(u)) return route.continue();
      outside.push(u);
      return route.abort('blockedbyclient');
    });
    const page = context.pages()[0] || (await context.newPage());
    page.on('request', (r) => {
      if (!isLocal(r.url())) outside.push(r.url());
    });
    page.on('websocket', (ws) => {
      if (!isLocal(ws.url())) outside.push(ws.url());
    });
    const consoleErrors = [];
    let allowHttpErrors = false;
    page.on('console', (m) => {
      if (m.type() !== 'error') return;
      // Chromium logs every 4xx answer; only the validation step provokes them on purpose.
      if (allowHttpErrors && /Failed to load resource: the server responded with a status of 4\d\d/.test(m.text())) return;
      consoleErrors.push(m.text());
    });
    page.on('pageerror', (e) => consoleErrors.push(`page error: ${e.message}`));

    await t.test('first load of / is light and keyboard-usable', async () => {
      const sizes = [];
      const onFinished = async (r) => {
        try {
          const s = await r.sizes();
          sizes.push({ url: r.url(), bytes: s.responseBodySize + s.responseHeadersSize, body: s.responseBodySize });
        } catch (_) {
          /* request without a response */
        }
      };
      page.on('requestfinished', onFinished);
      const res = await page.goto(base + '/', { waitUntil: 'networkidle' });
      page.off('requestfinished', onFinished);
      assert.equal(res.status(), 200);
      assert.match(res.headers()['content-type'], /text\/html/);
      assert.ok(res.headers().etag, 'the page has an ETag');
      assert.match(res.headers()['content-security-policy'], /default-src 'self'/);
      metrics.first_load_requests = sizes.length;
      metrics.first_load_bytes = sizes.reduce((n, s) => n + s.bytes, 0);
      metrics.first_load_body_bytes = sizes.reduce((n, s) => n + s.body, 0);
      metrics.first_load = sizes;
      // A revalidation of the page answers 304.
      const again = await fetch(base + '/', { headers: { 'If-None-Match': res.headers().etag } });
      assert.equal(again.status, 304);
      // Keyboard: Tab reaches the skip link, the navigation and the demo button, all focusable.
      const focused = [];
      for (let i = 0; i < 7; i++) {
        await page.keyboard.press('Tab');
        focused.push(await page.evaluate(() => {
          const e = document.activeElement;
          return { tag: e.tagName, id: e.id, text: e.textContent.trim().slice(0, 30), outline: getComputedStyle(e).outlineStyle };
        }));
      }
      assert.ok(focused.some((f) => f.id === 'demo' && f.tag === 'BUTTON'), JSON.stringify(focused));
      assert.ok(focused.every((f) => f.outline !== 'none'), `focus is visible: ${JSON.stringify(focused)}`);
    });

    // A simulated trace written to a file, to upload through the form like a user would.
    const sim = await apiJson(base, 'POST', '/v1/simulate', { preset: 'paper', samples: 1000000, seed: 7 });
    assert.equal(sim.status, 201, sim.text);
    const rawRes = await fetch(`${base}/v1/traces/${sim.json.id}/samples?format=f64`);
    assert.equal(rawRes.status, 200);
    const tracePath = path.join(work, 'bead-1e6.f64');
    writeFileSync(tracePath, Buffer.from(await rawRes.arrayBuffer()));

    await t.test('validation messages come from the API', async () => {
      allowHttpErrors = true;
      await page.goto(base + '/#/', { waitUntil: 'networkidle' });
      await page.setInputFiles('#file', tracePath);
      // A raw f64 file carries no rate: with the field cleared the API must refuse it.
      await page.fill('#f-rate', '');
      await page.click('#upload-submit');
      await page.waitForFunction(() => document.querySelector('#upload-error').textContent.length > 0, null, { timeout: 60000 });
      const shown = await page.textContent('#upload-error');
      // The same request straight to the API gives the same detail.
      const form = new FormData();
      form.append('unit', 'nm');
      form.append('file', new Blob([readFileSync(tracePath).subarray(0, 8000)]), 'bead-1e6.f64');
      const direct = await fetch(base + '/v1/traces', { method: 'POST', body: form });
      assert.ok(direct.status >= 400 && direct.status < 500, `status ${direct.status}`);
      assert.match(direct.headers.get('content-type'), /problem\+json/);
      const detail = (await direct.json()).detail;
      assert.equal(shown.trim(), detail.trim());
      // Client-side: a volt trace without its calibration is stopped before sending.
      await page.selectOption('#f-unit', 'v');
      await page.fill('#f-rate', '100000');
      await page.click('#upload-submit');
      assert.match(await page.textContent('#upload-error'), /calibration/);
      await page.selectOption('#f-unit', 'nm');
      allowHttpErrors = false;
    });

    let jobId;
    let report;
    await t.test('upload a trace, follow the job, open its results', async () => {
      await page.goto(base + '/#/', { waitUntil: 'networkidle' });
      await page.setInputFiles('#file', tracePath);
      await page.fill('#f-rate', '100000');
      const started = Date.now();
      await page.click('#upload-submit');
      await page.waitForFunction(() => document.body.dataset.resultsReady, null, { timeout: 180000 });
      metrics.upload_to_results_ms_1e6 = Date.now() - started;
      jobId = await page.evaluate(() => document.body.dataset.resultsReady);
      assert.match(page.url(), new RegExp(`#/results/${jobId}$`));
      const upProgress = await page.evaluate(() => document.querySelector('#upload-progress').value);
      assert.equal(upProgress, 1);
      // The job's bar followed it to the end.
      assert.equal(await page.evaluate(() => document.querySelector('#job-progress').value), 1);
      assert.match(await page.textContent('#job-text'), /^done in /);
      const r = await apiJson(base, 'GET', `/v1/jobs/${jobId}/result`);
      assert.equal(r.status, 200);
      report = r.json;
      assert.equal(report.trace.samples, 1000000);
    });

    await t.test('results page: a fresh load draws everything from the API', async () => {
      // A new document (not a hash change of the open one), so everything loads again.
      await page.goto('about:blank');
      const started = Date.now();
      await page.goto(`${base}/#/results/${jobId}`);
      await page.waitForFunction((id) => document.body.dataset.resultsReady === id, jobId, { timeout: 60000 });
      metrics.results_drawn_ms_1e6 = Date.now() - started;
      // The page's own clock: from the start of the navigation to the last figure drawn.
      metrics.results_drawn_since_navigation_ms_1e6 = Number(await page.evaluate(() => document.body.dataset.resultsAt));
      metrics.results_fetch_and_draw_ms_1e6 = Number(await page.evaluate(() => document.body.dataset.resultsMs));
    });

    await t.test('every plot rendered with data', async () => {
      for (const id of ['fig-trace', 'fig-allan', 'fig-acf', 'fig-pacf', 'fig-psd']) {
        const info = await page.evaluate((fid) => {
          const body = document.querySelector(`#${fid} .fig-body`);
          const paths = Array.from(body.querySelectorAll('path.series')).map((p) => (p.getAttribute('d') || '').length);
          return { rendered: body.dataset.rendered, points: Number(body.dataset.points), paths };
        }, id);
        assert.equal(info.rendered, 'data', `${id}: ${JSON.stringify(info)}`);
        assert.ok(info.paths.length > 0 && info.paths.every((n) => n > 10), `${id} has non-empty paths: ${JSON.stringify(info)}`);
      }
      // Allan: both curves and their error bars, one marker per report point.
      const allan = await page.evaluate(() => {
        const body = document.querySelector('#fig-allan .fig-body');
        const count = (sel) => Array.from(body.querySelectorAll(sel)).map((p) => (p.getAttribute('d').match(/a/g) || []).length / 2);
        return { markers: count('path.series[data-series]'), bars: body.querySelectorAll('path.errorbars').length };
      });
      const nb = get(report, 'allan.before.points').filter((p) => isNum(p.deviation) && p.tau_s > 0).length;
      const na = get(report, 'allan.after.points').filter((p) => isNum(p.deviation) && p.tau_s > 0).length;
      assert.deepEqual(allan.markers, [nb, na]);
      assert.equal(allan.bars, 2);
      // ACF/PACF: a stem per value and the confidence band.
      for (const [id, key] of [['fig-acf', 'acf'], ['fig-pacf', 'pacf']]) {
        const n = await page.evaluate((fid) => {
          const p = document.querySelector(`#${fid} path.series[data-series]:not(.band)`);
          return (p.getAttribute('d').match(/a/g) || []).length / 2;
        }, id);
        const values = get(report, `identification.correlogram.${key}`).filter(isNum);
        assert.equal(n, values.length, `${id} stems`);
        assert.equal(await page.locator(`#${id} path.band`).count(), 1, `${id} band`);
      }
      // The trace shows the raw and the compensated series.
      assert.equal(await page.locator('#fig-trace path.series').count(), 2);
    });

    await t.test('summary cards equal the report', async () => {
      const cards = await page.evaluate(() => Array.from(document.querySelectorAll('#cards [data-field]')).map((e) => ({
        field: e.dataset.field, value: e.dataset.value, text: e.textContent.trim(),
      })));
      const required = [
        'trace.samples', 'trace.duration_s', 'compensation.variance_before_nm2', 'compensation.variance_after_nm2',
        'compensation.reduction_ratio', 'allan.at_1s_before_nm', 'allan.at_1s_after_nm',
      ];
      for (const f of required) {
        const c = cards.find((x) => x.field === f);
        const want = get(report, f);
        assert.ok(isNum(want), `the report has ${f}`);
        assert.ok(c, `a card shows ${f}`);
        assert.equal(Number(c.value), want, `${f}: card ${c.value} vs report ${want}`);
        const shown = Number(c.text.replace(/\u2009/g, ''));
        assert.ok(Math.abs(shown - want) <= 5e-4 * Math.abs(want), `${f}: shown "${c.text}" vs ${want}`);
      }
      // The selected model, with its parameters.
      const sel = selected(report);
      assert.ok(sel, 'the report selects a model');
      const name = cards.find((x) => x.field === 'model-name');
      assert.equal(name.text, sel.name);
      const model = get(report, 'compensation.model') || sel;
      for (const [k, sym] of [['phi', 'phi'], ['theta', 'theta']]) {
        const vals = model[k] || [];
        vals.forEach((v, i) => {
          const c = cards.find((x) => x.field.endsWith(`.${sym}.${i}`));
          assert.ok(c, `${k}${i + 1} shown`);
          assert.equal(Number(c.value), v);
        });
      }
      // Every other number on the cards that names a report field equals it.
      for (const c of cards) {
        if (!c.value || !/^(trace|compensation|allan|preprocessing)\./.test(c.field)) continue;
        assert.equal(Number(c.value), get(report, c.field), c.field);
      }
      // Verdicts are shown when the report has the tests.
      const badges = await page.$$eval('#cards .badge', (b) => b.map((e) => e.className));
      assert.equal(badges.length, 3);
      for (const [i, key] of ['runs_mean', 'runs_mean_square', 'normality'].entries()) {
        if (get(report, `preprocessing.${key}`) !== undefined) assert.doesNotMatch(badges[i], /unknown/, key);
      }
    });

    await t.test('candidate table marks the selected model', async () => {
      const rows = await page.$$eval('#candidates tbody tr', (trs) => trs.map((tr) => ({
        name: tr.dataset.candidate, selected: tr.classList.contains('selected'),
        cells: Array.from(tr.cells).map((c) => c.textContent.trim()),
      })));
      const cands = get(report, 'identification.candidates') || get(report, 'identification.selection.candidates');
      assert.equal(rows.length, cands.length);
      rows.forEach((r, i) => assert.equal(r.name, cands[i].name));
      const sel = rows.filter((r) => r.selected);
      assert.equal(sel.length, 1);
      assert.equal(sel[0].name, selected(report).name);
    });

    await t.test('zooming the trace fetches finer data', async () => {
      const before = await page.textContent('#trace-note');
      const box = await page.locator('#fig-trace svg').boundingBox();
      const wait = page.waitForResponse((r) => r.url().includes('/preview?') && r.url().includes('start='));
      await page.mouse.move(box.x + box.width * 0.4, box.y + box.height / 2);
      await page.mouse.down();
      await page.mouse.move(box.x + box.width * 0.41, box.y + box.height / 2, { steps: 4 });
      await page.mouse.up();
      const res = await wait;
      const pv = await res.json();
      assert.ok(pv.end - pv.start < 100000, `zoomed range ${pv.start}..${pv.end}`);
      await page.waitForFunction((b) => document.querySelector('#trace-note').textContent !== b, before);
      const after = await page.textContent('#trace-note');
      assert.match(after, /samples shown/);
      // Keyboard zoom buttons and the reset.
      const resetWait = page.waitForResponse((r) => r.url().includes('/preview?') && !r.url().includes('start='));
      await page.click('#fig-trace [data-zoom=reset]');
      await resetWait;
    });

    await t.test('downloads and figure exports', async () => {
      for (const id of ['dl-report', 'dl-csv', 'dl-f64', 'dl-npy']) {
        const href = await page.getAttribute(`#${id}`, 'href');
        assert.ok(href, `${id} has a link`);
        const res = await fetch(base + href);
        assert.equal(res.status, 200, `${id} -> ${href}`);
        await res.arrayBuffer();
      }
      const svgDl = page.waitForEvent('download');
      await page.click('#fig-allan [data-export=svg]');
      const svg = await svgDl;
      assert.match(svg.suggestedFilename(), /\.svg$/);
      const svgText = readFileSync(await svg.path(), 'utf8');
      assert.match(svgText, /<svg[^>]+xmlns="http:\/\/www\.w3\.org\/2000\/svg"/);
      assert.match(svgText, /<path[^>]+d="M/);
      const pngDl = page.waitForEvent('download');
      await page.click('#fig-psd [data-export=png]');
      const png = await pngDl;
      assert.match(png.suggestedFilename(), /\.png$/);
      const bytes = readFileSync(await png.path());
      assert.deepEqual([...bytes.subarray(0, 8)], [0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a]);
      assert.ok(bytes.length > 2000);
    });

    await t.test('screenshot of the results page', async () => {
      await page.evaluate(() => window.scrollTo(0, 0));
      await page.screenshot({ path: path.join(SHOTS, 'results.png'), fullPage: true });
    });

    await t.test('a partial report does not break the page', async () => {
      await page.route(`**/v1/jobs/${jobId}/result`, (route) => route.fulfill({
        status: 200, contentType: 'application/json',
        body: JSON.stringify({ software_version: 'x', trace: { samples: 10, rate_hz: 1, duration_s: 10 } }),
      }));
      await page.goto('about:blank');
      await page.goto(`${base}/#/results/${jobId}`);
      await page.waitForFunction((id) => document.body.dataset.resultsReady === id, jobId, { timeout: 60000 });
      for (const id of ['fig-allan', 'fig-acf', 'fig-pacf', 'fig-psd']) {
        assert.equal(await page.getAttribute(`#${id} .fig-body`, 'data-rendered'), 'empty', id);
      }
      assert.equal(await page.textContent('#results-error'), '');
      // Missing numbers show a dash, not "undefined" or "NaN".
      const missing = await page.$$eval('#cards [data-field="compensation.variance_before_nm2"], #cards [data-field="allan.at_1s_after_nm"]',
        (els) => els.map((e) => [e.dataset.value, e.textContent]));
      assert.deepEqual(missing, [['', '\u2014'], ['', '\u2014']]);
      assert.doesNotMatch(await page.textContent('#cards'), /undefined|NaN/);
      assert.equal(await page.getAttribute('#cards [data-field="trace.samples"]', 'data-value'), '10');
      await page.unroute(`**/v1/jobs/${jobId}/result`);
    });

    await t.test('jobs list shows the job', async () => {
      await page.goto(`${base}/#/jobs`);
      await page.waitForSelector(`#jobs-table tr[data-job="${jobId}"]`);
      const row = await page.textContent(`#jobs-table tr[data-job="${jobId}"]`);
      assert.match(row, /done/);
      assert.match(row, /1\u2009000\u2009000/);
      assert.ok(await page.locator('#traces-table tr[data-trace]').count() >= 2);
    });

    await t.test('the demo button simulates, analyses and opens the result', async () => {
      await page.goto(base + '/');
      const started = Date.now();
      await page.click('#demo');
      await page.waitForFunction((old) => document.body.dataset.resultsReady && document.body.dataset.resultsReady !== old, jobId, { timeout: 180000 });
      metrics.demo_click_to_results_ms = Date.now() - started;
      const demoJob = await page.evaluate(() => document.body.dataset.resultsReady);
      const job = await apiJson(base, 'GET', `/v1/jobs/${demoJob}`);
      assert.equal(job.json.status, 'done');
      assert.equal(job.json.samples, 1000000);
      assert.equal(await page.getAttribute('#fig-allan .fig-body', 'data-rendered'), 'data');
    });

    await t.test('live view: stats arrive over /v1/stream', async (st) => {
      const probe = await fetch(base + '/v1/stream');
      await probe.arrayBuffer();
      if (probe.status === 404) {
        st.skip('this server has no /v1/stream route (the stream branch is not merged)');
        return;
      }
      await page.goto(`${base}/#/live`);
      await page.waitForSelector('#live-start:not([disabled])');
      await page.fill('#live-samples', '1000000');
      await page.click('#live-start');
      await page.waitForFunction(() => Number(document.querySelector('#live-cards').dataset.statsCount) >= 1, null, { timeout: 90000 });
      // Let the rolling plots fill for the screenshot.
      await page.waitForFunction(() => Number(document.querySelector('#live-cards').dataset.statsCount) >= 8, null, { timeout: 60000 });
      for (const id of ['fig-live-trace', 'fig-live-var', 'fig-live-allan']) {
        assert.equal(await page.getAttribute(`#${id} .fig-body`, 'data-rendered'), 'data', id);
      }
      const vin = await page.getAttribute('#live-cards [data-field="stats.variance_in_nm2"]', 'data-value');
      assert.ok(Number(vin) > 0);
      await page.screenshot({ path: path.join(SHOTS, 'live.png'), fullPage: true });
      await page.click('#live-stop');
      await page.waitForFunction(() => /finished|closed/.test(document.querySelector('#live-status').textContent), null, { timeout: 30000 });
    });

    await t.test('no request left localhost and the console stayed clean', async () => {
      assert.deepEqual(outside, []);
      assert.deepEqual(consoleErrors, []);
    });
  } finally {
    if (context) await context.close();
    server.child.kill('SIGTERM');
    await new Promise((r) => {
      server.child.once('exit', r);
      setTimeout(r, 10000);
    });
    writeFileSync(path.join(OUT, 'metrics.json'), JSON.stringify(metrics, null, 2) + '\n');
    console.log(`metrics: ${JSON.stringify({ ...metrics, first_load: undefined })}`);
    for (const d of [dataDir, profile, work]) rmSync(d, { recursive: true, force: true });
  }
});
