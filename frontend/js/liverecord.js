// The samples of the run the live view follows, kept in the browser: up to `maxSamples` per
// channel (30 min at 1 kHz by default), the oldest dropped beyond that.
//
// Samples are stored by their tick index i (t = i / rate_hz) in fixed chunks of CHUNK
// samples: chunk k holds indices [k·CHUNK, (k+1)·CHUNK), one Float32Array per channel, in
// slot k mod nSlots of a ring of nSlots = ceil(maxSamples / CHUNK) + 1 slots. A chunk is
// allocated the first time its slot is used and recycled (filled with NaN) when a newer
// chunk needs the slot; nothing is allocated per frame. Memory: 4 bytes × channels ×
// nSlots × CHUNK, about 4 · 12 · 1.8 M ≈ 87 MB for the twelve drawn channels of a 30 min run
// at 1 kHz (plus 1/16 of that for the block summaries), allocated as the run grows.
//
// Each chunk also keeps, per channel and per BLOCK samples, the block's min and max and
// their offsets, updated as samples are written: the decimation (livedecimate.js) reads a
// long span through them instead of sample by sample.
//
// Because a sample's place is its index, merging is exact: a sample written twice is kept
// once. The kept samples are the indices [first, end). A frame after a gap in the stream
// leaves NaN "holes" [end, frame start) that a later write (the backfill) fills. Samples
// written below `first` (the backfill of a page opened mid-run, which arrives in index
// order from its start) are a "prefix" that joins the kept samples when it reaches `first`;
// until then `first` does not move. Samples older than end − maxSamples are refused.

export const CHUNK = 16384;
export const BLOCK = 64;
const BLOCKS = CHUNK / BLOCK;
export const MAX_SAMPLES = 1800000; // 30 min at 1 kHz

class Chunk {
  constructor(nChannels) {
    this.k = -1;
    this.ys = [];
    this.bmin = [];
    this.bmax = [];
    this.bminAt = [];
    this.bmaxAt = [];
    for (let c = 0; c < nChannels; c++) {
      this.ys.push(new Float32Array(CHUNK));
      this.bmin.push(new Float32Array(BLOCKS));
      this.bmax.push(new Float32Array(BLOCKS));
      this.bminAt.push(new Uint8Array(BLOCKS));
      this.bmaxAt.push(new Uint8Array(BLOCKS));
    }
  }

  /** Make this the chunk k: every value NaN (nothing written yet). */
  claim(k) {
    this.k = k;
    for (let c = 0; c < this.ys.length; c++) {
      this.ys[c].fill(NaN);
      this.bmin[c].fill(NaN);
      this.bmax[c].fill(NaN);
    }
  }

  /** Recompute the summaries of the blocks holding offsets [from, to) of channel c. */
  summarize(c, from, to) {
    const y = this.ys[c];
    for (let b = Math.floor(from / BLOCK); b * BLOCK < to; b++) {
      let lo = NaN;
      let hi = NaN;
      let loAt = 0;
      let hiAt = 0;
      const base = b * BLOCK;
      for (let j = 0; j < BLOCK; j++) {
        const v = y[base + j];
        if (v !== v) continue; // NaN: no value
        if (!(v >= lo)) { lo = v; loAt = j; }
        if (!(v <= hi)) { hi = v; hiAt = j; }
      }
      this.bmin[c][b] = lo;
      this.bmax[c][b] = hi;
      this.bminAt[c][b] = loAt;
      this.bmaxAt[c][b] = hiAt;
    }
  }
}

export class LiveRecord {
  /** @param channels the names of the channels kept, in the order of `write`'s columns */
  constructor(channels, { maxSamples = MAX_SAMPLES } = {}) {
    this.channels = channels;
    this.maxSamples = maxSamples;
    this.nSlots = Math.ceil(maxSamples / CHUNK) + 1;
    this.slots = new Array(this.nSlots).fill(null);
    this.reset();
  }

  /** Forget every sample (a new run). Allocated chunks stay for reuse. */
  reset() {
    this.first = 0;
    this.end = 0;
    this.empty = true;
    this.prefix = null; // {lo, hi}: samples written below first, not joined yet
    this.holes = []; // [lo, hi) ranges inside [first, end) without samples
    this.dropped = 0; // samples dropped as the oldest, beyond maxSamples
    for (const s of this.slots) if (s !== null) s.k = -1;
  }

  get kept() {
    return this.end - this.first;
  }

  /** Samples not received (yet): the holes inside [first, end), and before first those a
   * page that joined mid-run still has to fetch (see nextMissing). */
  get missing() {
    let n = 0;
    if (!this.empty) {
      const floor = Math.max(0, this.end - this.maxSamples);
      const have = this.prefix === null ? 0 : this.prefix.hi - this.prefix.lo;
      n += Math.max(0, this.first - floor - have);
    }
    for (const [lo, hi] of this.holes) n += hi - lo;
    return n;
  }

  /**
   * The first range [a, b) of samples the record lacks, or null: the samples before the
   * first received (a page that joined mid-run: from the start of the run, or from
   * end − maxSamples), else the first hole.
   */
  nextMissing() {
    if (this.empty) return null;
    const floor = Math.max(0, this.end - this.maxSamples);
    if (this.first > floor) return [this.prefix === null ? floor : this.prefix.hi, this.first];
    return this.holes.length > 0 ? [this.holes[0][0], this.holes[0][1]] : null;
  }

  /** The chunk holding index i, or null when it is not kept. */
  chunkOf(i) {
    const k = Math.floor(i / CHUNK);
    const s = this.slots[k % this.nSlots];
    return s !== null && s.k === k ? s : null;
  }

  /** The value of channel c at index i: NaN when not kept (outside [first, end)). */
  value(c, i) {
    if (this.empty || i < this.first || i >= this.end) return NaN;
    const s = this.chunkOf(i);
    return s === null ? NaN : s.ys[c][i - s.k * CHUNK];
  }

  /**
   * Samples index … index+n−1; cols[c] the values of channel c (an array-like, read from
   * `offset`), or null for a channel the source does not carry (NaN). Returns how many of
   * them were taken (the rest: older than the bound, or already kept).
   */
  write(index, n, cols, offset = 0) {
    if (n <= 0) return 0;
    const stop = index + n;
    if (this.empty) {
      this.first = index;
      this.end = index;
      this.empty = false;
    }
    let taken = 0;
    if (stop > this.end) {
      // new samples at the end: a gap before them is a hole; drop the oldest beyond the bound
      const from = Math.max(index, this.end);
      if (from > this.end) {
        if (from - this.end >= this.maxSamples) {
          this.reset();
          return this.write(index, n, cols, offset);
        }
        this.fillNaN(this.end, from);
        this.holes.push([this.end, from]);
      }
      this.end = stop;
      this.trim();
      const at = Math.max(from, this.end - this.maxSamples);
      this.put(at, stop - at, cols, offset + (at - index));
      taken += stop - at;
    }
    // samples inside [first, end): only where holes are
    for (const [lo, hi] of this.holes) {
      const a = Math.max(lo, index);
      const b = Math.min(hi, stop);
      if (a < b) {
        this.put(a, b - a, cols, offset + (a - index));
        taken += b - a;
      }
    }
    this.subtractHoles(index, Math.min(stop, this.end));
    // samples below first: the prefix
    const low = Math.max(index, this.end - this.maxSamples);
    const lowStop = Math.min(stop, this.first);
    if (low < lowStop) taken += this.writePrefix(low, lowStop, cols, offset + (low - index));
    return taken;
  }

  writePrefix(a, b, cols, offset) {
    const p = this.prefix;
    if (p !== null && a > p.hi) return 0; // not contiguous with the prefix: refused
    const from = p === null ? a : Math.max(a, p.hi);
    if (from >= b) return 0;
    this.put(from, b - from, cols, offset + (from - a));
    if (p === null) this.prefix = { lo: from, hi: b };
    else p.hi = b;
    if (this.prefix.hi >= this.first) {
      this.first = this.prefix.lo;
      this.prefix = null;
    }
    return b - from;
  }

  /** Drop the oldest samples beyond maxSamples (and the prefix and holes below them). */
  trim() {
    const lo = this.end - this.maxSamples;
    if (this.first < lo) {
      this.dropped += lo - this.first;
      this.first = lo;
    }
    if (this.prefix !== null && this.prefix.lo < lo) {
      this.prefix.lo = lo;
      if (this.prefix.hi <= lo) this.prefix = null;
    }
    this.subtractHoles(-Infinity, this.first);
  }

  subtractHoles(a, b) {
    if (this.holes.length === 0 || a >= b) return;
    const out = [];
    for (const [lo, hi] of this.holes) {
      if (hi <= a || lo >= b) out.push([lo, hi]);
      else {
        if (lo < a) out.push([lo, a]);
        if (hi > b) out.push([b, hi]);
      }
    }
    this.holes = out;
  }

  /** The chunk for index i, claimed (or allocated) when its slot holds an older one. */
  claimChunk(i) {
    const k = Math.floor(i / CHUNK);
    const slot = k % this.nSlots;
    let s = this.slots[slot];
    if (s === null) {
      s = new Chunk(this.channels.length);
      this.slots[slot] = s;
      s.claim(k);
    } else if (s.k !== k) {
      if (s.k > k) return null; // a newer chunk is there: i is beyond the bound
      s.claim(k);
    }
    return s;
  }

  fillNaN(a, b) {
    for (let i = a; i < b;) {
      const s = this.claimChunk(i);
      const stop = Math.min(b, (Math.floor(i / CHUNK) + 1) * CHUNK);
      if (s !== null) {
        const off = i - s.k * CHUNK;
        for (let c = 0; c < this.channels.length; c++) {
          s.ys[c].fill(NaN, off, off + stop - i);
          s.summarize(c, off, off + stop - i);
        }
      }
      i = stop;
    }
  }

  /** Write the values positionally, chunk by chunk, and update the block summaries. */
  put(a, n, cols, offset) {
    const b = a + n;
    for (let i = a; i < b;) {
      const s = this.claimChunk(i);
      const stop = Math.min(b, (Math.floor(i / CHUNK) + 1) * CHUNK);
      if (s !== null) {
        const off = i - s.k * CHUNK;
        const m = stop - i;
        const from = offset + (i - a);
        for (let c = 0; c < this.channels.length; c++) {
          const src = cols[c];
          const y = s.ys[c];
          if (src === null || src === undefined) y.fill(NaN, off, off + m);
          else if (typeof src.subarray === "function") y.set(src.subarray(from, from + m), off);
          else for (let j = 0; j < m; j++) y[off + j] = src[from + j];
          s.summarize(c, off, off + m);
        }
      }
      i = stop;
    }
  }
}
