// Live tuning of the running test through PATCH /api/runs/{id}/gains: the PID loop it has
// (the voice coil's force loop, or the position loop of a position test), its LQR weight
// set, its skyhook damping.
//
// A change applies only on Enter in one of the loop's fields or on the Apply button: kp, ki
// and kd go together as one PATCH; typing, pauses, leaving a field and the arrow keys only
// edit (the field is marked pending against the active value, gainfield.js). Revert puts
// the active values back. Escape is the page's e-stop key (controls.js) and is left to it;
// when the run ends (e-stop included) a pending edit is discarded. Each gain shows the
// stable range the server computes for it (GET /api/runs/{id}/gain-limits), fetched when a
// run is followed and again after every applied change. A refusal (409 from the safety
// gate, 422) shows a one-line headline and the server's full text in a <details>; the
// refused values stay in the fields, marked invalid, so they can be fixed. PATCHes go one
// at a time, in order.

import { api, ApiError } from "./api.js";
import { el, fmt } from "./dom.js";
import { GainField } from "./gainfield.js";

const PID = ["kp", "ki", "kd"];
const PID_UNITS = {
  force_pid: { kp: "V/N", ki: "V/(N·s)", kd: "V·s/N" },
  position_pid: { kp: "V/m", ki: "V/(m·s)", kd: "V·s/m" },
};
const LOOP_WORDS = { force_pid: "force loop", position_pid: "position loop", skyhook: "skyhook loop", lqr: "LQR loop" };
const FORCE_CONTROLLERS = new Set(["lqr", "skyhook", "force_pid"]);
const byId = (id) => document.getElementById(id);

/** Which PID loop a validated scenario has, and its gains. */
export function pidLoop(scenario) {
  const ctl = scenario.controller ?? {};
  if (ctl.kind === "position_pid") return { loop: "position_pid", gains: ctl.gains ?? {} };
  if (scenario.actuator?.kind === "voice_coil" && FORCE_CONTROLLERS.has(ctl.kind)) {
    return { loop: "force_pid", gains: scenario.actuator.force_pid ?? {} };
  }
  return null;
}

/** A short text for a gain_change event's gains. */
export function gainsLabel(loop, gains) {
  if (loop === "lqr") return gains.weights ? `LQR ${gains.weights}` : "LQR K";
  if (loop === "skyhook") return `c_sky ${fmt(gains.c_sky_Nspm)}`;
  return `kp ${fmt(gains.kp)} ki ${fmt(gains.ki)} kd ${fmt(gains.kd)}`;
}

export class Tuning {
  constructor(ui) {
    this.ui = ui;
    this.runId = null;
    this.rate = null;
    this.live = false;
    this.pid = null; // the PID loop's name, or null
    this.lqrActive = null; // the weight set acting ("" when custom weights or K), or null
    this.lastIndex = {}; // loop → the tick of the change acting now
    this.queue = Promise.resolve();
    this.logged = new Set();
    this.lastLqr = null;
    this.lqrOwnIndex = null; // the tick of this page's last weight-set change
    this.lqrInFlight = false;
    this.limitsAsked = 0;
    const field = (name, id) => new GainField(name, byId(id), byId(`${id}-state`), byId(`${id}-range`));
    this.fields = { kp: field("kp", "gain-kp"), ki: field("ki", "gain-ki"), kd: field("kd", "gain-kd") };
    this.sky = field("c_sky_Nspm", "c-sky");
    this.sky.setUnit("N·s/m");
    this.apply = byId("tune-apply");
    this.revert = byId("tune-revert");
    this.lqrState = byId("lqr-weights-state");
    this.basis = byId("tune-basis");
    for (const f of Object.values(this.fields)) this.onEnter(f.input, () => this.applyPid());
    this.onEnter(this.sky.input, () => this.applySkyhook());
    this.onEnter(ui.weights, () => this.applyLqr());
    ui.weights.addEventListener("change", () => this.showLqr());
    for (const f of this.allFields()) f.input.addEventListener("input", () => this.showButtons());
    for (const f of this.allFields()) f.input.addEventListener("keydown", () => this.showButtons()); // after its step
    this.apply.addEventListener("click", () => this.applyAll());
    this.revert.addEventListener("click", () => this.revertAll());
    this.end(null);
  }

  onEnter(node, action) {
    node.addEventListener("keydown", (e) => {
      if (e.key !== "Enter" || e.isComposing) return;
      e.preventDefault();
      action();
    });
  }

  allFields() {
    return [...Object.values(this.fields), this.sky];
  }

  /** A run went live: read its scenario and offer the loops it has. */
  async load(runId) {
    const again = runId === this.runId; // the same run announced once more: keep the edits
    this.runId = runId;
    if (!again) {
      this.logged.clear();
      this.lastIndex = {};
      this.ui.log.replaceChildren();
      this.message("", "");
    }
    let run;
    try {
      run = await api.run(runId);
    } catch (err) {
      this.message(`could not read run ${runId}: ${err.message}`, "refused");
      return [];
    }
    if (this.runId !== runId) return [];
    this.rate = run.rate_hz;
    const sc = run.scenario;
    const pid = pidLoop(sc);
    const ctl = sc.controller ?? {};
    this.pid = pid ? pid.loop : null;
    if (!again) {
      for (const k of PID) {
        const f = this.fields[k];
        f.setUnit(pid ? PID_UNITS[pid.loop][k] : "");
        this.ui.units[k].textContent = pid ? `[${PID_UNITS[pid.loop][k]}]` : "";
        f.setLimit(null);
        f.revert();
        f.setActive(pid ? (pid.gains[k] ?? 0) : null);
      }
      this.lqrActive = ctl.kind === "lqr" ? (ctl.weights ?? "") : null;
      this.ui.weights.value = this.lqrActive ?? "";
      this.sky.setLimit(null);
      this.sky.revert();
      this.sky.setActive(ctl.kind === "skyhook" ? ctl.c_sky_Nspm : null);
    }
    // gains changed before this page saw the run (a reload or reconnect mid-run); once
    // more for the same run, only what is new (the fields keep what is being typed)
    for (const ev of run.events ?? []) if (ev.kind === "gain_change") this.applyEvent(ev);
    this.showLqr();
    this.live = run.status === "queued" || run.status === "running";
    this.enable(this.live);
    const loops = [pid ? `${LOOP_WORDS[pid.loop]} (${pid.loop})` : null,
      ctl.kind === "lqr" ? "LQR weights" : null, ctl.kind === "skyhook" ? "skyhook damping" : null].filter(Boolean);
    this.ui.loop.textContent = loops.length
      ? `Run ${runId} (${run.name}): ${loops.join(", ")}.`
      : `Run ${runId} (${run.name}) has no live gains (controller ${ctl.kind}).`;
    if (loops.length) this.refreshLimits();
    return run.events ?? [];
  }

  enable(live) {
    const on = live && this.runId !== null;
    for (const f of Object.values(this.fields)) f.input.disabled = !(on && this.pid);
    this.ui.weights.disabled = !(on && this.lqrActive !== null);
    this.sky.input.disabled = !(on && this.sky.active !== null);
    this.showButtons();
  }

  /** The run ended (or none yet): nothing to tune, a pending edit is discarded; the log stays. */
  end(status) {
    this.live = false;
    for (const f of this.allFields()) f.revert();
    this.ui.weights.value = this.lqrActive ?? "";
    this.showLqr();
    this.enable(false);
    if (status !== null) this.ui.loop.textContent = `Run ${this.runId} ${status}: no test running.`;
  }

  /** The stable range of each gain, from the server, with the other gains as they act. */
  async refreshLimits() {
    const runId = this.runId;
    const asked = ++this.limitsAsked;
    let doc;
    try {
      doc = await api.gainLimits(runId);
    } catch (err) {
      if (runId !== this.runId || asked !== this.limitsAsked) return;
      for (const f of this.allFields()) if (f.active !== null) f.setLimit({ error: err.message });
      return;
    }
    if (runId !== this.runId || asked !== this.limitsAsked) return;
    for (const f of this.allFields()) f.setLimit(doc.gains[f.name] ?? null);
    const late = doc.delay_ticks ? `, the actuator ${doc.delay_ticks} period(s) late` : "";
    this.basis.textContent = `Stable ranges: ${doc.basis}${late}; the safety gate has the last word.`;
  }

  showButtons() {
    const pending = this.pendingLoops().length > 0;
    const live = this.live && this.runId !== null;
    this.apply.disabled = !(live && pending);
    const marked = this.allFields().some((f) => f.dirty || f.input.getAttribute("aria-invalid") === "true");
    this.revert.disabled = !(pending || marked || this.ui.weights.value !== (this.lqrActive ?? ""));
  }

  showLqr() {
    const w = this.ui.weights.value;
    const pending = this.lqrActive !== null && w !== this.lqrActive;
    this.ui.weights.dataset.pending = String(pending);
    this.ui.weights.classList.toggle("pending", pending);
    const active = this.lqrActive === "" ? "custom" : this.lqrActive;
    this.lqrState.textContent = this.lqrActive === null ? "" : pending ? `pending: ${w} (active ${active})` : `active ${active}`;
    this.lqrState.classList.toggle("pending", pending);
    this.showButtons();
  }

  pendingLoops() {
    const out = [];
    if (this.pid && PID.some((k) => this.fields[k].pending)) out.push(this.pid);
    if (this.sky.active !== null && this.sky.pending) out.push("skyhook");
    if (this.lqrActive !== null && this.ui.weights.value !== "" && this.ui.weights.value !== this.lqrActive) out.push("lqr");
    return out;
  }

  /** The message line; for a refusal a headline, and the server's full text on demand. */
  message(text, kind, detail = null) {
    const msg = this.ui.msg;
    msg.className = `tune-msg ${kind}`;
    msg.dataset.kind = kind;
    if (detail === null) {
      msg.replaceChildren(text);
      return;
    }
    msg.replaceChildren(el("div", { class: "tune-headline", text }),
      el("details", { class: "tune-detail" }, el("summary", { text: "the server's full text" }), el("p", { text: detail })));
  }

  applyAll() {
    const loops = this.pendingLoops();
    if (loops.includes(this.pid)) this.applyPid();
    if (loops.includes("skyhook")) this.applySkyhook();
    if (loops.includes("lqr")) this.applyLqr();
    return this.queue;
  }

  revertAll() {
    for (const f of this.allFields()) f.revert();
    this.ui.weights.value = this.lqrActive ?? "";
    this.ui.weights.removeAttribute("aria-invalid");
    this.showLqr();
    this.message("Reverted to the active gains.", "");
  }

  /** One PATCH at a time, in order; onOk(answer) on success, the fields asked marked and
   * onFail() on refusal. */
  send(body, asked, onOk, onFail = () => {}) {
    const runId = this.runId;
    this.queue = this.queue.then(async () => {
      if (runId !== this.runId || !this.live) return;
      try {
        const res = await api.gains(runId, body);
        onOk(res);
        const t = this.rate ? ` (t = ${fmt(res.index / this.rate)} s)` : "";
        this.message(`Applied from tick ${res.index}${t}: ${gainsLabel(res.loop, { ...res.gains, weights: body.lqr?.weights })}.`, "ok");
        this.ui.msg.title = res.gate ?? "";
        this.refreshLimits();
      } catch (err) {
        onFail();
        this.refused(err, asked);
      }
      this.showButtons();
    });
    return this.queue;
  }

  /** The gate's 409 or a 422: a headline naming what was refused, the details below. */
  refused(err, asked) {
    const loop = Object.keys(asked)[0];
    const entries = Object.entries(asked[loop]);
    const changed = entries.filter(([, v]) => v.changed);
    const named = changed.length ? changed : entries;
    const shown = named.map(([k, v]) => `${k === "c_sky_Nspm" ? "c_sky" : k} ${fmt(v.value)}${v.unit ? ` ${v.unit}` : ""}`);
    const names = named.map(([k]) => k);
    if (err instanceof ApiError && err.status === 409) {
      const detail = String(err.detail);
      const verb = shown.length > 1 ? "make" : "makes";
      const head = /unstable/.test(detail)
        ? `Refused: ${shown.join(", ")} ${verb} the ${LOOP_WORDS[loop]} unstable`
        : `Refused: ${detail.split(/[:;]/)[0]}`;
      this.mark(loop, names);
      this.message(head, "refused", detail);
    } else if (err instanceof ApiError && err.status === 422) {
      const fields = err.fieldErrors();
      const bad = fields.map((f) => f.path.split(".").pop()).filter((k) => k in asked[loop]);
      this.mark(loop, bad.length ? bad : names);
      this.message(`Refused: ${fields[0]?.msg ?? "not accepted"}`, "refused",
        fields.map((f) => `${f.path}: ${f.msg}`).join("\n"));
    } else {
      this.message(`Not applied: ${err.message}`, "refused", String(err.detail ?? err.message));
    }
  }

  mark(loop, names) {
    for (const k of names) {
      if (loop === "skyhook") this.sky.setInvalid(true);
      else if (loop === "lqr") this.ui.weights.setAttribute("aria-invalid", "true");
      else this.fields[k]?.setInvalid(true);
    }
  }

  /** kp, ki, kd as one PATCH, if every field holds a number and one of them is pending. */
  applyPid() {
    if (!this.pid || this.fields.kp.input.disabled) return Promise.resolve();
    const wanted = {};
    const asked = {};
    for (const k of PID) {
      const f = this.fields[k];
      const v = f.value;
      if (v === null) {
        f.setInvalid(true);
        this.message(`Not sent: ${k} "${f.input.value}" is not a number.`, "refused");
        return Promise.resolve();
      }
      wanted[k] = v;
      asked[k] = { value: v, unit: f.unit, changed: v !== f.active };
    }
    if (!PID.some((k) => asked[k].changed)) return Promise.resolve();
    const loop = this.pid;
    return this.send({ [loop]: wanted }, { [loop]: asked }, (res) => {
      this.lastIndex[loop] = res.index;
      for (const k of PID) this.fields[k].applied(res.gains[k]);
    });
  }

  applyLqr() {
    const weights = this.ui.weights.value;
    if (this.ui.weights.disabled || weights === "" || weights === this.lqrActive) return Promise.resolve();
    const before = this.lastLqr;
    this.lastLqr = weights; // the event carries K only, and may come before the answer: name it now
    this.lqrInFlight = true;
    return this.send({ lqr: { weights } }, { lqr: { weights: { value: weights, changed: true } } }, (res) => {
      this.lastIndex.lqr = res.index;
      this.lqrOwnIndex = res.index;
      this.lqrActive = weights;
      this.ui.weights.removeAttribute("aria-invalid");
      this.showLqr();
    }, () => {
      this.lastLqr = before;
    }).finally(() => {
      this.lqrInFlight = false;
    });
  }

  applySkyhook() {
    const f = this.sky;
    const v = f.value;
    if (f.input.disabled) return Promise.resolve();
    if (v === null) {
      f.setInvalid(true);
      this.message(`Not sent: c_sky "${f.input.value}" is not a number.`, "refused");
      return Promise.resolve();
    }
    if (v === f.active) return Promise.resolve();
    return this.send({ skyhook: { c_sky_Nspm: v } }, { skyhook: { c_sky_Nspm: { value: v, unit: f.unit, changed: true } } }, (res) => {
      this.lastIndex.skyhook = res.index;
      f.applied(res.gains.c_sky_Nspm);
    });
  }

  /** The text of a gain_change event for the log and the plot. */
  label(ev) {
    if (ev.loop === "lqr" && this.lastLqr) return `LQR ${this.lastLqr}`;
    return gainsLabel(ev.loop, ev.gains ?? {});
  }

  /** A gain_change event (stream or the run's record): log it once; the newest of its
   * loop is what acts. True the first time it is seen. */
  applyEvent(ev) {
    const key = `${ev.index}:${ev.loop}:${JSON.stringify(ev.gains)}`;
    const fresh = !this.logged.has(key);
    const gains = ev.gains ?? {};
    if (ev.index >= (this.lastIndex[ev.loop] ?? -1)) {
      this.lastIndex[ev.loop] = ev.index;
      if (this.pid && ev.loop === this.pid) for (const k of PID) this.fields[k].setActive(gains[k]);
      if (ev.loop === "skyhook") this.sky.setActive(gains.c_sky_Nspm);
      // a weight set changed elsewhere (another page, before a reload): its event has K only
      if (ev.loop === "lqr" && !this.lqrInFlight && ev.index !== this.lqrOwnIndex) {
        if (this.ui.weights.dataset.pending !== "true") this.ui.weights.value = "";
        this.lqrActive = "";
        this.showLqr();
      }
      if (fresh && this.live) this.refreshLimits();
    }
    if (fresh) {
      this.logged.add(key);
      const t = this.rate ? `t ${fmt(ev.index / this.rate)} s` : `tick ${ev.index}`;
      this.ui.log.append(el("li", { text: `${t} · ${ev.loop} · ${this.label(ev)}` }));
      this.ui.log.scrollTop = this.ui.log.scrollHeight;
    }
    this.showButtons();
    return fresh;
  }
}
