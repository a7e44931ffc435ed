// Design analysis from the server: the Bode plot of H_A, H_RS, H_TD (passive against LQR
// at the chosen weights, GET /api/bode), natural frequencies and mode shapes (GET
// /api/modes) and the LQR gain (GET /api/lqr). Loaded when the tab is first opened; the
// parts attached with `attach` (the recorded run's frequency view, frequency.js) are shown
// with it.

import { api, ApiError } from "./api.js";
import { el, fmt } from "./dom.js";
import { bodePlots } from "./plots.js";

const UNITS = { H_A: "1/s", H_RS: "s", H_TD: "s" };
const CUSTOM = ["q_rattle", "q_tire", "r_force"];

export class Analysis {
  constructor(ui, uPlot) {
    this.ui = ui;
    this.uPlot = uPlot;
    this.loaded = false;
    this.modes = null;
    this.bode = null;
    this.plots = [];
    this.seq = 0;
    this.parts = [];
    ui.form.addEventListener("submit", (e) => {
      e.preventDefault();
      this.update();
    });
    ui.weights.addEventListener("change", () => {
      ui.custom.hidden = ui.weights.value !== "custom";
      this.update();
    });
    ui.which.addEventListener("change", () => this.draw());
    for (const k of CUSTOM) ui[k].addEventListener("change", () => this.update());
  }

  /** Another part of the tab (an object with show()), shown whenever the tab is. */
  attach(part) {
    this.parts.push(part);
  }

  /** The natural frequencies [Hz] of GET /api/modes once loaded (else none). */
  modesHz() {
    return this.modes?.natural_frequencies_hz ?? [];
  }

  show() {
    for (const part of this.parts) part.show();
    if (!this.loaded) return this.update();
    this.draw(); // the width may have changed while hidden
    return Promise.resolve();
  }

  weightsQuery() {
    if (this.ui.weights.value !== "custom") return { weights: this.ui.weights.value };
    return Object.fromEntries(CUSTOM.map((k) => [k, this.ui[k].value.trim()]));
  }

  clearErrors() {
    for (const k of [...CUSTOM, "all"]) this.ui.errors[k].textContent = "";
    for (const k of CUSTOM) this.ui[k].removeAttribute("aria-invalid");
  }

  async update() {
    const seq = ++this.seq;
    this.clearErrors();
    const q = this.weightsQuery();
    try {
      const [bode, lqr, modes] = await Promise.all([
        api.bode(q, { f_min: 0.1, f_max: 100, points: 400 }), api.lqr(q), this.modes ?? api.modes()]);
      if (seq !== this.seq) return;
      this.bode = bode;
      this.modes = modes;
      this.loaded = true;
      this.draw();
      this.renderModes();
      this.renderLqr(lqr);
    } catch (err) {
      if (seq !== this.seq) return;
      this.showError(err);
    }
  }

  showError(err) {
    const fields = err instanceof ApiError ? err.fieldErrors() : [];
    if (fields.length === 0) {
      this.ui.errors.all.textContent = err instanceof ApiError ? String(err.detail) : err.message;
      return;
    }
    for (const f of fields) {
      const key = f.path.split(".").pop();
      if (CUSTOM.includes(key)) {
        this.ui.errors[key].textContent = f.msg;
        this.ui[key].setAttribute("aria-invalid", "true");
      } else {
        this.ui.errors.all.textContent = f.msg;
      }
    }
  }

  draw() {
    if (this.bode === null || this.ui.plot.offsetParent === null) return;
    for (const p of this.plots) p.destroy();
    this.plots = [];
    if (this.uPlot === null) {
      this.ui.plot.textContent = "uPlot missing: run ./run once";
      return;
    }
    const which = this.ui.which.value;
    const label = this.ui.weights.value === "custom" ? "LQR (custom weights)" : `LQR ${this.ui.weights.value}`;
    const hz = this.modes?.natural_frequencies_hz ?? [];
    this.plots = bodePlots(this.uPlot, this.ui.plot, this.bode, which, UNITS[which], hz, label);
  }

  renderModes() {
    const m = this.modes;
    const coords = m.coordinates ?? ["zs", "zu"];
    const head = el("tr", {}, el("th", { scope: "col", text: "mode" }), el("th", { scope: "col", class: "num", text: "ω [rad/s]" }),
      el("th", { scope: "col", class: "num", text: "f [Hz]" }),
      ...coords.map((c) => el("th", { scope: "col", class: "num", text: `${c} [1/√kg]` })), el("th", { scope: "col", text: "masses move" }));
    const rows = m.natural_frequencies_rad_s.map((w, i) => {
      const shape = m.mode_shapes[i];
      const together = shape[0] * shape[1] > 0;
      return el("tr", {}, el("td", { text: String(i + 1) }), el("td", { class: "num", text: fmt(w) }),
        el("td", { class: "num", text: fmt(m.natural_frequencies_hz[i]) }),
        ...shape.map((v) => el("td", { class: "num", text: fmt(v) })),
        el("td", { text: together ? "in phase" : "in opposition" }));
    });
    this.ui.modes.replaceChildren(el("thead", {}, head), el("tbody", {}, ...rows));
  }

  renderLqr(lqr) {
    const units = ["N/m", "N·s/m", "N/m", "N·s/m"];
    const rows = lqr.state.map((s, i) => el("tr", {}, el("td", { text: `K[${i}] (${s})` }),
      el("td", { class: "num", text: fmt(lqr.K[i]) }), el("td", { text: units[i] ?? "" })));
    const poles = lqr.closed_loop_poles.map(([re, im]) => `${fmt(re)} ${im < 0 ? "−" : "+"} ${fmt(Math.abs(im))}j`);
    rows.push(el("tr", {}, el("td", { text: "closed-loop poles [1/s]" }), el("td", { colspan: 2, text: poles.join(", ") })));
    this.ui.lqr.replaceChildren(el("tbody", {}, ...rows));
  }
}
