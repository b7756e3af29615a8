// dom.js - the page's DOM plumbing: element lookup and creation, the toast, and which view
// (section of index.html) is shown.
//
// Contract: h() builds elements from plain attributes (never from HTML strings, so report
// text can never inject markup); show(view) unhides exactly one <section id="view-...">
// and marks its navigation link with aria-current.
// Cost: h() is linear in its attributes and children.

export const $ = (sel, root = document) => root.querySelector(sel);
export const $$ = (sel, root = document) => Array.from(root.querySelectorAll(sel));

/** An element: attributes (class, text, on<event>, others verbatim) and children. */
export function h(tag, attrs, ...children) {
  const e = document.createElement(tag);
  if (attrs) {
    for (const [k, v] of Object.entries(attrs)) {
      if (v === undefined || v === null || v === false) continue;
      if (k === 'class') e.className = v;
      else if (k === 'text') e.textContent = v;
      else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
      else e.setAttribute(k, v === true ? '' : String(v));
    }
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    e.appendChild(typeof c === 'string' ? document.createTextNode(c) : c);
  }
  return e;
}

let toastTimer = 0;
/** A short message in the corner, read out by screen readers (role=status). */
export function toast(text) {
  const t = $('#toast');
  t.textContent = text;
  t.hidden = false;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => {
    t.hidden = true;
  }, 4000);
}

let current = 'upload';
/** Shows one view: upload, results, jobs or live. */
export function show(view) {
  current = view;
  for (const s of $$('.view')) s.hidden = s.id !== `view-${view}`;
  for (const a of $$('[data-nav]')) {
    if (a.dataset.nav === view) a.setAttribute('aria-current', 'page');
    else a.removeAttribute('aria-current');
  }
}

/** The view shown now. */
export const currentView = () => current;
