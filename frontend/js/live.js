// The live view: the followed run's channels at the full control rate in five uPlot panels
// (livepanels.js), drawn from the samples kept in the browser (liverecord.js: the whole
// run, up to 30 min), over the span livewindow.js gives (following the newest sample, or
// zoomed / scrolled back), decimated to about 2 points per pixel column (livedecimate.js).
// One redraw per animation frame, and only when something changed. Nothing here computes
// physics: channels are drawn as they come (only m -> mm on the labels).
//
// Operator: drag on a plot zooms x (every plot) and stops following; the wheel scrolls in
// time (Ctrl/⌘ + wheel zooms around the cursor); double-click or "Follow" follows again;
// "hold" freezes the picture while samples are still kept. A cursor synced across the plots
// with a readout (livecursor.js); per panel a scale choice, fixed or auto, off-scale markers
// (livescale.js), series shown or hidden by clicking their key (remembered in localStorage)
// and a PNG button. A page that joins mid-run backfills the run from its start
// (livebackfill.js).

import { el } from "./dom.js";
import { CursorReadout } from "./livecursor.js";
import { Backfill } from "./livebackfill.js";
import { decimate, niceRange } from "./livedecimate.js";
import { LIVE_PANELS, loadHidden, saveHidden, scaleLabel, seriesUnit } from "./livepanels.js";
import { LiveRecord } from "./liverecord.js";
import { findOffScale, MAX_RUNS, offScaleText, visibleExtent } from "./livescale.js";
import { BOTTOM_AXIS_PX, plotOptions, X_AXIS_PX } from "./liveplot.js";
import { bindToolbar, noteText } from "./livetoolbar.js";
import { LiveWindow } from "./livewindow.js";
import { tick } from "./plots.js";
import { pngButton } from "./pngexport.js";

export { LIVE_PANELS };

const HEAD_PX = 22;
const MIN_PLOT_PX = 56;
const WHEEL_PAN = 0.1; // of the span, per wheel notch (back: wheel up)
const WHEEL_ZOOM = 0.8;

export class LiveView {
  /**
   * @param root the element with data-testid live-plot; panels are built inside it
   * @param uPlot the uPlot constructor, or null when the vendor file is missing
   */
  constructor(root, uPlot, { windowS = 10 } = {}) {
    this.root = root;
    this.uPlot = uPlot;
    this.win = new LiveWindow(windowS);
    this.rate = null;
    this.runId = null;
    this.channels = LIVE_PANELS.flatMap((p) => p.series.map((s) => s.ch));
    this.record = new LiveRecord(this.channels);
    this.streamCols = this.channels.map(() => -1);
    this.frameCols = this.channels.map(() => null);
    this.backfill = new Backfill(this.record, () => this.runId, () => this.requestDraw());
    this.hidden = loadHidden();
    this.markers = [];
    this.limits = {};
    this.hold = false;
    this.dirty = false;
    this.forced = false;
    this.scheduled = false;
    this.draws = 0;
    this.panels = [];
    this.hover = null; // the panel under the mouse
    this.note = null;
    this.follow = null;
    this.drawFrame = () => this.draw();
    this.build();
  }

  build() {
    this.root.replaceChildren();
    if (this.uPlot === null) return; // the page says why
    LIVE_PANELS.forEach((spec) => this.root.append(this.buildPanel(spec)));
    this.readout = new CursorReadout(this.root);
    const last = this.panels.length - 1;
    this.panels.forEach((panel, i) => {
      const opts = plotOptions(panel, {
        first: i === 0, bottom: i === last, width: Math.max(200, panel.body.clientWidth),
        height: this.plotHeight(i === last), limits: this.limits, markers: () => this.markers,
        onCursor: (u) => this.onCursor(panel, u), onSelect: (u) => this.onSelect(panel, u),
        onDblclick: () => this.followNow(),
      });
      panel.u = new this.uPlot(opts, [new Float64Array(0),
        ...panel.spec.series.map(() => new Float32Array(0))], panel.body);
      this.bindPlot(panel);
    });
    this.updateReadoutRows();
    new ResizeObserver(() => this.resize()).observe(this.root);
    window.addEventListener("resize", () => this.resize());
  }

  buildPanel(spec) {
    const select = el("select", { "aria-label": `${spec.title}: scale`, class: "scale", "data-testid": "live-scale" });
    select.append(el("option", { value: "auto", text: "auto" }));
    spec.scales.forEach((s, i) => {
      const opt = el("option", { value: String(i), text: scaleLabel(spec, s, tick) });
      if (JSON.stringify(s) === JSON.stringify(spec.scale)) opt.selected = true;
      select.append(opt);
    });
    const panel = {
      spec, select, u: null, mode: spec.scales.findIndex((s) => JSON.stringify(s) === JSON.stringify(spec.scale)),
      show: spec.series.map((s) => !this.hidden.has(s.ch)),
      chans: spec.series.map((s) => this.channels.indexOf(s.ch)),
      ranges: {}, grown: {}, cap: 0, n: -1, x: null, ys: [], data: null,
      off: new Int32Array(4 * MAX_RUNS), offCount: 0, offText: "",
    };
    this.setFixed(panel);
    const keys = el("span", { class: "keys" });
    panel.keys = spec.series.map((s, i) => {
      const key = el("button", {
        type: "button", class: "key", "data-ch": s.ch, "aria-pressed": String(panel.show[i]),
        title: `show or hide ${s.label}`,
      }, el("i", { style: `background:${s.color}` }), s.label);
      key.addEventListener("click", () => this.toggleSeries(panel, i));
      keys.append(key);
      return key;
    });
    panel.offNote = el("span", { class: "off-scale", "data-testid": "off-scale", "aria-live": "polite" });
    const title = `${spec.title} [${spec.unit}]`;
    const head = el("div", { class: "panel-head" }, el("span", { class: "panel-title", text: title }), keys,
      panel.offNote, select, pngButton(() => panel.u, title, `live-${spec.key}`));
    panel.body = el("div", { class: "panel-plot" });
    panel.box = el("div", { class: "live-panel", "data-panel": spec.key }, head, panel.body);
    select.addEventListener("change", () => {
      panel.mode = select.value === "auto" ? "auto" : Number(select.value);
      if (panel.mode !== "auto") this.setFixed(panel);
      panel.grown = {};
      this.requestDraw(true);
    });
    this.panels.push(panel);
    return panel.box;
  }

  setFixed(panel) {
    const r = panel.spec.scales[panel.mode];
    if (Array.isArray(r)) {
      panel.ranges.y = [-r[0], r[0]];
      panel.ranges.amps = [-r[1], r[1]];
    } else {
      panel.ranges.y = [-r, r];
    }
  }

  bindPlot(panel) {
    const over = panel.u.over;
    over.addEventListener("mouseenter", () => { this.hover = panel; });
    over.addEventListener("mouseleave", () => {
      if (this.hover === panel) this.hover = null;
      this.readout.hide();
    });
    over.addEventListener("wheel", (e) => {
      if (this.rate === null || this.record.empty) return;
      e.preventDefault();
      const [tFirst, tLast] = this.span();
      // notches: a mouse wheel's click is 100 px (or 3 lines); a touchpad sends fractions
      const delta = e.deltaY || e.deltaX;
      const notches = Math.max(-5, Math.min(5, e.deltaMode === 1 ? delta / 3 : delta / 100));
      if (e.ctrlKey || e.metaKey) {
        const t = panel.u.posToVal(e.offsetX, "x");
        this.win.zoomAt(t, WHEEL_ZOOM ** -notches, tFirst, tLast);
      } else {
        this.win.pan(notches * WHEEL_PAN, tFirst, tLast);
      }
      this.viewChanged();
    }, { passive: false });
  }

  /** The kept samples' first and last time [s] (0, 0 before any). */
  span() {
    const r = this.record;
    if (r.empty || this.rate === null) return [0, 0];
    return [r.first / this.rate, (r.end - 1) / this.rate];
  }

  onSelect(panel, u) {
    if (panel !== this.hover || u.select.width < 4) return;
    const a = u.posToVal(u.select.left, "x");
    const b = u.posToVal(u.select.left + u.select.width, "x");
    for (const p of this.panels) p.u.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
    this.win.zoom(a, b);
    this.viewChanged();
  }

  onCursor(panel, u) {
    if (panel !== this.hover || this.rate === null) return;
    const left = u.cursor.left;
    if (left === undefined || left < 0 || this.record.empty) {
      this.readout.hide();
      return;
    }
    const t = u.posToVal(left, "x");
    const r = this.record;
    const index = Math.min(r.end - 1, Math.max(r.first, Math.round(t * this.rate)));
    const box = this.root.getBoundingClientRect();
    const over = u.over.getBoundingClientRect();
    this.readout.show(index, index / this.rate, over.left - box.left + left, over.top - box.top + u.cursor.top);
  }

  updateReadoutRows() {
    if (!this.readout) return;
    this.readout.setRows(this.panels.map((p) => ({
      title: p.spec.title,
      rows: p.spec.series.flatMap((s, i) => (p.show[i] && p.chans[i] >= 0 ? [{
        ch: s.ch, label: s.label, color: s.color, ...seriesUnit(p.spec, s),
        value: (index) => this.record.value(p.chans[i], index),
      }] : [])),
    })));
  }

  toggleSeries(panel, i) {
    panel.show[i] = !panel.show[i];
    const ch = panel.spec.series[i].ch;
    if (panel.show[i]) this.hidden.delete(ch);
    else this.hidden.add(ch);
    saveHidden(this.hidden);
    panel.keys[i].setAttribute("aria-pressed", String(panel.show[i]));
    panel.u?.setSeries(i + 1, { show: panel.show[i] });
    panel.grown = {};
    this.updateReadoutRows();
    this.requestDraw(true);
  }

  /** Hooks for the toolbar: the window select, hold, Follow and the note on kept samples. */
  bindToolbar(els) {
    this.note = els.note;
    this.follow = els.follow;
    bindToolbar(this, els);
    this.showFollowing();
  }

  showFollowing() {
    this.root.dataset.following = String(this.win.following);
    if (this.follow) this.follow.setAttribute("aria-pressed", String(this.win.following));
  }

  viewChanged() {
    for (const p of this.panels) p.grown = {};
    this.showFollowing();
    this.requestDraw(true);
  }

  followNow() {
    this.win.follow();
    this.viewChanged();
  }

  plotHeight(bottom) {
    const scroller = this.root.closest(".content");
    const top = this.root.getBoundingClientRect().top + (scroller ? scroller.scrollTop : 0);
    const n = LIVE_PANELS.length;
    const avail = window.innerHeight - Math.max(0, top) - 14;
    const each = Math.floor((avail - n * (HEAD_PX + 1) - (BOTTOM_AXIS_PX - X_AXIS_PX)) / n);
    const h = Math.max(MIN_PLOT_PX, Math.min(240, each));
    return bottom ? h + BOTTOM_AXIS_PX - X_AXIS_PX : h;
  }

  resize() {
    const last = this.panels.length - 1;
    this.panels.forEach((p, i) => {
      if (p.u === null || p.body.clientWidth === 0) return;
      const w = p.body.clientWidth;
      const h = this.plotHeight(i === last);
      if (w !== p.u.width || h !== p.u.height) {
        p.u.setSize({ width: w, height: h });
        this.requestDraw(true);
      }
    });
  }

  /** The rig's limits (GET /api/params), drawn as dashed lines. */
  setLimits(params) {
    for (const row of params?.limits ?? []) this.limits[row.name] = row.value;
    this.requestDraw(true);
  }

  /** A hello or run_started: the channels and rate of the run now live. */
  configure(msg) {
    if (!msg.run) return;
    const index = new Map(msg.channels.map((c, i) => [c, i]));
    this.streamCols = this.channels.map((ch) => index.get(ch) ?? -1);
    if (msg.run.id === this.runId && msg.rate_hz === this.rate) return; // a reconnect: keep all
    this.runId = msg.run.id;
    this.rate = msg.rate_hz;
    this.markers = [];
    this.record.reset();
    this.win.follow();
    this.root.dataset.run = String(this.runId);
    this.viewChanged();
  }

  /** A stored run (GET /api/runs/{id}) that ended: drawn whole, fetched from the server. */
  showRun(run) {
    if (run.id === this.runId) return;
    this.runId = run.id;
    this.rate = run.rate_hz;
    this.markers = [];
    this.record.reset();
    this.win.follow();
    this.root.dataset.run = String(this.runId);
    this.viewChanged();
    this.backfill.load(run.id);
  }

  /** The run drawn is no longer live (a hello without a run): fetch what the page missed. */
  catchUp() {
    if (this.runId !== null) this.backfill.load(this.runId, this.record.empty ? 0 : this.record.end);
  }

  setWindow(seconds) {
    this.win.setSpan(seconds);
    this.viewChanged();
  }

  /** Hold: the view stops where it is (following resumes when released, if it was on). */
  setHold(hold) {
    if (hold === this.hold) return;
    this.hold = hold;
    if (hold) {
      this.heldFollowing = this.win.following;
      const [x0, x1] = this.win.range(...this.span());
      this.win.zoom(x0, x1);
    } else if (this.heldFollowing) {
      this.win.follow();
    }
    this.viewChanged();
  }

  push(frame) {
    if (frame.runId !== this.runId || this.rate === null) return;
    for (let c = 0; c < this.channels.length; c++) {
      const i = this.streamCols[c];
      this.frameCols[c] = i < 0 ? null : frame.channels[i];
    }
    this.record.write(frame.firstIndex, frame.nSamples, this.frameCols);
    this.backfill.start(this.runId);
    this.requestDraw();
  }

  /** A gain change or the run's end, at its tick. */
  addMarker(index, label, color) {
    if (this.rate === null) return;
    if (this.markers.some((m) => m.index === index && m.label === label)) return;
    this.markers.push({ index, t: index / this.rate, label, color });
    this.requestDraw(true);
  }

  /** Ask for a redraw at the next animation frame; `forced`: also while held. */
  requestDraw(forced = false) {
    this.dirty = true;
    this.forced ||= forced;
    if (!this.scheduled && this.uPlot !== null) {
      this.scheduled = true;
      requestAnimationFrame(this.drawFrame);
    }
  }

  draw() {
    this.scheduled = false;
    if (!this.dirty || this.root.offsetParent === null) return; // hidden tab: draw when shown
    if (this.hold && !this.forced) {
      this.showKept(); // held: the picture stays, the samples are still kept
      return;
    }
    this.dirty = false;
    this.forced = false;
    const rec = this.record;
    const rate = this.rate ?? 1;
    const [tFirst, tLast] = this.span();
    const [x0, x1] = this.win.range(tFirst, tLast);
    const i0 = rec.empty ? 0 : Math.max(rec.first, Math.ceil(x0 * rate - 1e-6));
    const i1 = rec.empty ? 0 : Math.min(rec.end, Math.floor(x1 * rate + 1e-6) + 1);
    for (const p of this.panels) this.drawPanel(p, i0, i1, rate, x0, x1);
    this.draws += 1;
    const ds = this.root.dataset;
    ds.samples = String(Math.max(0, i1 - i0));
    ds.draws = String(this.draws);
    this.showKept();
    this.showFollowing();
  }

  showKept() {
    const ds = this.root.dataset;
    ds.kept = String(this.record.kept);
    ds.firstIndex = String(this.record.first);
    ds.missing = String(this.record.missing);
    this.updateNote();
  }

  drawPanel(p, i0, i1, rate, x0, x1) {
    const cols = Math.max(16, Math.round(p.u.bbox.width / (window.devicePixelRatio || 1)));
    if (p.cap < 2 * cols) {
      p.cap = 2 * cols;
      p.x = new Float64Array(p.cap);
      p.ys = p.spec.series.map(() => new Float32Array(p.cap));
      p.n = -1;
    }
    const n = decimate(this.record, p.chans, p.show, i0, i1, cols, rate, p.x, p.ys);
    if (n !== p.n) {
      p.n = n;
      p.data = [p.x.subarray(0, n), ...p.ys.map((y) => y.subarray(0, n))];
    }
    if (p.mode === "auto") this.autoRanges(p, n);
    p.offCount = p.mode === "auto" ? 0 : findOffScale(p, n, p.ranges);
    const text = offScaleText(p);
    if (text !== p.offText) {
      p.offText = text;
      p.offNote.textContent = text;
    }
    p.u.batch(() => {
      p.u.setData(p.data, false);
      p.u.setScale("x", { min: x0, max: x1 });
      p.u.setScale("y", { min: p.ranges.y[0], max: p.ranges.y[1] });
      if (p.ranges.amps) p.u.setScale("amps", { min: p.ranges.amps[0], max: p.ranges.amps[1] });
    });
    p.box.dataset.xMin = String(p.u.scales.x.min);
    p.box.dataset.xMax = String(p.u.scales.x.max);
    p.box.dataset.yMin = String(p.ranges.y[0]);
    p.box.dataset.yMax = String(p.ranges.y[1]);
  }

  autoRanges(p, n) {
    const ext = [NaN, NaN];
    const fixed = p.spec.scales[0];
    const keys = Array.isArray(fixed) ? [["y", fixed[0]], ["amps", fixed[1]]] : [["y", fixed]];
    for (const [key, smallest] of keys) {
      visibleExtent(p, key, n, ext);
      let r = niceRange(ext[0], ext[1], smallest / 20);
      const g = p.grown[key];
      if (r === null) r = g ?? p.ranges[key];
      else if (g && this.win.following) r = [Math.min(r[0], g[0]), Math.max(r[1], g[1])];
      p.grown[key] = r;
      p.ranges[key] = r;
    }
  }

  updateNote() {
    if (this.note === null || this.rate === null) return;
    const text = noteText(this.record, this.rate, this.hold);
    if (this.note.textContent !== text) this.note.textContent = text;
  }

  /** After the tab comes back into view: size and draw what came meanwhile. */
  shown() {
    this.resize();
    this.requestDraw(true);
  }
}
