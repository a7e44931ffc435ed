// Live tuning of the running test through PATCH /api/runs/{id}/gains: the PID loop it has
// (the voice coil's force loop, or the position loop of a position test), its LQR weight
// set, its skyhook damping. A change goes as soon as it is made (Enter, the arrows, leaving
// the field, or a pause in typing), one request at a time; the safety gate's refusal (409)
// is shown with its reason and the inputs go back to the gains that act.

import { api, ApiError } from "./api.js";
import { el, fmt } from "./dom.js";

const PID_UNITS = {
  force_pid: ["V/N", "V/(N·s)", "V·s/N"],
  position_pid: ["V/m", "V/(m·s)", "V·s/m"],
};
const FORCE_CONTROLLERS = new Set(["lqr", "skyhook", "force_pid"]);
const TYPE_PAUSE_MS = 700;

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
    this.pid = null; // {loop, applied: {kp, ki, kd}}
    this.lqrApplied = null;
    this.skyApplied = null;
    this.queue = Promise.resolve();
    this.pending = null; // PID gains sent, not answered yet
    this.typing = null;
    this.logged = new Set();
    this.lastLqr = null;
    for (const k of ["kp", "ki", "kd"]) {
      const input = ui[k];
      input.addEventListener("change", () => this.applyPid());
      input.addEventListener("keydown", (e) => {
        if (e.key === "Enter") this.applyPid();
      });
      input.addEventListener("input", () => {
        clearTimeout(this.typing);
        this.typing = setTimeout(() => this.applyPid(), TYPE_PAUSE_MS);
      });
    }
    ui.weights.addEventListener("change", () => this.applyLqr());
    ui.csky.addEventListener("change", () => this.applySkyhook());
    this.end(null);
  }

  /** A run went live: read its scenario and offer the loops it has. */
  async load(runId) {
    this.runId = runId;
    this.logged.clear();
    this.ui.log.replaceChildren();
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
    this.pid = pid ? { loop: pid.loop, applied: { kp: pid.gains.kp ?? 0, ki: pid.gains.ki ?? 0, kd: pid.gains.kd ?? 0 } } : null;
    this.lqrApplied = ctl.kind === "lqr" ? (ctl.weights ?? "") : null; // "": custom weights or K
    this.skyApplied = ctl.kind === "skyhook" ? ctl.c_sky_Nspm : null;
    // gains changed before this page saw the run (a reload or reconnect mid-run)
    for (const ev of run.events ?? []) if (ev.kind === "gain_change") this.applyEvent(ev);
    this.showApplied();
    const live = run.status === "queued" || run.status === "running";
    this.enable(live);
    const loops = [pid ? `${pid.loop === "force_pid" ? "voice-coil force loop" : "position loop"} (${pid.loop})` : null,
      ctl.kind === "lqr" ? "LQR weights" : null, ctl.kind === "skyhook" ? "skyhook damping" : null].filter(Boolean);
    this.ui.loop.textContent = loops.length
      ? `Run ${runId} (${run.name}): ${loops.join(", ")}.`
      : `Run ${runId} (${run.name}) has no live gains (controller ${ctl.kind}).`;
    this.message("", "");
    return run.events ?? [];
  }

  enable(live) {
    const on = live && this.runId !== null;
    for (const k of ["kp", "ki", "kd"]) this.ui[k].disabled = !(on && this.pid);
    this.ui.weights.disabled = !(on && this.lqrApplied !== null);
    this.ui.csky.disabled = !(on && this.skyApplied !== null);
  }

  /** The run ended (or none yet): nothing to tune; the log stays. */
  end(status) {
    clearTimeout(this.typing);
    this.enable(false);
    if (status !== null) this.ui.loop.textContent = `Run ${this.runId} ${status}: no test running.`;
  }

  showApplied() {
    const units = this.pid ? PID_UNITS[this.pid.loop] : ["", "", ""];
    ["kp", "ki", "kd"].forEach((k, i) => {
      this.ui[k].value = this.pid ? String(this.pid.applied[k]) : "";
      this.ui[k].removeAttribute("aria-invalid");
      this.ui.units[k].textContent = units[i] ? `[${units[i]}]` : "";
    });
    this.ui.weights.value = this.lqrApplied ?? "";
    this.ui.csky.value = this.skyApplied === null ? "" : String(this.skyApplied);
  }

  message(text, kind) {
    this.ui.msg.textContent = text;
    this.ui.msg.className = `tune-msg ${kind}`;
  }

  /** One PATCH at a time, in order. */
  send(body, onOk, onRefused) {
    const runId = this.runId;
    this.queue = this.queue.then(async () => {
      if (runId !== this.runId) return;
      try {
        const res = await api.gains(runId, body);
        onOk(res);
        const t = this.rate ? ` (t = ${fmt(res.index / this.rate)} s)` : "";
        this.message(`Applied from tick ${res.index}${t}.`, "ok");
        this.ui.msg.title = res.gate ?? "";
      } catch (err) {
        onRefused();
        if (err instanceof ApiError && err.status === 409) {
          this.message(`Refused: ${err.detail}`, "refused");
        } else if (err instanceof ApiError && err.status === 422) {
          const fields = err.fieldErrors();
          for (const f of fields) {
            const key = f.path.split(".").pop();
            if (this.ui[key]) this.ui[key].setAttribute("aria-invalid", "true");
          }
          this.message(`Not accepted: ${fields.map((f) => f.msg).join("; ")}`, "refused");
        } else {
          this.message(`Not applied: ${err.message}`, "refused");
        }
      }
    });
    return this.queue;
  }

  applyPid() {
    clearTimeout(this.typing);
    if (!this.pid || this.ui.kp.disabled) return Promise.resolve();
    const wanted = {};
    for (const k of ["kp", "ki", "kd"]) {
      const s = this.ui[k].value.trim();
      const v = Number(s);
      if (s === "" || !Number.isFinite(v)) return Promise.resolve(); // still typing
      wanted[k] = v;
    }
    const a = this.pid.applied;
    if (wanted.kp === a.kp && wanted.ki === a.ki && wanted.kd === a.kd) return Promise.resolve();
    if (this.pending && wanted.kp === this.pending.kp && wanted.ki === this.pending.ki && wanted.kd === this.pending.kd) {
      return this.queue;
    }
    this.pending = wanted;
    const loop = this.pid.loop;
    return this.send({ [loop]: wanted }, (res) => {
      this.pending = null;
      this.pid.applied = { kp: res.gains.kp, ki: res.gains.ki, kd: res.gains.kd };
      for (const k of ["kp", "ki", "kd"]) this.ui[k].removeAttribute("aria-invalid");
    }, () => {
      this.pending = null;
      this.showApplied();
    });
  }

  applyLqr() {
    const weights = this.ui.weights.value;
    if (weights === "" || weights === this.lqrApplied) return Promise.resolve();
    this.lastLqr = weights; // the event carries K only: name it after what was asked
    return this.send({ lqr: { weights } }, () => {
      this.lqrApplied = weights;
    }, () => this.showApplied());
  }

  applySkyhook() {
    const v = Number(this.ui.csky.value);
    if (this.ui.csky.value.trim() === "" || !Number.isFinite(v) || v === this.skyApplied) return Promise.resolve();
    return this.send({ skyhook: { c_sky_Nspm: v } }, () => {
      this.skyApplied = v;
    }, () => this.showApplied());
  }

  /** The text of a gain_change event for the log and the plot. */
  label(ev) {
    if (ev.loop === "lqr" && this.lastLqr) return `LQR ${this.lastLqr}`;
    return gainsLabel(ev.loop, ev.gains ?? {});
  }

  /** A gain_change event (stream or the run's record): log it once and note what acts. */
  applyEvent(ev) {
    const key = `${ev.index}:${ev.loop}:${JSON.stringify(ev.gains)}`;
    if (this.logged.has(key)) return false;
    this.logged.add(key);
    const gains = ev.gains ?? {};
    if (this.pid && ev.loop === this.pid.loop) this.pid.applied = { kp: gains.kp, ki: gains.ki, kd: gains.kd };
    if (ev.loop === "skyhook") this.skyApplied = gains.c_sky_Nspm;
    const label = this.label(ev);
    const t = this.rate ? `t ${fmt(ev.index / this.rate)} s` : `tick ${ev.index}`;
    this.ui.log.append(el("li", { text: `${t} · ${ev.loop} · ${label}` }));
    this.ui.log.scrollTop = this.ui.log.scrollHeight;
    return true;
  }
}
