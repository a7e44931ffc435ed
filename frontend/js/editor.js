// The scenario editor: a form over one scenario object of the docs/physics.md §15 shape
// (name, road, controller, actuator, plant, duration, rate). The kinds, keys, units and
// starting values are roadfields.js's; the samples field is samplesfield.js's. Every check
// of a value is the server's: its 422 entries (loc, msg) are shown next to the field they
// name. The editor's own problems are only those of reading pasted samples ("line N: …").
//
// The name: a scenario loaded from a preset keeps the preset's name until it is edited; then
// it becomes "<preset>-edited" (autoName), unless the user typed a name of their own.

import { el } from "./dom.js";
import {
  choice, COIL_START, CONTROLLER_START, CONTROLLER_WAVE, int, NEEDS_COIL, num, PID_FIELDS,
  ROAD_KINDS, roadStart, WEIGHT_SETS, waveKinds, waveStart,
} from "./roadfields.js";
import { samplesField } from "./samplesfield.js";

export { WEIGHT_SETS };
/** sim/scenario.py MAX_NAME_CHARS */
export const MAX_NAME_CHARS = 200;

function parts(path) {
  return path.split(".").flatMap((p) => {
    const m = /^(.*)\[(\d+)\]$/.exec(p);
    return m ? [m[1], Number(m[2])] : [p];
  });
}

export function getPath(obj, path) {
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

/** A fresh random seed, 0 to 2³² − 1 (iso8608 takes 0 to 2⁶³ − 1). */
function newSeed() {
  return crypto.getRandomValues(new Uint32Array(1))[0];
}

export class ScenarioEditor {
  constructor(form, { onEdit = () => {} } = {}) {
    this.form = form;
    this.onEdit = onEdit;
    this.scenario = {};
    this.errorTargets = new Map();
    this.inputs = new Map();
    this.problems = new Map(); // path -> the editor's own problem (a samples parse)
    this.previewMarked = new Set(); // fields the preview's 422 marked
    this.baseName = null; // the preset's name, or null
    this.nameTyped = false;
  }

  /** Show `scenario`; `baseName` is the preset it comes from (its name until edited). */
  load(scenario, baseName = null) {
    this.scenario = structuredClone(scenario);
    this.baseName = baseName;
    this.nameTyped = false;
    if (baseName !== null) this.scenario.name = baseName;
    this.problems.clear();
    this.render();
  }

  value() {
    return structuredClone(this.scenario);
  }

  /** The name an edit gives: "<preset>-edited", cut to MAX_NAME_CHARS. */
  autoName() {
    return `${(this.baseName ?? "test").slice(0, MAX_NAME_CHARS - 7)}-edited`;
  }

  edited() {
    if (!this.nameTyped && this.baseName !== null && this.scenario.name !== this.autoName()) {
      this.scenario.name = this.autoName();
      const input = this.inputs.get("name");
      if (input) input.value = this.scenario.name;
    }
    this.onEdit();
  }

  /** The first problem the editor itself found (a samples text it could not read), or null. */
  firstProblem() {
    for (const [path, msg] of this.problems) return { path, msg };
    return null;
  }

  render() {
    this.errorTargets.clear();
    this.inputs.clear();
    this.previewMarked.clear();
    const s = this.scenario;
    const general = this.fieldset("Test", [
      this.nameField(),
      this.field("duration_s", num("duration_s", "duration", "s", "3")),
      this.field("control_rate_hz", num("control_rate_hz", "control rate", "Hz", "1000")),
      this.field("plant", choice("plant", "plant model", ["nonlinear", "linear"])),
      this.field("seed", int("seed", "sensor noise seed", "0")),
    ]);
    const roadKind = s.road?.kind in ROAD_KINDS ? s.road.kind : "bump";
    const road = this.fieldset("Road", [
      this.kindSelect("road", "road kind", Object.keys(ROAD_KINDS), roadKind, (kind) => roadStart(kind)),
      ...ROAD_KINDS[roadKind].map((f) => this.field(`road.${f.key}`, f)),
    ]);
    const ctl = s.controller?.kind ?? "passive";
    const controller = this.fieldset("Controller", [
      this.kindSelect("controller", "controller", Object.keys(CONTROLLER_START), ctl, (kind) => {
        if (NEEDS_COIL.has(kind) && this.scenario.actuator?.kind !== "voice_coil") this.scenario.actuator = structuredClone(COIL_START);
        return { kind, ...structuredClone(CONTROLLER_START[kind]) };
      }),
      ...this.controllerFields(ctl),
    ]);
    const act = s.actuator?.kind ?? "ideal";
    const actuator = this.fieldset("Actuator", [
      this.kindSelect("actuator", "actuator", ["ideal", "voice_coil"], act, (kind) => (
        kind === "ideal" ? { kind } : structuredClone(COIL_START))),
      ...(act === "ideal"
        ? [this.field("actuator.force_limit_N", num("force_limit_N", "force limit (clip)", "N", "none"))]
        : [
          ...PID_FIELDS("N").map((f) => this.field(`actuator.force_pid.${f.key}`, { ...f, label: `force loop ${f.label}` })),
          this.field("actuator.filter_hz", num("filter_hz", "load-cell low-pass", "Hz", "none")),
        ]),
    ]);
    const generalError = el("div", { class: "error", "data-error-for": "", role: "alert" });
    this.errorTargets.set("", generalError);
    this.form.replaceChildren(general, road, controller, actuator, generalError);
  }

  nameField() {
    const id = "sc-name";
    const err = this.errorBox(id, "name");
    const input = el("input", {
      id, type: "text", maxlength: String(MAX_NAME_CHARS), "data-path": "name", "data-testid": "scenario-name",
      "aria-describedby": err.id, autocomplete: "off",
    });
    input.value = this.scenario.name ?? "";
    input.placeholder = this.baseName !== null ? this.autoName() : "test (default)";
    input.addEventListener("input", () => {
      this.nameTyped = input.value !== "";
      this.set("name", input.value === "" ? (this.baseName !== null ? this.autoName() : undefined) : input.value);
    });
    this.inputs.set("name", input);
    return el("div", { class: "field" }, el("label", { for: id, text: "name" }), input, err);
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
    const wave = CONTROLLER_WAVE[kind];
    if (!wave) return [];
    const fields = this.waveFields(`controller.${wave.key}`, wave.label, wave.unit);
    if (kind !== "position_pid") return fields;
    return [...fields, ...PID_FIELDS("m").map((f) => this.field(`controller.gains.${f.key}`, { ...f, label: `position loop ${f.label}` }))];
  }

  waveFields(path, label, unit) {
    const kinds = waveKinds(unit);
    const w = getPath(this.scenario, path) ?? {};
    const kind = w.kind in kinds ? w.kind : "sine";
    return [
      this.kindSelect(path, label, Object.keys(kinds), kind, (k) => waveStart(k, unit)),
      ...kinds[kind].map((f) => this.field(`${path}.${f.key}`, f)),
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
      for (const p of [...this.problems.keys()]) if (p.startsWith(`${path}.`)) this.problems.delete(p);
      this.edited();
      this.render();
      this.inputs.get(fullPath)?.focus();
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

  /**
   * The field of `def` at `path` (e.g. "road.height_m"). A samples field (def.valueKey)
   * owns two keys, t_s and the values beside it ("road.zr_m"): both are derived from the
   * one definition here, so no caller can leave the second out.
   */
  field(path, def) {
    const id = `sc-${path}`.replace(/\W+/g, "-");
    if (def.type === "samples") return this.samplesFieldAt(id, path, def);
    const label = el("label", { for: id }, def.label, def.unit ? el("span", { class: "unit", text: ` [${def.unit}]` }) : "");
    const err = this.errorBox(id, path);
    let input;
    let extra = null;
    if (def.type === "select") {
      input = el("select", { id });
      const cur = getPath(this.scenario, path) ?? def.options[0];
      for (const o of def.options) {
        const opt = el("option", { value: o, text: o });
        if (o === cur) opt.selected = true;
        input.append(opt);
      }
      input.addEventListener("change", () => this.set(path, input.value));
    } else {
      input = el("input", { id, type: "number", step: def.type === "number" ? "any" : "1" });
      const v = getPath(this.scenario, path);
      input.value = v === undefined || v === null ? "" : String(v);
      if (def.hint) input.placeholder = def.hint === "none" ? "none" : `${def.hint} (default)`;
      input.addEventListener("input", () => this.set(path, readNumber(input)));
      if (def.type === "seed") {
        extra = el("button", { type: "button", class: "small", "data-testid": "new-seed", text: "new seed", title: "a fresh random seed: another road of the same class" });
        extra.addEventListener("click", () => {
          input.value = String(newSeed());
          this.set(path, Number(input.value));
        });
      }
    }
    input.dataset.path = path;
    input.setAttribute("aria-describedby", err.id);
    this.inputs.set(path, input);
    const control = extra ? el("div", { class: "with-button" }, input, extra) : input;
    return el("div", { class: "field" }, label, control, err);
  }

  samplesFieldAt(id, path, def) {
    const parent = path.slice(0, path.lastIndexOf("."));
    const valuePath = `${parent}.${def.valueKey}`;
    const err = this.errorBox(id, path, valuePath);
    const { area, node } = samplesField({
      id, valueKey: def.valueKey, unit: def.unit, errorBox: err,
      current: { t: getPath(this.scenario, path), v: getPath(this.scenario, valuePath) },
      onPoints: (t, v) => {
        setPath(this.scenario, path, t);
        setPath(this.scenario, valuePath, v);
        this.clearError(path);
        this.edited();
      },
      onProblem: (msg) => {
        if (msg) {
          this.problems.set(path, msg);
          err.textContent = msg;
          area.setAttribute("aria-invalid", "true");
        } else {
          this.problems.delete(path);
          this.clearError(path);
        }
      },
    });
    area.dataset.path = path;
    this.inputs.set(path, area);
    this.inputs.set(valuePath, area);
    return node;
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
    for (const [path, msg] of this.problems) {
      this.errorTargets.get(path).textContent = msg;
      this.inputs.get(path)?.setAttribute("aria-invalid", "true");
    }
  }

  /** The shown field a 422 path belongs to: itself, without a list index, or a parent. */
  targetOf(path) {
    let p = path.startsWith("scenario.") ? path.slice("scenario.".length) : path;
    while (p !== "" && !this.errorTargets.has(p)) {
      const bare = p.replace(/\[\d+\]$/, "");
      if (bare !== p) p = bare;
      else p = p.includes(".") ? p.slice(0, p.lastIndexOf(".")) : "";
    }
    if (p === "" && path !== "scenario" && path !== "") {
      // the object itself, e.g. "road": its kind select carries its errors
      const kindPath = `${path.split(".")[0]}.kind`;
      if (this.errorTargets.has(kindPath)) p = kindPath;
    }
    return p;
  }

  /**
   * Show 422 entries next to their fields. `path` is the loc after "body" ("road.height_m",
   * "road.t_s[3]", "controller.K[0]"); a path the form lacks goes to its nearest shown
   * parent, else below the form. Returns whether something was placed in the form.
   */
  showErrors(entries) {
    let placed = false;
    for (const { path, msg } of entries) {
      const p = this.targetOf(path);
      const box = this.errorTargets.get(p);
      box.textContent = box.textContent ? `${box.textContent}; ${msg}` : msg;
      this.inputs.get(p)?.setAttribute("aria-invalid", "true");
      placed = true;
    }
    return placed;
  }

  /** The preview's 422 (the server's check while editing): the message next to its field,
   * unless the box says so already (Start may have put the same one there). */
  markPreviewErrors(entries) {
    this.clearPreviewErrors();
    for (const { path, msg } of entries) {
      const p = this.targetOf(path);
      const box = this.errorTargets.get(p);
      if (!box.textContent.includes(msg)) box.textContent = box.textContent ? `${box.textContent}; ${msg}` : msg;
      this.inputs.get(p)?.setAttribute("aria-invalid", "true");
      this.previewMarked.add(p);
    }
  }

  /** Take the preview's marks away again (the scenario passed); others stay. */
  clearPreviewErrors() {
    for (const p of this.previewMarked) if (!this.problems.has(p)) this.clearError(p);
    this.previewMarked.clear();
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
