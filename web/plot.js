// plot.js - driftlab's own small SVG plotting module (no third-party code).
//
// A Figure draws layers into one SVG inside a container element:
//   line       {x, y}                 polyline; gaps at non-finite (or, on a log axis,
//                                     non-positive) values
//   markers    {x, y}                 circles
//   errorbars  {x, lo, hi}            vertical bars with caps (confidence intervals)
//   stems      {x, y}                 vertical lines from 0 with a marker (ACF, PACF)
//   hband      {x?, value}            +-value as dashed lines and a shaded band; value is a
//                                     number or one per x (a lag-dependent band)
//   envelope   {x, lo, hi}            filled band from lo to hi (min/max-decimated traces)
// Axes are linear ("nice" 1-2-5 ticks) or logarithmic (decade ticks, minor ticks at
// 2..9 x 10^k, labels 10^k). Every style is a presentation attribute, so the SVG that
// exportSVG() writes stands alone, and exportPNG() rasterises that same SVG on a canvas.
// With opts.zoom, dragging across the plot selects an x-range (opts.zoom.onZoom(x0, x1))
// and a double click resets (opts.zoom.onReset()).
//
// Cost: O(points) per render; the caller decimates data to about the plot's pixel width.

const SVGNS = 'http://www.w3.org/2000/svg';
const FONT = 'system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif';

/** Colours shared by all figures (colour-blind-safe pair for before/after). */
export const COLORS = {
  before: '#d55e00',
  after: '#0072b2',
  third: '#009e73',
  band: '#6b7280',
  grid: '#e5e7eb',
  axis: '#374151',
  text: '#111827',
  muted: '#4b5563',
};

function el(name, attrs, parent) {
  const e = document.createElementNS(SVGNS, name);
  if (attrs) for (const k in attrs) if (attrs[k] !== undefined && attrs[k] !== null) e.setAttribute(k, String(attrs[k]));
  if (parent) parent.appendChild(e);
  return e;
}

const finite = (v) => typeof v === 'number' && Number.isFinite(v);

/** Formats a number for a tick label given the tick step. */
export function formatTick(v, step) {
  if (v === 0) return '0';
  const a = Math.abs(v);
  if (a >= 1e5 || a < 1e-3) {
    const digits = Math.max(0, Math.min(3, Math.ceil(-Math.log10(Math.abs(step / v)) - 1e-9)));
    return v.toExponential(digits).replace('e+', 'e');
  }
  const dec = Math.max(0, Math.min(6, -Math.floor(Math.log10(step) + 1e-9)));
  return v.toFixed(dec);
}

/** "Nice" linear ticks covering [lo, hi] with about n intervals. */
export function linearTicks(lo, hi, n = 6) {
  if (!(hi > lo)) return { ticks: [lo], step: 1 };
  const raw = (hi - lo) / n;
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const r = raw / mag;
  const step = (r < 1.5 ? 1 : r < 3 ? 2 : r < 7 ? 5 : 10) * mag;
  const ticks = [];
  for (let t = Math.ceil(lo / step - 1e-9) * step; t <= hi + step * 1e-9; t += step) {
    ticks.push(Math.abs(t) < step * 1e-9 ? 0 : t);
  }
  return { ticks, step };
}

/** Decade and minor ticks of a log axis over [lo, hi] (both > 0). */
export function logTicks(lo, hi) {
  const k0 = Math.floor(Math.log10(lo) + 1e-9);
  const k1 = Math.ceil(Math.log10(hi) - 1e-9);
  const major = [];
  const minor = [];
  for (let k = k0; k <= k1; k++) {
    const d = Math.pow(10, k);
    if (d >= lo * (1 - 1e-9) && d <= hi * (1 + 1e-9)) major.push(k);
    for (let m = 2; m <= 9; m++) {
      const v = m * d;
      if (v >= lo && v <= hi) minor.push(v);
    }
  }
  return { major, minor };
}

class Scale {
  constructor(kind, lo, hi, p0, p1) {
    this.kind = kind;
    this.lo = lo;
    this.hi = hi;
    this.p0 = p0;
    this.p1 = p1;
    if (kind === 'log') {
      this.a = Math.log10(lo);
      this.b = Math.log10(hi);
    } else {
      this.a = lo;
      this.b = hi;
    }
    if (!(this.b > this.a)) {
      const pad = kind === 'log' ? 0.5 : Math.abs(this.a) * 0.1 || 1;
      this.a -= pad;
      this.b += pad;
      if (kind === 'log') {
        this.lo = Math.pow(10, this.a);
        this.hi = Math.pow(10, this.b);
      } else {
        this.lo = this.a;
        this.hi = this.b;
      }
    }
  }
  ok(v) {
    return finite(v) && (this.kind !== 'log' || v > 0);
  }
  map(v) {
    const t = this.kind === 'log' ? Math.log10(v) : v;
    return this.p0 + ((t - this.a) / (this.b - this.a)) * (this.p1 - this.p0);
  }
  invert(p) {
    const t = this.a + ((p - this.p0) / (this.p1 - this.p0)) * (this.b - this.a);
    return this.kind === 'log' ? Math.pow(10, t) : t;
  }
}

/** Extent of the values that fit the axis kind, with a relative margin. */
function extent(values, kind, margin) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const v of values) {
    if (!finite(v) || (kind === 'log' && v <= 0)) continue;
    if (v < lo) lo = v;
    if (v > hi) hi = v;
  }
  if (lo === Infinity) return null;
  if (kind === 'log') {
    const f = Math.pow(10, margin * Math.max(Math.log10(hi / lo), 0.3));
    return [lo / f, hi * f];
  }
  const pad = (hi - lo) * margin || Math.abs(hi) * 0.1 || 1;
  return [lo - pad, hi + pad];
}

function fmt(v) {
  return Math.round(v * 100) / 100;
}

/** A figure in a container; call setData() to (re)draw it. */
export class Figure {
  /**
   * @param {HTMLElement} container
   * @param {object} opts {title, xlabel, ylabel, xscale, yscale, height, name, zoom, yZero}
   */
  constructor(container, opts) {
    this.container = container;
    this.opts = Object.assign({ xscale: 'linear', yscale: 'linear', height: 300 }, opts);
    this.layers = [];
    this.xrange = null;
    this.svg = null;
    this.points = 0;
    if (typeof ResizeObserver !== 'undefined') {
      let last = 0;
      this.resizer = new ResizeObserver(() => {
        const w = this.container.clientWidth;
        if (this.svg && Math.abs(w - last) > 4) {
          last = w;
          this.render();
        }
      });
      this.resizer.observe(container);
    }
  }

  /** Replaces the layers; `xrange` fixes the x-axis (e.g. a zoomed window). */
  setData(layers, xrange) {
    this.layers = (layers || []).filter((l) => l && l.kind);
    this.xrange = xrange || null;
    this.render();
  }

  /** Width of the plot in pixels (the container's). */
  width() {
    return Math.max(320, Math.floor(this.container.clientWidth || 640));
  }

  render() {
    const o = this.opts;
    const W = this.width();
    const H = o.height;
    const m = { l: 70, r: 16, t: o.title ? 30 : 12, b: 46 };
    const svg = el('svg', {
      xmlns: SVGNS,
      width: W,
      height: H,
      viewBox: `0 0 ${W} ${H}`,
      role: 'img',
      'font-family': FONT,
      'font-size': 12,
      class: 'figure-svg',
    });
    if (o.title) el('title', null, svg).textContent = o.title;
    el('rect', { x: 0, y: 0, width: W, height: H, fill: '#ffffff' }, svg);

    // Extents over every layer.
    const xs = [];
    const ys = [];
    let zeroLine = false;
    const push = (dst, src) => {
      for (let i = 0; i < src.length; i++) dst.push(src[i]);
    };
    for (const L of this.layers) {
      if (L.x) push(xs, L.x);
      for (const k of ['y', 'lo', 'hi']) if (L[k]) push(ys, L[k]);
      if (L.kind === 'hband') {
        const vals = Array.isArray(L.value) ? L.value : [L.value];
        for (const v of vals) if (finite(v)) ys.push(v, -v);
      }
      if (L.kind === 'stems') {
        ys.push(0);
        zeroLine = true;
      }
    }
    let xe = this.xrange || extent(xs, o.xscale, o.xscale === 'log' ? 0.04 : 0);
    let ye = o.yrange || extent(ys, o.yscale, 0.06);
    this.points = this.layers.reduce((n, L) => n + ((L.x || L.y || []).length || 0), 0);
    const empty = !xe || !ye;
    if (!xe) xe = o.xscale === 'log' ? [1, 10] : [0, 1];
    if (!ye) ye = o.yscale === 'log' ? [1, 10] : [0, 1];
    const sx = new Scale(o.xscale, xe[0], xe[1], m.l, W - m.r);
    const sy = new Scale(o.yscale, ye[0], ye[1], H - m.b, m.t);
    this.sx = sx;
    this.sy = sy;
    this.margins = m;

    const axes = el('g', { class: 'axes' }, svg);
    this.drawAxis(axes, sx, 'x', W, H, m);
    this.drawAxis(axes, sy, 'y', W, H, m);
    el('rect', {
      x: m.l, y: m.t, width: W - m.l - m.r, height: H - m.t - m.b,
      fill: 'none', stroke: COLORS.axis, 'stroke-width': 1,
    }, svg);
    if (o.title) {
      el('text', { x: m.l, y: 19, 'font-size': 14, 'font-weight': 600, fill: COLORS.text }, svg).textContent = o.title;
    }
    if (o.xlabel) {
      el('text', { x: (m.l + W - m.r) / 2, y: H - 8, 'text-anchor': 'middle', fill: COLORS.text }, svg).textContent = o.xlabel;
    }
    if (o.ylabel) {
      el('text', {
        x: 0, y: 0, 'text-anchor': 'middle', fill: COLORS.text,
        transform: `translate(14 ${(m.t + H - m.b) / 2}) rotate(-90)`,
      }, svg).textContent = o.ylabel;
    }

    const clipId = `clip-${o.name || 'fig'}-${Math.random().toString(36).slice(2, 8)}`;
    const defs = el('defs', null, svg);
    const cp = el('clipPath', { id: clipId }, defs);
    el('rect', { x: m.l, y: m.t, width: W - m.l - m.r, height: H - m.t - m.b }, cp);
    const plot = el('g', { 'clip-path': `url(#${clipId})`, class: 'plot-area' }, svg);
    if (zeroLine && sy.ok(0)) {
      el('line', { x1: m.l, x2: W - m.r, y1: fmt(sy.map(0)), y2: fmt(sy.map(0)), stroke: COLORS.axis, 'stroke-width': 1 }, plot);
    }
    for (const L of this.layers) this.drawLayer(plot, L, sx, sy);
    if (empty) {
      el('text', {
        x: (m.l + W - m.r) / 2, y: (m.t + H - m.b) / 2, 'text-anchor': 'middle', fill: COLORS.muted,
      }, svg).textContent = o.emptyText || 'no data';
    }
    this.drawLegend(svg, W, m);
    if (o.zoom) this.attachZoom(svg, W, H, m);

    if (this.svg) this.container.replaceChild(svg, this.svg);
    else this.container.appendChild(svg);
    this.svg = svg;
    this.container.dataset.points = String(this.points);
    this.container.dataset.rendered = empty ? 'empty' : 'data';
  }

  drawAxis(g, s, which, W, H, m) {
    const isX = which === 'x';
    const grid = (p) => (isX
      ? el('line', { x1: fmt(p), x2: fmt(p), y1: m.t, y2: H - m.b, stroke: COLORS.grid, 'stroke-width': 1 }, g)
      : el('line', { x1: m.l, x2: W - m.r, y1: fmt(p), y2: fmt(p), stroke: COLORS.grid, 'stroke-width': 1 }, g));
    const tick = (p, len) => (isX
      ? el('line', { x1: fmt(p), x2: fmt(p), y1: H - m.b, y2: H - m.b + len, stroke: COLORS.axis }, g)
      : el('line', { x1: m.l - len, x2: m.l, y1: fmt(p), y2: fmt(p), stroke: COLORS.axis }, g));
    const label = (p, text, sup) => {
      const t = isX
        ? el('text', { x: fmt(p), y: H - m.b + 18, 'text-anchor': 'middle', fill: COLORS.text }, g)
        : el('text', { x: m.l - 8, y: fmt(p) + 4, 'text-anchor': 'end', fill: COLORS.text }, g);
      t.textContent = text;
      if (sup !== undefined) {
        const ts = el('tspan', { dy: -6, 'font-size': 9 }, t);
        ts.textContent = sup;
      }
    };
    if (s.kind === 'log') {
      const { major, minor } = logTicks(s.lo, s.hi);
      for (const v of minor) {
        grid(s.map(v)).setAttribute('stroke-opacity', '0.5');
        tick(s.map(v), 3);
      }
      const every = major.length > 8 ? Math.ceil(major.length / 8) : 1;
      for (const k of major) {
        const p = s.map(Math.pow(10, k));
        grid(p);
        tick(p, 6);
        if (k % every === 0) label(p, '10', String(k).replace('-', '\u2212'));
      }
      if (major.length < 2) {
        // Less than a decade: label some minor ticks too, in plain numbers (2 and 5, else all
        // of them, else linear ticks inside the range), so that at least two labels show.
        const mant = (v) => Math.round(v / Math.pow(10, Math.floor(Math.log10(v) + 1e-9)));
        let extra = minor.filter((v) => mant(v) === 2 || mant(v) === 5);
        if (major.length + extra.length < 2) extra = minor.length > 8 ? minor.filter((v) => mant(v) % 2 === 0) : minor;
        if (major.length + extra.length < 2) {
          const lt = linearTicks(s.lo, s.hi, 3);
          extra = lt.ticks.filter((v) => v > 0);
          for (const v of extra) {
            grid(s.map(v));
            tick(s.map(v), 4);
          }
        }
        for (const v of extra) label(s.map(v), formatTick(v, v / 10));
      }
    } else {
      const { ticks, step } = linearTicks(s.lo, s.hi, isX ? Math.max(3, Math.floor((W - m.l - m.r) / 110)) : 5);
      for (const v of ticks) {
        const p = s.map(v);
        grid(p);
        tick(p, 5);
        label(p, formatTick(v, step).replace('-', '\u2212'));
      }
    }
  }

  drawLayer(g, L, sx, sy) {
    const color = L.color || COLORS.after;
    const width = L.width || 1.5;
    const xs = L.x || [];
    const d = [];
    if (L.kind === 'line') {
      let pen = false;
      for (let i = 0; i < xs.length; i++) {
        const x = xs[i];
        const y = L.y[i];
        if (!sx.ok(x) || !sy.ok(y)) {
          pen = false;
          continue;
        }
        d.push(`${pen ? 'L' : 'M'}${fmt(sx.map(x))} ${fmt(sy.map(y))}`);
        pen = true;
      }
      if (d.length) {
        el('path', {
          d: d.join(''), fill: 'none', stroke: color, 'stroke-width': width,
          'stroke-dasharray': L.dash, 'stroke-linejoin': 'round', class: 'series', 'data-series': L.label,
        }, g);
      }
    } else if (L.kind === 'markers' || L.kind === 'stems') {
      const r = L.radius || 3;
      const stems = [];
      for (let i = 0; i < xs.length; i++) {
        const x = xs[i];
        const y = L.y[i];
        if (!sx.ok(x) || !sy.ok(y)) continue;
        const px = fmt(sx.map(x));
        const py = fmt(sy.map(y));
        d.push(`M${fmt(px - r)} ${py}a${r} ${r} 0 1 0 ${2 * r} 0a${r} ${r} 0 1 0 ${-2 * r} 0`);
        if (L.kind === 'stems' && sy.ok(0)) stems.push(`M${px} ${fmt(sy.map(0))}V${py}`);
      }
      if (stems.length) el('path', { d: stems.join(''), stroke: color, 'stroke-width': width, fill: 'none', class: 'series' }, g);
      if (d.length) {
        el('path', {
          d: d.join(''), fill: L.hollow ? '#ffffff' : color, stroke: color, 'stroke-width': 1,
          class: 'series', 'data-series': L.label,
        }, g);
      }
    } else if (L.kind === 'errorbars') {
      const cap = L.cap || 3;
      for (let i = 0; i < xs.length; i++) {
        const x = xs[i];
        const lo = L.lo[i];
        const hi = L.hi[i];
        if (!sx.ok(x) || !sy.ok(lo) || !sy.ok(hi)) continue;
        const px = fmt(sx.map(x));
        const y0 = fmt(sy.map(lo));
        const y1 = fmt(sy.map(hi));
        d.push(`M${px} ${y0}V${y1}M${fmt(px - cap)} ${y0}h${2 * cap}M${fmt(px - cap)} ${y1}h${2 * cap}`);
      }
      if (d.length) el('path', { d: d.join(''), stroke: color, 'stroke-width': 1, fill: 'none', class: 'series errorbars' }, g);
    } else if (L.kind === 'hband') {
      const x0 = sx.p0;
      const x1 = sx.p1;
      const vals = Array.isArray(L.value) ? L.value : null;
      const up = [];
      const down = [];
      if (vals && xs.length === vals.length) {
        for (let i = 0; i < xs.length; i++) {
          if (!sx.ok(xs[i]) || !finite(vals[i])) continue;
          const px = fmt(sx.map(xs[i]));
          up.push(`${up.length ? 'L' : 'M'}${px} ${fmt(sy.map(vals[i]))}`);
          down.push(`${down.length ? 'L' : 'M'}${px} ${fmt(sy.map(-vals[i]))}`);
        }
      } else if (finite(L.value)) {
        up.push(`M${x0} ${fmt(sy.map(L.value))}H${x1}`);
        down.push(`M${x0} ${fmt(sy.map(-L.value))}H${x1}`);
        el('rect', {
          x: x0, width: x1 - x0, y: fmt(sy.map(L.value)),
          height: Math.max(0, fmt(sy.map(-L.value) - sy.map(L.value))), fill: color, 'fill-opacity': 0.12,
        }, g);
      }
      if (up.length) {
        el('path', {
          d: up.join('') + down.join(''), stroke: color, 'stroke-width': 1, 'stroke-dasharray': '5 4', fill: 'none',
          class: 'series band', 'data-series': L.label,
        }, g);
      }
    } else if (L.kind === 'envelope') {
      const top = [];
      const bottom = [];
      for (let i = 0; i < xs.length; i++) {
        if (!sx.ok(xs[i]) || !sy.ok(L.lo[i]) || !sy.ok(L.hi[i])) continue;
        const px = fmt(sx.map(xs[i]));
        top.push(`${px} ${fmt(sy.map(L.hi[i]))}`);
        bottom.push(`${px} ${fmt(sy.map(L.lo[i]))}`);
      }
      if (top.length) {
        // The band, plus its outline so that one-sample buckets still show as a line.
        el('path', {
          d: `M${top.join('L')}L${bottom.reverse().join('L')}Z`, fill: color, 'fill-opacity': L.opacity || 0.55,
          stroke: color, 'stroke-width': 0.8, 'stroke-linejoin': 'round', class: 'series', 'data-series': L.label,
        }, g);
      }
    }
  }

  drawLegend(svg, W, m) {
    const items = this.layers.filter((L) => L.label && !L.nolegend);
    if (!items.length) return;
    const g = el('g', { class: 'legend' }, svg);
    const lineH = 16;
    const widthOf = (s) => 28 + s.length * 6.6;
    const boxW = Math.max(...items.map((L) => widthOf(L.label))) + 8;
    const x = this.opts.legendLeft ? m.l + 8 : W - m.r - boxW - 6;
    const y = m.t + 6;
    el('rect', {
      x, y, width: boxW, height: items.length * lineH + 8, fill: '#ffffff', 'fill-opacity': 0.85,
      stroke: COLORS.grid,
    }, g);
    items.forEach((L, i) => {
      const cy = y + 4 + lineH * i + lineH / 2;
      const color = L.color || COLORS.after;
      if (L.kind === 'markers' || L.kind === 'stems') {
        el('circle', { cx: x + 14, cy, r: 3.5, fill: color }, g);
      } else if (L.kind === 'envelope') {
        el('rect', { x: x + 6, y: cy - 5, width: 16, height: 10, fill: color, 'fill-opacity': 0.55 }, g);
      } else {
        el('line', {
          x1: x + 6, x2: x + 22, y1: cy, y2: cy, stroke: color, 'stroke-width': 2,
          'stroke-dasharray': L.kind === 'hband' ? '5 4' : L.dash,
        }, g);
      }
      el('text', { x: x + 28, y: cy + 4, fill: COLORS.text }, g).textContent = L.label;
    });
  }

  attachZoom(svg, W, H, m) {
    const zoom = this.opts.zoom;
    let start = null;
    let sel = null;
    const px = (ev) => {
      const r = svg.getBoundingClientRect();
      return Math.min(W - m.r, Math.max(m.l, ((ev.clientX - r.left) / r.width) * W));
    };
    svg.style.cursor = 'crosshair';
    svg.addEventListener('pointerdown', (ev) => {
      if (ev.button !== 0) return;
      start = px(ev);
      sel = el('rect', { x: start, y: m.t, width: 0, height: H - m.t - m.b, fill: COLORS.after, 'fill-opacity': 0.15, stroke: COLORS.after }, svg);
      svg.setPointerCapture(ev.pointerId);
    });
    svg.addEventListener('pointermove', (ev) => {
      if (start === null || !sel) return;
      const p = px(ev);
      sel.setAttribute('x', String(Math.min(start, p)));
      sel.setAttribute('width', String(Math.abs(p - start)));
    });
    svg.addEventListener('pointerup', (ev) => {
      if (start === null) return;
      const p = px(ev);
      const a = Math.min(start, p);
      const b = Math.max(start, p);
      start = null;
      if (sel) sel.remove();
      sel = null;
      if (b - a > 4) zoom.onZoom(this.sx.invert(a), this.sx.invert(b));
    });
    svg.addEventListener('dblclick', () => zoom.onReset());
  }

  /** The figure as a standalone SVG document. */
  svgString() {
    if (!this.svg) return '';
    const copy = this.svg.cloneNode(true);
    copy.removeAttribute('class');
    copy.removeAttribute('style');
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + new XMLSerializer().serializeToString(copy);
  }

  /** Downloads the figure as SVG. */
  exportSVG(filename) {
    download(new Blob([this.svgString()], { type: 'image/svg+xml' }), filename);
  }

  /** Renders the SVG on a canvas (2x for sharpness) and resolves to a PNG blob. */
  toPNG(scale = 2) {
    const text = this.svgString();
    const w = Number(this.svg.getAttribute('width'));
    const h = Number(this.svg.getAttribute('height'));
    return new Promise((resolve, reject) => {
      const url = URL.createObjectURL(new Blob([text], { type: 'image/svg+xml' }));
      const img = new Image();
      img.onload = () => {
        const c = document.createElement('canvas');
        c.width = w * scale;
        c.height = h * scale;
        const ctx = c.getContext('2d');
        ctx.fillStyle = '#ffffff';
        ctx.fillRect(0, 0, c.width, c.height);
        ctx.drawImage(img, 0, 0, c.width, c.height);
        URL.revokeObjectURL(url);
        c.toBlob((b) => (b ? resolve(b) : reject(new Error('the canvas gave no PNG'))), 'image/png');
      };
      img.onerror = () => {
        URL.revokeObjectURL(url);
        reject(new Error('the SVG could not be rasterised'));
      };
      img.src = url;
    });
  }

  /** Downloads the figure as PNG. */
  async exportPNG(filename) {
    download(await this.toPNG(), filename);
  }
}

/** Saves a blob under a file name (through a temporary blob: link). */
export function download(blob, filename) {
  const url = URL.createObjectURL(blob);
  const a = document.createElement('a');
  a.href = url;
  a.download = filename;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}
