// User presets on the server (docs/api.md §Scenarios): "Save as preset…" (a name and a
// description, PUT /api/user-presets/{name}), "Delete" for a user preset (asked twice),
// "Export JSON" (a download of the preset document) and "Import JSON" (a preset file read
// here, then saved under the name in the form, and selected). The document:
//   {"format": "quartercar-preset", "version": 1, "name", "description", "scenario"}
// The saved scenario carries the preset's name, so that its runs are stored under it. The
// server validates the scenario as a run's; its refusal is shown in the form.

import { ApiError, call } from "./api.js";
import { downloadBlob, el } from "./dom.js";

export const FORMAT = "quartercar-preset";
export const NAME_RULE = /^[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}$/;
const CONFIRM_MS = 4000;

export const userPresetApi = {
  list: () => call("GET", "api/user-presets"),
  get: (name) => call("GET", `api/user-presets/${encodeURIComponent(name)}`),
  put: (name, body) => call("PUT", `api/user-presets/${encodeURIComponent(name)}`, body),
  remove: (name) => call("DELETE", `api/user-presets/${encodeURIComponent(name)}`),
  downloadUrl: (name) => `api/user-presets/${encodeURIComponent(name)}?download=1`,
};

/** The preset document of a scenario, as the server stores it. */
export function presetDocument(name, description, scenario) {
  return { format: FORMAT, version: 1, name, description, scenario: { ...scenario, name } };
}

/** A preset file's text as {name, description, scenario}, or throws an Error saying why not. */
export function readPresetFile(text) {
  let doc;
  try {
    doc = JSON.parse(text);
  } catch (err) {
    throw new Error(`not JSON: ${err.message}`);
  }
  if (doc === null || typeof doc !== "object" || doc.format !== FORMAT) {
    throw new Error(`not a preset file: "format" must be "${FORMAT}"`);
  }
  if (doc.version !== 1) throw new Error(`preset file version ${doc.version}; this page reads version 1`);
  if (doc.scenario === null || typeof doc.scenario !== "object" || Array.isArray(doc.scenario)) {
    throw new Error('the file has no "scenario" object');
  }
  return { name: typeof doc.name === "string" ? doc.name : "", description: typeof doc.description === "string" ? doc.description : "", scenario: doc.scenario };
}

export class UserPresetsUi {
  /**
   * @param ui {save, del, exportJson, importJson, msg, form, formTitle, name, description, formError, cancel}
   * @param current () => {name, user: bool, dirty: bool, scenario}: the picked preset and the
   *   editor's scenario
   * @param existing (name) => the listed user preset of that name ({description}) or null
   * @param onSaved async (name) => void: reload the list and select it
   * @param onDeleted async (name) => void
   */
  constructor(ui, { current, existing, onSaved, onDeleted }) {
    this.ui = ui;
    this.current = current;
    this.existing = existing;
    this.replacing = null; // the name the user agreed to replace (Save pressed twice)
    this.onSaved = onSaved;
    this.onDeleted = onDeleted;
    this.importing = null; // {scenario} while the form saves an imported file
    this.confirmTimer = null;
    ui.save.addEventListener("click", () => this.openSave());
    ui.del.addEventListener("click", () => this.remove());
    ui.exportJson.addEventListener("click", () => this.exportJson());
    ui.importJson.addEventListener("change", () => this.importFile());
    ui.cancel.addEventListener("click", () => this.closeForm());
    ui.form.addEventListener("submit", (e) => {
      e.preventDefault();
      this.submit();
    });
    ui.name.addEventListener("input", () => {
      this.replacing = null;
      this.ui.formError.textContent = "";
      this.checkName();
    });
  }

  /** Enable Delete for a user preset only. */
  update() {
    const cur = this.current();
    this.ui.del.disabled = !(cur.user && cur.name);
    this.resetDelete();
  }

  openForm(title, name, description) {
    this.ui.formTitle.textContent = title;
    this.ui.name.value = name;
    this.ui.description.value = description;
    this.ui.formError.textContent = "";
    this.replacing = null;
    this.ui.form.hidden = false;
    this.checkName();
    this.ui.name.focus();
    this.ui.name.select();
  }

  closeForm() {
    this.ui.form.hidden = true;
    this.importing = null;
    this.ui.importJson.value = "";
  }

  openSave() {
    const cur = this.current();
    this.importing = null;
    const name = cur.scenario.name && NAME_RULE.test(cur.scenario.name) ? cur.scenario.name : "";
    this.openForm("Save the scenario as a preset", name, "");
  }

  checkName() {
    const ok = NAME_RULE.test(this.ui.name.value);
    this.ui.name.setAttribute("aria-invalid", String(!ok && this.ui.name.value !== ""));
    return ok;
  }

  async submit() {
    const name = this.ui.name.value.trim();
    this.ui.name.value = name;
    if (!this.checkName()) {
      this.ui.formError.textContent = "The name must be 1 to 100 letters, digits, '.', '_' or '-', the first not '.'.";
      this.ui.name.setAttribute("aria-invalid", "true");
      return;
    }
    const old = this.existing(name);
    if (old && this.replacing !== name) {
      this.replacing = name;
      if (this.ui.description.value.trim() === "") this.ui.description.value = old.description ?? "";
      this.ui.formError.textContent = `A user preset ${name} exists: press Save again to replace it.`;
      return;
    }
    const scenario = this.importing ? this.importing.scenario : this.current().scenario;
    const description = this.ui.description.value.trim();
    this.ui.formError.textContent = "";
    try {
      await userPresetApi.put(name, { description, scenario: { ...scenario, name } });
    } catch (err) {
      this.ui.formError.textContent = this.refusal(err);
      return;
    }
    this.closeForm();
    this.ui.msg.textContent = `Saved as ${name}.`;
    await this.onSaved(name);
  }

  refusal(err) {
    if (!(err instanceof ApiError)) return `could not reach the server: ${err.message}`;
    const fields = err.fieldErrors();
    if (fields.length > 0) return `The server refuses it: ${fields.map((f) => f.msg).join("; ")}`;
    return String(err.detail);
  }

  resetDelete() {
    clearTimeout(this.confirmTimer);
    this.ui.del.textContent = "Delete";
    this.ui.del.classList.remove("confirm");
    delete this.ui.del.dataset.confirm;
  }

  async remove() {
    const cur = this.current();
    if (!cur.user) return;
    if (this.ui.del.dataset.confirm !== "1") {
      this.ui.del.dataset.confirm = "1";
      this.ui.del.textContent = `Delete ${cur.name}?`;
      this.ui.del.classList.add("confirm");
      this.confirmTimer = setTimeout(() => this.resetDelete(), CONFIRM_MS);
      return;
    }
    this.resetDelete();
    try {
      await userPresetApi.remove(cur.name);
      this.ui.msg.textContent = `Deleted ${cur.name}.`;
    } catch (err) {
      this.ui.msg.textContent = this.refusal(err);
      if (!(err instanceof ApiError && err.status === 404)) return;
    }
    await this.onDeleted(cur.name);
  }

  exportJson() {
    const cur = this.current();
    if (cur.user && !cur.dirty) {
      const a = el("a", { href: userPresetApi.downloadUrl(cur.name), download: `${cur.name}.json` });
      document.body.append(a);
      a.click();
      a.remove();
      return;
    }
    const name = cur.scenario.name && NAME_RULE.test(cur.scenario.name) ? cur.scenario.name : "scenario";
    const doc = presetDocument(name, "", cur.scenario);
    downloadBlob(`${name}.json`, new Blob([`${JSON.stringify(doc, null, 1)}\n`], { type: "application/json" }));
  }

  async importFile() {
    const file = this.ui.importJson.files?.[0];
    if (!file) return;
    let doc;
    try {
      doc = readPresetFile(await file.text());
    } catch (err) {
      this.closeForm();
      this.ui.msg.textContent = `${file.name}: ${err.message}`;
      return;
    }
    this.ui.msg.textContent = "";
    this.openForm(`Import ${file.name} as a preset`, doc.name, doc.description);
    this.importing = { scenario: doc.scenario };
  }
}
