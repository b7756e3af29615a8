// figures.js - the page's plots: one Figure (plot.js) per <figure class="fig"> element,
// created on first use, with its SVG and PNG export buttons wired.
//
// Contract: fig(id, opts) returns the same Figure for the same element id; options given
// on a later call are merged into the figure's (a new report may change a label); exported files are named driftlab-<figure>[-<tag>].svg|png, where
// the tag (the job shown, for the results) is set with setExportTag().
// Cost: constant per call; drawing is plot.js's.

import { Figure } from './plot.js';
import { $, $$, toast } from './dom.js';

const figures = {};
let exportTag = '';

/** The suffix of exported file names (e.g. the short id of the job shown), or ''. */
export function setExportTag(tag) {
  exportTag = tag || '';
}

/** The Figure of a <figure id=...> element (created on first use). */
export function fig(id, opts) {
  if (!figures[id]) {
    const box = document.getElementById(id);
    figures[id] = new Figure($('.fig-body', box), Object.assign({ name: box.dataset.name }, opts));
    for (const b of $$('[data-export]', box)) {
      b.addEventListener('click', async () => {
        const f = figures[id];
        const stem = `driftlab-${box.dataset.name}${exportTag ? '-' + exportTag : ''}`;
        try {
          if (b.dataset.export === 'svg') f.exportSVG(`${stem}.svg`);
          else await f.exportPNG(`${stem}.png`);
        } catch (e) {
          toast(`Export failed: ${e.message}`);
        }
      });
    }
  } else if (opts) {
    Object.assign(figures[id].opts, opts);
  }
  return figures[id];
}
