// One live gain's input in the Live tuning box: the value the loop uses (active), the value
// typed (pending while it differs), the stable range the server computed for it
// (GET /api/runs/{id}/gain-limits, with the other gains at their active values), and the
// arrow keys' proportional steps. It never sends anything: tuning.js applies a loop's
// fields together on Enter or the Apply button.
//
// Arrow steps (the field only; the value stays pending):
//   ArrowUp   v → v·1.1   (Shift: v·2),   ArrowDown v → v/1.1 (Shift: v/2)
//   v = 0     ArrowUp → 1 % of stable_max, or 1e-4 (in the gain's unit) with no upper edge
//   never above 0.9 · stable_max: the step stops there and the field says so.
// The page computes no physics: the range and its unit are the server's; the steps are a
// way of typing.
//
// State for tests and styles on the input: data-pending="true" and the class "pending" while
// the typed value differs from the active one, data-clamped="true" after a step stopped at
// 0.9 · stable_max, aria-invalid="true" for text that is not a number or a value refused.
// The range element carries data-stable-min / data-stable-max ("" for none).

import { fmt } from "./dom.js";

export const STEP = 1.1;
export const BIG_STEP = 2;
export const CAP = 0.9; // of stable_max, the highest value a step makes
export const FROM_ZERO = 0.01; // of stable_max, the first step up from 0
export const FROM_ZERO_UNBOUNDED = 1e-4;
const DIGITS = 4;
const NUMBER = /^\+?(\d+\.?\d*|\.\d+)(e[+-]?\d+)?$/i;

/** The number a field holds ("," taken as the decimal point), or null if it is not one. */
export function parseGain(text) {
  const s = text.trim().replace(",", ".");
  if (!NUMBER.test(s)) return null;
  const v = Number(s);
  return Number.isFinite(v) ? v : null;
}

/** x to DIGITS significant digits, never above x (a step must not round past the cap). */
export function roundDown(x) {
  if (!(x > 0)) return 0;
  let r = Number(x.toPrecision(DIGITS));
  if (r > x) {
    const q = 10 ** (Math.floor(Math.log10(x)) - DIGITS + 1);
    r = Number((r - q).toPrecision(DIGITS));
  }
  return r;
}

/** The value after one arrow step from v, and whether the cap stopped it. */
export function stepValue(v, up, big, stableMax) {
  const cap = stableMax === null || stableMax === undefined ? Infinity : CAP * stableMax;
  let next;
  if (v <= 0) {
    if (!up) return { value: 0, clamped: false };
    next = Number.isFinite(cap) ? FROM_ZERO * stableMax : FROM_ZERO_UNBOUNDED;
  } else {
    const f = big ? BIG_STEP : STEP;
    next = up ? v * f : v / f;
  }
  next = up ? roundDown(next) : Number(next.toPrecision(DIGITS));
  if (next > cap) return { value: roundDown(cap), clamped: true };
  if (up && next <= v) next = v; // a value already at the cap's digits stays
  return { value: next, clamped: false };
}

export class GainField {
  /** input: the text field; state: its line of text; range: the stable range's element. */
  constructor(name, input, state, range, unit = "") {
    this.name = name;
    this.input = input;
    this.state = state;
    this.range = range;
    this.unit = unit;
    this.active = null;
    this.limit = null; // {stable_min, stable_max, unit, active_stable} or {error}
    this.dirty = false; // the user edited the field since it last showed the active value
    this.clamped = false;
    input.addEventListener("input", () => {
      this.dirty = true;
      this.clamped = false;
      this.input.removeAttribute("aria-invalid");
      this.update();
    });
    input.addEventListener("keydown", (e) => {
      if (e.key !== "ArrowUp" && e.key !== "ArrowDown") return; // Escape, Enter: not ours
      e.preventDefault();
      if (!this.input.disabled) this.step(e.key === "ArrowUp", e.shiftKey);
    });
  }

  /** The typed value (null when it is not a number). */
  get value() {
    return parseGain(this.input.value);
  }

  get pending() {
    return this.dirty && this.value !== this.active;
  }

  setUnit(unit) {
    this.unit = unit;
    this.renderRange();
  }

  /** What the loop uses now; the field follows unless the user is editing it. */
  setActive(v) {
    this.active = v;
    if (!this.dirty) this.input.value = v === null ? "" : String(v);
    this.update();
  }

  /** Put the active value back: nothing pending, nothing marked. */
  revert() {
    this.dirty = false;
    this.clamped = false;
    this.input.value = this.active === null ? "" : String(this.active);
    this.input.removeAttribute("aria-invalid");
    this.update();
  }

  /** The applied value is active now: the field shows it and is no longer pending. */
  applied(v) {
    this.dirty = false;
    this.clamped = false;
    this.input.removeAttribute("aria-invalid");
    this.setActive(v);
  }

  setInvalid(on) {
    if (on) this.input.setAttribute("aria-invalid", "true");
    else this.input.removeAttribute("aria-invalid");
  }

  setLimit(limit) {
    this.limit = limit;
    this.renderRange();
  }

  step(up, big) {
    const v = this.value ?? this.active ?? 0;
    const max = this.limit && !this.limit.error ? this.limit.stable_max : null;
    const { value, clamped } = stepValue(v, up, big, max);
    this.input.value = String(value);
    this.dirty = true;
    this.clamped = clamped;
    this.input.removeAttribute("aria-invalid");
    this.update();
  }

  update() {
    const pending = this.pending;
    this.input.dataset.pending = String(pending);
    this.input.classList.toggle("pending", pending);
    this.input.dataset.clamped = String(this.clamped);
    const u = this.unit ? ` ${this.unit}` : "";
    let text;
    if (this.active === null) text = "";
    else if (!pending) text = `active ${fmt(this.active)}${u}`;
    else if (this.value === null) text = `not a number (active ${fmt(this.active)})`;
    else text = `pending: ${fmt(this.value)} (active ${fmt(this.active)})`;
    if (this.clamped && this.limit) {
      text += ` · stopped at ${CAP} × the stable max (${fmt(this.limit.stable_max)}${u})`;
    }
    this.state.textContent = text;
    this.state.classList.toggle("pending", pending);
    if (this.value === null && this.dirty) this.input.setAttribute("aria-invalid", "true");
  }

  renderRange() {
    const r = this.range;
    const lim = this.limit;
    r.classList.remove("unstable");
    if (lim === null) {
      r.textContent = this.active === null ? "" : "stable range: …";
      r.dataset.stableMin = "";
      r.dataset.stableMax = "";
      return;
    }
    if (lim.error) {
      r.textContent = `stable range unknown (${lim.error})`;
      r.dataset.stableMin = "";
      r.dataset.stableMax = "";
      return;
    }
    const u = lim.unit ? ` ${lim.unit}` : "";
    r.dataset.stableMin = lim.stable_min === null ? "" : String(lim.stable_min);
    r.dataset.stableMax = lim.stable_max === null ? "" : String(lim.stable_max);
    let text;
    if (lim.stable_min === null) text = "no stable value with the other gains as they are";
    else if (lim.stable_max === null) text = `stable ${fmt(lim.stable_min)} – ${fmt(lim.bound)}${u} (no limit found)`;
    else text = `stable ${fmt(lim.stable_min)} – ${fmt(lim.stable_max)}${u}`;
    if (!lim.active_stable) {
      text = `active value unstable; ${text}`;
      r.classList.add("unstable");
    }
    r.textContent = text;
    r.title = "with the other gains at their active values; linear model at the control rate (the safety gate's)";
  }
}
