// Editing a stored run from the Runs tab: a dialog for its name and notes (saved with PATCH
// /api/runs/{id}; the server's 422 is shown next to the field it names and the dialog stays
// open), and a confirmation before DELETE /api/runs/{id} (a live run's delete button is
// disabled; should the server still answer 409, its reason is shown in the dialog). After a
// change the list is asked again (onDone).

import { editRun, deleteRun } from "./runapi.js";

export class RunEditor {
  /** ui: {edit, form, title, name, notes, nameErr, notesErr, err, cancel, del, delWhat, delErr, delConfirm, delCancel}. */
  constructor(ui, { onEdited = () => {}, onDeleted = () => {} } = {}) {
    this.ui = ui;
    this.onEdited = onEdited;
    this.onDeleted = onDeleted;
    this.run = null;
    this.busy = false;
    ui.form.addEventListener("submit", (e) => {
      e.preventDefault();
      this.save();
    });
    ui.cancel.addEventListener("click", () => ui.edit.close());
    ui.delConfirm.closest("form").addEventListener("submit", (e) => {
      e.preventDefault();
      this.confirmDelete();
    });
    ui.delCancel.addEventListener("click", () => ui.del.close());
  }

  clearErrors() {
    const u = this.ui;
    for (const [input, err] of [[u.name, u.nameErr], [u.notes, u.notesErr]]) {
      input.removeAttribute("aria-invalid");
      err.textContent = "";
    }
    u.err.textContent = "";
  }

  /** Open the dialog for `run` ({id, name, notes}), the name field focused (or the notes). */
  open(run, focus = "name") {
    const u = this.ui;
    this.run = run;
    this.clearErrors();
    u.title.textContent = `Run ${run.id}`;
    u.name.value = run.name;
    u.notes.value = run.notes ?? "";
    u.edit.showModal();
    (focus === "notes" ? u.notes : u.name).focus();
  }

  async save() {
    if (this.busy || this.run === null) return;
    const u = this.ui;
    const changes = {};
    if (u.name.value !== this.run.name) changes.name = u.name.value;
    if (u.notes.value !== (this.run.notes ?? "")) changes.notes = u.notes.value;
    if (Object.keys(changes).length === 0) {
      u.edit.close();
      return;
    }
    this.clearErrors();
    this.busy = true;
    u.form.dataset.saving = "true";
    try {
      const run = await editRun(this.run.id, changes);
      u.edit.close();
      this.onEdited(run);
    } catch (err) {
      const fields = err.fieldErrors ? err.fieldErrors() : [];
      const targets = { name: [u.name, u.nameErr], notes: [u.notes, u.notesErr] };
      let shown = false;
      for (const f of fields) {
        const target = targets[f.path];
        if (!target) continue;
        target[0].setAttribute("aria-invalid", "true");
        target[1].textContent = f.msg;
        shown = true;
      }
      if (!shown) u.err.textContent = `not saved: ${fields.map((f) => f.msg).join("; ") || err.message}`;
    } finally {
      this.busy = false;
      delete u.form.dataset.saving;
    }
  }

  /** Ask before deleting `run` ({id, name}). */
  askDelete(run) {
    const u = this.ui;
    this.run = run;
    u.delErr.textContent = "";
    u.delWhat.textContent = `Delete run ${run.id} “${run.name}” with its trace and events? This cannot be undone.`;
    u.delConfirm.disabled = false;
    u.del.showModal();
    u.delCancel.focus();
  }

  async confirmDelete() {
    if (this.busy || this.run === null) return;
    const u = this.ui;
    const id = this.run.id;
    this.busy = true;
    u.delConfirm.disabled = true;
    try {
      await deleteRun(id);
      u.del.close();
      this.onDeleted(id);
    } catch (err) {
      if (err.status === 404) { // gone already: the list is out of date
        u.del.close();
        this.onDeleted(id);
      } else {
        u.delErr.textContent = `not deleted: ${err.message}`;
      }
    } finally {
      this.busy = false;
      u.delConfirm.disabled = false;
    }
  }
}
