// The five panels of the live view and their series: which stream channels each draws, the
// unit on its axis and in the cursor readout (`display` multiplies values for the labels
// only, m -> mm: the page computes nothing physical), its fixed y scales and the rig limit
// drawn on it. A fixed scale is a half-range in the channel's own unit (± value), the default
// marked by `scale`; every panel also has "auto" (livedecimate.js niceRange). A series may
// carry its own unit and display factor (the coil panel: volts on the left axis, amps on
// the right); `limit` names the GET /api/params limit drawn as a dashed line. The channels
// the operator hid are kept in localStorage under HIDDEN_KEY (a JSON list of names).

export const HIDDEN_KEY = "quartercar.live.hidden";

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
      { ch: "v_coil", label: "voltage", color: "#0891b2", unit: "V" },
      { ch: "i_coil", label: "current", color: "#db2777", scale: "amps", unit: "A" },
    ],
    scales: [[5, 1.5], [15, 5], [30, 13]], scale: [15, 5], limit: "coil_voltage_limit_V",
  },
];

/** The unit and display factor of series s of panel p (for labels and the readout). */
export function seriesUnit(p, s) {
  return { unit: s.unit ?? p.unit, display: s.display ?? (s.unit ? 1 : p.display) };
}

/** The text of a fixed scale choice. */
export function scaleLabel(panel, s, tick) {
  if (Array.isArray(s)) return `±${s[0]} V / ±${s[1]} A`;
  return `±${tick(s * panel.display)} ${panel.unit}`;
}

/** The channels hidden on this browser (a Set of names). */
export function loadHidden() {
  try {
    const v = JSON.parse(localStorage.getItem(HIDDEN_KEY) ?? "[]");
    return new Set(Array.isArray(v) ? v.map(String) : []);
  } catch {
    return new Set();
  }
}

export function saveHidden(hidden) {
  try {
    localStorage.setItem(HIDDEN_KEY, JSON.stringify([...hidden]));
  } catch {
    // storage refused (private mode): shown or hidden for this page only
  }
}
