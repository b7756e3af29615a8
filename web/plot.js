// plot.js - driftlab's own small SVG plotting module (no third-party code).
//
// A Figure draws layers into one SVG inside a container element:
//   line       {x, y}                 polyline; gaps at non-finite (or, on a log axis,
//                                     non-positive) values
//   markers    {x, y, lo?, hi?}       circles; lo/hi (an interval per point) only feed the
//                                     hover readout, errorbars draw them
//   errorbars  {x, lo, hi}            vertical bars with caps (confidence intervals)
//   stems      {x, y}                 vertical lines from 0 with a marker (ACF, PACF)
//   hband      {x?, value}            +-value as dashed lines and a shaded band; value is a
//                                     number or one per x (a lag-dependent band)
//   envelope   {x, lo, hi}            filled band from lo to hi (min/max-decimated traces)
//   guide      {slope, at: [x, y],    a light dashed power law y = y0 (x/x0)^slope across
//               label}                the plot (log-log only), labelled where it leaves the
//                                     plot; no legend, no readout, no part in the extents
// Axes are linear ("nice" 1-2-5 ticks) or logarithmic: 1, 2 and 5 times 10^k labelled when a
// decade is tall or wide enough for them, otherwise the decades alone; the labels of one
// axis share one notation (plain decimals, or powers of ten when a label would need more
// than three decimals or five digits). The legend sits above the plot area, never over the
// data. Hovering the plot area (or the arrow keys, when the plot has the focus) shows a
// readout of the nearest point: x, then every labelled layer's value at it (with the
// interval where the layer has one). Every style is a presentation attribute, so the SVG that
// exportSVG() writes stands alone, and exportPNG() rasterises that same SVG on a canvas.
// Every plot zooms its x-range: dragging across the plot selects a range, Shift+drag pans
// a zoomed plot, a double click restores the full range (a log axis zooms and pans in log
// space, since the drag is in pixels); the y-axis fits the points inside the range. With
// opts.zoom = {onZoom(x0, x1), onReset()} the caller does the zooming instead (the trace
// refetches finer data); opts.zoom === false turns zooming off.
// For tests, the SVG carries its mapping: data-x-scale/data-y-scale (linear|log),
// data-x-domain/data-y-domain ("lo hi"), data-plot ("left top right bottom", SVG units) and
// data-zoomed (present while zoomed).
//
// Cost: O(points) per render; a readout is O(layers log points). The caller decimates data
// to about the plot's pixel width.

const SVGNS = 'http://www.w3.org/2000/svg';
const FONT = 'system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif';

/** Colours shared by all figures. Raw/before is a dark orange and compensated/after a
 * blue (a colour-blind-safe pair, Okabe-Ito), both at least 3:1 against white so that lines
 * and legend swatches stand out (WCAG 2.2, 1.4.11). */
export const COLORS = {
  before: '#c45400',
  after: '#0067a3',
  third: '#007a5a',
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

/** Mantissa (1..9) and exponent of a tick value m * 10^k. */
function mantExp(v) {
  const k = Math.floor(Math.log10(v) + 1e-9);
  return [Math.round(v / Math.pow(10, k)), k];
}

/**
 * The values to label on a log axis over [lo, hi] and their texts, in one notation:
 * [{v, text, sup?}], where sup is an exponent shown raised after text ("2x10" + "-4").
 * `perDecade` is the axis length of one decade in pixels, `minGap` the pixels two labels
 * need between them.
 */
export function logLabels(lo, hi, perDecade, minGap) {
  const { major, minor } = logTicks(lo, hi);
  const decades = major.map((k) => Math.pow(10, k));
  // 2 and 5 are 0.3 and 0.4 decades from their neighbours.
  let values;
  if (perDecade * 0.3 >= minGap) {
    values = decades.concat(minor.filter((v) => [2, 5].includes(mantExp(v)[0]))).sort((a, b) => a - b);
  } else {
    const every = Math.max(1, Math.ceil(minGap / Math.max(perDecade, 1e-9)));
    values = major.filter((k) => k % every === 0).map((k) => Math.pow(10, k));
  }
  if (values.length < 2) values = decades.concat(minor).sort((a, b) => a - b);
  if (values.length < 2) values = linearTicks(lo, hi, 3).ticks.filter((v) => v > 0);
  const plain = values.every((v) => v >= 1e-3 && v < 1e5 && Math.abs(v * 1000 - Math.round(v * 1000)) < 1e-6 * Math.max(1, v * 1000));
  return values.map((v) => {
    if (plain) return { v, text: plainNumber(v) };
    const k = Math.floor(Math.log10(v) + 1e-9);
    const m = Number((v / Math.pow(10, k)).toPrecision(3));
    return { v, text: m === 1 ? '10' : `${m}\u00d710`, sup: String(k).replace('-', '\u2212') };
  });
}

/** The shortest decimal text of a value with at most three decimals (0.5, 2, 0.002, 20). */
function plainNumber(v) {
  return String(Number(v.toFixed(3)));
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

/** A value in a readout: 4 significant digits, exponent form for extremes. */
export function readoutNumber(v) {
  if (!finite(v)) return '\u2014';
  if (v === 0) return '0';
  const a = Math.abs(v);
  let t = v.toPrecision(4);
  // Trailing zeros of the decimals carry no information; an exponent keeps all four digits.
  if (t.includes('e') || a >= 1e5 || a < 1e-3) t = v.toExponential(3).replace('e+', 'e');
  else if (t.includes('.')) t = t.replace(/0+$/, '').replace(/\.$/, '');
  return t.replace('-', '\u2212');
}

/** The index in the ascending array xs whose value is nearest to x (by the scale's pixels). */
function nearestIndex(xs, x, s) {
  let lo = 0;
  let hi = xs.length - 1;
  if (hi < 0) return -1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (xs[mid] < x) lo = mid;
    else hi = mid;
  }
  const d = (i) => (s.ok(xs[i]) ? Math.abs(s.map(xs[i]) - s.map(x)) : Infinity);
  return d(lo) <= d(hi) ? lo : hi;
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
    // The user's zoom of the x-axis ([lo, hi]), kept across setData() until reset.
    this.view = null;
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

  /** Zooms the x-axis to [lo, hi] (null, or a range covering all: the full range). */
  zoomTo(range) {
    const full = this.fullX;
    // In the axis' own space, with a tolerance for the rounding of pixel round trips.
    const t = (v) => (this.opts.xscale === 'log' ? Math.log10(v) : v);
    const eps = full ? 1e-9 * (t(full[1]) - t(full[0])) : 0;
    const covers = range && full && t(range[0]) <= t(full[0]) + eps && t(range[1]) >= t(full[1]) - eps;
    this.view = range && range[1] > range[0] && !covers ? [range[0], range[1]] : null;
    this.render();
  }

  /** How this plot zooms, for its accessible name. */
  zoomHint() {
    const z = this.opts.zoom;
    if (z === false) return '';
    if (z && z.onZoom) return '; drag across to zoom, double click to reset';
    return '; drag across, or + and -, to zoom, Shift+drag to pan, double click or 0 to reset';
  }

  /** Width of the plot in pixels (the container's). */
  width() {
    return Math.max(320, Math.floor(this.container.clientWidth || 640));
  }

  render() {
    // A drag in progress keeps its SVG (a live plot redraws every 200 ms); the redraw follows
    // the drag.
    if (this.dragging) {
      this.pendingRender = true;
      return;
    }
    this.pendingRender = false;
    const o = this.opts;
    const W = this.width();
    const H = o.height;
    const m = { l: 70, r: 16, t: o.title ? 30 : 12, b: 46 };
    const legend = this.legendLayout(W, m);
    m.t += legend.height;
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
    const view = this.view;
    // Within a zoomed range, only the points inside it set the y-axis.
    const inView = (x) => !view || (x >= view[0] && x <= view[1]);
    for (const L of this.layers) {
      if (L.kind === 'guide') continue;
      if (L.x) push(xs, L.x);
      for (const k of ['y', 'lo', 'hi']) {
        if (!L[k]) continue;
        if (!view || !L.x) push(ys, L[k]);
        else for (let i = 0; i < L[k].length; i++) if (inView(L.x[i])) ys.push(L[k][i]);
      }
      if (L.kind === 'hband') {
        const vals = Array.isArray(L.value) ? L.value : [L.value];
        vals.forEach((v, i) => {
          if (finite(v) && (!Array.isArray(L.value) || !L.x || inView(L.x[i]))) ys.push(v, -v);
        });
      }
      if (L.kind === 'stems') {
        ys.push(0);
        zeroLine = true;
      }
    }
    this.fullX = this.xrange || extent(xs, o.xscale, o.xscale === 'log' ? 0.04 : 0);
    let xe = view || this.fullX;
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
    this.drawLegend(svg, legend);
    svg.setAttribute('data-x-scale', sx.kind);
    svg.setAttribute('data-y-scale', sy.kind);
    svg.setAttribute('data-x-domain', `${sx.lo} ${sx.hi}`);
    svg.setAttribute('data-y-domain', `${sy.lo} ${sy.hi}`);
    svg.setAttribute('data-plot', `${m.l} ${m.t} ${W - m.r} ${H - m.b}`);
    if (view) svg.setAttribute('data-zoomed', '');
    if (o.zoom !== false && !empty) this.attachZoom(svg, W, H, m);
    if (!empty) this.attachReadout(svg, W, H, m);

    const hadFocus = this.svg && document.activeElement === this.svg;
    if (this.svg) this.container.replaceChild(svg, this.svg);
    else this.container.appendChild(svg);
    this.svg = svg;
    if (hadFocus) svg.focus({ preventScroll: true });
    // New data under a resting pointer (a live plot): the readout follows it.
    if (!empty && this.hoverX !== null && this.hoverX !== undefined) {
      if (this.container.matches(':hover')) this.showReadout(this.hoverX);
      else this.hoverX = null;
    }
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
      const cls = `tick-label ${which}`;
      const t = isX
        ? el('text', { x: fmt(p), y: H - m.b + 18, 'text-anchor': 'middle', fill: COLORS.text, class: cls }, g)
        : el('text', { x: m.l - 8, y: fmt(p) + 4, 'text-anchor': 'end', fill: COLORS.text, class: cls }, g);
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
      for (const k of major) {
        const p = s.map(Math.pow(10, k));
        grid(p);
        tick(p, 6);
      }
      const perDecade = Math.abs(s.p1 - s.p0) / (s.b - s.a);
      // x labels are up to 5 characters wide, y labels one line tall.
      for (const L of logLabels(s.lo, s.hi, perDecade, isX ? 44 : 18)) {
        const p = s.map(L.v);
        if (!major.some((k) => Math.abs(Math.pow(10, k) - L.v) <= 1e-9 * L.v) && !minor.includes(L.v)) {
          grid(p);
          tick(p, 4);
        }
        label(p, L.text, L.sup);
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
    } else if (L.kind === 'guide') {
      this.drawGuide(g, L, sx, sy);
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

  /** A power-law guide line, clipped to the plot, its label just inside where it leaves. */
  drawGuide(g, L, sx, sy) {
    if (sx.kind !== 'log' || sy.kind !== 'log' || !L.at || !(L.at[0] > 0) || !(L.at[1] > 0)) return;
    const [x0, y0] = L.at;
    // In log-log pixels the line is straight: its ends at the x-domain's edges.
    const yAt = (x) => y0 * Math.pow(x / x0, L.slope);
    let a = { x: sx.map(sx.lo), y: sy.map(yAt(sx.lo)) };
    let b = { x: sx.map(sx.hi), y: sy.map(yAt(sx.hi)) };
    const top = Math.min(sy.p0, sy.p1);
    const bottom = Math.max(sy.p0, sy.p1);
    const clip = (p, q) => {
      // Moves p along p->q until it is within [top, bottom].
      for (const edge of [top, bottom]) {
        if ((p.y < top && edge === top) || (p.y > bottom && edge === bottom)) {
          const t = (edge - p.y) / (q.y - p.y);
          if (!(t >= 0 && t <= 1)) return null;
          return { x: p.x + t * (q.x - p.x), y: edge };
        }
      }
      return p;
    };
    const a2 = clip(a, b);
    const b2 = a2 && clip(b, a2);
    if (!a2 || !b2 || Math.hypot(b2.x - a2.x, b2.y - a2.y) < 20) return;
    a = a2;
    b = b2;
    const color = L.color || COLORS.band;
    el('path', {
      d: `M${fmt(a.x)} ${fmt(a.y)}L${fmt(b.x)} ${fmt(b.y)}`, stroke: color, 'stroke-width': 1,
      'stroke-dasharray': '2 4', 'stroke-opacity': 0.8, fill: 'none', class: 'guide', 'data-slope': L.slope,
    }, g);
    if (L.label) {
      // The label at the right-hand end, pulled inside the plot.
      const end = a.x > b.x ? a : b;
      const tx = Math.min(end.x - 4, sx.p1 - 4);
      const ty = Math.min(bottom - 4, Math.max(top + 12, end.y + (L.slope > 0 ? 12 : -4)));
      el('text', {
        x: fmt(tx), y: fmt(ty), 'text-anchor': 'end', fill: COLORS.muted, 'font-size': 11, class: 'guide-label',
      }, g).textContent = L.label;
    }
  }

  /** Where the legend's items go: rows above the plot area, as wide as the plot. */
  legendLayout(W, m) {
    const items = this.layers.filter((L) => L.label && !L.nolegend && L.kind !== 'guide');
    const rowH = 18;
    const widthOf = (L) => 30 + L.label.length * 6.8;
    const place = [];
    let x = m.l;
    let row = 0;
    for (const L of items) {
      const w = widthOf(L);
      if (x > m.l && x + w > W - m.r) {
        row += 1;
        x = m.l;
      }
      place.push({ L, x, y: m.t + row * rowH + rowH / 2 });
      x += w + 12;
    }
    return { place, height: items.length ? (row + 1) * rowH + 4 : 0 };
  }

  drawLegend(svg, legend) {
    if (!legend.place.length) return;
    const g = el('g', { class: 'legend' }, svg);
    for (const { L, x, y } of legend.place) {
      const color = L.color || COLORS.after;
      if (L.kind === 'markers' || L.kind === 'stems') {
        el('circle', { cx: x + 11, cy: y, r: 4, fill: color }, g);
      } else if (L.kind === 'envelope') {
        el('rect', { x: x + 2, y: y - 6, width: 18, height: 12, fill: color, 'fill-opacity': L.opacity || 0.55, stroke: color, 'stroke-width': 1.5 }, g);
      } else {
        el('line', {
          x1: x + 2, x2: x + 20, y1: y, y2: y, stroke: color, 'stroke-width': 2.5,
          'stroke-dasharray': L.kind === 'hband' ? '5 4' : L.dash,
        }, g);
      }
      el('text', { x: x + 26, y: y + 4, fill: COLORS.text, class: 'legend-label' }, g).textContent = L.label;
    }
  }

  /**
   * The readout of the point nearest to x: {index, x, lines: [{label, y, lo, hi}]}, from
   * the labelled layers; null when there is none.
   */
  readoutAt(x) {
    const layers = this.layers.filter((L) => L.label && L.x && L.x.length && L.kind !== 'errorbars' && L.kind !== 'guide');
    if (!layers.length) return null;
    const base = layers.find((L) => L.kind !== 'hband') || layers[0];
    const i = nearestIndex(base.x, x, this.sx);
    if (i < 0) return null;
    const xv = base.x[i];
    const lines = [];
    for (const L of layers) {
      const j = L === base ? i : nearestIndex(L.x, xv, this.sx);
      if (j < 0 || !(this.sx.ok(L.x[j]))) continue;
      if (L.kind === 'hband') {
        const v = Array.isArray(L.value) ? L.value[j] : L.value;
        if (finite(v)) lines.push({ label: L.label, y: v, band: true });
      } else if (L.kind === 'envelope') {
        lines.push({ label: L.label, lo: L.lo[j], hi: L.hi[j] });
      } else if (L.y) {
        lines.push({ label: L.label, y: L.y[j], lo: L.lo ? L.lo[j] : undefined, hi: L.hi ? L.hi[j] : undefined });
      }
    }
    return { index: i, x: xv, lines };
  }

  /** The readout's text: "<x>" then "<layer>: <value>" per line. */
  readoutText(r) {
    const o = this.opts;
    const ro = o.readout || {};
    const xText = ro.x ? ro.x(r.x) : `${o.xlabel || 'x'} = ${readoutNumber(r.x)}`;
    const unit = ro.yunit ? ` ${ro.yunit}` : '';
    const lines = r.lines.map((l) => {
      let v;
      if (l.band) v = `\u00b1${readoutNumber(l.y)}`;
      else if (l.y === undefined) v = `${readoutNumber(l.lo)} to ${readoutNumber(l.hi)}${unit}`;
      else {
        v = `${readoutNumber(l.y)}${unit}`;
        if (finite(l.lo) && finite(l.hi)) v += ` (interval ${readoutNumber(l.lo)} to ${readoutNumber(l.hi)})`;
      }
      return `${l.label}: ${v}`;
    });
    return [xText, ...lines];
  }

  /** Hover (and arrow keys on the focused plot) show the readout of the nearest point. */
  attachReadout(svg, W, H, m) {
    const box = this.container;
    let tip = box.querySelector('.readout');
    if (!tip) {
      tip = document.createElement('div');
      tip.className = 'readout';
      tip.setAttribute('aria-live', 'polite');
      tip.hidden = true;
      box.appendChild(tip);
    }
    tip.hidden = true;
    const cursor = el('g', { class: 'cursor', 'pointer-events': 'none' }, svg);
    let current = -1;
    const showAt = (x) => {
      const r = this.readoutAt(x);
      cursor.textContent = '';
      if (!r) {
        tip.hidden = true;
        return;
      }
      current = r.index;
      const px = this.sx.map(r.x);
      el('line', { x1: fmt(px), x2: fmt(px), y1: m.t, y2: H - m.b, stroke: COLORS.axis, 'stroke-width': 1, 'stroke-dasharray': '3 3' }, cursor);
      for (const l of r.lines) {
        if (l.band || !finite(l.y) || !this.sy.ok(l.y)) continue;
        el('circle', { cx: fmt(px), cy: fmt(this.sy.map(l.y)), r: 4.5, fill: 'none', stroke: COLORS.text, 'stroke-width': 1.5 }, cursor);
      }
      tip.textContent = '';
      for (const line of this.readoutText(r)) {
        const d = document.createElement('div');
        d.textContent = line;
        tip.appendChild(d);
      }
      tip.dataset.index = String(r.index);
      tip.dataset.x = String(r.x);
      tip.hidden = false;
      // Beside the cursor, on whichever side has room.
      const scale = svg.getBoundingClientRect().width / W || 1;
      const left = px * scale;
      const w = tip.offsetWidth;
      tip.style.left = `${Math.max(0, left + 12 + w > box.clientWidth ? left - 12 - w : left + 12)}px`;
      tip.style.top = `${m.t * scale + 4}px`;
    };
    const hide = () => {
      cursor.textContent = '';
      tip.hidden = true;
      this.hoverX = null;
    };
    this.showReadout = showAt;
    svg.addEventListener('pointermove', (ev) => {
      const r = svg.getBoundingClientRect();
      const px = ((ev.clientX - r.left) / r.width) * W;
      const py = ((ev.clientY - r.top) / r.height) * H;
      if (px < m.l || px > W - m.r || py < m.t || py > H - m.b) hide();
      else {
        this.hoverX = this.sx.invert(px);
        showAt(this.hoverX);
      }
    });
    svg.addEventListener('pointerleave', hide);
    svg.setAttribute('tabindex', '0');
    svg.setAttribute('aria-label', `${this.opts.ariaLabel || this.opts.name || 'plot'}: arrow keys read the values${this.zoomHint()}`);
    svg.addEventListener('keydown', (ev) => {
      const layer = this.layers.find((L) => L.label && L.x && L.x.length && L.kind !== 'errorbars' && L.kind !== 'hband');
      if (!layer) return;
      if (ev.key === 'Escape') return hide();
      const step = ev.key === 'ArrowRight' ? 1 : ev.key === 'ArrowLeft' ? -1 : 0;
      if (!step) return;
      ev.preventDefault();
      const n = layer.x.length;
      let i = current < 0 ? (step > 0 ? 0 : n - 1) : Math.min(n - 1, Math.max(0, current + step));
      while (i > 0 && i < n - 1 && !this.sx.ok(layer.x[i])) i += step;
      showAt(layer.x[i]);
    });
    svg.addEventListener('blur', hide);
  }

  /**
   * Drag to zoom the x-range, Shift+drag to pan a zoomed plot, double click to reset; with
   * opts.zoom {onZoom, onReset} the caller is told instead.
   */
  attachZoom(svg, W, H, m) {
    const own = !(this.opts.zoom && this.opts.zoom.onZoom);
    const zoom = own
      ? { onZoom: (a, b) => this.zoomTo([a, b]), onReset: () => this.zoomTo(null) }
      : this.opts.zoom;
    let start = null;
    let pan = false;
    let sel = null;
    const px = (ev) => {
      const r = svg.getBoundingClientRect();
      return Math.min(W - m.r, Math.max(m.l, ((ev.clientX - r.left) / r.width) * W));
    };
    svg.style.cursor = 'crosshair';
    svg.addEventListener('pointerdown', (ev) => {
      if (ev.button !== 0) return;
      start = px(ev);
      this.dragging = true;
      pan = own && ev.shiftKey && !!this.view;
      if (!pan) sel = el('rect', { x: start, y: m.t, width: 0, height: H - m.t - m.b, fill: COLORS.after, 'fill-opacity': 0.15, stroke: COLORS.after, class: 'zoom-selection' }, svg);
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
      const from = start;
      start = null;
      this.dragging = false;
      if (sel) sel.remove();
      sel = null;
      if (pan && Math.abs(from - p) > 1) {
        // The range moves with the pointer: the point grabbed stays under it.
        const shift = from - p;
        zoom.onZoom(this.sx.invert(m.l + shift), this.sx.invert(W - m.r + shift));
      } else if (!pan && b - a > 4) zoom.onZoom(this.sx.invert(a), this.sx.invert(b));
      else if (this.pendingRender) this.render();
    });
    svg.addEventListener('pointercancel', () => {
      start = null;
      this.dragging = false;
      if (sel) sel.remove();
      sel = null;
      if (this.pendingRender) this.render();
    });
    svg.addEventListener('dblclick', () => zoom.onReset());
    if (!own) return;
    // From the keyboard: + and - zoom about the middle (in the axis' own space), 0 resets.
    svg.addEventListener('keydown', (ev) => {
      const f = ev.key === '+' || ev.key === '=' ? 0.25 : ev.key === '-' ? -0.5 : null;
      if (ev.key === '0') {
        ev.preventDefault();
        zoom.onReset();
      } else if (f !== null) {
        ev.preventDefault();
        const a = m.l + (W - m.r - m.l) * f;
        const b = W - m.r - (W - m.r - m.l) * f;
        zoom.onZoom(this.sx.invert(a), this.sx.invert(b));
      }
    });
  }

  /** The figure as a standalone SVG document. */
  svgString() {
    if (!this.svg) return '';
    const copy = this.svg.cloneNode(true);
    copy.removeAttribute('class');
    copy.removeAttribute('style');
    copy.removeAttribute('tabindex');
    for (const c of copy.querySelectorAll('.cursor')) c.remove();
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
