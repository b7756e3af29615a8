// Checks of the dashboard computed inside the page (used by dashboard.test.mjs): layout
// overflow at a given width, text and focus-ring contrast from computed styles, and colour
// arithmetic for the plots.
//
// References: WCAG 2.2 (relative luminance and contrast ratio, success criteria 1.4.3 text
// contrast, 1.4.11 non-text contrast, 2.4.7/2.4.13 focus); CIE 1976 L*a*b* colour difference
// (Delta E*ab) for telling two plot colours apart.
// Contract: `installHelpers` is a function for context.addInitScript (it defines
// window.__dlChecks in every document); the other exports run through page.evaluate.
// Cost: linear in the number of elements of the page.

/** Defines window.__dlChecks: colour parsing, compositing, luminance and contrast. */
export function installHelpers() {
  const parse = (c) => {
    const m = /rgba?\(([^)]+)\)/.exec(c || '');
    if (!m) return null;
    const p = m[1].split(/[\s,/]+/).filter(Boolean).map(Number);
    return { r: p[0], g: p[1], b: p[2], a: p.length > 3 ? p[3] : 1 };
  };
  const over = (top, bottom) => {
    const a = top.a + bottom.a * (1 - top.a);
    if (a === 0) return { r: 0, g: 0, b: 0, a: 0 };
    const mix = (k) => (top[k] * top.a + bottom[k] * bottom.a * (1 - top.a)) / a;
    return { r: mix('r'), g: mix('g'), b: mix('b'), a };
  };
  const lum = (c) => {
    const f = (v) => {
      const s = v / 255;
      return s <= 0.04045 ? s / 12.92 : ((s + 0.055) / 1.055) ** 2.4;
    };
    return 0.2126 * f(c.r) + 0.7152 * f(c.g) + 0.0722 * f(c.b);
  };
  const ratio = (a, b) => {
    const [hi, lo] = [lum(a), lum(b)].sort((x, y) => y - x);
    return (hi + 0.05) / (lo + 0.05);
  };
  /** The opaque colour behind an element: its own and its ancestors' backgrounds over white. */
  const background = (e) => {
    const layers = [];
    for (let n = e; n && n.nodeType === 1; n = n.parentElement) {
      const c = parse(getComputedStyle(n).backgroundColor);
      if (c && c.a > 0) {
        layers.push(c);
        if (c.a >= 1) break;
      }
    }
    let out = { r: 255, g: 255, b: 255, a: 1 };
    for (let i = layers.length - 1; i >= 0; i--) out = over(layers[i], out);
    return out;
  };
  /** Whether an element or an ancestor is see-through (disabled controls are dimmed). */
  const dimmed = (e) => {
    for (let n = e; n && n.nodeType === 1; n = n.parentElement) {
      if (Number(getComputedStyle(n).opacity) < 1) return true;
    }
    return false;
  };
  const hex = (c) => `#${[c.r, c.g, c.b].map((v) => Math.round(v).toString(16).padStart(2, '0')).join('')}`;
  window.__dlChecks = { parse, over, lum, ratio, background, dimmed, hex };
}

/**
 * Elements that stick out of the window horizontally, at the current viewport: those whose
 * right edge passes the window's, unless an ancestor clips or scrolls them (a table in its
 * scrolling box). Also the document's scroll width.
 */
export async function overflow(page) {
  return page.evaluate(() => {
    const W = window.innerWidth;
    const out = [];
    const clipped = (e) => {
      for (let n = e.parentElement; n && n !== document.body; n = n.parentElement) {
        const ox = getComputedStyle(n).overflowX;
        if (ox === 'auto' || ox === 'scroll' || ox === 'hidden' || ox === 'clip') return true;
      }
      return false;
    };
    for (const e of document.body.querySelectorAll('*')) {
      if (e.closest('[hidden]') || e.closest('.visually-hidden') || e.closest('.skip')) continue;
      const r = e.getBoundingClientRect();
      if (r.width === 0 || r.height === 0) continue;
      if ((r.right > W + 0.5 || r.left < -0.5) && !clipped(e)) {
        out.push(`${e.tagName.toLowerCase()}${e.id ? '#' + e.id : ''}.${String(e.className && e.className.baseVal !== undefined ? e.className.baseVal : e.className).split(' ')[0]} ${Math.round(r.left)}..${Math.round(r.right)}`);
      }
    }
    return { innerWidth: W, scrollWidth: document.documentElement.scrollWidth, outside: out.slice(0, 12), count: out.length };
  });
}

/**
 * Every visible text of the page (HTML, not the plots) whose colour has less contrast with
 * its background than WCAG asks: 4.5:1, 3:1 for large text (24 px, or 18.66 px bold).
 * Dimmed (disabled) controls are exempt, as WCAG exempts inactive components.
 * Plot text (SVG fill on the white plot) is checked too, at 4.5:1.
 */
export async function lowContrast(page) {
  return page.evaluate(() => {
    const C = window.__dlChecks;
    const bad = [];
    let checked = 0;
    const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
    for (let n = walker.nextNode(); n; n = walker.nextNode()) {
      const e = n.parentElement;
      if (!e || !n.textContent.trim() || e.closest('[hidden]') || e.closest('.visually-hidden') || e.closest('.skip')) continue;
      const cs = getComputedStyle(e);
      if (cs.visibility === 'hidden' || cs.display === 'none' || C.dimmed(e)) continue;
      const r = e.getBoundingClientRect();
      if (r.width === 0 || r.height === 0) continue;
      let fg;
      let bg;
      if (e.closest('svg')) {
        fg = C.parse(getComputedStyle(e).fill) || C.parse(cs.color);
        bg = { r: 255, g: 255, b: 255, a: 1 };
      } else {
        bg = C.background(e);
        fg = C.over(C.parse(cs.color), bg);
      }
      const px = parseFloat(cs.fontSize);
      const large = px >= 24 || (px >= 18.66 && Number(cs.fontWeight) >= 700);
      const need = large ? 3 : 4.5;
      const ratio = C.ratio(fg, bg);
      checked += 1;
      if (ratio < need) bad.push({ text: n.textContent.trim().slice(0, 40), fg: C.hex(fg), bg: C.hex(bg), ratio: Number(ratio.toFixed(2)), need });
    }
    return { checked, bad };
  });
}

/** The focused element's focus indicator: its outline, and the outline's contrast with what
 * surrounds it (the parent's background, as the ring is drawn outside the element). */
export async function focusRing(page) {
  return page.evaluate(() => {
    const C = window.__dlChecks;
    const e = document.activeElement;
    if (!e || e === document.body) return null;
    // A visually hidden file input shows its focus on the drop box around it.
    const shown = e.id === 'file' ? document.querySelector('#drop') : e;
    const cs = getComputedStyle(shown);
    const ring = C.parse(cs.outlineColor);
    const bg = C.background(shown.parentElement || shown);
    return {
      key: e.id || e.getAttribute('href') || e.textContent.trim() || e.getAttribute('aria-label'),
      style: cs.outlineStyle,
      width: parseFloat(cs.outlineWidth),
      color: ring ? C.hex(ring) : cs.outlineColor,
      against: C.hex(bg),
      ratio: ring ? Number(C.ratio(C.over(ring, bg), bg).toFixed(2)) : 0,
    };
  });
}

/** sRGB (0-255) to CIE L*a*b* (D65). */
export function lab({ r, g, b }) {
  const lin = (v) => {
    const s = v / 255;
    return s <= 0.04045 ? s / 12.92 : ((s + 0.055) / 1.055) ** 2.4;
  };
  const [R, G, B] = [lin(r), lin(g), lin(b)];
  const X = (0.4124 * R + 0.3576 * G + 0.1805 * B) / 0.95047;
  const Y = 0.2126 * R + 0.7152 * G + 0.0722 * B;
  const Z = (0.0193 * R + 0.1192 * G + 0.9505 * B) / 1.08883;
  const f = (t) => (t > 216 / 24389 ? Math.cbrt(t) : (24389 / 27 * t + 16) / 116);
  return { L: 116 * f(Y) - 16, a: 500 * (f(X) - f(Y)), b: 200 * (f(Y) - f(Z)) };
}

/** CIE 1976 colour difference Delta E*ab of two sRGB colours. */
export function deltaE(c1, c2) {
  const p = lab(c1);
  const q = lab(c2);
  return Math.hypot(p.L - q.L, p.a - q.a, p.b - q.b);
}

/** A colour `#rrggbb` at `alpha` over another (both {r, g, b}). */
export function composite(hexColor, alpha, under) {
  const n = parseInt(hexColor.slice(1), 16);
  const top = { r: (n >> 16) & 255, g: (n >> 8) & 255, b: n & 255 };
  const mix = (k) => top[k] * alpha + under[k] * (1 - alpha);
  return { r: mix('r'), g: mix('g'), b: mix('b') };
}
