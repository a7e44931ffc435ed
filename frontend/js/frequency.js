// The Analysis tab's "Recorded run" part: a stored run in frequency. Pick a run (the recent
// ones of GET /api/runs, or an id typed) and a channel: its power spectral density (GET
// /api/runs/{id}/psd, Welch on the server), log-log, with its rms. For a sine or chirp road,
// "Response" draws the measured H_A, H_RS or H_TD (GET /api/runs/{id}/response: a sine fit
// at the road frequency, or H1 = Pxy/Pxx with the coherence γ² over the chirp's band) over the
// model's Bode curve for the run's own controller, magnitude and phase (and γ² for a chirp),
// in the look of the Bode plot above; "collect sine points" keeps the point of each sine run
// drawn, so that several sine runs make a sweep. Every number is the server's; the page only
// draws. A refusal (422: the field and its range) is shown in one line, not as a page error.

import { api, ApiError } from "./api.js";
import { el, fmt } from "./dom.js";
import { AXIS_FONT, drawMarkers, GRID, TICKS, tick } from "./plots.js";
import { pngButton } from "./pngexport.js";

const RESPONSE_ROADS = new Set(["sine", "chirp"]);
const MEASURED = "#d62728";
const MODEL = "#1f77b4";
const RUNS_LISTED = 100;
const DYNAMIC_RANGE = 1e10; // the PSD plot spans at most 100 dB below its peak

const val = (u, v) => (v === null || v === undefined ? "–" : tick(v));
const logX = { time: false, distr: 3, log: 10 };

function axes(xLabel, yLabel, extra = {}) {
  return [
    { grid: GRID, ticks: TICKS, font: AXIS_FONT, label: xLabel, labelFont: AXIS_FONT, values: (u, s) => s.map((v) => (v === null ? "" : tick(v))) },
    { grid: GRID, ticks: TICKS, font: AXIS_FONT, size: 64, label: yLabel, labelFont: AXIS_FONT, values: (u, s) => s.map((v) => (v === null ? "" : tick(v))), ...extra },
  ];
}

/** A row with the chart's PNG button, and the chart's box below it (returned). */
function chartBox(parent, getPlot, title, name) {
  const chart = el("div", { class: "freq-chart" });
  parent.append(el("div", { class: "freq-head" }, pngButton(getPlot, title, name)), chart);
  return chart;
}

/** The log-log PSD of one channel, from GET /api/runs/{id}/psd. */
export function psdPlot(uPlot, container, doc) {
  container.replaceChildren();
  const f = [];
  const p = [];
  doc.f_hz.forEach((fi, i) => {
    if (fi > 0) { // a log axis has no 0 Hz; a PSD of exactly 0 has no log either
      f.push(fi);
      p.push(doc.psd[i] > 0 ? doc.psd[i] : null);
    }
  });
  const title = `PSD of ${doc.channel}, run ${doc.run} ${doc.name}: rms ${fmt(doc.rms)} ${doc.unit}`;
  let u = null;
  const box = chartBox(container, () => u, title, `psd-run-${doc.run}-${doc.channel}`);
  u = new uPlot({
    width: Math.max(300, container.clientWidth - 14),
    height: 260,
    title,
    // at most DYNAMIC_RANGE below the peak: a noise-free simulated channel's floor (1e-20)
    // would take the plot over
    scales: { x: logX, y: { distr: 3, log: 10, range: (u, min, max) => uPlot.rangeLog(Math.max(min, max / DYNAMIC_RANGE), max, 10, false) } },
    legend: { show: true, live: true },
    cursor: { drag: { x: true, y: false } },
    axes: axes("frequency [Hz]", `PSD [${doc.psd_unit}]`),
    series: [{ label: "f [Hz]", value: val },
      { label: `${doc.channel} [${doc.psd_unit}]`, stroke: MODEL, width: 1.5, points: { show: false }, value: val }],
  }, [f, p], box);
  container.dataset.series = "1";
  container.dataset.points = String(p.filter((v) => v !== null).length);
  container.dataset.run = String(doc.run);
  container.dataset.rms = String(doc.rms);
  return u;
}

/** Measured response over the model's curve: magnitude, phase, and γ² for a chirp. */
export function responsePlots(uPlot, container, doc, modesHz = []) {
  container.replaceChildren();
  const runs = doc.runs ?? [doc.run];
  const runLabel = runs.length > 1 ? `runs ${runs.join(", ")}` : `run ${runs[0]}`;
  const runFile = runs.length > 1 ? `runs-${runs.join("-")}` : `run-${runs[0]}`;
  const width = Math.max(300, container.clientWidth - 14);
  const chirp = doc.kind === "chirp";
  const curve = doc.model?.curve ?? null;
  const plots = [];
  const markers = modesHz.map((hz, i) => ({ t: hz, label: `mode ${i + 1}`, color: "#6b7280" }));
  const modelLabel = doc.model?.controller ? `model (${doc.model.controller})` : "model";
  const measuredLabel = chirp ? `measured H1, ${runLabel}` : `measured, ${runLabel} (sine fit)`;
  // one x grid for the curve and the measured frequencies (uPlot.join fills the gaps with null)
  const tables = [[doc.f_hz, doc.magnitude, doc.phase_deg]];
  if (curve) tables.unshift([curve.f_hz, curve.magnitude, curve.phase_deg]);
  const fAll = [...doc.f_hz, ...(curve ? [curve.f_hz[0], curve.f_hz[curve.f_hz.length - 1]] : [])];
  let [lo, hi] = [Math.min(...fAll), Math.max(...fAll)];
  if (!(hi > lo)) [lo, hi] = [lo / 3, hi * 3]; // one sine point and no model curve
  const x = { ...logX, auto: false, range: [lo, hi] }; // one x range for all the plots
  const measuredSeries = (label) => ({
    label, stroke: MEASURED, width: chirp ? 1.5 : 0, spanGaps: chirp,
    points: { show: true, size: chirp ? 4 : 9, fill: MEASURED, stroke: MEASURED }, value: val,
  });
  const modelSeries = { label: modelLabel, stroke: MODEL, width: 2, points: { show: false }, spanGaps: true, value: val };
  const make = (title, yLabel, column, yScale, extra) => {
    let u = null;
    const box = chartBox(container, () => u, title, `response-${runFile}-${doc.response}-${column === 1 ? "magnitude" : "phase"}`);
    const joined = uPlot.join(tables.map((t) => [t[0], t[column]]));
    u = new uPlot({
      width, height: 210, title,
      scales: { x, y: yScale },
      legend: { show: true, live: false },
      cursor: { drag: { x: false, y: false } },
      axes: axes(column === 2 && !chirp ? "frequency [Hz]" : undefined, yLabel, extra),
      series: [{ label: "f [Hz]", value: val }, ...(curve ? [modelSeries] : []), measuredSeries(measuredLabel)],
      hooks: { draw: [(p) => drawMarkers(p, markers, column === 1, true)] },
    }, joined, box);
    plots.push(u);
  };
  const which = doc.response;
  make(`|${which}| magnitude, ${runLabel}`, `|${which}| [${doc.unit}]`, 1, { distr: 3, log: 10 }, {});
  make(`${which} phase (wrapped to ±180°), ${runLabel}`, "phase [°]", 2, { auto: false, range: [-180, 180] }, { incrs: [45, 90, 180] });
  if (chirp) {
    let u = null;
    const title = `coherence γ² of ${doc.output} with ${doc.input}, run ${doc.run}`;
    const box = chartBox(container, () => u, title, `coherence-run-${doc.run}`);
    u = new uPlot({
      width, height: 160, title,
      scales: { x, y: { auto: false, range: [0, 1.05] } },
      legend: { show: true, live: false },
      cursor: { drag: { x: false, y: false } },
      axes: axes("frequency [Hz]", "γ² [1]", { incrs: [0.25, 0.5] }),
      series: [{ label: "f [Hz]", value: val }, { label: "γ²", stroke: "#2ca02c", width: 1.5, points: { show: true, size: 4 }, value: val }],
    }, [doc.f_hz, doc.coherence], box);
    plots.push(u);
  }
  container.dataset.series = String((curve ? 1 : 0) + 1);
  container.dataset.points = String(doc.f_hz.length);
  container.dataset.kind = doc.kind;
  container.dataset.run = runs.join(",");
  return plots;
}

export class FrequencyView {
  constructor(ui, uPlot, { modesHz = () => [] } = {}) {
    this.ui = ui;
    this.uPlot = uPlot;
    this.modesHz = modesHz;
    this.run = null; // the chosen run's record (GET /api/runs/{id})
    this.psd = null;
    this.response = null;
    this.points = new Map(); // run id -> its sine point's answer, while "collect" is on
    this.plots = [];
    this.seq = { choose: 0, psd: 0, response: 0 };
    this.choosing = Promise.resolve();
    ui.form.addEventListener("submit", (e) => {
      e.preventDefault();
      this.drawPsd();
    });
    ui.run.addEventListener("change", () => {
      ui.runId.value = "";
      this.choosing = this.choose(ui.run.value);
    });
    ui.runId.addEventListener("change", () => {
      this.choosing = this.choose(ui.runId.value.trim());
    });
    ui.refresh.addEventListener("click", () => this.listRuns());
    ui.responseGo.addEventListener("click", () => this.drawResponse());
    ui.keep.addEventListener("change", () => {
      if (!ui.keep.checked) this.points.clear();
    });
  }

  /** The tab was opened: list the runs (new ones may have come), redraw at the current width. */
  show() {
    this.redraw();
    return this.listRuns();
  }

  async listRuns() {
    try {
      const runs = await api.runs(RUNS_LISTED);
      const keep = this.ui.run.value;
      const options = runs.map((r) => el("option", { value: String(r.id), text: `${r.id} · ${r.name} · ${r.status}` }));
      this.ui.run.replaceChildren(el("option", { value: "", text: runs.length ? "choose a run…" : "no runs yet" }), ...options);
      if (keep && runs.some((r) => String(r.id) === keep)) this.ui.run.value = keep;
    } catch (err) {
      this.error(err);
    }
  }

  error(err) {
    let text = err instanceof ApiError ? String(err.detail) : err.message;
    const fields = err instanceof ApiError ? err.fieldErrors() : [];
    if (fields.length) text = fields.map((f) => f.msg).join("; ");
    this.ui.error.textContent = text;
    if (fields.some((f) => f.path === "segment_s")) this.ui.segment.setAttribute("aria-invalid", "true");
  }

  clearError() {
    this.ui.error.textContent = "";
    this.ui.segment.removeAttribute("aria-invalid");
  }

  /** A run picked or typed: its channels into the channel picker, Response enabled for a
   *  sine or chirp road. */
  async choose(idText) {
    const seq = ++this.seq.choose;
    this.clearError();
    this.run = null;
    this.ui.responseGo.disabled = true;
    this.ui.road.textContent = "";
    if (!/^\d+$/.test(idText ?? "")) {
      if (idText) this.ui.error.textContent = `run id: a whole number >= 1, got "${idText}"`;
      return;
    }
    try {
      const run = await api.run(Number(idText));
      if (seq !== this.seq.choose) return;
      this.run = run;
      const keep = this.ui.channel.value || "acc_s";
      const channels = run.columns.filter((c) => c !== "t");
      this.ui.channel.replaceChildren(...channels.map((c) => el("option", { value: c, text: c })));
      this.ui.channel.value = channels.includes(keep) ? keep : channels[0];
      const road = run.scenario?.road ?? {};
      const ok = RESPONSE_ROADS.has(road.kind);
      this.ui.responseGo.disabled = !ok;
      this.ui.road.textContent = road.kind === "sine" ? `sine road ${fmt(road.frequency_hz)} Hz`
        : road.kind === "chirp" ? `chirp road ${fmt(road.f0_hz)}–${fmt(road.f1_hz)} Hz` : `${road.kind ?? "no"} road: no response`;
      this.ui.info.textContent = `run ${run.id} ${run.name}: ${run.status}, ${run.n_samples} samples at ${fmt(run.rate_hz)} Hz`;
    } catch (err) {
      if (seq === this.seq.choose) this.error(err);
    }
  }

  /** The chosen run's id once its record is in (null: none chosen). */
  async chosenId() {
    await this.choosing;
    return this.run?.id ?? null;
  }

  async drawPsd() {
    const seq = ++this.seq.psd;
    const id = await this.chosenId();
    if (seq !== this.seq.psd) return;
    this.clearError();
    if (id === null) {
      this.ui.error.textContent = "choose a run first";
      return;
    }
    const q = { channel: this.ui.channel.value, detrend: this.ui.detrend.value, segment_s: this.ui.segment.value.trim() };
    try {
      const doc = await api.runPsd(id, q);
      if (seq !== this.seq.psd) return;
      this.psd = doc;
      const live = doc.live ? ` (live: the ${doc.n_samples} samples stored so far)` : "";
      this.ui.info.textContent = `PSD of ${doc.channel}: rms ${fmt(doc.rms)} ${doc.unit} over ${doc.n_samples} samples; ` +
        `${doc.n_segments} Hann segments of ${fmt(doc.segment_s)} s, 50 % overlap, ${doc.detrend} detrend, Δf = ${fmt(1 / doc.segment_s)} Hz${live}`;
      this.redraw();
    } catch (err) {
      if (seq === this.seq.psd) this.error(err);
    }
  }

  async drawResponse() {
    const seq = ++this.seq.response;
    const id = await this.chosenId();
    if (seq !== this.seq.response) return;
    this.clearError();
    if (id === null) return;
    const q = { response: this.ui.response.value, source: this.ui.source.value, segment_s: this.ui.segment.value.trim() };
    try {
      const doc = await api.runResponse(id, q);
      if (seq !== this.seq.response) return;
      this.response = this.collect(doc);
      const notes = doc.notes.length ? ` Note: ${doc.notes.join("; ")}.` : "";
      if (doc.kind === "sine") {
        const m = doc.model?.magnitude?.[0];
        const kept = this.response.runs ? ` ${this.response.runs.length} sine points collected.` : "";
        this.ui.info.textContent = `${doc.response} at ${fmt(doc.f_hz[0])} Hz: measured ${fmt(doc.magnitude[0])} ${doc.unit}, ` +
          `${fmt(doc.phase_deg[0])}°; model ${fmt(m)} ${doc.unit}, ${fmt(doc.model?.phase_deg?.[0])}°; ` +
          `fit residual ${fmt(100 * doc.residual.output, 3)} % (output), ${doc.window.periods} periods from ${fmt(doc.window.start_s)} s.${kept}${notes}`;
      } else {
        const good = doc.coherence.filter((g) => g > 0.9).length;
        this.ui.info.textContent = `${doc.response} over ${fmt(doc.band_hz[0])}–${fmt(doc.band_hz[1])} Hz: H1 in ${doc.n_segments} segments ` +
          `of ${fmt(doc.segment_s)} s; γ² > 0.9 at ${good} of ${doc.coherence.length} frequencies.${notes}`;
      }
      this.redraw();
    } catch (err) {
      if (seq === this.seq.response) this.error(err);
    }
  }

  /** The answer to draw: `doc` itself, or with "collect sine points" on and a sine run, the
   *  points of every sine run collected for the same response and source, in frequency
   *  order, over the latest run's model curve. */
  collect(doc) {
    if (!this.ui.keep.checked || doc.kind !== "sine") return doc;
    const first = this.points.values().next().value;
    if (first && (first.response !== doc.response || first.source !== doc.source)) this.points.clear();
    this.points.set(doc.run, doc);
    const kept = [...this.points.values()].sort((a, b) => a.f_hz[0] - b.f_hz[0]);
    return { ...doc, runs: kept.map((d) => d.run), f_hz: kept.map((d) => d.f_hz[0]),
      magnitude: kept.map((d) => d.magnitude[0]), phase_deg: kept.map((d) => d.phase_deg[0]) };
  }

  redraw() {
    if (this.ui.section.offsetParent === null || this.uPlot === null) {
      if (this.uPlot === null && (this.psd || this.response)) this.ui.error.textContent = "uPlot missing: run ./run once";
      return;
    }
    for (const p of this.plots) p.destroy();
    this.plots = [];
    if (this.psd) {
      this.ui.psdPlot.hidden = false;
      this.plots.push(psdPlot(this.uPlot, this.ui.psdPlot, this.psd));
    }
    if (this.response) {
      this.ui.responsePlot.hidden = false;
      this.plots.push(...responsePlots(this.uPlot, this.ui.responsePlot, this.response, this.modesHz()));
    }
  }
}
