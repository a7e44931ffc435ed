// The uPlot options of one live panel (live.js): its x scale (seconds, set by the view), y
// scales read from the panel's current ranges (fixed or auto, livescale.js), axes (the time
// labels on the bottom panel only), the cursor (synced across the panels, drag selects an
// x span, double-click handed to the view), and the draw hook: the rig limit, the event
// markers and the off-scale marks.

import { drawOffScale } from "./livescale.js";
import { AXIS_FONT, drawLimit, drawMarkers, GRID, TICKS, tick } from "./plots.js";

export const X_AXIS_PX = 6;
export const BOTTOM_AXIS_PX = 44;
export const CURSOR_SYNC_KEY = "quartercar-live";

/**
 * @param panel the live panel (spec, ranges, show, off…)
 * @param o {first, bottom, width, height, limits, markers: () => [], onCursor(u),
 *   onSelect(u), onDblclick()}
 */
export function plotOptions(panel, o) {
  const { spec } = panel;
  const scales = {
    x: { time: false, auto: false },
    y: { auto: false, range: () => panel.ranges.y },
  };
  const axes = [
    {
      scale: "x", grid: GRID, ticks: TICKS, font: AXIS_FONT, size: o.bottom ? BOTTOM_AXIS_PX - 14 : X_AXIS_PX, gap: 3,
      values: o.bottom ? (u, splits) => splits.map(tick) : (u, splits) => splits.map(() => ""),
      label: o.bottom ? "t [s]" : undefined, labelSize: o.bottom ? 14 : 0, labelFont: AXIS_FONT,
    },
    {
      scale: "y", grid: GRID, ticks: TICKS, font: AXIS_FONT, size: 52, gap: 3, space: 16,
      values: (u, splits) => splits.map((v) => tick(v * spec.display)),
    },
  ];
  if (Array.isArray(spec.scale)) {
    scales.amps = { auto: false, range: () => panel.ranges.amps };
    axes.push({
      scale: "amps", side: 1, grid: { show: false }, ticks: TICKS, font: AXIS_FONT, size: 44, gap: 3, space: 16,
      values: (u, splits) => splits.map(tick), stroke: "#db2777",
    });
  } else {
    axes.push({ scale: "y", side: 1, grid: { show: false }, ticks: { show: false }, size: 44, values: () => [] });
  }
  return {
    width: o.width,
    height: o.height,
    legend: { show: false },
    cursor: {
      sync: { key: CURSOR_SYNC_KEY, setSeries: false },
      drag: { x: true, y: false, setScale: false, dist: 4 },
      points: { show: false },
      bind: { dblclick: () => () => { o.onDblclick(); return null; } },
    },
    padding: [8, 0, 0, 0],
    pxAlign: 1,
    scales,
    axes,
    series: [{}, ...spec.series.map((s, i) => ({
      label: s.label, stroke: s.color, width: s.width ?? 1.5, dash: s.dash, scale: s.scale ?? "y",
      points: { show: false }, show: panel.show[i],
    }))],
    hooks: {
      draw: [(u) => {
        drawLimit(u, o.limits[spec.limit], "y");
        drawMarkers(u, o.markers(), o.first);
        drawOffScale(u, panel);
      }],
      setCursor: [o.onCursor],
      setSelect: [o.onSelect],
    },
  };
}
