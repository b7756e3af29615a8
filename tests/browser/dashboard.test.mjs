// Browser test of the driftlab dashboard (issue 6 acceptance).
//
// Starts the built `driftlab serve` on an ephemeral loopback port (--port 0) with a temporary
// data directory, drives Debian's headless Chromium with playwright-core, and checks, against
// the REST API itself: keyboard use and the 1280x800 layout, an upload of a simulated trace
// through the page's form (file chooser opened from the keyboard), the upload and job
// progress, cancelling during an upload and during a job, every plot of the results page
// drawn with data, the summary cards and the candidate table equal to the report at the
// precision shown, the downloads and figure exports, the jobs list with a delete, the demo
// button, the live view (at least one `stats` update over /v1/stream), that no request left
// localhost and that the console stayed clean.
// Writes docs/screenshots/{results,live}.png and tests/browser/out/metrics.json (page weight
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

    /** The layout at 1280x800: nothing wider than the window, text at readable sizes. */
    const checkLayout = async (view) => {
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
      assert.equal(m.innerWidth, 1280);
      assert.equal(m.innerHeight, 800);
      assert.ok(m.scrollWidth <= m.innerWidth, `${view}: no horizontal scrolling at 1280 px (${m.scrollWidth})`);
      assert.ok(m.htmlMin >= 12, `${view}: smallest text ${m.htmlMin}px (${m.htmlAt})`);
      if (m.svgMin !== Infinity) assert.ok(m.svgMin >= 11, `${view}: smallest plot label ${m.svgMin.toFixed(1)}px (${m.svgAt})`);
      metrics.layout = metrics.layout || {};
      metrics.layout[view] = { smallest_text_px: m.htmlMin, smallest_plot_label_px: m.svgMin === Infinity ? null : Number(m.svgMin.toFixed(1)) };
    };

    await t.test('keyboard: every control of the upload view is reachable, focus is visible', async () => {
      await checkLayout('upload');
      // The submit button is on the first screen.
      const submit = await page.locator('#upload-submit').boundingBox();
      assert.ok(submit.y + submit.height <= 800, `upload button at y=${submit.y}`);
      const controls = await page.evaluate(() => Array.from(document.querySelectorAll(
        'a[href], button:not([disabled]), input:not([disabled]), select:not([disabled])'))
        .filter((e) => !e.closest('[hidden]') && !e.closest('.skip'))
        .map((e) => e.id || e.getAttribute('href') || e.textContent.trim()));
      const reached = [];
      await page.evaluate(() => document.activeElement && document.activeElement.blur());
      for (let i = 0; i < controls.length + 3; i++) {
        await page.keyboard.press('Tab');
        reached.push(await page.evaluate(() => {
          const e = document.activeElement;
          // A visually hidden file input shows its focus on the drop box around it.
          const shown = e.id === 'file' ? document.querySelector('#drop') : e;
          // Past the last control the focus leaves the page (the body has it).
          if (e === document.body) return { key: 'body' };
          return {
            key: e.id || e.getAttribute('href') || e.textContent.trim(),
            outline: getComputedStyle(shown).outlineStyle,
            width: parseFloat(getComputedStyle(shown).outlineWidth),
          };
        }));
      }
      const keys = new Set(reached.map((r) => r.key));
      for (const c of controls) assert.ok(keys.has(c), `Tab reaches ${c}: ${JSON.stringify([...keys])}`);
      for (const r of reached) {
        if (r.key === 'body') continue;
        assert.ok(r.outline !== 'none' && r.width >= 2, `focus visible on ${r.key}: ${JSON.stringify(r)}`);
      }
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

    await t.test('jobs list: state, sizes and timings; deleting a job and a trace', async () => {
      await page.goto(`${base}/#/jobs`);
      await page.waitForSelector(`#jobs-table tr[data-job="${jobId}"]`);
      await checkLayout('jobs');
      const job = (await apiJson(base, 'GET', `/v1/jobs/${jobId}`)).json;
      const cells = await page.$$eval(`#jobs-table tr[data-job="${jobId}"] td`, (tds) => tds.map((td) => td.textContent.trim()));
      assert.equal(cells[2], job.status);
      assert.equal(cells[3], '1\u2009000\u2009000');
      assert.equal(cells[4], '7.6 MiB');
      const runMs = /^(\d+) ms$/.exec(cells[6]);
      const runS = /^([\d.]+) s$/.exec(cells[6]);
      assert.ok(runMs || runS, `run time shown: ${cells[6]}`);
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
      await checkLayout('live');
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
