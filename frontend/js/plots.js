// uPlot helpers shared by the plots, and the two plots of finished data: the run overlay
// (runs.js) and the Bode plot (analysis.js), each with a PNG button (pngexport.js); the live
// view is live.js. Nothing here computes physics: the plots draw what the server answered.

import { el } from "./dom.js";
import { pngButton } from "./pngexport.js";

export const DPR = () => window.devicePixelRatio || 1;
export const GRID = { stroke: "#e5e7eb", width: 1 };
export const TICKS = { stroke: "#d1d5db", width: 1, size: 4 };
export const AXIS_FONT = "11px system-ui, sans-serif";

/** A tick label: at most 6 significant digits, no trailing zeros. */
export function tick(v) {
  return v === null || v === undefined ? "" : String(Number(v.toPrecision(6)));
}

/** Vertical event lines (and their labels) on a plot whose x scale is seconds. */
export function drawMarkers(u, markers, labels, labelsAtBottom = false) {
  if (markers.length === 0) return;
  const { ctx } = u;
  const { left, top, width, height } = u.bbox;
  const { min, max } = u.scales.x;
  const dpr = DPR();
  ctx.save();
  ctx.beginPath();
  ctx.rect(left, top, width, height);
  ctx.clip();
  ctx.lineWidth = dpr;
  ctx.font = `${11 * dpr}px system-ui, sans-serif`;
  for (const m of markers) {
    if (m.t < min || m.t > max) continue;
    const x = Math.round(u.valToPos(m.t, "x", true)) + 0.5;
    ctx.strokeStyle = m.color;
    ctx.setLineDash([4 * dpr, 3 * dpr]);
    ctx.beginPath();
    ctx.moveTo(x, top);
    ctx.lineTo(x, top + height);
    ctx.stroke();
    if (labels) {
      ctx.fillStyle = m.color;
      ctx.fillText(m.label, x + 3 * dpr, labelsAtBottom ? top + height - 5 * dpr : top + 12 * dpr);
    }
  }
  ctx.restore();
}

export function drawLimit(u, limit, scaleKey = "y") {
  if (!limit) return;
  const { ctx } = u;
  const { left, width } = u.bbox;
  const dpr = DPR();
  ctx.save();
  ctx.strokeStyle = "rgba(220, 38, 38, 0.55)";
  ctx.lineWidth = dpr;
  ctx.setLineDash([2 * dpr, 4 * dpr]);
  for (const v of [limit, -limit]) {
    const sc = u.scales[scaleKey];
    if (v < sc.min || v > sc.max) continue;
    const y = Math.round(u.valToPos(v, scaleKey, true)) + 0.5;
    ctx.beginPath();
    ctx.moveTo(left, y);
    ctx.lineTo(left + width, y);
    ctx.stroke();
  }
  ctx.restore();
}

const RUN_COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2"];

/** Several runs' traces of one channel against t, on one plot (x grids joined). */
export function overlayPlot(uPlot, container, traces, channel, unit) {
  container.replaceChildren();
  const tables = traces.map((tr) => [tr.t, tr.y]);
  const data = uPlot.join(tables);
  const width = Math.max(300, container.clientWidth);
  const opts = {
    width,
    height: 300,
    scales: { x: { time: false } },
    cursor: { drag: { x: true, y: false } },
    axes: [
      { grid: GRID, ticks: TICKS, font: AXIS_FONT, label: "t [s]", labelFont: AXIS_FONT, values: (u, s) => s.map(tick) },
      { grid: GRID, ticks: TICKS, font: AXIS_FONT, size: 60, label: `${channel} [${unit}]`, labelFont: AXIS_FONT, values: (u, s) => s.map(tick) },
    ],
    series: [{ label: "t [s]", value: (u, v) => (v === null ? "–" : tick(v)) },
      ...traces.map((tr, i) => ({
        label: `run ${tr.id} ${tr.name}`, stroke: RUN_COLORS[i % RUN_COLORS.length], width: 1.5,
        spanGaps: true, points: { show: false }, value: (u, v) => (v === null ? "–" : tick(v)),
      }))],
  };
  const u = new uPlot(opts, data, container);
  container.prepend(el("div", { class: "png-row" },
    pngButton(() => u, `${channel} of runs ${traces.map((tr) => tr.id).join(", ")}`, `overlay-${channel}`)));
  container.dataset.series = String(traces.length);
  return u;
}

/**
 * Bode magnitude and phase of one transfer function, passive against active, from the
 * columns of GET /api/bode. `modesHz`: natural frequencies drawn as dashed lines.
 */
export function bodePlots(uPlot, container, bode, which, unit, modesHz, activeLabel) {
  container.replaceChildren();
  const f = bode.freq_hz;
  const width = Math.max(300, container.clientWidth);
  const markers = modesHz.map((hz, i) => ({ t: hz, label: `mode ${i + 1}: ${tick(Number(hz.toPrecision(3)))} Hz`, color: "#6b7280" }));
  const common = (title, yLabel, ylog, bottom) => ({
    width,
    height: 210,
    title,
    scales: { x: { time: false, distr: 3, log: 10 }, y: ylog ? { distr: 3, log: 10 } : { auto: false, range: [-180, 180] } },
    legend: { show: true, live: false },
    cursor: { drag: { x: false, y: false } },
    axes: [
      { grid: GRID, ticks: TICKS, font: AXIS_FONT, label: bottom ? "frequency [Hz]" : undefined, labelFont: AXIS_FONT, values: (u, s) => s.map((v) => (v === null ? "" : tick(v))) },
      { grid: GRID, ticks: TICKS, font: AXIS_FONT, size: 60, label: yLabel, labelFont: AXIS_FONT, values: (u, s) => s.map((v) => (v === null ? "" : tick(v))), ...(ylog ? {} : { incrs: [45, 90, 180] }) },
    ],
    series: [
      { label: "f [Hz]", show: true, value: (u, v) => (v === null ? "–" : tick(v)) },
      { label: "passive", stroke: "#6b7280", width: 1.5, dash: [6, 4], points: { show: false }, value: (u, v) => (v === null ? "–" : tick(v)) },
      { label: activeLabel, stroke: "#1f77b4", width: 2, points: { show: false }, value: (u, v) => (v === null ? "–" : tick(v)) },
    ],
    hooks: { draw: [(u) => drawMarkers(u, markers, ylog, true)] },
  });
  const magBox = document.createElement("div");
  const phaseBox = document.createElement("div");
  container.append(magBox, phaseBox);
  const mag = new uPlot(common(`|${which}| magnitude`, `|${which}| [${unit}]`, true, false),
    [f, bode[`passive_${which}`], bode[`active_${which}`]], magBox);
  const phase = new uPlot(common(`${which} phase (wrapped to ±180°)`, "phase [°]", false, true),
    [f, bode[`passive_${which}_deg`], bode[`active_${which}_deg`]], phaseBox);
  magBox.prepend(el("div", { class: "png-row" }, pngButton(() => mag, `|${which}| magnitude, passive and ${activeLabel}`, `bode-${which}-magnitude`)));
  phaseBox.prepend(el("div", { class: "png-row" }, pngButton(() => phase, `${which} phase, passive and ${activeLabel}`, `bode-${which}-phase`)));
  container.dataset.series = String(mag.series.length - 1);
  return [mag, phase];
}
