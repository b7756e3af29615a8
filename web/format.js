// format.js - reading values out of API answers and writing them for people.
//
// Contract: every function takes whatever the API answered (a number, a string, null, a
// missing field) and never throws; a value that is missing or not finite shows as an em dash,
// so a partial report never prints "undefined" or "NaN". Numbers use thin spaces (U+2009) as
// thousands separators, as in SI practice (BIPM SI Brochure, 9th ed., sec. 5.4.4).
// Cost: each call is proportional to the length of its text.

/** Reads a dotted path ("a.b.c") from an object; undefined when any step is missing. */
export function get(obj, path) {
  let v = obj;
  for (const k of path.split('.')) {
    if (v === null || v === undefined || typeof v !== 'object') return undefined;
    v = v[k];
  }
  return v;
}

export const isNum = (v) => typeof v === 'number' && Number.isFinite(v);
export const arr = (v) => (Array.isArray(v) ? v : []);
export const DASH = '\u2014';

/** A number for display: 4 significant digits, exponent form for extremes. */
export function fmtNum(v, digits = 4) {
  if (!isNum(v)) return DASH;
  if (v === 0) return '0';
  const a = Math.abs(v);
  if (a >= 1e6 || a < 1e-3) return v.toExponential(digits - 1).replace('e+', 'e');
  if (Number.isInteger(v) && a < 1e6) return String(v);
  return v.toPrecision(digits);
}

/** A large value whose differences matter (AIC, log-likelihood): fixed with one decimal. */
export function fmtFixed(v) {
  if (!isNum(v)) return DASH;
  if (Math.abs(v) >= 1e12) return v.toExponential(6);
  const [i, f] = v.toFixed(1).split('.');
  return `${i.replace(/\B(?=(\d{3})+(?!\d))/g, '\u2009')}.${f}`;
}

/** An integer with thin-space thousands separators. */
export function fmtInt(v) {
  if (!isNum(v)) return DASH;
  return Math.round(v).toString().replace(/\B(?=(\d{3})+(?!\d))/g, '\u2009');
}

export function fmtBytes(n) {
  if (!isNum(n)) return DASH;
  const u = ['B', 'KiB', 'MiB', 'GiB', 'TiB'];
  let i = 0;
  while (n >= 1024 && i < u.length - 1) {
    n /= 1024;
    i++;
  }
  return `${i ? n.toFixed(1) : n} ${u[i]}`;
}

export function fmtSeconds(s) {
  if (!isNum(s)) return DASH;
  if (s < 1) return `${(s * 1000).toFixed(0)} ms`;
  if (s < 120) return `${s.toFixed(s < 10 ? 2 : 1)} s`;
  return `${(s / 60).toFixed(1)} min`;
}

/** A duration with an SI prefix and 3 significant digits: 10 µs, 2.5 ms, 1.31 s. */
export function fmtDuration(s) {
  if (!isNum(s)) return DASH;
  const a = Math.abs(s);
  if (a === 0) return '0 s';
  if (a < 1e-3) return `${Number((s * 1e6).toPrecision(3))} \u00b5s`;
  if (a < 1) return `${Number((s * 1e3).toPrecision(3))} ms`;
  return `${Number(s.toPrecision(3))} s`;
}

export function fmtTime(iso) {
  if (!iso) return DASH;
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? iso : d.toLocaleString();
}

const SUB = '\u2080\u2081\u2082\u2083\u2084\u2085\u2086\u2087\u2088\u2089';
export const subscript = (i) => String(i).split('').map((d) => SUB[Number(d)]).join('');
export const shortId = (id) => (id ? String(id).slice(-8) : '');
