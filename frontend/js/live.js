// The live view: a sliding window (10 s by default) of the stream's channels at the full
// control rate, in five uPlot panels with fixed y scales (a choice per panel, no autoscale
// jitter) and the x scale the window ending at the newest sample. Nothing here computes
// physics: channels are drawn as they come (only m -> mm on the axis labels).
//
// One preallocated ring buffer per drawn channel (Float32Array, window × rate samples) is
// filled by push(frame); a redraw is asked with requestAnimationFrame only when new samples
// came, and it unrolls the rings into preallocated display arrays that uPlot reads in place.

import { el } from "./dom.js";
import { AXIS_FONT, drawLimit, drawMarkers, GRID, TICKS, tick } from "./plots.js";

/**
 * The live panels. `display` multiplies values for the axis labels only (m -> mm); scale
 * options are half-ranges in the channel's own unit (± value), the default first marked by
 * `scale`; `limit` names the /api/params limit drawn as a dashed line.
 */
export const LIVE_PANELS = [
  {
    key: "road", title: "Road zr", unit: "mm", display: 1000,
    series: [{ ch: "zr", label: "road zr", color: "#8d6e63" }],
    scales: [0.005, 0.01, 0.025, 0.05, 0.1], scale: 0.025,
  },
  {
    key: "acc", title: "Body (sprung mass) acceleration", unit: "m/s²", display: 1,
    series: [
      { ch: "acc_s", label: "z̈s", color: "#1f77b4" },
      { ch: "acc_s_meas", label: "accelerometer", color: "#93c5fd", width: 1 },
    ],
    scales: [2, 5, 10, 20, 50], scale: 10,
  },
  {
    key: "defl", title: "Suspension and tire deflection", unit: "mm", display: 1000,
    series: [
      { ch: "zsusp", label: "suspension zsusp", color: "#2ca02c" },
      { ch: "zt", label: "tire zt", color: "#ff7f0e" },
      { ch: "zsusp_ref", label: "zsusp reference", color: "#111827", dash: [5, 4], width: 1 },
    ],
    scales: [0.005, 0.01, 0.025, 0.04, 0.1], scale: 0.025, limit: "suspension_travel_limit_m",
  },
  {
    key: "force", title: "Actuator force", unit: "N", display: 1,
    series: [
      { ch: "f_cmd", label: "commanded", color: "#6b7280", dash: [5, 4] },
      { ch: "f_act", label: "actual", color: "#d62728" },
      { ch: "f_meas", label: "measured (load cell)", color: "#9467bd", width: 1 },
    ],
    scales: [5, 10, 25, 50, 100, 400], scale: 50, limit: "force_limit_N",
  },
  {
    key: "coil", title: "Coil voltage and current", unit: "V | A", display: 1,
    series: [
      { ch: "v_coil", label: "voltage [V]", color: "#0891b2" },
      { ch: "i_coil", label: "current [A]", color: "#db2777", scale: "amps" },
    ],
    scales: [[5, 1.5], [15, 5], [30, 13]], scale: [15, 5], limit: "coil_voltage_limit_V",
  },
];

function scaleLabel(panel, s) {
  if (Array.isArray(s)) return `±${s[0]} V / ±${s[1]} A`;
  return `±${tick(s * panel.display)} ${panel.unit}`;
}

export class LiveView {
  /**
   * @param root the element with data-testid live-plot; panels are built inside it
   * @param uPlot the uPlot constructor, or null when the vendor file is missing
   */
  constructor(root, uPlot, { windowS = 10 } = {}) {
    this.root = root;
    this.uPlot = uPlot;
    this.windowS = windowS;
    this.rate = null;
    this.runId = null;
    this.channelIndex = new Map();
    this.cap = 0;
    this.head = 0;
    this.count = 0;
    this.lastIndex = -1;
    this.rings = [];
    this.ringX = null;
    this.dispX = null;
    this.disp = [];
    this.markers = [];
    this.limits = {};
    this.hold = false;
    this.dirty = false;
    this.scheduled = false;
    this.draws = 0;
    this.panels = [];
    this.channels = LIVE_PANELS.flatMap((p) => p.series.map((s) => s.ch));
    this.drawFrame = () => this.draw();
    this.build();
  }

  build() {
    this.root.replaceChildren();
    if (this.uPlot === null) return; // the page says why
    for (const spec of LIVE_PANELS) {
      const select = el("select", { "aria-label": `${spec.title}: fixed scale`, class: "scale" });
      spec.scales.forEach((s, i) => {
        const opt = el("option", { value: String(i), text: scaleLabel(spec, s) });
        if (JSON.stringify(s) === JSON.stringify(spec.scale)) opt.selected = true;
        select.append(opt);
      });
      const keys = el("span", { class: "keys" });
      for (const s of spec.series) {
        keys.append(el("span", { class: "key" }, el("i", { style: `background:${s.color}` }), s.label));
      }
      const head = el("div", { class: "panel-head" },
        el("span", { class: "panel-title", text: `${spec.title} [${spec.unit}]` }), keys, select);
      const body = el("div", { class: "panel-plot" });
      const box = el("div", { class: "live-panel", "data-panel": spec.key }, head, body);
      this.root.append(box);
      const panel = { spec, box, body, select, u: null, range: spec.scale };
      select.addEventListener("change", () => {
        panel.range = spec.scales[Number(select.value)];
        this.applyRange(panel);
      });
      this.panels.push(panel);
    }
    const last = this.panels.length - 1;
    this.panels.forEach((panel, i) => {
      panel.u = new this.uPlot(this.plotOptions(panel, i === 0, i === last), this.emptyData(panel), panel.body);
    });
    new ResizeObserver(() => this.resize()).observe(this.root);
    window.addEventListener("resize", () => this.resize());
  }

  plotOptions(panel, first, bottom) {
    const { spec } = panel;
    const aHalf = Array.isArray(panel.range) ? panel.range[1] : null;
    const scales = {
      x: { time: false, auto: false, range: (u, min, max) => (min === null ? [0, this.windowS] : [min, max]) },
      y: { auto: false, range: () => this.yRange(panel, 0) },
    };
    const axes = [
      {
        scale: "x", grid: GRID, ticks: TICKS, font: AXIS_FONT, size: bottom ? 30 : 6, gap: 3,
        values: bottom ? (u, splits) => splits.map(tick) : (u, splits) => splits.map(() => ""),
        label: bottom ? "t [s]" : undefined, labelSize: bottom ? 14 : 0, labelFont: AXIS_FONT,
      },
      {
        scale: "y", grid: GRID, ticks: TICKS, font: AXIS_FONT, size: 52, gap: 3, space: 16,
        values: (u, splits) => splits.map((v) => tick(v * spec.display)),
      },
    ];
    if (aHalf !== null) {
      scales.amps = { auto: false, range: () => this.yRange(panel, 1) };
      axes.push({
        scale: "amps", side: 1, grid: { show: false }, ticks: TICKS, font: AXIS_FONT, size: 44, gap: 3, space: 16,
        values: (u, splits) => splits.map(tick), stroke: "#db2777",
      });
    } else {
      axes.push({ scale: "y", side: 1, grid: { show: false }, ticks: { show: false }, size: 44, values: () => [] });
    }
    return {
      width: Math.max(200, panel.body.clientWidth),
      height: this.plotHeight(),
      legend: { show: false },
      cursor: { drag: { x: false, y: false, setScale: false }, points: { show: false } },
      padding: [8, 0, 0, 0],
      pxAlign: 1,
      scales,
      axes,
      series: [{}, ...spec.series.map((s) => ({
        label: s.label, stroke: s.color, width: s.width ?? 1.5, dash: s.dash, scale: s.scale ?? "y",
        points: { show: false },
      }))],
      hooks: {
        draw: [(u) => {
          drawLimit(u, this.limits[spec.limit], "y");
          drawMarkers(u, this.markers, first);
        }],
      },
    };
  }

  yRange(panel, which) {
    const r = Array.isArray(panel.range) ? panel.range[which] : panel.range;
    return [-r, r];
  }

  applyRange(panel) {
    if (panel.u === null) return;
    panel.u.batch(() => {
      panel.u.setScale("y", { min: this.yRange(panel, 0)[0], max: this.yRange(panel, 0)[1] });
      if (panel.u.scales.amps) panel.u.setScale("amps", { min: this.yRange(panel, 1)[0], max: this.yRange(panel, 1)[1] });
    });
  }

  emptyData(panel) {
    return [new Float64Array(0), ...panel.spec.series.map(() => new Float32Array(0))];
  }

  plotHeight() {
    const top = this.root.getBoundingClientRect().top;
    const avail = window.innerHeight - Math.max(0, top) - 12;
    return Math.max(80, Math.min(240, Math.floor(avail / LIVE_PANELS.length) - 24));
  }

  resize() {
    const h = this.plotHeight();
    for (const p of this.panels) {
      if (p.u === null || p.body.clientWidth === 0) continue;
      const w = p.body.clientWidth;
      if (w !== p.u.width || h !== p.u.height) p.u.setSize({ width: w, height: h });
    }
  }

  /** The rig's limits (GET /api/params), drawn as dashed lines. */
  setLimits(params) {
    for (const row of params?.limits ?? []) this.limits[row.name] = row.value;
    this.requestDraw();
  }

  /** A hello or run_started: the channels and rate of the run now live. */
  configure(msg) {
    if (!msg.run) return;
    const sameRun = msg.run.id === this.runId;
    this.channelIndex = new Map(msg.channels.map((c, i) => [c, i]));
    if (sameRun && msg.rate_hz === this.rate) return; // a reconnect mid-run: keep the window
    this.runId = msg.run.id;
    this.rate = msg.rate_hz;
    this.markers = [];
    this.allocate(Math.max(1, Math.round(this.windowS * this.rate)));
    this.root.dataset.run = String(this.runId);
    this.requestDraw();
  }

  allocate(cap, keep = false) {
    const old = keep && this.count > 0 ? this.unroll() : null;
    const oldCount = old ? Math.min(this.count, cap) : 0;
    this.cap = cap;
    this.ringX = new Float64Array(cap);
    this.dispX = new Float64Array(cap);
    this.rings = this.channels.map(() => new Float32Array(cap));
    this.disp = this.channels.map(() => new Float32Array(cap));
    this.head = 0;
    this.count = 0;
    if (old) {
      const from = old.n - oldCount;
      this.ringX.set(old.x.subarray(from, old.n), 0);
      this.rings.forEach((r, i) => r.set(old.ys[i].subarray(from, old.n), 0));
      this.count = oldCount;
      this.head = oldCount % cap;
    }
  }

  setWindow(seconds) {
    this.windowS = seconds;
    if (this.rate !== null) this.allocate(Math.max(1, Math.round(seconds * this.rate)), true);
    this.requestDraw();
  }

  setHold(hold) {
    this.hold = hold;
    if (!hold) this.requestDraw();
  }

  push(frame) {
    if (frame.runId !== this.runId || this.cap === 0) return;
    const n = frame.nSamples;
    const skip = Math.max(0, n - this.cap); // a frame longer than the window: keep its end
    const m = n - skip;
    const first = Math.min(m, this.cap - this.head);
    for (let c = 0; c < this.channels.length; c++) {
      const idx = this.channelIndex.get(this.channels[c]);
      const ring = this.rings[c];
      if (idx === undefined) {
        ring.fill(NaN, this.head, this.head + first);
        if (first < m) ring.fill(NaN, 0, m - first);
        continue;
      }
      const src = frame.channels[idx];
      ring.set(src.subarray(skip, skip + first), this.head);
      if (first < m) ring.set(src.subarray(skip + first, n), 0);
    }
    const rate = this.rate;
    let k = this.head;
    for (let j = skip; j < n; j++) {
      this.ringX[k] = (frame.firstIndex + j) / rate;
      k = k + 1 === this.cap ? 0 : k + 1;
    }
    this.head = k;
    this.count = Math.min(this.cap, this.count + m);
    this.lastIndex = frame.firstIndex + n - 1;
    this.requestDraw();
  }

  /** A gain change or the run's end, at its tick. */
  addMarker(index, label, color) {
    if (this.rate === null) return;
    if (this.markers.some((m) => m.index === index && m.label === label)) return;
    this.markers.push({ index, t: index / this.rate, label, color });
    this.requestDraw();
  }

  requestDraw() {
    this.dirty = true;
    if (!this.scheduled && this.uPlot !== null) {
      this.scheduled = true;
      requestAnimationFrame(this.drawFrame);
    }
  }

  /** The rings in time order, into the display arrays (no allocation once full). */
  unroll() {
    const n = this.count;
    if (this.cap === 0) return { n: 0, x: new Float64Array(0), ys: this.channels.map(() => new Float32Array(0)) };
    if (n < this.cap) {
      // not wrapped yet: the samples sit at 0..n-1 in order
      return { n, x: this.ringX.subarray(0, n), ys: this.rings.map((r) => r.subarray(0, n)) };
    }
    const h = this.head;
    const tail = this.cap - h;
    this.dispX.set(this.ringX.subarray(h), 0);
    this.dispX.set(this.ringX.subarray(0, h), tail);
    for (let c = 0; c < this.rings.length; c++) {
      this.disp[c].set(this.rings[c].subarray(h), 0);
      this.disp[c].set(this.rings[c].subarray(0, h), tail);
    }
    return { n, x: this.dispX, ys: this.disp };
  }

  draw() {
    this.scheduled = false;
    if (!this.dirty || this.hold || this.root.offsetParent === null) return; // hidden tab: draw when shown
    this.dirty = false;
    const { n, x, ys } = this.unroll();
    const tEnd = this.rate !== null && this.lastIndex >= 0 ? this.lastIndex / this.rate : 0;
    const xMin = Math.max(0, tEnd - this.windowS);
    const xMax = xMin + this.windowS;
    let c = 0;
    for (const p of this.panels) {
      const data = [x];
      for (let s = 0; s < p.spec.series.length; s++) data.push(ys[c++]);
      p.u.batch(() => {
        p.u.setData(data, false);
        p.u.setScale("x", { min: xMin, max: xMax });
      });
    }
    this.draws += 1;
    this.root.dataset.samples = String(n);
    this.root.dataset.draws = String(this.draws);
  }

  /** After the tab comes back into view: size and draw what came meanwhile. */
  shown() {
    this.resize();
    this.dirty = true;
    this.requestDraw();
  }
}
