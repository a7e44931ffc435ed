// The road preview: the edited scenario's road zr(t), and the reference or commanded
// voltage of a position, force or open-loop test, in a small uPlot under the editor before
// Start. The server computes it (POST /api/preview: the scenario's own shapes on the tick
// grid, min/max per bucket down to at most 2000 points, docs/api.md §Scenarios); the page
// only draws. A request goes ~300 ms after the last edit; an answer older than the newest
// request is dropped; a busy (503) or unreachable server is asked again a little later
// (1 s, 3 s). A refused scenario (422) shows the server's message here and next to
// the field it names (onRefused), and the plot is kept, marked stale, until the next good
// answer.
//
// Hooks (docs/dashboard.md): data-testid="preview-plot" with data-state (loading, ok,
// refused, error), data-series (series drawn), data-points (points per series) and
// data-draws (plots drawn so far).

import { ApiError, call } from "./api.js";
import { el } from "./dom.js";
import { pngButton } from "./pngexport.js";
import { AXIS_FONT, GRID, TICKS, tick } from "./plots.js";

export const DEBOUNCE_MS = 300;
const RETRY_BUSY_MS = 1000;
const RETRY_AWAY_MS = 3000;
const STYLE = {
  zr: { label: "road zr", color: "#8d6e63", width: 1.5 },
  zsusp_ref: { label: "zsusp ref", color: "#111827", width: 1.2, dash: [5, 3] },
  f_ref: { label: "force ref", color: "#d62728", width: 1.2 },
  v_ref: { label: "coil voltage", color: "#0891b2", width: 1.2 },
};
/** Axis label factor and unit: m is drawn in mm, as on the live plot. */
const DISPLAY = { m: [1000, "mm"], N: [1, "N"], V: [1, "V"] };

export class RoadPreview {
  /**
   * @param box the element data-testid=preview-plot (the plot is built inside it)
   * @param status an element for the state line
   * @param uPlot the uPlot constructor, or null when it is missing
   */
  constructor(box, status, uPlot, { onRefused = () => {}, onAccepted = () => {} } = {}) {
    this.box = box;
    this.onRefused = onRefused; // (entries [{path, msg}]) => void: mark the fields
    this.onAccepted = onAccepted; // () => void: the scenario is valid again
    this.status = status;
    this.uPlot = uPlot;
    this.plot = null;
    this.timer = null;
    this.seq = 0;
    this.pending = null;
    this.draws = 0;
    this.plotBox = el("div", { class: "preview-plot" });
    const head = el("div", { class: "preview-head" }, el("span", { class: "preview-title", text: "Preview (from the server)" }),
      pngButton(() => this.plot, () => `preview: ${this.title ?? ""}`, "road-preview"));
    box.replaceChildren(head, this.plotBox, status); // the state line inside: it stays with the plot
    box.setAttribute("role", "figure");
    box.setAttribute("aria-label", "road preview of the edited scenario");
    box.dataset.state = "loading";
    box.dataset.series = "0";
    box.dataset.points = "0";
    box.dataset.draws = "0";
    this.resize = new ResizeObserver(() => this.fit());
    this.resize.observe(box);
    if (uPlot === null) this.plotBox.append(el("p", { class: "plot-missing", text: "uPlot missing: run ./run once" }));
  }

  /** Preview `scenario` (an object of docs/physics.md §15) after the debounce. */
  schedule(scenario) {
    this.pending = structuredClone(scenario);
    this.title = scenario.name ?? "test";
    clearTimeout(this.timer);
    this.box.dataset.state = "loading";
    this.status.textContent = "updating…";
    this.timer = setTimeout(() => this.fetch(), DEBOUNCE_MS);
  }

  async fetch() {
    const seq = ++this.seq;
    const scenario = this.pending;
    try {
      const doc = await call("POST", "api/preview", { scenario });
      if (seq !== this.seq) return;
      this.onAccepted();
      this.draw(doc);
    } catch (err) {
      if (seq !== this.seq) return;
      if (!(err instanceof ApiError) || err.status === 503) { // busy, or away: again later
        this.status.textContent = err instanceof ApiError ? "the server is busy; trying again…" : "the server does not answer; trying again…";
        this.timer = setTimeout(() => this.fetch(), err instanceof ApiError ? RETRY_BUSY_MS : RETRY_AWAY_MS);
        return;
      }
      const refused = err instanceof ApiError && err.status === 422;
      if (refused) this.onRefused(err.fieldErrors());
      const text = refused ? err.fieldErrors().map((f) => f.msg).join("; ") : String(err.detail);
      this.box.dataset.state = refused ? "refused" : "error";
      this.box.classList.add("stale");
      this.status.textContent = refused ? `No preview: the server refuses this scenario: ${text}` : `No preview: ${text}`;
      this.status.classList.add("error");
    }
  }

  fit() {
    if (!this.plot) return;
    const w = this.plotBox.clientWidth;
    if (w > 0 && Math.abs(w - this.plot.width) > 2) this.plot.setSize({ width: w, height: this.plot.height });
  }

  draw(doc) {
    this.box.classList.remove("stale");
    this.status.classList.remove("error");
    const n = doc.t_s.length;
    const what = doc.decimated ? `${doc.ticks} ticks, min/max of ${n / 2} buckets` : `${doc.ticks} ticks`;
    this.status.textContent = `${doc.duration_s} s at ${doc.rate_hz} Hz: ${what}`;
    this.box.dataset.state = "ok";
    this.box.dataset.series = String(doc.series.length);
    this.box.dataset.points = String(n);
    if (this.uPlot === null) return;
    const units = [...new Set(doc.series.map((s) => s.unit))];
    const scaleOf = (unit) => (unit === units[0] ? "y" : "y2");
    const axis = (unit, side) => {
      const [factor, shown] = DISPLAY[unit] ?? [1, unit];
      return {
        scale: scaleOf(unit), side, grid: side === 3 ? GRID : { show: false }, ticks: TICKS, font: AXIS_FONT, size: 46,
        label: `${shown}`, labelFont: AXIS_FONT, labelSize: 14, values: (u, vals) => vals.map((v) => tick(v * factor)),
      };
    };
    const opts = {
      width: Math.max(200, this.plotBox.clientWidth),
      height: 130,
      scales: { x: { time: false }, y: { range: withZero }, y2: { range: withZero } },
      legend: { show: true, live: false },
      cursor: { drag: { x: false, y: false }, points: { show: false } },
      axes: [
        { grid: GRID, ticks: TICKS, font: AXIS_FONT, size: 28, values: (u, vals) => vals.map((v) => `${tick(v)} s`) },
        axis(units[0], 3),
        ...(units.length > 1 ? [axis(units[1], 1)] : []),
      ],
      series: [{ label: "t [s]" }, ...doc.series.map((s) => {
        const st = STYLE[s.name] ?? { label: s.name, color: "#1f77b4", width: 1 };
        return { label: st.label, stroke: st.color, width: st.width, dash: st.dash, scale: scaleOf(s.unit), points: { show: false } };
      })],
    };
    const data = [doc.t_s, ...doc.series.map((s) => s.values)];
    this.plot?.destroy();
    this.plotBox.replaceChildren();
    this.plot = new this.uPlot(opts, data, this.plotBox);
    this.draws += 1;
    this.box.dataset.draws = String(this.draws);
  }
}

/** A y range that holds the data and 0, with a margin (a flat 0 still gets a range). */
function withZero(u, min, max) {
  const lo = Math.min(0, min ?? 0);
  const hi = Math.max(0, max ?? 0);
  const pad = hi > lo ? 0.08 * (hi - lo) : 1e-3;
  return [lo - pad, hi + pad];
}
