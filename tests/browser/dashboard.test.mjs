// Browser test of the driftlab dashboard.
//
// Starts the built `driftlab serve` on an ephemeral loopback port (--port 0) with a temporary
// data directory, drives Debian's headless Chromium with playwright-core, and checks, against
// the REST API itself: keyboard use and the 1280x800 layout, an upload of a simulated trace
// through the page's form (file chooser opened from the keyboard), the upload and job
// progress, cancelling during an upload and during a job, every plot of the results page
// drawn with data, the summary cards and the candidate table equal to the report at the
// precision shown, the downloads and figure exports, the jobs list with a delete, the demo
// button, the live view (at least one `stats` update over /v1/stream; the drift method's
// filtered drift card and plotted drift), that no request left
// localhost and that the console stayed clean. As a lab user meets the page: at 800 and
// 1280 px nothing leaves the window horizontally; text and focus rings have their WCAG
// contrast (from the computed styles, page_checks.mjs); every plot has a hover readout that
// shows the report's value at a known point; log axes label in one notation; ACF/PACF lags
// are in samples and seconds; table numbers do not wrap; raw and compensated colours are
// told apart and the legend covers no data; the cards say in words what the compensation
// did and warn about non-white residuals, a negligible reduction and a missing tau = 1 s
// (on the 0.2 s reference series, tests/data/ref_series.csv); an error clears the progress
// and focuses the field at fault, in the form's words.
// Writes docs/screenshots/{results,live}.png (1280 px), {results,live}-800.png and
// tests/browser/out/metrics.json (page weight
// of the first load of /, time until a 1e6-sample job's results are drawn); the server's pid
// goes to tests/browser/out/server.pid so run.sh can stop it if this process dies.
//
// Needs Node.js 18 or newer (playwright-core 1.61). Environment: DRIFTLAB_BIN (the binary;
// default $CARGO_TARGET_DIR/release/driftlab or ../../target/release/driftlab), CHROMIUM
// (default /usr/bin/chromium).

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { spawn } from 'node:child_process';
import { mkdtempSync, rmSync, writeFileSync, mkdirSync, existsSync, readFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { composite, deltaE, focusRing, installHelpers, lowContrast, overflow } from './page_checks.mjs';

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

// Servers still running when this process ends, for whatever reason, are killed with it.
const servers = new Set();
process.on('exit', () => {
  for (const c of servers) c.kill('SIGKILL');
});
for (const sig of ['SIGINT', 'SIGTERM', 'SIGHUP']) {
  process.on(sig, () => {
    for (const c of servers) c.kill('SIGKILL');
    process.exit(128 + 2);
  });
}

/** Starts `driftlab serve --port 0` and resolves with its base URL once it listens. */
function startServer(dataDir) {
  const bin = findBinary();
  const child = spawn(bin, ['serve', '--host', '127.0.0.1', '--port', '0', '--data-dir', dataDir, '--log-level', 'warn'], {
    stdio: ['ignore', 'pipe', 'pipe'],
  });
  servers.add(child);
  child.once('exit', () => servers.delete(child));
  if (child.pid) writeFileSync(path.join(OUT, 'server.pid'), `${child.pid}\n`);
  let log = '';
  return new Promise((resolve, reject) => {
    const fail = (why) => {
      clearTimeout(timer);
      child.kill('SIGKILL');
      reject(new Error(`${why}:\n${log}`));
    };
    const timer = setTimeout(() => fail('driftlab did not start within 60 s'), 60000);
    child.on('error', (e) => fail(`driftlab could not be started (${bin}): ${e.message}`));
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
    child.on('exit', (code) => fail(`driftlab exited with ${code}`));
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

/** Polls a job until it leaves the queue (at most 60 s); resolves with its final status. */
async function jobEnd(base, id) {
  let st = 'queued';
  for (let i = 0; i < 600 && (st === 'queued' || st === 'running'); i++) {
    if (i > 0) await new Promise((r) => setTimeout(r, 100));
    st = (await apiJson(base, 'GET', `/v1/jobs/${id}`)).json.status;
  }
  return st;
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

/**
 * The number a displayed text stands for and the step of its last digit: "1.234e-4" ->
 * [1.234e-4, 1e-7], "66.61" -> [66.61, 0.01], "7\u2009036\u2009671.3" -> [7036671.3, 0.1];
 * null when the text is not one number.
 */
function shownNumber(text) {
  const t = text.replace(/[\u2009\u202f\s]/g, '').replace(/\u2212/g, '-');
  const m = /^([-+]?\d+)(?:\.(\d+))?(?:e([-+]?\d+))?$/i.exec(t);
  if (!m) return null;
  const decimals = m[2] ? m[2].length : 0;
  const exp = m[3] ? Number(m[3]) : 0;
  return [Number(t), 10 ** (exp - decimals)];
}

/** Asserts that `text` shows `want` rounded to the digits it displays. */
function assertShown(text, want, what) {
  const s = shownNumber(text);
  assert.ok(s, `${what}: "${text}" is not a number`);
  const [shown, step] = s;
  // Half a unit of the last digit shown, plus the rounding of the decimal conversion itself.
  const tol = step / 2 + 1e-12 * Math.abs(want);
  assert.ok(Math.abs(shown - want) <= tol, `${what}: shown "${text}", the report has ${want} (tolerance ${tol})`);
}

/** How many times a path command letter occurs in an SVG path's d attribute. */
const commands = (d, letter) => (d.match(new RegExp(letter, 'g')) || []).length;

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
    await context.addInitScript(installHelpers);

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
    // The last trace preview the page drew, to compare the trace's hover readout with.
    let lastPreview = null;
    page.on('response', (r) => {
      if (r.url().includes('/preview?') && r.status() === 200) lastPreview = r.json().catch(() => null);
    });

    await t.test('first load of /: page weight, everything from this server', async () => {
      const loads = [];
      const onFinished = (r) => loads.push(r);
      page.on('requestfinished', onFinished);
      const res = await page.goto(base + '/', { waitUntil: 'networkidle' });
      page.off('requestfinished', onFinished);
      assert.equal(res.status(), 200);
      assert.match(res.headers()['content-type'], /text\/html/);
      assert.ok(res.headers().etag, 'the page has an ETag');
      assert.match(res.headers()['content-security-policy'], /default-src 'self'/);
      const sizes = [];
      for (const r of loads) {
        const response = await r.response();
        if (!response) continue;
        const s = await r.sizes();
        const body = await response.body();
        sizes.push({
          url: r.url(),
          status: response.status(),
          encoding: response.headers()['content-encoding'] || 'identity',
          // On the wire: headers plus the (possibly compressed) body.
          transferred: s.responseHeadersSize + s.responseBodySize,
          // The body as the page uses it.
          uncompressed: body.length,
        });
      }
      assert.ok(sizes.length >= 4, `page, two scripts and the stylesheet: ${JSON.stringify(sizes)}`);
      for (const x of sizes) assert.ok(x.url.startsWith(base + '/'), `loaded from this server: ${x.url}`);
      metrics.first_load_requests = sizes.length;
      metrics.first_load_transferred_bytes = sizes.reduce((n, x) => n + x.transferred, 0);
      metrics.first_load_uncompressed_bytes = sizes.reduce((n, x) => n + x.uncompressed, 0);
      metrics.first_load = sizes;
      // A revalidation of the page answers 304.
      const again = await fetch(base + '/', { headers: { 'If-None-Match': res.headers().etag } });
      assert.equal(again.status, 304);
    });

    /** The layout at `width` x 800: nothing outside the window horizontally, text at
     * readable sizes and with its contrast. */
    const checkLayout = async (view, width = 1280) => {
      if ((page.viewportSize() || {}).width !== width) {
        await page.setViewportSize({ width, height: 800 });
        // Two frames: the resize observers redraw the plots at the new width.
        await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
      }
      const m = await page.evaluate(() => {
        const visible = (e) => {
          const r = e.getBoundingClientRect();
          const cs = getComputedStyle(e);
          return r.width > 1 && r.height > 1 && cs.visibility !== 'hidden' && cs.display !== 'none';
        };
        let htmlMin = Infinity;
        let htmlAt = '';
        const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
        for (let n = walker.nextNode(); n; n = walker.nextNode()) {
          const e = n.parentElement;
          if (!n.textContent.trim() || !e || e.closest('svg') || e.closest('.visually-hidden') || !visible(e)) continue;
          const px = parseFloat(getComputedStyle(e).fontSize);
          if (px < htmlMin) {
            htmlMin = px;
            htmlAt = `${e.tagName}.${e.className}: ${n.textContent.trim().slice(0, 30)}`;
          }
        }
        // Plot labels: the font size times the scale the SVG is drawn at (exponents excluded).
        let svgMin = Infinity;
        let svgAt = '';
        for (const t of document.querySelectorAll('svg text')) {
          if (!t.textContent.trim() || !visible(t)) continue;
          const ctm = t.getScreenCTM();
          const px = parseFloat(getComputedStyle(t).fontSize) * (ctm ? Math.hypot(ctm.a, ctm.b) : 1);
          if (px < svgMin) {
            svgMin = px;
            svgAt = t.textContent.trim().slice(0, 30);
          }
        }
        return {
          scrollWidth: document.documentElement.scrollWidth,
          innerWidth: window.innerWidth,
          innerHeight: window.innerHeight,
          htmlMin, htmlAt, svgMin, svgAt,
        };
      });
      assert.equal(m.innerWidth, width);
      assert.equal(m.innerHeight, 800);
      assert.ok(m.scrollWidth <= m.innerWidth, `${view}: no horizontal scrolling at ${width} px (${m.scrollWidth})`);
      const o = await overflow(page);
      assert.equal(o.count, 0, `${view} at ${width} px: outside the window: ${o.outside.join('; ')}`);
      assert.ok(m.htmlMin >= 12, `${view}: smallest text ${m.htmlMin}px (${m.htmlAt})`);
      if (m.svgMin !== Infinity) assert.ok(m.svgMin >= 11, `${view}: smallest plot label ${m.svgMin.toFixed(1)}px (${m.svgAt})`);
      const c = await lowContrast(page);
      assert.ok(c.checked > 10, `${view}: texts checked for contrast: ${c.checked}`);
      assert.deepEqual(c.bad, [], `${view} at ${width} px: text below its contrast minimum`);
      metrics.layout = metrics.layout || {};
      metrics.layout[`${view}@${width}`] = {
        smallest_text_px: m.htmlMin, smallest_plot_label_px: m.svgMin === Infinity ? null : Number(m.svgMin.toFixed(1)), texts_contrast_checked: c.checked,
      };
    };
    /** The layout at 800 px, then back at 1280 px. */
    const checkBothWidths = async (view) => {
      await checkLayout(view, 800);
      await checkLayout(view, 1280);
    };

    /** Tabs through the page n times; the focus ring of every stop (null past the end). */
    const tabRings = async (n) => {
      const rings = [];
      for (let i = 0; i < n; i++) {
        await page.keyboard.press('Tab');
        rings.push(await focusRing(page));
      }
      return rings;
    };
    const assertRing = (r) => {
      assert.ok(r.style !== 'none' && r.width >= 2, `focus visible on ${r.key}: ${JSON.stringify(r)}`);
      assert.ok(r.ratio >= 3, `focus ring of ${r.key} at least 3:1 against its surroundings: ${JSON.stringify(r)}`);
    };

    await t.test('keyboard: every control of the upload view is reachable, focus is visible', async () => {
      await checkBothWidths('upload');
      // The rate field starts empty: files with a time column (or rate_hz) carry their rate.
      assert.equal(await page.inputValue('#f-rate'), '');
      // The submit button is on the first screen.
      const submit = await page.locator('#upload-submit').boundingBox();
      assert.ok(submit.y + submit.height <= 800, `upload button at y=${submit.y}`);
      const controls = await page.evaluate(() => Array.from(document.querySelectorAll(
        'a[href], button:not([disabled]), input:not([disabled]), select:not([disabled])'))
        .filter((e) => !e.closest('[hidden]') && !e.closest('.skip'))
        .map((e) => e.id || e.getAttribute('href') || e.textContent.trim()));
      await page.evaluate(() => document.activeElement && document.activeElement.blur());
      // Past the last control the focus leaves the page (null).
      const reached = (await tabRings(controls.length + 3)).filter(Boolean);
      const keys = new Set(reached.map((r) => r.key));
      for (const c of controls) assert.ok(keys.has(c), `Tab reaches ${c}: ${JSON.stringify([...keys])}`);
      for (const r of reached) assertRing(r);
      metrics.focus_rings_checked = reached.length;
      // The navigation works from the keyboard.
      await page.focus('a[data-nav=jobs]');
      await page.keyboard.press('Enter');
      await page.waitForFunction(() => !document.querySelector('#view-jobs').hidden);
      await page.focus('a[data-nav=upload]');
      await page.keyboard.press('Enter');
      await page.waitForFunction(() => !document.querySelector('#view-upload').hidden);
    });

    // A simulated trace written to a file, to upload through the form like a user would.
    const sim = await apiJson(base, 'POST', '/v1/simulate', { preset: 'paper', samples: 1000000, seed: 7 });
    assert.equal(sim.status, 201, sim.text);
    const rawRes = await fetch(`${base}/v1/traces/${sim.json.id}/samples?format=f64`);
    assert.equal(rawRes.status, 200);
    const tracePath = path.join(work, 'bead-1e6.f64');
    writeFileSync(tracePath, Buffer.from(await rawRes.arrayBuffer()));
    // The reference series: 0.2 s at 100 kHz with a time column, two data columns.
    const refPath = path.join(work, 'ref_series.csv');
    writeFileSync(refPath, readFileSync(path.join(ROOT, 'tests', 'data', 'ref_series.csv')));

    /** Submits the upload form and waits for its error; the error, the focused field and
     * whether the progress panel is shown. */
    const submitForError = async () => {
      await page.evaluate(() => {
        document.querySelector('#upload-error').textContent = '';
      });
      await page.click('#upload-submit');
      await page.waitForFunction(() => document.querySelector('#upload-error').textContent.length > 0, null, { timeout: 60000 });
      return page.evaluate(() => ({
        error: document.querySelector('#upload-error').textContent,
        focus: document.activeElement && document.activeElement.id,
        invalid: document.activeElement && document.activeElement.getAttribute('aria-invalid'),
        progress: !document.querySelector('#progress-block').hidden,
      }));
    };

    await t.test('validation messages come from the API, in the form\'s words, at the field at fault', async () => {
      allowHttpErrors = true;
      await page.goto(base + '/#/', { waitUntil: 'networkidle' });
      await page.setInputFiles('#file', tracePath);
      // A raw f64 file carries no rate: with the field empty (as it starts) the API refuses it.
      await page.fill('#f-rate', '');
      const missing = await submitForError();
      const shown = missing.error;
      // The upload's progress ("sent; the server is reading...") does not outlive the error,
      // and the focus goes to the rate field.
      assert.equal(missing.progress, false, 'no stale progress after the error');
      assert.equal(missing.focus, 'f-rate');
      assert.equal(missing.invalid, 'true');
      // The same request straight to the API gives the same detail.
      const form = new FormData();
      form.append('unit', 'nm');
      form.append('file', new Blob([readFileSync(tracePath).subarray(0, 8000)]), 'bead-1e6.f64');
      const direct = await fetch(base + '/v1/traces', { method: 'POST', body: form });
      assert.ok(direct.status >= 400 && direct.status < 500, `status ${direct.status}`);
      assert.match(direct.headers.get('content-type'), /problem\+json/);
      const detail = (await direct.json()).detail;
      // The API's detail, with its parameter named by the form's label.
      assert.match(detail, /rate_hz/);
      assert.equal(shown.trim(), detail.trim().replace(/\brate_hz\b/g, '\u201cSampling rate (Hz)\u201d'));
      assert.doesNotMatch(shown, /rate_hz/);
      // Client-side: a volt trace without its calibration is stopped before sending.
      await page.selectOption('#f-unit', 'v');
      await page.fill('#f-rate', '100000');
      const volt = await submitForError();
      assert.match(volt.error, /calibration/);
      assert.equal(volt.focus, 'f-scale');
      await page.selectOption('#f-unit', 'nm');
      await page.fill('#f-rate', '');
      // A text file without a single number is no trace: said before anything is sent.
      const garbage = path.join(work, 'notes.txt');
      writeFileSync(garbage, 'bead 3, left trap\nsee the lab book\n');
      await page.setInputFiles('#file', garbage);
      const none = await submitForError();
      assert.match(none.error, /^No numbers found in notes\.txt/);
      assert.equal(none.focus, 'file');
      // A .txt the parser refuses is called a text file, not a "csv trace".
      const ragged = path.join(work, 'ragged.txt');
      writeFileSync(ragged, '1.0\n2.0\n3.0,4.0\n');
      await page.setInputFiles('#file', ragged);
      const rag = await submitForError();
      assert.match(rag.error, /^the text file ragged\.txt cannot be read: line 3/);
      assert.doesNotMatch(rag.error, /csv trace/);
      assert.equal(rag.focus, 'file');
      assert.equal(rag.progress, false);
      // A column the file does not have (several data columns are all kept, so only a
      // wrong name is an error): the message lists the columns and focuses the Column field.
      await page.setInputFiles('#file', refPath);
      await page.fill('#f-column', 'w_nm');
      const unknown = await submitForError();
      assert.match(unknown.error, /z_nm/);
      assert.equal(unknown.focus, 'f-column');
      await page.fill('#f-column', '');
      allowHttpErrors = false;
    });

    let jobId;
    let report;
    await t.test('upload a trace, follow the job, open its results', async () => {
      await page.goto(base + '/#/', { waitUntil: 'networkidle' });
      // The file picker, opened from the keyboard.
      const chooser = page.waitForEvent('filechooser');
      await page.focus('#file');
      await page.keyboard.press('Space');
      await (await chooser).setFiles(tracePath);
      assert.match(await page.textContent('#file-name'), /bead-1e6\.f64/);
      await page.fill('#f-rate', '100000');
      await page.focus('#upload-submit');
      const started = Date.now();
      await page.keyboard.press('Enter');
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
        return {
          markers: count('path.series[data-series]'),
          bars: Array.from(body.querySelectorAll('path.errorbars')).map((p) => p.getAttribute('d')),
        };
      });
      const pts = (k) => get(report, `allan.${k}.points`).filter((p) => isNum(p.deviation) && p.tau_s > 0);
      assert.deepEqual(allan.markers, [pts('before').length, pts('after').length]);
      // One vertical bar per point whose interval can be drawn on a log axis.
      const withInterval = (k) => pts(k).filter((p) => p.lower > 0 && p.upper > 0).length;
      assert.equal(allan.bars.length, 2);
      assert.deepEqual(allan.bars.map((d) => commands(d, 'V')), [withInterval('before'), withInterval('after')]);
      assert.ok(withInterval('before') > 5 && withInterval('after') > 5, 'the report has intervals');
      // ACF/PACF: a stem per value and the confidence band.
      for (const [id, key] of [['fig-acf', 'acf'], ['fig-pacf', 'pacf']]) {
        const n = await page.evaluate((fid) => {
          const p = document.querySelector(`#${fid} path.series[data-series]:not(.band)`);
          return (p.getAttribute('d').match(/a/g) || []).length / 2;
        }, id);
        const values = get(report, `identification.correlogram.${key}`).filter(isNum);
        assert.equal(n, values.length, `${id} stems`);
        const band = await page.locator(`#${id} path.band`).getAttribute('d');
        assert.ok(band && commands(band, 'M') >= 2, `${id}: the band's two lines drawn: ${band}`);
      }
      // The trace shows the raw and the compensated series.
      assert.equal(await page.locator('#fig-trace path.series').count(), 2);
    });

    await t.test('plots: colours told apart, legends beside the data, log axes in one notation, lags in samples and seconds', async () => {
      // Raw and compensated bands differ clearly (CIE76 Delta E >= 20; 2.3 is a just
      // noticeable difference), and where they overlap the compensated band on top keeps its
      // own colour instead of mixing with the raw one into a third, greyish one.
      const bands = await page.$$eval('#fig-trace path.series', (ps) => ps.map((p) => ({
        fill: p.getAttribute('fill'), opacity: Number(p.getAttribute('fill-opacity')), label: p.dataset.series,
      })));
      const white = { r: 255, g: 255, b: 255 };
      const raw = composite(bands[0].fill, bands[0].opacity, white);
      const comp = composite(bands[1].fill, bands[1].opacity, white);
      const both = composite(bands[1].fill, bands[1].opacity, raw);
      for (const [a, b, what] of [[raw, comp, 'raw vs compensated'], [raw, both, 'raw vs overlap']]) {
        assert.ok(deltaE(a, b) >= 20, `${what}: Delta E ${deltaE(a, b).toFixed(1)}`);
      }
      assert.ok(deltaE(comp, both) < 10, `the overlap reads as compensated: Delta E ${deltaE(comp, both).toFixed(1)}`);
      assert.equal(bands[1].label.startsWith('compensated'), true, 'compensated drawn last, on top');
      for (const id of ['fig-trace', 'fig-allan', 'fig-psd', 'fig-acf', 'fig-pacf']) {
        const g = await page.evaluate((fid) => {
          const svg = document.querySelector(`#${fid} svg`);
          const [l, t, r, b] = svg.dataset.plot.split(' ').map(Number);
          const legend = svg.querySelector('g.legend');
          const lb = legend ? legend.getBBox() : null;
          const swatches = legend ? Array.from(legend.querySelectorAll('line, rect, circle')).map((e) => e.getAttribute('stroke') || e.getAttribute('fill')) : [];
          const label = (cls) => Array.from(svg.querySelectorAll(`text.tick-label.${cls}`)).map((e) => ({ text: e.textContent, power: !!e.querySelector('tspan') }));
          const texts = Array.from(svg.querySelectorAll(':scope > text')).map((e) => e.textContent);
          return { plot: { l, t, r, b }, legend: lb && { x: lb.x, y: lb.y, w: lb.width, h: lb.height }, swatches, x: label('x'), y: label('y'), xs: svg.dataset.xScale, ys: svg.dataset.yScale, texts };
        }, id);
        // The legend is above the plot area, never over the data.
        assert.ok(g.legend, `${id} has a legend`);
        assert.ok(g.legend.y + g.legend.h <= g.plot.t + 0.5, `${id}: legend ${JSON.stringify(g.legend)} clear of the plot area ${JSON.stringify(g.plot)}`);
        // Swatches at least 3:1 against the white plot (WCAG 1.4.11).
        for (const c of g.swatches) {
          const n = parseInt(c.slice(1), 16);
          const sw = { r: (n >> 16) & 255, g: (n >> 8) & 255, b: n & 255 };
          const lum = (q) => ['r', 'g', 'b'].map((k) => q[k] / 255).map((v) => (v <= 0.04045 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4))
            .reduce((acc, v, i) => acc + v * [0.2126, 0.7152, 0.0722][i], 0);
          const ratio = 1.05 / (lum(sw) + 0.05);
          assert.ok(ratio >= 3, `${id}: legend swatch ${c} at ${ratio.toFixed(2)}:1`);
        }
        // Every log axis labels in one notation, with at least two labels.
        for (const [axis, kind] of [['x', g.xs], ['y', g.ys]]) {
          const labels = g[axis];
          assert.ok(labels.length >= 2, `${id} ${axis}: ${JSON.stringify(labels)}`);
          if (kind !== 'log') continue;
          const plain = labels.every((q) => !q.power && /^\d+(\.\d+)?$/.test(q.text));
          const power = labels.every((q) => q.power);
          assert.ok(plain || power, `${id} ${axis}: one notation: ${JSON.stringify(labels)}`);
        }
        if (id === 'fig-allan') assert.ok(g.y.length >= 3, `Allan y labels: ${JSON.stringify(g.y)}`);
        if (id === 'fig-acf' || id === 'fig-pacf') {
          assert.ok(g.texts.includes('lag (samples; 1 sample = 10 \u00b5s)'), `${id} x label: ${JSON.stringify(g.texts)}`);
        }
      }
    });

    /** Hovers a plot at data point (x, y) and returns its readout: {x, lines}. */
    const hoverAt = async (figId, x, y) => {
      const at = await page.evaluate(([fid, xv, yv]) => {
        const svg = document.querySelector(`#${fid} svg`);
        svg.scrollIntoView({ block: 'center' });
        const [l, t, r, b] = svg.dataset.plot.split(' ').map(Number);
        const map = (v, kind, [lo, hi], p0, p1) => {
          const f = kind === 'log' ? (Math.log10(v) - Math.log10(lo)) / (Math.log10(hi) - Math.log10(lo)) : (v - lo) / (hi - lo);
          return p0 + f * (p1 - p0);
        };
        const px = map(xv, svg.dataset.xScale, svg.dataset.xDomain.split(' ').map(Number), l, r);
        let py = yv === null ? (t + b) / 2 : map(yv, svg.dataset.yScale, svg.dataset.yDomain.split(' ').map(Number), b, t);
        py = Math.min(b - 2, Math.max(t + 2, py));
        const box = svg.getBoundingClientRect();
        const k = box.width / Number(svg.getAttribute('width'));
        return { cx: box.left + px * k, cy: box.top + py * k };
      }, [figId, x, y]);
      await page.mouse.move(at.cx - 3, at.cy);
      await page.mouse.move(at.cx, at.cy);
      await page.waitForSelector(`#${figId} .readout:not([hidden])`);
      return page.evaluate((fid) => {
        const r = document.querySelector(`#${fid} .readout`);
        return { x: Number(r.dataset.x), lines: Array.from(r.children).map((d) => d.textContent) };
      }, figId);
    };
    /** The numbers of a readout line after its label: "raw: 1.2 nm (interval 1 to 1.4)". */
    const readoutNumbers = (line) => {
      const body = line.includes(': ') ? line.slice(line.indexOf(': ') + 2) : line;
      return (body.match(/[\u2212-]?\d+(?:\.\d+)?(?:e[-+]?\d+)?/g) || []).map((x) => x.replace('\u2212', '-'));
    };
    /** The index of the point a readout shows (exactly one of xs), near the one aimed at. */
    const shownIndex = (xs, r, aimed, what) => {
      const i = xs.indexOf(r.x);
      assert.ok(i >= 0 && Math.abs(i - aimed) <= 1, `${what}: readout at x = ${r.x} (index ${i}), aimed at index ${aimed}`);
      return i;
    };

    await t.test('every plot has a hover readout with the value at a known point', async () => {
      // Allan deviation: tau, both deviations and their intervals.
      const before = get(report, 'allan.before.points');
      const after = get(report, 'allan.after.points');
      const aim = before.findIndex((p, n) => n >= before.length / 2 && p.lower > 0);
      const allan = await hoverAt('fig-allan', before[aim].tau_s, before[aim].deviation);
      const i = shownIndex(before.map((p) => p.tau_s), allan, aim, 'Allan');
      assert.match(allan.lines[0], /^\u03c4 = /);
      const rawLine = allan.lines.find((l) => l.startsWith('raw: '));
      assert.match(rawLine, / nm \(interval .* to .*\)$/);
      const [d, lo, hi] = readoutNumbers(rawLine);
      assertShown(d, before[i].deviation, 'Allan readout deviation');
      assertShown(lo, before[i].lower, 'Allan readout lower');
      assertShown(hi, before[i].upper, 'Allan readout upper');
      const pa = after.find((p) => p.tau_s === before[i].tau_s);
      assertShown(readoutNumbers(allan.lines.find((l) => l.startsWith('compensated: ')))[0], pa.deviation, 'Allan readout compensated');
      // Residual PSD: frequency and density.
      const psd = selected(report).residual_psd;
      const pr = await hoverAt('fig-psd', psd.frequency_hz[4], psd.density_nm2_per_hz[4]);
      const j = shownIndex(psd.frequency_hz, pr, 4, 'PSD');
      assert.match(pr.lines[0], /^f = .* Hz$/);
      assertShown(readoutNumbers(pr.lines[0])[0], psd.frequency_hz[j], 'PSD readout f');
      assertShown(readoutNumbers(pr.lines[1])[0], psd.density_nm2_per_hz[j], 'PSD readout density');
      assert.match(pr.lines[1], /nm\u00b2\/Hz$/);
      // ACF and PACF: the lag in samples and seconds, and the value.
      const cg = get(report, 'identification.correlogram');
      for (const [id, key] of [['fig-acf', 'acf'], ['fig-pacf', 'pacf']]) {
        const vals = cg[key];
        // The report's convention: max_lag + 1 values start at lag 0, max_lag values at lag 1.
        const first = vals.length === cg.max_lag + 1 ? 0 : 1;
        const cr = await hoverAt(id, 3, vals[3 - first]);
        assert.equal(cr.x, 3);
        assert.equal(cr.lines[0], 'lag 3 samples = 30 \u00b5s');
        const line = cr.lines.find((l) => l.startsWith(`${key.toUpperCase()}: `));
        assertShown(readoutNumbers(line)[0], vals[3 - first], `${id} readout`);
      }
      // The trace: time and the min..max of both series in the bucket under the cursor.
      const pv = await lastPreview;
      const per = pv.bucket_samples || 1;
      const times = pv.raw.min_nm.map((_, n) => (pv.start + (n + 0.5) * per) / pv.rate_hz);
      const middle = Math.floor(times.length / 2);
      const tr = await hoverAt('fig-trace', times[middle], null);
      const k = shownIndex(times, tr, middle, 'trace');
      assert.match(tr.lines[0], /^t = .* s$/);
      for (const [label, env] of [['raw', pv.raw], ['compensated', pv.compensated]]) {
        const [mn, mx] = readoutNumbers(tr.lines.find((l) => l.startsWith(label)));
        assertShown(mn, env.min_nm[k] - env.mean_nm, `trace readout ${label} min`);
        assertShown(mx, env.max_nm[k] - env.mean_nm, `trace readout ${label} max`);
      }
      await page.mouse.move(0, 0);
    });

    /** The x-domain of a plot's SVG and whether it is zoomed. */
    const domainOf = (figId) => page.evaluate((fid) => {
      const svg = document.querySelector(`#${fid} svg`);
      return { domain: svg.dataset.xDomain.split(' ').map(Number), scale: svg.dataset.xScale, zoomed: svg.hasAttribute('data-zoomed'), plot: svg.dataset.plot.split(' ').map(Number) };
    }, figId);
    /** Drags across a plot from fraction f0 to f1 of its plot area (left to right). */
    // A live plot replaces its SVG with every message, so the figure's container (which
    // stays) is scrolled into view and the SVG's box read in one step in the page.
    const svgBox = async (figId) => {
      await page.locator(`#${figId}`).scrollIntoViewIfNeeded();
      return page.evaluate((fid) => {
        const svg = document.querySelector(`#${fid} svg`);
        const r = svg.getBoundingClientRect();
        return { x: r.x, y: r.y, width: r.width, attrWidth: Number(svg.getAttribute('width')) };
      }, figId);
    };
    const dragAcross = async (figId, f0, f1, shift) => {
      const box = await svgBox(figId);
      const { plot } = await domainOf(figId);
      const k = box.width / box.attrWidth;
      const at = (f) => box.x + (plot[0] + f * (plot[2] - plot[0])) * k;
      const y = box.y + ((plot[1] + plot[3]) / 2) * k;
      if (shift) await page.keyboard.down('Shift');
      await page.mouse.move(at(f0), y);
      await page.mouse.down();
      await page.mouse.move(at(f1), y, { steps: 5 });
      await page.mouse.up();
      if (shift) await page.keyboard.up('Shift');
    };
    /** Zooms a plot to 25 %..60 % of its width and checks the new x-domain (in log space
     * on a log axis); returns the domain before. Restores it with a double click unless
     * `keep`. */
    const checkZoom = async (figId, keep) => {
      const before = await domainOf(figId);
      assert.equal(before.zoomed, false, `${figId} starts unzoomed`);
      await dragAcross(figId, 0.25, 0.6);
      await page.waitForFunction((fid) => document.querySelector(`#${fid} svg`).hasAttribute('data-zoomed'), figId);
      const after = await domainOf(figId);
      const log = before.scale === 'log';
      const t = (v) => (log ? Math.log10(v) : v);
      const [a, b] = before.domain.map(t);
      const want = [a + 0.25 * (b - a), a + 0.6 * (b - a)];
      const got = after.domain.map(t);
      // Within a pixel of the aimed positions.
      const px = (b - a) / (before.plot[2] - before.plot[0]);
      for (const i of [0, 1]) assert.ok(Math.abs(got[i] - want[i]) <= 1.5 * px, `${figId} zoomed to ${after.domain} (aimed at ${want}, ${log ? 'log' : 'linear'})`);
      if (keep) return before;
      const box = await svgBox(figId);
      const k = box.width / box.attrWidth;
      await page.mouse.dblclick(box.x + ((after.plot[0] + after.plot[2]) / 2) * k, box.y + ((after.plot[1] + after.plot[3]) / 2) * k);
      await page.waitForFunction((fid) => !document.querySelector(`#${fid} svg`).hasAttribute('data-zoomed'), figId);
      const reset = await domainOf(figId);
      assert.deepEqual(reset.domain, before.domain, `${figId}: double click restores the x-domain`);
      return before;
    };

    await t.test('every plot zooms its x-range (log axes in log space), double click restores it', async () => {
      for (const id of ['fig-allan', 'fig-psd', 'fig-acf', 'fig-pacf']) await checkZoom(id);
      // Zoomed, the y-axis fits the points in the range; Shift+drag pans; + / - / 0 from the keyboard.
      const full = await domainOf('fig-allan');
      await checkZoom('fig-allan', true);
      const zoomed = await domainOf('fig-allan');
      const ys = await page.evaluate(() => document.querySelector('#fig-allan svg').dataset.yDomain.split(' ').map(Number));
      const inRange = get(report, 'allan.before.points').concat(get(report, 'allan.after.points'))
        .filter((p) => p.tau_s >= zoomed.domain[0] && p.tau_s <= zoomed.domain[1]);
      assert.ok(inRange.length >= 2, `points in the zoomed range: ${inRange.length}`);
      for (const p of inRange) assert.ok(p.deviation >= ys[0] && p.deviation <= ys[1], `tau ${p.tau_s}: ${p.deviation} within the y-axis ${ys}`);
      await dragAcross('fig-allan', 0.6, 0.4, true);
      await page.waitForFunction((d) => document.querySelector('#fig-allan svg').dataset.xDomain !== d, `${zoomed.domain[0]} ${zoomed.domain[1]}`);
      const panned = await domainOf('fig-allan');
      const width = (d) => Math.log10(d[1]) - Math.log10(d[0]);
      assert.ok(Math.abs(width(panned.domain) - width(zoomed.domain)) < 1e-9, 'a pan keeps the width');
      assert.ok(panned.domain[0] > zoomed.domain[0], `dragged left, the range moves right: ${panned.domain} vs ${zoomed.domain}`);
      await page.focus('#fig-allan svg');
      await page.keyboard.press('0');
      assert.deepEqual((await domainOf('fig-allan')).domain, full.domain, '0 resets');
      await page.keyboard.press('+');
      const plus = await domainOf('fig-allan');
      assert.ok(plus.zoomed && Math.abs(width(plus.domain) - width(full.domain) / 2) < 1e-9, `+ halves the log range: ${plus.domain}`);
      await page.keyboard.press('-');
      assert.deepEqual((await domainOf('fig-allan')).domain, full.domain, '- undoes +');
      await page.mouse.move(0, 0);
    });

    await t.test('the Allan plot: noise-slope guides through the middle raw point, toggled off and on', async () => {
      const guides = () => page.$$eval('#fig-allan path.guide', (ps) => ps.map((p) => Number(p.dataset.slope)));
      const slopes = await guides();
      assert.deepEqual(slopes.sort((a, b) => a - b), [-1, -0.5, 0, 0.5, 1].filter((k) => slopes.includes(k)));
      assert.ok(slopes.length >= 3, `guides drawn: ${slopes}`);
      const labels = await page.$$eval('#fig-allan text.guide-label', (ts) => ts.map((x) => x.textContent));
      assert.equal(labels.length, slopes.length);
      for (const l of labels) assert.match(l, /^\u03c4[\u207b\u207a]?[\u00b9\u00bd\u2070]$/);
      // Each passes through the middle raw marker: its pixel is on every guide's line.
      const onLine = await page.evaluate(() => {
        const svg = document.querySelector('#fig-allan svg');
        const raw = svg.querySelector('path.series[data-series="raw"]').getAttribute('d');
        const marks = [...raw.matchAll(/M([\d.]+) ([\d.]+)/g)];
        const mid = marks[Math.floor(marks.length / 2)];
        // A marker's path starts one radius (3) left of its centre.
        const [x0, y0] = [Number(mid[1]) + 3, Number(mid[2])];
        return Array.from(svg.querySelectorAll('path.guide')).map((p) => {
          const [x1, y1, x2, y2] = p.getAttribute('d').match(/[\d.]+/g).map(Number);
          return Math.abs((y2 - y1) * (x0 - x1) - (x2 - x1) * (y0 - y1)) / Math.hypot(x2 - x1, y2 - y1);
        });
      });
      for (const dist of onLine) assert.ok(dist < 1.5, `a guide misses the first raw point by ${dist} px`);
      // Not in the legend and not in the readout.
      assert.doesNotMatch(await page.textContent('#fig-allan g.legend'), /\u03c4/);
      await page.uncheck('#allan-guides');
      assert.equal((await guides()).length, 0);
      await page.check('#allan-guides');
      assert.equal((await guides()).length, slopes.length);
      // Log axes label 1, 2 and 5 of each decade (where a decade spans at least one).
      for (const id of ['fig-allan', 'fig-psd']) {
        const labels = await page.evaluate((fid) => {
          const svg = document.querySelector(`#${fid} svg`);
          return ['x', 'y'].map((a) => ({
            domain: svg.dataset[`${a}Domain`].split(' ').map(Number),
            values: Array.from(svg.querySelectorAll(`text.tick-label.${a}`)).map((t) => {
              const sup = t.querySelector('tspan');
              const base = (sup ? t.firstChild.textContent : t.textContent).replace('\u00d710', '');
              const e = sup ? Number(sup.textContent.replace('\u2212', '-')) : 0;
              return (base === '10' && sup ? 1 : Number(base)) * 10 ** e;
            }),
          }));
        }, id);
        for (const { domain, values } of labels) {
          if (Math.log10(domain[1] / domain[0]) < 1) continue;
          for (const v of values) {
            const mant = Math.round(v / 10 ** Math.floor(Math.log10(v) + 1e-9));
            assert.ok([1, 2, 5].includes(mant), `${id}: tick label ${v} is not 1, 2 or 5 times a power of ten (${values})`);
          }
        }
      }
    });

    await t.test('summary cards equal the report at the precision shown', async () => {
      await checkLayout('results');
      const cards = await page.evaluate(() => Array.from(document.querySelectorAll('#cards [data-field]')).map((e) => ({
        field: e.dataset.field, value: e.dataset.value, text: e.textContent.trim(),
      })));
      const required = [
        'trace.samples', 'trace.duration_s', 'compensation.variance_before_nm2', 'compensation.variance_after_nm2',
        'compensation.reduction_ratio', 'allan.at_1s_before_nm', 'allan.at_1s_after_nm',
      ];
      for (const f of required) {
        assert.ok(isNum(get(report, f)), `the report has ${f}`);
        assert.ok(cards.some((x) => x.field === f), `a card shows ${f}`);
      }
      // The selected model, with its parameters.
      const sel = selected(report);
      assert.ok(sel, 'the report selects a model');
      const name = cards.find((x) => x.field === 'model-name');
      assert.equal(name.text, sel.name);
      const model = get(report, 'compensation.model');
      for (const k of ['phi', 'theta', 'sigma2']) {
        const vals = [].concat(model[k]);
        vals.forEach((v, i) => {
          const f = k === 'sigma2' ? 'compensation.model.sigma2' : `compensation.model.${k}.${i}`;
          assert.ok(cards.some((x) => x.field === f), `${f} shown`);
        });
      }
      // Every number on the cards that names a report field shows it (the report as the
      // test fetched it from the API, rounded to the digits on the screen).
      let compared = 0;
      for (const c of cards) {
        if (!/^(trace|compensation|allan|preprocessing)\./.test(c.field)) continue;
        const want = get(report, c.field);
        assert.ok(isNum(want), `${c.field} is a number in the report`);
        assertShown(c.text, want, c.field);
        compared += 1;
      }
      assert.ok(compared >= required.length + 3, `compared ${compared} numbers`);
      metrics.card_numbers_compared = compared;
      // The selected model's residuals fail Ljung-Box on this trace (fixed seed): the card
      // warns, in words, not only the candidate table.
      const lb = selected(report).ljung_box.filter((x) => isNum(x.p_value)).pop();
      assert.ok(lb.p_value < 0.05, `Ljung-Box p = ${lb.p_value} on the simulated trace`);
      const warning = await page.textContent('#cards [data-warning="residuals-not-white"]');
      assert.match(warning, new RegExp(`^residuals not white: Ljung\u2013Box p = \\S+ at lag ${lb.lag} \\(below 0\\.05\\)`));
      assertShown(/p = (\S+) at/.exec(warning)[1], lb.p_value, 'Ljung-Box p on the card');
      // The verdicts say what the report concluded.
      const badges = await page.$$eval('#cards .badge', (b) => b.map((e) => ({ cls: e.className, text: e.textContent })));
      assert.equal(badges.length, 3);
      const verdicts = [
        [get(report, 'preprocessing.runs_mean.stationary'), 'stationary', 'not stationary'],
        [get(report, 'preprocessing.runs_mean_square.stationary'), 'stationary', 'not stationary'],
        [get(report, 'preprocessing.normality.normal'), 'normal', 'not normal'],
      ];
      verdicts.forEach(([ok, yes, no], i) => {
        assert.equal(typeof ok, 'boolean', `verdict ${i} in the report`);
        assert.match(badges[i].cls, ok ? /\bgood\b/ : /\bbad\b/);
        assert.ok(badges[i].text.endsWith(`: ${ok ? yes : no}`), badges[i].text);
      });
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
      // sigma^2, AIC and BIC at the precision shown; the Ljung-Box p-values of each lag.
      rows.forEach((r, i) => {
        const c = cands[i];
        assertShown(r.cells[3], c.sigma2_nm2, `${c.name} sigma2`);
        assertShown(r.cells[5], c.aic, `${c.name} AIC`);
        assertShown(r.cells[6], c.bic, `${c.name} BIC`);
        const lb = [...r.cells[7].matchAll(/p\((\d+)\) = ([^;]+)/g)];
        assert.equal(lb.length, c.ljung_box.length, `${c.name} Ljung-Box lags`);
        lb.forEach((m, j) => {
          assert.equal(Number(m[1]), c.ljung_box[j].lag);
          assertShown(m[2], c.ljung_box[j].p_value, `${c.name} Ljung-Box p(${m[1]})`);
        });
      });
    });

    await t.test('numbers in the candidate table never wrap, at 1280 and 800 px', async () => {
      const lines = () => page.$$eval('#candidates td.num, #candidates td .nowrap', (els) => els.map((e) => {
        const range = document.createRange();
        range.selectNodeContents(e);
        const tops = new Set(Array.from(range.getClientRects()).filter((r) => r.width > 0).map((r) => Math.round(r.top)));
        return { text: e.textContent, lines: tops.size };
      }));
      for (const width of [1280, 800]) {
        await checkLayout('results', width);
        const cells = await lines();
        assert.ok(cells.length > 10, `cells checked: ${cells.length}`);
        for (const c of cells) assert.equal(c.lines, 1, `at ${width} px "${c.text}" is on ${c.lines} lines`);
      }
      await page.setViewportSize({ width: 1280, height: 800 });
    });

    await t.test('zooming the trace fetches finer data', async () => {
      await page.locator('#fig-trace svg').scrollIntoViewIfNeeded();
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

    await t.test('downloads: report JSON and the compensated trace', async () => {
      const fetchDownload = async (id) => {
        const dl = page.waitForEvent('download');
        await page.click(`#${id}`);
        const d = await dl;
        return { name: d.suggestedFilename(), bytes: readFileSync(await d.path()) };
      };
      const rep = await fetchDownload('dl-report');
      assert.match(rep.name, /\.json$/);
      assert.deepEqual(JSON.parse(rep.bytes.toString('utf8')), report);
      const f64 = await fetchDownload('dl-f64');
      assert.equal(f64.bytes.length, 8 * 1000000);
      const corrected = new Float64Array(f64.bytes.buffer, f64.bytes.byteOffset, 1000000);
      assert.ok(corrected.every(Number.isFinite));
      const csv = await fetchDownload('dl-csv');
      assert.match(csv.name, /\.csv$/);
      const rows = csv.bytes.toString('utf8').split('\n').filter((l) => l && !l.startsWith('#'));
      assert.match(rows[0], /^[a-z_,]+$/i, `a header row: ${rows[0]}`);
      assert.equal(rows.length - 1, 1000000);
      // The CSV holds the same numbers as the float64 download (shortest round-trip digits).
      for (let i = 1; i < rows.length; i += 997) {
        assert.equal(Number(rows[i].split(',').pop()), corrected[i - 1], `row ${i}`);
      }
      const npy = await fetchDownload('dl-npy');
      assert.equal(npy.bytes.subarray(0, 6).toString('latin1'), '\x93NUMPY');
    });

    await t.test('every figure exports as SVG and PNG', async () => {
      for (const id of ['fig-trace', 'fig-allan', 'fig-psd', 'fig-acf', 'fig-pacf']) {
        const svgDl = page.waitForEvent('download');
        await page.click(`#${id} [data-export=svg]`);
        const svg = await svgDl;
        assert.match(svg.suggestedFilename(), /\.svg$/);
        const svgText = readFileSync(await svg.path(), 'utf8');
        assert.match(svgText, /<svg[^>]+xmlns="http:\/\/www\.w3\.org\/2000\/svg"/, id);
        assert.match(svgText, /<path[^>]+class="series[^"]*"[^>]+d="M|<path[^>]+d="M[^"]+"[^>]+class="series/, `${id}: the SVG has the data`);
        const pngDl = page.waitForEvent('download');
        await page.click(`#${id} [data-export=png]`);
        const png = await pngDl;
        assert.match(png.suggestedFilename(), /\.png$/);
        const bytes = readFileSync(await png.path());
        assert.deepEqual([...bytes.subarray(0, 8)], [0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a], id);
        assert.ok(bytes.length > 2000, `${id}: PNG of ${bytes.length} bytes`);
      }
    });

    await t.test('screenshots of the results page at 1280 and 800 px', async () => {
      await page.mouse.move(0, 0);
      await page.evaluate(() => window.scrollTo(0, 0));
      await page.screenshot({ path: path.join(SHOTS, 'results.png'), fullPage: true });
      await checkLayout('results', 800);
      await page.evaluate(() => window.scrollTo(0, 0));
      await page.screenshot({ path: path.join(SHOTS, 'results-800.png'), fullPage: true });
      await checkLayout('results', 1280);
    });

    await t.test('results focus rings: the downloads, the plot tools and the plots themselves', async () => {
      await page.focus('#trace-demean');
      const rings = (await tabRings(20)).filter(Boolean);
      assert.ok(rings.length >= 15, `stops: ${rings.length}`);
      for (const r of rings) assertRing(r);
    });

    await t.test('a short trace: the cards explain the compensation, the residuals and the missing tau = 1 s', async () => {
      // The 0.2 s reference series (time column t_s, so the rate comes from the file),
      // through the form with the rate left empty.
      await page.goto(base + '/#/', { waitUntil: 'networkidle' });
      await page.setInputFiles('#file', refPath);
      await page.fill('#f-column', 'z_nm');
      await page.fill('#f-rate', '');
      await page.click('#upload-submit');
      await page.waitForFunction((old) => document.body.dataset.resultsReady && document.body.dataset.resultsReady !== old, jobId, { timeout: 120000 });
      const refJob = await page.evaluate(() => document.body.dataset.resultsReady);
      const ref = (await apiJson(base, 'GET', `/v1/jobs/${refJob}/result`)).json;
      const rows = readFileSync(refPath, 'utf8').split('\n').filter((l) => /^\d/.test(l)).length;
      assert.equal(ref.trace.samples, rows);
      // Where the rate came from.
      assert.match(await page.textContent('#cards [data-rate-source]'), /time column/);
      // The compensation in words: the change of variance as a percentage.
      const c = ref.compensation;
      const change = (1 - c.variance_after_nm2 / c.variance_before_nm2) * 100;
      const cardText = await page.$$eval('#cards .card', (cs) => cs.map((e) => e.textContent));
      const variance = cardText.find((x) => /^Variance raw/.test(x));
      const pct = /variance (?:changed|reduced|grew) by ([\d.]+) %/.exec(variance);
      assert.ok(pct, `the variance card says what changed: ${variance}`);
      assertShown(pct[1], Math.abs(change), 'variance change (%)');
      const negligible = await page.$$('#cards [data-warning="negligible-reduction"]');
      assert.equal(negligible.length, Math.abs(change) < 2 || change < 0 ? 1 : 0, `warning for a change of ${change} %`);
      if (Math.abs(change) < 2) assert.match(variance, /removed almost nothing/);
      // The selected model's Ljung-Box verdict, on the card (the longest lag with a p-value).
      const sel = selected(ref);
      const lb = sel.ljung_box.filter((x) => isNum(x.p_value)).pop();
      const model = cardText.find((x) => /^Selected model/.test(x));
      assert.match(model, new RegExp(`Ljung\u2013Box p = [\\d.e-]+ at lag ${lb.lag}`));
      const warned = await page.$$('#cards [data-warning="residuals-not-white"]');
      assert.equal(warned.length, lb.p_value < 0.05 ? 1 : 0, `Ljung-Box p = ${lb.p_value}`);
      if (lb.p_value < 0.05) assert.match(model, /residuals not white/);
      // No tau = 1 s in a 0.2 s trace: said, with the longest tau reached and the duration.
      assert.equal(ref.allan.at_1s_before_nm, null);
      const noTau = await page.textContent('#cards [data-warning="no-tau-1s"]');
      const longest = Math.max(...ref.allan.before.points.map((p) => p.tau_s));
      assert.match(noTau, /^not available: the longest \u03c4 computed is .* for this 200 ms trace; \u03c4 = 1 s needs a longer record$/);
      assert.ok(longest < 1);
      // With "subtract means" off, the offset between raw and compensated is explained.
      assert.equal(await page.textContent('#trace-offset'), '');
      await page.uncheck('#trace-demean');
      const offset = await page.textContent('#trace-offset');
      assert.match(offset, /^Means kept: the raw trace sits at .* nm and the compensated one at .* nm, because the analysis removes the trace's mean/);
      await page.check('#trace-demean');
      assert.equal(await page.textContent('#trace-offset'), '');
      // The compensated CSV names the analysed column and has a time column; the
      // dashboard's own reader (the API) takes it back at the same rate.
      const href = await page.getAttribute('#dl-csv', 'href');
      const csvText = await (await fetch(new URL(href, base))).text();
      const header = csvText.split('\n').find((l) => l && !l.startsWith('#'));
      assert.equal(header, 't_s,z_nm', 'the corrected CSV header names the analysed column');
      const back = await fetch(`${base}/v1/traces?name=corrected.csv`, { method: 'POST', headers: { 'Content-Type': 'text/csv' }, body: csvText });
      assert.equal(back.status, 201, await back.clone().text());
      const backJson = await back.json();
      assert.equal(backJson.rate_hz, ref.trace.rate_hz);
      assert.equal(backJson.samples, ref.trace.samples);
      assert.equal((await apiJson(base, 'DELETE', `/v1/traces/${backJson.id}`)).status, 204);
      // The Jobs table and the Live picker name its trace and channel, model and result.
      const refJobInfo = (await apiJson(base, 'GET', `/v1/jobs/${refJob}`)).json;
      assert.equal(refJobInfo.channel, 'z_nm');
      assert.equal(refJobInfo.summary.model, sel.name);
      assert.equal(refJobInfo.summary.variance_ratio, c.reduction_ratio);
      await page.goto(`${base}/#/jobs`);
      const refRow = `#jobs-table tr[data-job="${refJob}"]`;
      await page.waitForSelector(refRow);
      const cell = (name) => page.textContent(`${refRow} td[data-cell=${name}]`);
      assert.equal(await cell('trace'), 'ref_series.csv \u00b7 z_nm');
      assert.equal(await cell('model'), sel.name);
      const ratioShown = /^variance ratio (\S+)/.exec(await cell('result'));
      assert.ok(ratioShown, await cell('result'));
      assertShown(ratioShown[1], c.reduction_ratio, 'jobs table variance ratio');
      await page.goto(`${base}/#/live`);
      await page.waitForSelector(`#live-job option[value="${refJob}"]`, { state: 'attached' });
      const option = await page.textContent(`#live-job option[value="${refJob}"]`);
      assert.match(option, new RegExp(`^ref_series\\.csv \u00b7 z_nm \u00b7 ${sel.name.replace(/[()]/g, '\\$&')} \u00b7 variance ratio \\S+ \u00b7 20\u2009000 samples \u00b7 job `));
      await page.goto(`${base}/#/results/${refJob}`);
      await page.waitForFunction((id) => document.body.dataset.resultsReady === id, refJob, { timeout: 60000 });
      await checkLayout('results (short trace)', 800);
      await checkLayout('results (short trace)', 1280);
      metrics.short_trace = { variance_change_pct: change, ljung_box_p: lb.p_value, reduction_ratio: c.reduction_ratio };
    });

    await t.test('the Allan family: the selector shows each deviation with error bars, guides and a (tau, deviation, interval) readout', async () => {
      const tr = await apiJson(base, 'POST', '/v1/simulate', { preset: 'paper', samples: 200000, seed: 5 });
      assert.equal(tr.status, 201, tr.text);
      const devs = ['adev', 'mdev', 'hdev', 'tdev', 'totdev'];
      const sub = await apiJson(base, 'POST', '/v1/jobs', { trace_id: tr.json.id, options: { allan: { deviations: devs } } });
      assert.equal(sub.status, 202, sub.text);
      assert.equal(await jobEnd(base, sub.json.id), 'done');
      const fam = (await apiJson(base, 'GET', `/v1/jobs/${sub.json.id}/result`)).json;
      await page.goto(`${base}/#/results/${sub.json.id}`);
      await page.waitForFunction((id) => document.body.dataset.resultsReady === id, sub.json.id, { timeout: 60000 });
      const options = await page.$$eval('#allan-deviation option', (os) => os.map((o) => o.value));
      assert.deepEqual(options, devs);
      for (const dev of devs) {
        await page.selectOption('#allan-deviation', dev);
        const curve = dev === 'adev' ? fam.allan : fam.allan.family.find((f) => f.deviation === dev);
        const before = curve.before.points.filter((p) => p.deviation > 0);
        const withBars = before.filter((p) => p.lower > 0 && p.upper > 0).length;
        const bars = await page.$$eval('#fig-allan path.errorbars', (ps) => ps.map((p) => (p.getAttribute('d').match(/V/g) || []).length));
        assert.equal(bars[0], withBars, `${dev}: one error bar per raw interval`);
        assert.ok(await page.locator('#fig-allan path.guide').count() >= 3, `${dev}: slope guides`);
        const aim = Math.floor(before.length / 2);
        const r = await hoverAt('fig-allan', before[aim].tau_s, before[aim].deviation);
        const i = shownIndex(before.map((p) => p.tau_s), r, aim, dev);
        assert.match(r.lines[0], /^\u03c4 = /);
        const line = r.lines.find((l) => l.startsWith('raw: '));
        assert.match(line, new RegExp(` ${dev === 'tdev' ? 'nm s' : 'nm'} \\(interval .* to .*\\)$`), `${dev}: ${line}`);
        const [d, lo, hi] = readoutNumbers(line);
        assertShown(d, before[i].deviation, `${dev} readout deviation`);
        assertShown(lo, before[i].lower, `${dev} readout lower`);
        assertShown(hi, before[i].upper, `${dev} readout upper`);
        await page.mouse.move(0, 0);
      }
      await page.selectOption('#allan-deviation', 'adev');
      assert.equal((await apiJson(base, 'DELETE', `/v1/jobs/${sub.json.id}?purge=true`)).status, 204);
      assert.equal((await apiJson(base, 'DELETE', `/v1/traces/${tr.json.id}`)).status, 204);
    });

    await t.test('a drift-method job: the drift card and the removed drift drawn over the raw trace', async () => {
      const tr = await apiJson(base, 'POST', '/v1/simulate', { preset: 'paper', samples: 200000, seed: 6 });
      assert.equal(tr.status, 201, tr.text);
      const sub = await apiJson(base, 'POST', '/v1/jobs', { trace_id: tr.json.id, options: { compensation: { method: 'drift' } } });
      assert.equal(sub.status, 202, sub.text);
      assert.equal(await jobEnd(base, sub.json.id), 'done');
      const report = (await apiJson(base, 'GET', `/v1/jobs/${sub.json.id}/result`)).json;
      await page.goto(`${base}/#/results/${sub.json.id}`);
      await page.waitForFunction((id) => document.body.dataset.resultsReady === id, sub.json.id, { timeout: 60000 });
      const crossing = report.drift.drift_dominates_from_s;
      if (report.drift.drift_detected) {
        assert.ok(crossing > 0, 'a detected drift has a crossing time');
        const shown = await page.textContent('[data-field="drift.drift_dominates_from_s"]');
        assertShown(shown, crossing, 'drift dominates from');
      } else {
        assert.equal(await page.locator('[data-field="drift.drift_dominates_from_s"]').count(), 0);
      }
      await page.waitForFunction(() => (document.querySelector('#fig-trace svg')?.textContent || '').includes('drift removed'), null, { timeout: 30000 });
      assert.equal((await apiJson(base, 'DELETE', `/v1/jobs/${sub.json.id}?purge=true`)).status, 204);
      assert.equal((await apiJson(base, 'DELETE', `/v1/traces/${tr.json.id}`)).status, 204);
    });

    await t.test('instrument files through the form: a TDMS and a Bluelake HDF5 file keep every channel', async () => {
      // The npTDMS and h5py fixtures (tests/data/formats, scripts/reference/formats.py); the
      // rate comes from each file, the column from the form or the default rule.
      const cases = [
        { file: 'qpd.tdms', column: '', format: 'tdms', channels: ['QPD/x', 'QPD/y', 'QPD/sum', 'Reference/x'], sections: ['QPD/x', 'QPD/y', 'Reference/x'] },
        { file: 'bluelake.h5', column: 'Force 1x', format: 'hdf5', channels: ['Force HF/Force 1x', 'Force HF/Force 1y', 'Force HF/Force 2x'], sections: ['Force HF/Force 1x', 'Force HF/Force 1y', 'Force HF/Force 2x'] },
      ];
      for (const c of cases) {
        const old = await page.evaluate(() => document.body.dataset.resultsReady || '');
        await page.goto(base + '/#/', { waitUntil: 'networkidle' });
        await page.setInputFiles('#file', path.join(ROOT, 'tests', 'data', 'formats', c.file));
        await page.fill('#f-column', c.column);
        await page.fill('#f-rate', '');
        await page.click('#upload-submit');
        await page.waitForFunction((o) => document.body.dataset.resultsReady && document.body.dataset.resultsReady !== o, old, { timeout: 120000 });
        const id = await page.evaluate(() => document.body.dataset.resultsReady);
        const job = (await apiJson(base, 'GET', `/v1/jobs/${id}`)).json;
        const trace = (await apiJson(base, 'GET', `/v1/traces/${job.trace_id}`)).json;
        assert.equal(trace.format, c.format, c.file);
        assert.deepEqual(trace.channels.map((x) => x.name), c.channels, c.file);
        const report = (await apiJson(base, 'GET', `/v1/jobs/${id}/result`)).json;
        assert.deepEqual((report.channels || []).map((x) => x.name), c.sections, c.file);
        // The switcher is there exactly when the report has several sections.
        assert.equal(await page.isVisible('#channel-pick'), c.sections.length > 1, c.file);
      }
    });

    await t.test('a two-channel trace: the channel switcher shows each channel\'s section, trace and download', async () => {
      // Two AR(1) columns from a seeded generator, the second ten times the first's scale,
      // in a CSV with a header: one stored trace of two position channels.
      const n = 4000;
      let state = 20261222;
      const uniform = () => {
        state = (state * 1103515245 + 12345) % 2147483648;
        return (state + 0.5) / 2147483648;
      };
      const gauss = () => Math.sqrt(-2 * Math.log(uniform())) * Math.cos(2 * Math.PI * uniform());
      let x = 0;
      let y = 0;
      const rows = ['x_nm,y_nm'];
      for (let i = 0; i < n; i++) {
        x = 0.8 * x + gauss();
        y = 0.5 * y + 10 * gauss();
        rows.push(`${x.toFixed(6)},${y.toFixed(6)}`);
      }
      const up = await fetch(`${base}/v1/traces?rate_hz=1000`, {
        method: 'POST', headers: { 'Content-Type': 'text/csv' }, body: rows.join('\n') + '\n',
      });
      const tr = JSON.parse(await up.text());
      assert.equal(up.status, 201, JSON.stringify(tr));
      assert.equal(tr.channels.length, 2, JSON.stringify(tr.channels));
      const sub = await apiJson(base, 'POST', '/v1/jobs', { trace_id: tr.id });
      assert.equal(sub.status, 202, sub.text);
      assert.equal(await jobEnd(base, sub.json.id), 'done');
      const report = (await apiJson(base, 'GET', `/v1/jobs/${sub.json.id}/result`)).json;
      assert.equal(report.channels.length, 2, 'a section per channel');
      await page.goto(`${base}/#/results/${sub.json.id}`);
      await page.waitForFunction((id) => document.body.dataset.resultsReady === id, sub.json.id, { timeout: 60000 });
      assert.equal(await page.isVisible('#channel-pick'), true);
      const names = await page.$$eval('#result-channel option', (os) => os.map((o) => o.textContent));
      assert.deepEqual(names, report.channels.map((c, i) => c.name ?? `channel ${i}`));
      const field = 'compensation.variance_before_nm2';
      const card = `#cards [data-field="${field}"]`;
      assertShown(await page.textContent(card), get(report.channels[0].report, field), `${field} of channel 0`);
      const before = await page.getAttribute('#dl-csv', 'href');
      await page.selectOption('#result-channel', '1');
      const wanted = get(report.channels[1].report, field);
      await page.waitForFunction(([sel, v]) => {
        const e = document.querySelector(sel);
        return e && Number(e.dataset.value) === v;
      }, [card, wanted], { timeout: 10000 });
      assertShown(await page.textContent(card), wanted, `${field} of channel 1`);
      // The second channel's variance is about a hundred times the first's: a different section.
      assert.ok(wanted > 20 * get(report.channels[0].report, field), `${wanted}`);
      const after = await page.getAttribute('#dl-csv', 'href');
      assert.notEqual(after, before);
      assert.match(after, /channel=1/);
      const dl = await fetch(new URL(after, base));
      assert.equal(dl.status, 200);
      assert.match(await dl.text(), /y_nm/);
    });

    await t.test('a calibration job: the calibration card, the three stiffnesses, the blocked spectrum with its model and residuals', async () => {
      // A point-sampled trapped bead (an AR(1) series, fc 950 Hz at 100 kHz) in volts,
      // from a seeded generator, uploaded with its scale.
      const n = 1 << 17;
      const rate = 100000;
      const c = Math.exp(-2 * Math.PI * 950 / rate);
      let state = 20261221;
      const uniform = () => {
        state = (state * 1103515245 + 12345) % 2147483648;
        return (state + 0.5) / 2147483648;
      };
      const volts = new Float64Array(n);
      let x = 0;
      for (let i = 0; i < n; i++) {
        const g = Math.sqrt(-2 * Math.log(uniform())) * Math.cos(2 * Math.PI * uniform());
        x = c * x + Math.sqrt(1 - c * c) * 0.0115 * g;
        volts[i] = x;
      }
      const up = await fetch(`${base}/v1/traces?rate_hz=${rate}&unit=V&scale_nm_per_v=800`, {
        method: 'POST', headers: { 'Content-Type': 'application/octet-stream' }, body: Buffer.from(volts.buffer),
      });
      const tr = JSON.parse(await up.text());
      assert.equal(up.status, 201, JSON.stringify(tr));
      const calibration = { bead_diameter_um: 1, diode: 'none', aliasing: true, fit_range_hz: [100, 45000] };
      const sub = await apiJson(base, 'POST', '/v1/jobs', { trace_id: tr.id, options: { calibration } });
      assert.equal(sub.status, 202, sub.text);
      assert.equal(await jobEnd(base, sub.json.id), 'done');
      const report = (await apiJson(base, 'GET', `/v1/jobs/${sub.json.id}/result`)).json;
      assert.ok(report.calibration && report.calibration.allan_fit && report.calibration.consistency, 'the report has the calibration');
      await page.goto(`${base}/#/results/${sub.json.id}`);
      await page.waitForFunction((id) => document.body.dataset.resultsReady === id, sub.json.id, { timeout: 60000 });
      assert.equal(await page.isVisible('#calibration'), true);
      for (const f of ['physics.kappa_pn_per_nm', 'physics.kappa_std_error', 'fc_hz', 'fc_std_error', 'diffusion',
        'diffusion_std_error', 'sensitivity.rd_um_per_v', 'sensitivity.rd_std_error', 'sensitivity.rf_pn_per_v',
        'sensitivity.rf_std_error', 'chi2_per_dof']) {
        const shown = await page.textContent(`#calibration [data-field="calibration.${f}"]`);
        assertShown(shown, get(report.calibration, f), f);
      }
      const v = report.calibration.consistency;
      for (let i = 0; i < 3; i++) {
        assertShown(await page.textContent(`[data-field="calibration.consistency.kappa.${i}.value"]`), v.kappa[i].value, `kappa ${v.kappa[i].method}`);
        assertShown(await page.textContent(`[data-field="calibration.consistency.kappa.${i}.std_error"]`), v.kappa[i].std_error, `kappa error ${v.kappa[i].method}`);
      }
      assert.deepEqual(await page.$$eval('#calibration [data-method]', (es) => es.map((e) => e.dataset.method)), ['spectrum', 'allan', 'equipartition']);
      assert.equal(await page.getAttribute('#calibration [data-consistent]', 'data-consistent'), String(v.consistent));
      assertShown(await page.textContent('[data-field="calibration.consistency.max_z"]'), v.max_z, 'largest z');
      // The spectrum on log axes: one marker per block, the model as a line; the residuals
      // one marker per block around the +-2 band.
      const blocks = report.calibration.spectrum.frequency_hz.length;
      const plots = await page.evaluate(() => ['#fig-calibration', '#fig-calibration-residual'].map((id) => {
        const svg = document.querySelector(`${id} svg`);
        return {
          x: svg.dataset.xScale, y: svg.dataset.yScale, text: svg.textContent,
          series: [...svg.querySelectorAll('path.series')].map((p) => ({ name: p.dataset.series, d: p.getAttribute('d') })),
        };
      }));
      assert.equal(plots[0].x, 'log');
      assert.equal(plots[0].y, 'log');
      const spectrum = plots[0].series.find((p) => (p.name || '').startsWith('blocked spectrum'));
      assert.ok(spectrum, `the blocked spectrum is drawn: ${JSON.stringify(plots[0].series.map((p) => p.name))}`);
      assert.equal(commands(spectrum.d, 'a'), 2 * blocks, 'one marker per block');
      const model = plots[0].series.find((p) => p.name === 'fitted model');
      assert.ok(model, 'the model is drawn');
      assert.equal(commands(model.d, 'L'), blocks - 1, 'the model is a line through every block');
      assert.equal(plots[1].x, 'log');
      const residual = plots[1].series.find((p) => p.name === 'residual');
      assert.ok(residual, 'the residuals are drawn');
      assert.equal(commands(residual.d, 'a'), 2 * blocks, 'one residual per block');
      assert.equal((await apiJson(base, 'DELETE', `/v1/jobs/${sub.json.id}?purge=true`)).status, 204);
      assert.equal((await apiJson(base, 'DELETE', `/v1/traces/${tr.id}`)).status, 204);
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

    await t.test('jobs list: state, sizes and timings; deleting a job and a trace', async () => {
      await page.goto(`${base}/#/jobs`);
      await page.waitForSelector(`#jobs-table tr[data-job="${jobId}"]`);
      await checkBothWidths('jobs');
      const job = (await apiJson(base, 'GET', `/v1/jobs/${jobId}`)).json;
      const cells = await page.$$eval(`#jobs-table tr[data-job="${jobId}"] td`, (tds) => tds.map((td) => td.textContent.trim()));
      // The job names its trace (the uploaded file), the model it selected and its result.
      assert.equal(cells[1], 'bead-1e6.f64');
      assert.equal(cells[3], job.status);
      assert.equal(cells[4], selected(report).name);
      assert.equal(job.summary.model, selected(report).name);
      const shownRatio = /^variance ratio (\S+)ADEV\(1 s\) (\S+) \u2192 (\S+) nm$/.exec(cells[5]);
      assert.ok(shownRatio, `result cell: ${cells[5]}`);
      assertShown(shownRatio[1], report.compensation.reduction_ratio, 'jobs table variance ratio');
      assertShown(shownRatio[2], report.allan.at_1s_before_nm, 'jobs table ADEV(1 s) raw');
      assertShown(shownRatio[3], report.allan.at_1s_after_nm, 'jobs table ADEV(1 s) compensated');
      assert.equal(cells[6], '1\u2009000\u2009000');
      // Rates with the thousands spacing used elsewhere.
      assert.equal(cells[7], '100\u2009000 Hz');
      assert.equal(cells[8], '7.6 MiB');
      const runMs = /^(\d+) ms$/.exec(cells[10]);
      const runS = /^([\d.]+) s$/.exec(cells[10]);
      assert.ok(runMs || runS, `run time shown: ${cells[10]}`);
      // Rates with the thousands spacing used elsewhere.
      const rates = await page.$$eval('#traces-table tbody tr td:nth-child(4)', (tds) => tds.map((td) => td.textContent));
      assert.ok(rates.includes('100\u2009000 Hz'), JSON.stringify(rates));
      if (runMs) assertShown(runMs[1], job.run_s * 1000, 'run time (ms)');
      else assertShown(runS[1], job.run_s, 'run time (s)');
      // A finished job of a spare trace, deleted with its button (after the confirmation),
      // then the trace, which no job needs any more.
      const spare = await apiJson(base, 'POST', '/v1/simulate', { preset: 'paper', samples: 20000, seed: 3 });
      assert.equal(spare.status, 201);
      const spareJob = await apiJson(base, 'POST', '/v1/jobs', { trace_id: spare.json.id });
      assert.equal(spareJob.status, 202);
      let spareStatus = spareJob.json.status;
      for (let i = 0; i < 600 && (spareStatus === 'queued' || spareStatus === 'running'); i++) {
        await new Promise((r) => setTimeout(r, 100));
        spareStatus = (await apiJson(base, 'GET', `/v1/jobs/${spareJob.json.id}`)).json.status;
      }
      assert.equal(spareStatus, 'done');
      await page.click('#jobs-refresh');
      const jobRow = `#jobs-table tr[data-job="${spareJob.json.id}"]`;
      await page.waitForSelector(jobRow);
      page.once('dialog', (d) => d.accept());
      await page.click(`${jobRow} button.danger`);
      await page.waitForSelector(jobRow, { state: 'detached' });
      assert.equal((await apiJson(base, 'GET', `/v1/jobs/${spareJob.json.id}`)).status, 404);
      const row = `#traces-table tr[data-trace="${spare.json.id}"]`;
      await page.waitForSelector(row);
      page.once('dialog', (d) => d.accept());
      await page.click(`${row} button.danger`);
      await page.waitForSelector(row, { state: 'detached' });
      assert.equal((await apiJson(base, 'GET', `/v1/traces/${spare.json.id}`)).status, 404);
    });

    await t.test('the demo button simulates, analyses and opens the result', async () => {
      await page.goto(base + '/');
      await page.focus('#demo');
      const started = Date.now();
      await page.keyboard.press('Enter');
      await page.waitForFunction((old) => document.body.dataset.resultsReady && document.body.dataset.resultsReady !== old, jobId, { timeout: 180000 });
      metrics.demo_click_to_results_ms = Date.now() - started;
      const demoJob = await page.evaluate(() => document.body.dataset.resultsReady);
      const job = await apiJson(base, 'GET', `/v1/jobs/${demoJob}`);
      assert.equal(job.json.status, 'done');
      assert.equal(job.json.samples, 1000000);
      assert.equal(await page.getAttribute('#fig-allan .fig-body', 'data-rendered'), 'data');
    });

    await t.test('cancel during an upload', async () => {
      const tracesBefore = (await apiJson(base, 'GET', '/v1/traces?limit=100')).json.items.length;
      await page.goto(base + '/#/', { waitUntil: 'networkidle' });
      // A slow link (2 MB/s up), so the 8 MB upload is still going when Cancel is pressed.
      const cdp = await context.newCDPSession(page);
      await cdp.send('Network.enable');
      await cdp.send('Network.emulateNetworkConditions', {
        offline: false, latency: 0, downloadThroughput: -1, uploadThroughput: 2 * 1024 * 1024,
      });
      try {
        await page.setInputFiles('#file', tracePath);
        await page.fill('#f-rate', '100000');
        await page.click('#upload-submit');
        await page.waitForFunction(() => {
          const p = document.querySelector('#upload-progress');
          return p.hasAttribute('value') && p.value > 0.05 && p.value < 0.9;
        }, null, { timeout: 30000 });
        assert.match(await page.textContent('#upload-text'), /^[\d.]+ (KiB|MiB) of 7\.6 MiB$/);
        await page.focus('#upload-cancel');
        await page.keyboard.press('Enter');
        await page.waitForFunction(() => document.querySelector('#upload-error').textContent === 'Cancelled.', null, { timeout: 30000 });
      } finally {
        await cdp.send('Network.emulateNetworkConditions', { offline: false, latency: 0, downloadThroughput: -1, uploadThroughput: -1 });
        await cdp.detach();
      }
      assert.equal(await page.isEnabled('#upload-submit'), true);
      assert.equal(await page.isDisabled('#upload-cancel'), true);
      // The server dropped the partial upload.
      await new Promise((r) => setTimeout(r, 500));
      assert.equal((await apiJson(base, 'GET', '/v1/traces?limit=100')).json.items.length, tracesBefore);
    });

    await t.test('cancel during a job: progress shows stage and fraction, then the job stops', async () => {
      // 10^7 samples, so the analysis runs long enough to be cancelled.
      const big = await apiJson(base, 'POST', '/v1/simulate', { preset: 'paper', samples: 10000000, seed: 11 });
      assert.equal(big.status, 201, big.text);
      await page.goto(`${base}/#/jobs`);
      const row = `#traces-table tr[data-trace="${big.json.id}"]`;
      await page.waitForSelector(row);
      await page.click(`${row} button:text-is("Analyze")`);
      await page.waitForFunction(() => /\u00b7 \d+ %$/.test(document.querySelector('#job-text').textContent), null, { timeout: 60000 });
      const shown = await page.textContent('#job-text');
      const running = (await apiJson(base, 'GET', '/v1/jobs?limit=100')).json.items.find((j) => j.trace_id === big.json.id);
      assert.ok(running, 'the page created a job for the trace');
      assert.match(shown, /^[a-z][a-z _-]* \u00b7 \d+ %$/i, `stage and fraction: ${shown}`);
      await page.focus('#upload-cancel');
      await page.keyboard.press('Enter');
      await page.waitForFunction(() => document.querySelector('#upload-error').textContent === 'Cancelled.', null, { timeout: 60000 });
      assert.match(await page.textContent('#job-text'), /^cancelled/);
      assert.equal((await apiJson(base, 'GET', `/v1/jobs/${running.id}`)).json.status, 'cancelled');
      assert.equal((await apiJson(base, 'DELETE', `/v1/traces/${big.json.id}`)).status, 204);
    });

    await t.test('live view: stats arrive over /v1/stream', async (st) => {
      const probe = await fetch(base + '/v1/stream');
      await probe.arrayBuffer();
      if (probe.status === 404) {
        st.skip('this server has no /v1/stream route (the stream branch is not merged)');
        return;
      }
      // The server's messages, to compare the plots with.
      let lastStats = null;
      let summary = null;
      const onSocket = (ws) => ws.on('framereceived', (f) => {
        if (typeof f.payload !== 'string') return;
        const m = JSON.parse(f.payload);
        if (m.type === 'stats') lastStats = m;
        if (m.type === 'summary') summary = m;
      });
      page.on('websocket', onSocket);
      await page.goto(`${base}/#/live`);
      await page.waitForSelector('#live-start:not([disabled])');
      await page.fill('#live-samples', '2000000');
      await page.click('#live-start');
      // During the warm-up the plots say so (not "press Start stream").
      await page.waitForFunction(() => /warming up/.test(document.querySelector('#fig-live-trace svg').textContent), null, { timeout: 60000 });
      // The simulated trace is stored, and the page says so.
      await page.waitForFunction(() => /simulated trace is stored/.test(document.querySelector('#live-stored').textContent));
      await page.waitForFunction(() => Number(document.querySelector('#live-cards').dataset.statsCount) >= 1, null, { timeout: 90000 });
      // The same card title as on the results page, whatever tau the stream has reached.
      const titles = await page.$$eval('#live-cards h3', (hs) => hs.map((x) => x.textContent));
      assert.ok(titles.includes('Allan deviation at \u03c4 = 1 s'), JSON.stringify(titles));
      assert.ok(titles.includes('Variance raw \u2192 compensated'), JSON.stringify(titles));
      // Let the rolling plots fill for the screenshot.
      await page.waitForFunction(() => Number(document.querySelector('#live-cards').dataset.statsCount) >= 8, null, { timeout: 60000 });
      for (const id of ['fig-live-trace', 'fig-live-var', 'fig-live-allan']) {
        assert.equal(await page.getAttribute(`#${id} .fig-body`, 'data-rendered'), 'data', id);
      }
      const vin = await page.getAttribute('#live-cards [data-field="stats.variance_in_nm2"]', 'data-value');
      assert.ok(Number(vin) > 0);
      // One comparison, one wording: raw and compensated, never in/out or before/after.
      const liveText = await page.textContent('#view-live');
      assert.doesNotMatch(liveText, /\b(in\s*\/\s*out|before\s*\/\s*after|in\s*\u2192\s*out)\b/i);
      // The running Allan deviation has a readout too, with the interval.
      const tau = await page.evaluate(() => Number(document.querySelector('#fig-live-allan svg').dataset.xDomain.split(' ')[0]) * 3);
      const ra = await hoverAt('fig-live-allan', tau, null);
      assert.match(ra.lines[0], /^\u03c4 = [\d.]+ (\u00b5s|ms|s)$/);
      assert.ok(ra.lines.some((l) => /^raw: \S+ nm \(interval \S+ to \S+\)$/.test(l)) && ra.lines.some((l) => /^compensated: \S+ nm \(interval \S+ to \S+\)$/.test(l)), JSON.stringify(ra.lines));
      await page.mouse.move(0, 0);
      await checkLayout('live', 800);
      await page.screenshot({ path: path.join(SHOTS, 'live-800.png'), fullPage: true });
      await checkLayout('live', 1280);
      await page.screenshot({ path: path.join(SHOTS, 'live.png'), fullPage: true });
      // The stream may have ended on its own meanwhile; else stop it.
      if (await page.isEnabled('#live-stop')) await page.click('#live-stop');
      await page.waitForFunction(() => /finished|closed/.test(document.querySelector('#live-status').textContent), null, { timeout: 30000 });
      page.off('websocket', onSocket);
      // With the stream over, the live Allan plot holds the summary's points: one error bar
      // per interval, and the readout at a known point shows its deviation and interval.
      const final = get(summary, 'stats.allan') || get(lastStats, 'allan');
      assert.ok(final && final.length >= 5, `Allan points at the end: ${final && final.length}`);
      await page.waitForFunction((n) => {
        const m = document.querySelector('#fig-live-allan path.series[data-series="raw"]');
        return m && (m.getAttribute('d').match(/a/g) || []).length / 2 === n;
      }, final.length, { timeout: 10000 });
      const bars = await page.$$eval('#fig-live-allan path.errorbars', (ps) => ps.map((p) => (p.getAttribute('d').match(/V/g) || []).length));
      const withBars = (lo, hi) => final.filter((p) => p[lo] > 0 && p[hi] > 0).length;
      assert.deepEqual(bars, [withBars('lower_in_nm', 'upper_in_nm'), withBars('lower_out_nm', 'upper_out_nm')], 'live Allan error bars');
      assert.ok(bars[0] >= 5, `live error bars: ${bars}`);
      const aim = Math.floor(final.length / 2);
      const lr = await hoverAt('fig-live-allan', final[aim].tau_s, final[aim].deviation_in_nm);
      const li = shownIndex(final.map((p) => p.tau_s), lr, aim, 'live Allan');
      const [ld, llo, lhi] = readoutNumbers(lr.lines.find((l) => l.startsWith('raw: ')));
      assertShown(ld, final[li].deviation_in_nm, 'live Allan readout deviation');
      assertShown(llo, final[li].lower_in_nm, 'live Allan readout lower');
      assertShown(lhi, final[li].upper_in_nm, 'live Allan readout upper');
      await page.mouse.move(0, 0);
      // Every live plot zooms its x-range and a double click restores the full one.
      for (const id of ['fig-live-trace', 'fig-live-var', 'fig-live-allan']) await checkZoom(id);
      await page.mouse.move(0, 0);

      // The drift method: the start message asks for it, the "Filtered drift" card shows the
      // server's last drift_nm with its sd, and the trace plot draws the filtered drift.
      let driftStart = null;
      let driftReady = null;
      let driftStats = null;
      const onDrift = (ws) => {
        ws.on('framesent', (f) => {
          if (typeof f.payload !== 'string') return;
          const m = JSON.parse(f.payload);
          if (m.type === 'start') driftStart = m;
        });
        ws.on('framereceived', (f) => {
          if (typeof f.payload !== 'string') return;
          const m = JSON.parse(f.payload);
          if (m.type === 'ready') driftReady = m;
          if (m.type === 'stats') driftStats = m;
          if (m.type === 'summary') driftStats = m.stats;
        });
      };
      page.on('websocket', onDrift);
      await page.fill('#live-samples', '600000');
      await page.selectOption('#live-method', 'drift');
      await page.click('#live-start');
      await page.waitForFunction(() => {
        const v = document.querySelector('#live-cards [data-field="stats.drift_nm"]');
        return v && v.dataset.value !== '';
      }, null, { timeout: 120000 });
      assert.deepEqual(driftStart.kalman, { method: 'drift' });
      assert.equal(driftReady.method, 'drift');
      const driftTitles = await page.$$eval('#live-cards h3', (hs) => hs.map((x) => x.textContent));
      assert.ok(driftTitles.includes('Filtered drift'), JSON.stringify(driftTitles));
      await page.waitForSelector('#fig-live-trace path.series[data-series="filtered drift"]', { state: 'attached', timeout: 30000 });
      if (await page.isEnabled('#live-stop')) await page.click('#live-stop');
      await page.waitForFunction(() => /finished|closed/.test(document.querySelector('#live-status').textContent), null, { timeout: 30000 });
      page.off('websocket', onDrift);
      // The card holds the last message's value (the summary's at the end).
      await page.waitForFunction((want) => Number(document.querySelector('#live-cards [data-field="stats.drift_nm"]').dataset.value) === want,
        driftStats.drift_nm, { timeout: 10000 });
      const sdText = await page.textContent('#live-cards [data-field="live-drift-sd"]');
      assert.match(sdText, /^\u00b1 \S+ nm \(1 sd\)/);
      await page.selectOption('#live-method', 'kalman');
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
