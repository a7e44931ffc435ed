// The y scales of a live panel and its off-scale markers.
//
// A scale is fixed (± the chosen half-range) or "auto": the range of the points drawn of the
// shown series (livedecimate.js niceRange: 5 % margin, widened to a 1-2-5 step), which while
// the view follows the newest sample only grows (the union with the range before), so the
// axis does not jitter as data comes; it starts afresh when the view or the choice changes.
//
// Off scale: on a fixed scale, where a shown series' drawn points leave the range, runs of
// consecutive points above (below) it are found after each decimation and drawn as a red
// bar along the top (bottom) edge of the plot with a ▲ (▼) at its middle; the panel's head
// says "off scale" with the series' labels. Every extreme survives the min/max decimation,
// so no excursion is missed.

import { DPR } from "./plots.js";

export const MAX_RUNS = 512;
const RED = "#dc2626";

/** Min and max of the first n points of the shown series drawn on scale `key`, into out. */
export function visibleExtent(panel, key, n, out) {
  let lo = Infinity;
  let hi = -Infinity;
  const series = panel.spec.series;
  for (let i = 0; i < series.length; i++) {
    if (!panel.show[i] || (series[i].scale ?? "y") !== key) continue;
    const y = panel.ys[i];
    for (let j = 0; j < n; j++) {
      const v = y[j];
      if (v < lo) lo = v;
      if (v > hi) hi = v;
    }
  }
  out[0] = lo === Infinity ? NaN : lo;
  out[1] = hi === -Infinity ? NaN : hi;
  return out;
}

/**
 * The runs of points of the shown series outside their scale's range [lo, hi] (ranges: a
 * map key -> [lo, hi]) into panel.off (Int32Array of (series, +1 above / −1 below, first
 * point, last point)); returns how many, at most MAX_RUNS.
 */
export function findOffScale(panel, n, ranges) {
  let count = 0;
  const off = panel.off;
  const series = panel.spec.series;
  for (let i = 0; i < series.length; i++) {
    if (!panel.show[i]) continue;
    const range = ranges[series[i].scale ?? "y"];
    const lo = range[0];
    const hi = range[1];
    const y = panel.ys[i];
    let dir = 0;
    let start = 0;
    for (let j = 0; j <= n; j++) {
      const v = j < n ? y[j] : NaN;
      const d = v > hi ? 1 : v < lo ? -1 : 0;
      if (d !== dir) {
        if (dir !== 0 && count < MAX_RUNS) {
          off[4 * count] = i;
          off[4 * count + 1] = dir;
          off[4 * count + 2] = start;
          off[4 * count + 3] = j - 1;
          count += 1;
        }
        dir = d;
        start = j;
      }
    }
  }
  return count;
}

/** Draw the off-scale runs of the panel (a uPlot draw hook). */
export function drawOffScale(u, panel) {
  const count = panel.offCount;
  if (count === 0) return;
  const { ctx } = u;
  const { left, top, width, height } = u.bbox;
  const dpr = DPR();
  const x = panel.data[0];
  const size = 5 * dpr;
  ctx.save();
  ctx.fillStyle = RED;
  for (let r = 0; r < count; r++) {
    const dir = panel.off[4 * r + 1];
    const a = u.valToPos(x[panel.off[4 * r + 2]], "x", true);
    const b = u.valToPos(x[panel.off[4 * r + 3]], "x", true);
    const x0 = Math.max(left, Math.min(a, b) - dpr);
    const x1 = Math.min(left + width, Math.max(a, b) + dpr);
    const edge = dir > 0 ? top : top + height;
    ctx.fillRect(x0, dir > 0 ? edge : edge - 2 * dpr, Math.max(x1 - x0, dpr), 2 * dpr);
    const mid = (x0 + x1) / 2;
    ctx.beginPath();
    if (dir > 0) {
      ctx.moveTo(mid, edge + 1 * dpr);
      ctx.lineTo(mid - size, edge + 1 * dpr + 1.6 * size);
      ctx.lineTo(mid + size, edge + 1 * dpr + 1.6 * size);
    } else {
      ctx.moveTo(mid, edge - 1 * dpr);
      ctx.lineTo(mid - size, edge - 1 * dpr - 1.6 * size);
      ctx.lineTo(mid + size, edge - 1 * dpr - 1.6 * size);
    }
    ctx.closePath();
    ctx.fill();
  }
  ctx.restore();
}

/** The head text for the runs found: "off scale: label ▲, label ▼", or "". */
export function offScaleText(panel) {
  if (panel.offCount === 0) return ""; // the common case: nothing allocated
  const seen = new Set();
  const parts = [];
  for (let r = 0; r < panel.offCount; r++) {
    const i = panel.off[4 * r];
    const key = `${i}:${panel.off[4 * r + 1]}`;
    if (seen.has(key)) continue;
    seen.add(key);
    parts.push(`${panel.spec.series[i].label} ${panel.off[4 * r + 1] > 0 ? "▲" : "▼"}`);
  }
  return parts.length ? `off scale: ${parts.join(", ")}` : "";
}
