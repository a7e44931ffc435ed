// The scenario editor: a form over one scenario object of the docs/physics.md §15
// shape (road, controller, actuator, plant, duration, rate). It knows the keys, units and
// a starting value for each kind, and nothing else: every check is the server's, whose 422
// entries (loc, msg) are shown next to the field they name.

import { el } from "./dom.js";

const num = (key, label, unit, hint) => ({ key, label, unit, type: "number", hint });
const int = (key, label, hint) => ({ key, label, unit: "", type: "int", hint });
const choice = (key, label, options) => ({ key, label, unit: "", type: "select", options });
const samples = (valueKey, unit) => ({ key: "t_s", valueKey, label: "samples", unit, type: "samples" });

/** Waveform shapes (physics.md section 8) with the amplitude unit u: m, N or V. */
function waveKinds(u) {
  const valueKey = u === "m" ? "zr_m" : `values_${u}`;
  return {
    sine: [num(`amplitude_${u}`, "amplitude", u), num("frequency_hz", "frequency", "Hz"), num("start_s", "start", "s", "0")],
    step: [num(`height_${u}`, "height", u), num("start_s", "start", "s", "0"), num("rise_s", "rise time", "s", "0.01")],
    bump: [num(`height_${u}`, "height", u), num("length_m", "length", "m", "0.30"), num("speed_mps", "speed", "m/s", "20"), num("start_s", "start", "s", "0.5")],
    samples: [samples(valueKey, u)],
  };
}

const ROAD_KINDS = {
  bump: [num("height_m", "height", "m", "0.02"), num("length_m", "length", "m", "0.30"), num("speed_mps", "speed", "m/s", "20"), num("start_s", "start", "s", "0.5")],
  sine: [num("amplitude_m", "amplitude", "m"), num("frequency_hz", "frequency", "Hz"), num("start_s", "start", "s", "0")],
  step: [num("height_m", "height", "m"), num("start_s", "start", "s", "0"), num("rise_s", "rise time", "s", "0.01")],
  chirp: [num("amplitude_m", "amplitude", "m"), num("f0_hz", "start frequency f0", "Hz"), num("f1_hz", "end frequency f1", "Hz"), num("start_s", "start", "s", "0")],
  iso8608: [choice("road_class", "ISO 8608 class", ["A", "B", "C", "D", "E", "F", "G", "H"]), num("speed_mps", "speed", "m/s"), int("seed", "seed", "0")],
  samples: [samples("zr_m", "m")],
};

/** A starting object when the user picks a kind (the editor's suggestion, not a default of the server). */
const ROAD_START = {
  bump: { height_m: 0.02, length_m: 0.3, speed_mps: 20, start_s: 0.5 },
  sine: { amplitude_m: 0.002, frequency_hz: 15 },
  step: { height_m: 0.01, start_s: 0.5 },
  chirp: { amplitude_m: 0.002, f0_hz: 0.5, f1_hz: 20 },
  iso8608: { road_class: "C", speed_mps: 20, seed: 0 },
  samples: { t_s: [0, 1], zr_m: [0, 0] },
};

function waveStart(kind, u) {
  const value = u === "m" ? 0.01 : u === "N" ? 20 : 14;
  const valueKey = u === "m" ? "zr_m" : `values_${u}`;
  return {
    sine: { [`amplitude_${u}`]: value, frequency_hz: u === "V" ? 0.1 : 0.5 },
    step: { [`height_${u}`]: value, start_s: 0.5 },
    bump: { [`height_${u}`]: value, length_m: 0.3, speed_mps: 20, start_s: 0.5 },
    samples: { t_s: [0, 1], [valueKey]: [0, 0] },
  }[kind];
}

const PID_FIELDS = (unit) => [num("kp", "kp", `V/${unit}`), num("ki", "ki", `V/(${unit}·s)`), num("kd", "kd", `V·s/${unit}`)];

const CONTROLLER_START = {
  passive: {},
  lqr: { weights: "ride-moderate" },
  skyhook: { c_sky_Nspm: 120 },
  force_pid: { reference: { kind: "sine", ...waveStart("sine", "N") } },
  position_pid: { reference: { kind: "sine", ...waveStart("sine", "m") }, gains: { kp: 600, ki: 3000, kd: 20 } },
  open_loop: { voltage: { kind: "sine", ...waveStart("sine", "V") } },
};
const NEEDS_COIL = new Set(["force_pid", "position_pid", "open_loop"]);
export const WEIGHT_SETS = ["ride-heavy", "ride-moderate", "road-holding"];

function parts(path) {
  return path.split(".").flatMap((p) => {
    const m = /^(.*)\[(\d+)\]$/.exec(p);
    return m ? [m[1], Number(m[2])] : [p];
  });
}

function getPath(obj, path) {
  let cur = obj;
  for (const p of parts(path)) {
    if (cur === null || typeof cur !== "object") return undefined;
    cur = cur[p];
  }
  return cur;
}

function setPath(obj, path, value) {
  const ps = parts(path);
  let cur = obj;
  for (let i = 0; i < ps.length - 1; i++) {
    if (cur[ps[i]] === null || typeof cur[ps[i]] !== "object") cur[ps[i]] = typeof ps[i + 1] === "number" ? [] : {};
    cur = cur[ps[i]];
  }
  const last = ps[ps.length - 1];
  if (value === undefined) delete cur[last];
  else cur[last] = value;
}

/** "0.5" -> 0.5; "" -> undefined (key left out: the server's default, or its "required"). */
function readNumber(input) {
  const s = input.value.trim();
  if (s === "") return undefined;
  const v = Number(s);
  return Number.isFinite(v) ? v : s; // a non-number goes as typed: the server names the field
}

/** Two numbers per line (t_s, value), separated by commas, semicolons or spaces; other lines skipped. */
export function parseSamples(text) {
  const t = [];
  const v = [];
  for (const line of text.split(/\r?\n/)) {
    const cells = line.trim().split(/[\s,;]+/);
    if (cells.length < 2) continue;
    const a = Number(cells[0]);
    const b = Number(cells[1]);
    if (cells[0] === "" || !Number.isFinite(a) || !Number.isFinite(b)) continue;
    t.push(a);
    v.push(b);
  }
  return { t, v };
}

export class ScenarioEditor {
  constructor(form, { onEdit = () => {} } = {}) {
    this.form = form;
    this.onEdit = onEdit;
    this.scenario = {};
    this.errorTargets = new Map();
    this.inputs = new Map();
  }

  load(scenario) {
    this.scenario = structuredClone(scenario);
    this.render();
  }

  value() {
    return structuredClone(this.scenario);
  }

  edited() {
    this.onEdit();
  }

  render() {
    this.errorTargets.clear();
    this.inputs.clear();
    const s = this.scenario;
    const general = this.fieldset("Test", [
      this.field("name", { key: "name", label: "name", unit: "", type: "text" }),
      this.field("duration_s", num("duration_s", "duration", "s", "3")),
      this.field("control_rate_hz", num("control_rate_hz", "control rate", "Hz", "1000")),
      this.field("plant", choice("plant", "plant model", ["nonlinear", "linear"])),
      this.field("seed", int("seed", "sensor noise seed", "0")),
    ]);
    const roadKind = s.road?.kind ?? "bump";
    const road = this.fieldset("Road", [
      this.kindSelect("road", "road kind", Object.keys(ROAD_KINDS), roadKind, (kind) => ({ kind, ...ROAD_START[kind] })),
      ...ROAD_KINDS[roadKind].map((f) => this.field(`road.${f.key}`, f)),
    ]);
    const ctl = s.controller?.kind ?? "passive";
    const controller = this.fieldset("Controller", [
      this.kindSelect("controller", "controller", Object.keys(CONTROLLER_START), ctl, (kind) => {
        if (NEEDS_COIL.has(kind) && this.scenario.actuator?.kind !== "voice_coil") {
          this.scenario.actuator = { kind: "voice_coil", force_pid: { kp: 0.4, ki: 40, kd: 0 } };
        }
        return { kind, ...structuredClone(CONTROLLER_START[kind]) };
      }),
      ...this.controllerFields(ctl),
    ]);
    const act = s.actuator?.kind ?? "ideal";
    const actuator = this.fieldset("Actuator", [
      this.kindSelect("actuator", "actuator", ["ideal", "voice_coil"], act, (kind) => (
        kind === "ideal" ? { kind } : { kind, force_pid: { kp: 0.4, ki: 40, kd: 0 } })),
      ...(act === "ideal"
        ? [this.field("actuator.force_limit_N", num("force_limit_N", "force limit (clip)", "N", "none"))]
        : [
          ...PID_FIELDS("N").map((f) => this.field(`actuator.force_pid.${f.key}`, { ...f, label: `force loop ${f.label}` })),
          this.field("actuator.filter_hz", num("filter_hz", "load-cell low-pass", "Hz", "none")),
        ]),
    ]);
    const general_error = el("div", { class: "error", "data-error-for": "", role: "alert" });
    this.errorTargets.set("", general_error);
    this.form.replaceChildren(general, road, controller, actuator, general_error);
  }

  controllerFields(kind) {
    const c = this.scenario.controller ?? {};
    if (kind === "lqr") {
      const mode = Array.isArray(c.K) ? "K" : ["q_rattle", "q_tire", "r_force"].some((k) => k in c) ? "custom" : "named";
      const modeSelect = this.plainSelect("sc-lqr-mode", "LQR design", [["named", "a named weight set"], ["custom", "weights q_rattle, q_tire, r_force"], ["K", "an explicit gain K"]], mode, (m) => {
        const state = this.scenario.controller.state;
        this.scenario.controller = m === "named" ? { kind: "lqr", weights: "ride-moderate" }
          : m === "custom" ? { kind: "lqr", q_rattle: 1e4, q_tire: 1e5, r_force: 1e-4 }
            : { kind: "lqr", K: [null, null, null, null] };
        if (state) this.scenario.controller.state = state;
        this.edited();
        this.render();
      });
      if (mode === "named") return [modeSelect, this.field("controller.weights", choice("weights", "weight set", WEIGHT_SETS)), this.stateSelect()];
      if (mode === "custom") {
        return [modeSelect, this.field("controller.q_rattle", num("q_rattle", "q_rattle", "1/s⁴")),
          this.field("controller.q_tire", num("q_tire", "q_tire", "1/s⁴")), this.field("controller.r_force", num("r_force", "r_force", "1/kg²")),
          this.stateSelect()];
      }
      const units = ["N/m", "N·s/m", "N/m", "N·s/m"];
      return [modeSelect, ...["zsusp", "vs", "zt", "vu"].map((x, i) => this.field(`controller.K[${i}]`, num(`K[${i}]`, `K ${x}`, units[i]))),
        this.stateSelect()];
    }
    if (kind === "skyhook") return [this.field("controller.c_sky_Nspm", num("c_sky_Nspm", "skyhook damping", "N·s/m", "120")), this.stateSelect()];
    if (kind === "force_pid") return this.waveFields("controller.reference", "force reference", "N");
    if (kind === "position_pid") {
      return [...this.waveFields("controller.reference", "position reference", "m"),
        ...PID_FIELDS("m").map((f) => this.field(`controller.gains.${f.key}`, { ...f, label: `position loop ${f.label}` }))];
    }
    if (kind === "open_loop") return this.waveFields("controller.voltage", "coil voltage", "V");
    return [];
  }

  waveFields(path, label, unit) {
    const kinds = waveKinds(unit);
    const w = getPath(this.scenario, path) ?? {};
    const kind = w.kind in kinds ? w.kind : "sine";
    return [
      this.kindSelect(path, label, Object.keys(kinds), kind, (k) => ({ kind: k, ...waveStart(k, unit) })),
      ...kinds[kind].map((f) => this.field(`${path}.${f.key}`, f, f.valueKey ? `${path}.${f.valueKey}` : null)),
    ];
  }

  fieldset(legend, children) {
    return el("fieldset", {}, el("legend", { text: legend }), ...children);
  }

  errorBox(id, ...paths) {
    const box = el("div", { class: "error", id: `${id}-err`, "aria-live": "polite", "data-error-for": paths[0] });
    for (const p of paths) this.errorTargets.set(p, box);
    return box;
  }

  /** A select that replaces the object at `path` with make(kind) and redraws the form. */
  kindSelect(path, label, kinds, current, make) {
    const fullPath = `${path}.kind`;
    return this.plainSelect(`sc-${path}-kind`.replace(/\W+/g, "-"), label, kinds.map((k) => [k, k]), current, (kind) => {
      setPath(this.scenario, path, make(kind));
      this.edited();
      this.render();
    }, fullPath);
  }

  /** What LQR or skyhook acts on: left out (true in simulation, the estimate on a rig),
   * the true state, or the server's Kalman estimate from the measured channels. */
  stateSelect() {
    const c = this.scenario.controller;
    return this.plainSelect("sc-controller-state", "state from", [
      ["", "default"],
      ["true", "true state"],
      ["estimated", "Kalman estimate"],
    ], c.state ?? "", (value) => {
      if (value) c.state = value;
      else delete c.state;
      this.edited();
    }, "controller.state");
  }

  plainSelect(id, label, options, current, onChange, errorPath = null) {
    const select = el("select", { id });
    for (const [value, text] of options) {
      const opt = el("option", { value, text });
      if (value === current) opt.selected = true;
      select.append(opt);
    }
    select.addEventListener("change", () => onChange(select.value));
    const err = this.errorBox(id, ...(errorPath ? [errorPath] : []));
    select.setAttribute("aria-describedby", err.id);
    if (errorPath) {
      select.dataset.path = errorPath;
      this.inputs.set(errorPath, select);
    }
    return el("div", { class: "field" }, el("label", { for: id, text: label }), select, err);
  }

  field(path, def, valuePath = null) {
    const id = `sc-${path}`.replace(/\W+/g, "-");
    const label = el("label", { for: id }, def.label, def.unit ? el("span", { class: "unit", text: ` [${def.unit}]` }) : "");
    const err = this.errorBox(id, path, ...(valuePath ? [valuePath] : []));
    let input;
    if (def.type === "select") {
      input = el("select", { id });
      const cur = getPath(this.scenario, path) ?? def.options[0];
      for (const o of def.options) {
        const opt = el("option", { value: o, text: o });
        if (o === cur) opt.selected = true;
        input.append(opt);
      }
      input.addEventListener("change", () => this.set(path, input.value));
    } else if (def.type === "samples") {
      const t = getPath(this.scenario, path) ?? [];
      const count = el("span", { class: "hint", text: `${Array.isArray(t) ? t.length : 0} points` });
      input = el("input", { id, type: "file", accept: ".csv,.txt,text/csv,text/plain" });
      input.addEventListener("change", async () => {
        const file = input.files?.[0];
        if (!file) return;
        const { t: ts, v } = parseSamples(await file.text());
        this.set(path, ts);
        this.set(valuePath, v);
        count.textContent = `${ts.length} points from ${file.name}`;
      });
      label.replaceChildren(`samples: t_s [s], ${valuePath.split(".").pop()} (a file of two columns)`);
      input.setAttribute("aria-describedby", err.id);
      input.dataset.path = path;
      this.inputs.set(path, input);
      return el("div", { class: "field samples" }, label, count, input, err);
    } else {
      input = el("input", { id, type: def.type === "text" ? "text" : "number", step: def.type === "int" ? "1" : "any" });
      if (def.type === "text") input.setAttribute("maxlength", "200");
      const v = getPath(this.scenario, path);
      input.value = v === undefined || v === null ? "" : String(v);
      if (def.hint) input.placeholder = def.hint === "none" ? "none" : `${def.hint} (default)`;
      input.addEventListener("input", () => this.set(path, def.type === "text" ? (input.value || undefined) : readNumber(input)));
    }
    input.dataset.path = path;
    input.setAttribute("aria-describedby", err.id);
    this.inputs.set(path, input);
    return el("div", { class: "field" }, label, input, err);
  }

  set(path, value) {
    setPath(this.scenario, path, value);
    this.clearError(path);
    this.edited();
  }

  clearError(path) {
    const box = this.errorTargets.get(path);
    if (box) box.textContent = "";
    this.inputs.get(path)?.removeAttribute("aria-invalid");
  }

  clearErrors() {
    for (const box of this.errorTargets.values()) box.textContent = "";
    for (const input of this.inputs.values()) input.removeAttribute("aria-invalid");
  }

  /**
   * Show 422 entries next to their fields. `path` is the loc after "body" ("road.height_m",
   * "controller.K[0]"); a path the form lacks goes to its nearest shown parent, else below
   * the form. Returns whether something was placed in the form.
   */
  showErrors(entries) {
    let placed = false;
    for (const { path, msg } of entries) {
      let p = path.startsWith("scenario.") ? path.slice("scenario.".length) : path;
      while (p !== "" && !this.errorTargets.has(p)) p = p.includes(".") ? p.slice(0, p.lastIndexOf(".")) : "";
      if (p === "" && path !== "scenario" && path !== "") {
        // the object itself, e.g. "road": its kind select carries its errors
        const kindPath = `${path.split(".")[0]}.kind`;
        if (this.errorTargets.has(kindPath)) p = kindPath;
      }
      const box = this.errorTargets.get(p);
      box.textContent = box.textContent ? `${box.textContent}; ${msg}` : msg;
      this.inputs.get(p)?.setAttribute("aria-invalid", "true");
      placed = true;
    }
    return placed;
  }

  /** Focus the first field with an error (after the details box opened). */
  focusFirstError() {
    for (const [p, box] of this.errorTargets) {
      if (box.textContent && this.inputs.has(p)) {
        this.inputs.get(p).focus();
        return;
      }
    }
  }
}
