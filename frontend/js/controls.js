// Test control: the preset picker, the scenario editor's start, stop, and the e-stop (the
// header button and the Escape key, anywhere on the page). A preset unchanged in the
// editor starts by name ({"preset": …}); an edited one as a scenario.

import { api, ApiError } from "./api.js";
import { ScenarioEditor } from "./editor.js";

export class Controls {
  constructor(ui, session, toast) {
    this.ui = ui;
    this.session = session;
    this.toast = toast;
    this.presets = new Map();
    this.presetName = null;
    this.dirty = false;
    this.editor = new ScenarioEditor(ui.form, { onEdit: () => this.setDirty(true) });
    ui.preset.addEventListener("change", () => this.pick(ui.preset.value));
    ui.start.addEventListener("click", () => this.start());
    ui.stop.addEventListener("click", () => this.stop());
    ui.estop.addEventListener("click", () => this.estop());
    ui.pace.addEventListener("change", () => this.clearPaceError());
    document.addEventListener("keydown", (e) => {
      if (e.key === "Escape" && !e.repeat) this.estop();
    }, { capture: true });
    session.onChange((run) => this.setLive(session.live, run));
  }

  get loaded() {
    return this.presets.size > 0;
  }

  async loadPresets() {
    const list = await api.presets();
    this.presets = new Map(list.map((p) => [p.name, p]));
    const sel = this.ui.preset;
    sel.replaceChildren(...list.map((p) => new Option(p.name, p.name)));
    const keep = this.presetName !== null && this.presets.has(this.presetName) ? this.presetName : list[0]?.name;
    if (keep !== undefined) {
      sel.value = keep;
      if (this.presetName !== keep) this.pick(keep);
    }
  }

  pick(name) {
    const p = this.presets.get(name);
    if (!p) return;
    this.presetName = name;
    this.ui.presetInfo.textContent = p.description;
    this.editor.load(p.scenario);
    this.ui.startError.textContent = "";
    this.setDirty(false);
  }

  setDirty(dirty) {
    this.dirty = dirty;
    this.ui.edited.hidden = !dirty;
  }

  setLive(live) {
    this.ui.start.disabled = live;
    this.ui.stop.disabled = !live;
  }

  clearPaceError() {
    this.ui.paceError.textContent = "";
    this.ui.pace.removeAttribute("aria-invalid");
  }

  async start() {
    this.editor.clearErrors();
    this.clearPaceError();
    this.ui.startError.textContent = "";
    if (this.presetName === null) return;
    const body = this.dirty ? { scenario: this.editor.value() } : { preset: this.presetName };
    body.pace = this.ui.pace.value;
    const name = this.dirty ? (body.scenario.name ?? "test") : this.presetName;
    this.ui.start.disabled = true;
    try {
      const res = await api.start(body);
      this.session.update({ id: res.id, name, status: res.status });
    } catch (err) {
      this.ui.start.disabled = this.session.live;
      this.showStartError(err);
    }
  }

  showStartError(err) {
    if (!(err instanceof ApiError)) {
      this.ui.startError.textContent = `could not reach the server: ${err.message}`;
      return;
    }
    const fields = err.fieldErrors();
    if (fields.length === 0) {
      this.ui.startError.textContent = typeof err.detail === "string" ? err.detail : err.message;
      return;
    }
    const forEditor = [];
    for (const f of fields) {
      if (f.path === "pace") {
        this.ui.paceError.textContent = f.msg;
        this.ui.pace.setAttribute("aria-invalid", "true");
      } else if (f.path === "preset" || f.path === "") {
        this.ui.startError.textContent = f.msg;
      } else {
        forEditor.push(f);
      }
    }
    if (forEditor.length > 0) {
      if (!this.dirty) {
        // a preset the server refused by name: show it as the scenario it is
        this.ui.startError.textContent = forEditor.map((f) => f.msg).join("; ");
        return;
      }
      this.ui.editorBox.open = true;
      this.editor.showErrors(forEditor);
      this.editor.focusFirstError();
      this.ui.startError.textContent = "The server refused the scenario: see the marked fields.";
    }
  }

  async stop() {
    const run = this.session.run;
    if (run === null) return;
    try {
      const res = await api.stop(run.id);
      this.session.update({ id: run.id, status: res.status });
    } catch (err) {
      this.ui.startError.textContent = err instanceof ApiError ? String(err.detail) : err.message;
    }
  }

  async estop() {
    try {
      const res = await api.estop();
      if (res.run === null) this.toast("E-stop pressed: nothing was running.");
      else this.toast(`E-stop: run ${res.run} stopped, actuator at zero.`);
    } catch (err) {
      this.toast(`E-STOP DID NOT REACH THE SERVER: ${err.message}`, true);
    }
  }
}
