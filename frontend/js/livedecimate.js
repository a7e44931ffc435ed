// Decimation of the kept samples (liverecord.js) for drawing: the samples [i0, i1) of some
// channels as at most 2 points per pixel column, so that a plot draws the same picture from
// far fewer points. Pure functions over preallocated output arrays: nothing is allocated.
//
// With at most 2·cols samples, the samples themselves: x_j = (i0 + j) / rate_hz.
// Otherwise min/max decimation: the span is cut into cols buckets,
//   bucket b = [i0 + ⌊b·N/cols⌋, i0 + ⌊(b+1)·N/cols⌋), N = i1 − i0,
// and each series gets its bucket's min and max (NaN ignored; NaN when the bucket has no
// value) as two points, in the order they occur, at x = the bucket's first and last
// sample's time. Every extreme of the data is drawn (a peak never disappears), and each
// point is within one pixel column of where it belongs. Buckets of more than 4 blocks are
// read through the record's block summaries where they cover whole blocks, so a long span
// costs about N / BLOCK reads per series, not N; shorter ones in one plain pass.

import { BLOCK, CHUNK } from "./liverecord.js";

const scratch = new Float64Array(4);

/**
 * Min and max of channel c over the indices [a, b) into out: [min, minIndex, max,
 * maxIndex]; NaN, −1 when none of them holds a value.
 */
export function minMax(rec, c, a, b, out = scratch) {
  let lo = Infinity; // NaN compares false: a sample or block without value is skipped
  let hi = -Infinity;
  let loAt = -1;
  let hiAt = -1;
  for (let i = a; i < b;) {
    const base = Math.floor(i / CHUNK) * CHUNK;
    const stop = Math.min(b, base + CHUNK);
    const s = rec.chunkOf(i);
    if (s !== null) {
      const y = s.ys[c];
      const from = i - base;
      const to = stop - base;
      // whole blocks inside [from, to): their summaries; the samples before and after them
      const b0 = Math.ceil(from / BLOCK);
      const b1 = Math.floor(to / BLOCK);
      const rawEnd = b0 < b1 ? b0 * BLOCK : to;
      for (let j = from; j < rawEnd; j++) {
        const v = y[j];
        if (v < lo) { lo = v; loAt = base + j; }
        if (v > hi) { hi = v; hiAt = base + j; }
      }
      if (b0 < b1) {
        const bmin = s.bmin[c];
        const bmax = s.bmax[c];
        for (let k = b0; k < b1; k++) {
          const l = bmin[k];
          if (l < lo) { lo = l; loAt = base + k * BLOCK + s.bminAt[c][k]; }
          const h = bmax[k];
          if (h > hi) { hi = h; hiAt = base + k * BLOCK + s.bmaxAt[c][k]; }
        }
        for (let j = b1 * BLOCK; j < to; j++) {
          const v = y[j];
          if (v < lo) { lo = v; loAt = base + j; }
          if (v > hi) { hi = v; hiAt = base + j; }
        }
      }
    }
    i = stop;
  }
  out[0] = loAt < 0 ? NaN : lo;
  out[1] = loAt;
  out[2] = hiAt < 0 ? NaN : hi;
  out[3] = hiAt;
  return out;
}

/** Channel c's samples [a, b) into y from position at (NaN where not kept). */
export function copyRaw(rec, c, a, b, y, at) {
  let i = a;
  while (i < b) {
    const k = Math.floor(i / CHUNK);
    const stop = Math.min(b, (k + 1) * CHUNK);
    const s = rec.chunkOf(i);
    const pos = at + (i - a);
    if (s === null) y.fill(NaN, pos, pos + stop - i);
    else y.set(s.ys[c].subarray(i - k * CHUNK, stop - k * CHUNK), pos);
    i = stop;
  }
}

/**
 * The points to draw for the samples [i0, i1) of the record's channels `chans` (indices into
 * rec.channels; a negative one, or one with show[s] false, is skipped and its y left as it
 * was), at most 2·cols of them: x (seconds) into x, channel chans[s] into ys[s]. Every
 * output array must hold 2·cols values. Returns the number of points.
 */
export function decimate(rec, chans, show, i0, i1, cols, rate, x, ys) {
  const n = Math.max(0, i1 - i0);
  if (n === 0) return 0;
  if (n <= 2 * cols) {
    for (let j = 0; j < n; j++) x[j] = (i0 + j) / rate;
    for (let s = 0; s < chans.length; s++) {
      if (chans[s] >= 0 && show[s]) copyRaw(rec, chans[s], i0, i1, ys[s], 0);
    }
    return n;
  }
  for (let bk = 0; bk < cols; bk++) {
    const a = i0 + Math.floor((bk * n) / cols);
    const b = i0 + Math.floor(((bk + 1) * n) / cols);
    x[2 * bk] = a / rate;
    x[2 * bk + 1] = (b - 1) / rate;
  }
  const small = n < 4 * BLOCK * cols; // buckets of a few blocks at most: one plain scan
  for (let s = 0; s < chans.length; s++) {
    const c = chans[s];
    if (c < 0 || !show[s]) continue;
    const y = ys[s];
    if (small) {
      scanBuckets(rec, c, i0, n, cols, y);
      continue;
    }
    for (let bk = 0; bk < cols; bk++) {
      const a = i0 + Math.floor((bk * n) / cols);
      const b = i0 + Math.floor(((bk + 1) * n) / cols);
      const m = minMax(rec, c, a, b);
      if (m[1] <= m[3]) {
        y[2 * bk] = m[0];
        y[2 * bk + 1] = m[2];
      } else {
        y[2 * bk] = m[2];
        y[2 * bk + 1] = m[0];
      }
    }
  }
  return 2 * cols;
}

/** The buckets' min/max points of channel c in one pass over its samples (short buckets). */
function scanBuckets(rec, c, i0, n, cols, y) {
  for (let bk = 0; bk < cols; bk++) {
    const a = i0 + Math.floor((bk * n) / cols);
    const b = i0 + Math.floor(((bk + 1) * n) / cols);
    let lo = Infinity; // NaN compares false: no value is skipped by the tests themselves
    let hi = -Infinity;
    let loAt = -1;
    let hiAt = -1;
    for (let i = a; i < b;) {
      const base = Math.floor(i / CHUNK) * CHUNK;
      const stop = Math.min(b, base + CHUNK);
      const chunk = rec.chunkOf(i);
      if (chunk !== null) {
        const arr = chunk.ys[c];
        for (let j = i - base, e = stop - base; j < e; j++) {
          const v = arr[j];
          if (v < lo) { lo = v; loAt = j + base; }
          if (v > hi) { hi = v; hiAt = j + base; }
        }
      }
      i = stop;
    }
    if (loAt < 0) {
      y[2 * bk] = NaN;
      y[2 * bk + 1] = NaN;
    } else if (loAt <= hiAt) {
      y[2 * bk] = lo;
      y[2 * bk + 1] = hi;
    } else {
      y[2 * bk] = hi;
      y[2 * bk + 1] = lo;
    }
  }
}

/** A 1-2-5 step near `raw` (> 0). */
export function niceStep(raw) {
  const p = 10 ** Math.floor(Math.log10(raw));
  const f = raw / p;
  return (f <= 1 ? 1 : f <= 2 ? 2 : f <= 5 ? 5 : 10) * p;
}

/**
 * The autoscale range of values lo … hi (NaN: none): 5 % margin on each side, then widened
 * to multiples of a 1-2-5 step of about a quarter of the span, so that small changes of the
 * data do not move it. `minHalf` is the smallest half-range (a flat trace gets ±minHalf
 * around its value). Returns [min, max], or null when there is no value.
 */
export function niceRange(lo, hi, minHalf) {
  if (!(lo <= hi)) return null;
  let a = lo;
  let b = hi;
  if (b - a < 2 * minHalf) {
    const mid = (a + b) / 2;
    a = mid - minHalf;
    b = mid + minHalf;
  }
  const margin = 0.05 * (b - a);
  a -= margin;
  b += margin;
  const step = niceStep((b - a) / 4);
  return [Math.floor(a / step) * step, Math.ceil(b / step) * step];
}
