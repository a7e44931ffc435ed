// The time span the live view draws: following the newest sample (the default), or fixed by
// the operator (drag-zoom, wheel, a window change while paused). Pure state, in seconds of
// the run (t = index / rate_hz); live.js asks it for the span to draw.
//
// Following with a window of w seconds: [x0, x0 + w] with x0 = max(t_first, t_last − w),
// so the newest sample is at the right edge once the run is longer than w (before that the
// axis spans [t_first, t_first + w] and fills). Following the whole run: [t_first,
// max(t_last, t_first + 1 s)]. Paused: the span it was given, kept while data comes.

export const MIN_SPAN_S = 0.005;

export class LiveWindow {
  /** @param spanS the window in seconds; Infinity: the whole run */
  constructor(spanS) {
    this.span = spanS;
    this.following = true;
    this.x0 = 0;
    this.x1 = Number.isFinite(spanS) ? spanS : 1;
  }

  /** [x0, x1] to draw, the kept samples spanning t_first … t_last (seconds). */
  range(tFirst, tLast) {
    if (!this.following) return [this.x0, this.x1];
    if (!Number.isFinite(this.span)) return [tFirst, Math.max(tLast, tFirst + 1)];
    const x0 = Math.max(tFirst, tLast - this.span);
    return [x0, x0 + this.span];
  }

  /** A new window: following again, at that width. */
  setSpan(spanS) {
    this.span = spanS;
    this.following = true;
  }

  follow() {
    this.following = true;
  }

  /** Stop following; draw [a, b] (at least MIN_SPAN_S wide). */
  zoom(a, b) {
    let lo = Math.min(a, b);
    let hi = Math.max(a, b);
    if (hi - lo < MIN_SPAN_S) {
      const mid = (lo + hi) / 2;
      lo = mid - MIN_SPAN_S / 2;
      hi = mid + MIN_SPAN_S / 2;
    }
    this.following = false;
    this.x0 = lo;
    this.x1 = hi;
  }

  /**
   * Move the span by `fraction` of its width (negative: back in time), from the span drawn
   * now, kept inside [t_first, t_last] where the span is narrower than that. Stops following.
   */
  pan(fraction, tFirst, tLast) {
    const [a, b] = this.range(tFirst, tLast);
    const w = b - a;
    let lo = a + fraction * w;
    const hiEdge = Math.max(tLast, tFirst + w);
    if (lo + w > hiEdge) lo = hiEdge - w;
    if (lo < tFirst) lo = tFirst;
    this.zoom(lo, lo + w);
  }

  /** Zoom by `factor` (< 1: in) around the time t, from the span drawn now. */
  zoomAt(t, factor, tFirst, tLast) {
    const [a, b] = this.range(tFirst, tLast);
    this.zoom(t - (t - a) * factor, t + (b - t) * factor);
  }
}
