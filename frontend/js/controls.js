// Test control: the preset picker (built-in presets and the user presets saved on the
// server, in two groups), the scenario editor and its road preview, start, stop, and the
// e-stop (the header button and the Escape key, anywhere on the page).
//
// What Start sends: a built-in preset left unchanged starts by name ({"preset": …}); a user
// preset, or any edited scenario, as a scenario ({"scenario": …}), whose name is the run's
// name (a user preset's own name; "<preset>-edited" once edited, unless the user typed one).

import { api, ApiError } from "./api.js";
import { el } from "./dom.js";
import { ScenarioEditor } from "./editor.js";
import { RoadPreview } from "./preview.js";
import { userPresetApi, UserPresetsUi } from "./userpresets.js";

export class Controls {
  constructor(ui, session, toast) {
    this.ui = ui;
    this.session = session;
    this.toast = toast;
    this.presets = new Map(); // name -> {name, description, scenario?, user}
    this.presetName = null;
    this.dirty = false;
    this.preview = null;
    this.userUi = null;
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

  /** The road preview (`more.preview`, `more.previewStatus`) and the user-preset tools. */
  extend(uPlot, more) {
    this.preview = new RoadPreview(more.preview, more.previewStatus, uPlot, {
      onRefused: (entries) => this.editor.markPreviewErrors(entries.filter((f) => f.path !== "" && f.path !== "scenario")),
      onAccepted: () => this.editor.clearPreviewErrors(),
    });
    this.userUi = new UserPresetsUi(more, {
      current: () => {
        const p = this.presets.get(this.presetName);
        return { name: this.presetName, user: Boolean(p?.user), dirty: this.dirty, scenario: this.editor.value() };
      },
      existing: (name) => (this.presets.get(name)?.user ? this.presets.get(name) : null),
      onSaved: (name) => this.loadPresets(name),
      onDeleted: () => this.loadPresets(null, true),
    });
    if (this.presetName !== null) this.preview.schedule(this.editor.value());
  }

  get loaded() {
    return this.presets.size > 0;
  }

  /** Fetch both lists and fill the picker; select `select` (a name) or keep the current one. */
  async loadPresets(select = null, forget = false) {
    const builtIn = await api.presets();
    let user = [];
    try {
      user = await userPresetApi.list();
    } catch (err) {
      if (!(err instanceof ApiError)) throw err; // the server is away: the caller says so
      this.ui.presetInfo.textContent = `user presets: ${err.message}`;
    }
    const names = new Set(builtIn.map((p) => p.name));
    user = user.filter((p) => !names.has(p.name)); // a built-in name always means the built-in
    this.presets = new Map([...builtIn.map((p) => [p.name, { ...p, user: false }]),
      ...user.map((p) => [p.name, { ...p, user: true }])]);
    const group = (label, list) => el("optgroup", { label }, ...list.map((p) => new Option(p.name, p.name)));
    const sel = this.ui.preset;
    sel.replaceChildren(group("Built-in", builtIn), ...(user.length > 0 ? [group("Saved on this server", user)] : []));
    sel.dataset.userPresets = String(user.length);
    const keep = select ?? (!forget && this.presetName !== null && this.presets.has(this.presetName) ? this.presetName : builtIn[0]?.name);
    if (keep !== undefined) {
      sel.value = keep;
      if (this.presetName !== keep || select !== null || forget) await this.pick(keep);
    }
  }

  async pick(name) {
    const p = this.presets.get(name);
    if (!p) return;
    this.presetName = name;
    this.ui.presetInfo.textContent = p.description || (p.user ? "(saved on this server)" : "");
    this.ui.startError.textContent = "";
    if (p.user) {
      try {
        p.scenario = (await userPresetApi.get(name)).scenario;
      } catch (err) {
        this.ui.startError.textContent = `user preset ${name}: ${err instanceof ApiError ? String(err.detail) : err.message}`;
        return;
      }
      if (this.presetName !== name) return; // another pick came meanwhile
    }
    this.editor.load(p.scenario, name);
    this.setDirty(false);
    this.userUi?.update();
  }

  setDirty(dirty) {
    this.dirty = dirty;
    this.ui.edited.hidden = !dirty;
    this.preview?.schedule(this.editor.value());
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
    const problem = this.editor.firstProblem();
    if (problem !== null) {
      this.ui.editorBox.open = true;
      this.editor.focusFirstError();
      this.ui.startError.textContent = `Not started: ${problem.msg}`;
      return;
    }
    const preset = this.presets.get(this.presetName);
    const byName = !this.dirty && !preset?.user;
    const body = byName ? { preset: this.presetName } : { scenario: this.editor.value() };
    body.pace = this.ui.pace.value;
    const name = byName ? this.presetName : (body.scenario.name ?? "test");
    this.ui.start.disabled = true;
    try {
      const res = await api.start(body);
      this.session.update({ id: res.id, name, status: res.status });
    } catch (err) {
      this.ui.start.disabled = this.session.live;
      this.showStartError(err, byName);
    }
  }

  showStartError(err, byName) {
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
      if (byName) {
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
