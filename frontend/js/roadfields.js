// The scenario editor's kinds and fields: for every road kind (sim/road.py ROAD_KINDS) and
// every waveform kind of a controller's reference or coil voltage (WAVEFORM_KINDS: sine,
// step, bump, samples), the keys the server takes with their units (docs/physics.md §8,
// §15), and the starting values the editor puts in when the user picks a kind. These are the
// editor's suggestions, never a default of the server, and nothing here checks a value:
// every check is the server's (its 422 shown next to the field).
//
// A field definition: {key, label, unit, type, hint?, options?, valueKey?}; type is
// "number", "int", "text", "select", "seed" (an integer with a "new seed" button) or
// "samples" (two columns t_s [s] and valueKey [unit], samplesfield.js).

export const num = (key, label, unit, hint) => ({ key, label, unit, type: "number", hint });
export const int = (key, label, hint) => ({ key, label, unit: "", type: "int", hint });
export const choice = (key, label, options) => ({ key, label, unit: "", type: "select", options });
const seed = (key, label) => ({ key, label, unit: "", type: "seed", hint: "0" });
const samples = (valueKey, unit) => ({ key: "t_s", valueKey, label: "samples", unit, type: "samples" });

/** The key of a waveform's sample values in unit u (sim/shape.py scenario_key). */
export const valuesKey = (u) => (u === "m" ? "zr_m" : `values_${u}`);

export const ISO8608_CLASSES = ["A", "B", "C", "D", "E", "F", "G", "H"];

export const ROAD_KINDS = {
  bump: [num("height_m", "height", "m", "0.02"), num("length_m", "length", "m", "0.30"), num("speed_mps", "speed", "m/s", "20"), num("start_s", "start", "s", "0.5")],
  sine: [num("amplitude_m", "amplitude", "m"), num("frequency_hz", "frequency", "Hz"), num("start_s", "start", "s", "0")],
  step: [num("height_m", "height", "m"), num("start_s", "start", "s", "0"), num("rise_s", "rise time", "s", "0.01")],
  chirp: [num("amplitude_m", "amplitude", "m"), num("f0_hz", "start frequency f0", "Hz"), num("f1_hz", "end frequency f1", "Hz"), num("start_s", "start", "s", "0")],
  iso8608: [choice("road_class", "ISO 8608 class", ISO8608_CLASSES), num("speed_mps", "speed", "m/s"), seed("seed", "random seed")],
  samples: [samples("zr_m", "m")],
};

/** A short example of two columns, scaled to the unit: the editor's start for samples. */
function samplesStart(u) {
  const a = u === "m" ? 0.01 : u === "N" ? 20 : 5;
  return { t_s: [0, 0.5, 0.6, 1.4, 1.5], [valuesKey(u)]: [0, 0, a, a, 0] };
}

/** A starting road object for each kind. */
export const ROAD_START = {
  bump: { height_m: 0.02, length_m: 0.3, speed_mps: 20, start_s: 0.5 },
  sine: { amplitude_m: 0.002, frequency_hz: 15 },
  step: { height_m: 0.01, start_s: 0.5 },
  chirp: { amplitude_m: 0.002, f0_hz: 0.5, f1_hz: 20 },
  iso8608: { road_class: "C", speed_mps: 20, seed: 0 },
  samples: samplesStart("m"),
};

export function roadStart(kind) {
  return { kind, ...structuredClone(ROAD_START[kind]) };
}

/** Waveform shapes (docs/physics.md §8) with the amplitude unit u: m, N or V. */
export function waveKinds(u) {
  return {
    sine: [num(`amplitude_${u}`, "amplitude", u), num("frequency_hz", "frequency", "Hz"), num("start_s", "start", "s", "0")],
    step: [num(`height_${u}`, "height", u), num("start_s", "start", "s", "0"), num("rise_s", "rise time", "s", "0.01")],
    bump: [num(`height_${u}`, "height", u), num("length_m", "length", "m", "0.30"), num("speed_mps", "speed", "m/s", "20"), num("start_s", "start", "s", "0.5")],
    samples: [samples(valuesKey(u), u)],
  };
}

/** A starting waveform object of a kind in unit u. */
export function waveStart(kind, u) {
  const value = u === "m" ? 0.01 : u === "N" ? 20 : 14;
  return {
    kind,
    ...{
      sine: { [`amplitude_${u}`]: value, frequency_hz: u === "V" ? 0.1 : 0.5 },
      step: { [`height_${u}`]: value, start_s: 0.5 },
      bump: { [`height_${u}`]: value, length_m: 0.3, speed_mps: 20, start_s: 0.5 },
      samples: samplesStart(u),
    }[kind],
  };
}

export const PID_FIELDS = (unit) => [num("kp", "kp", `V/${unit}`), num("ki", "ki", `V/(${unit}·s)`), num("kd", "kd", `V·s/${unit}`)];
export const COIL_START = { kind: "voice_coil", force_pid: { kp: 0.4, ki: 40, kd: 0 } };

export const CONTROLLER_START = {
  passive: {},
  lqr: { weights: "ride-moderate" },
  skyhook: { c_sky_Nspm: 120 },
  force_pid: { reference: waveStart("sine", "N") },
  position_pid: { reference: waveStart("sine", "m"), gains: { kp: 600, ki: 3000, kd: 20 } },
  open_loop: { voltage: waveStart("sine", "V") },
};
/** Controllers that drive the coil (sim/controller.py NEEDS_COIL). */
export const NEEDS_COIL = new Set(["force_pid", "position_pid", "open_loop"]);
export const WEIGHT_SETS = ["ride-heavy", "ride-moderate", "road-holding"];
/** The waveform of each controller that has one: its key, label and unit. */
export const CONTROLLER_WAVE = {
  force_pid: { key: "reference", label: "force reference", unit: "N" },
  position_pid: { key: "reference", label: "position reference", unit: "m" },
  open_loop: { key: "voltage", label: "coil voltage", unit: "V" },
};
