// The run this page follows: the live one, or the last one it saw. Many sources tell its
// status (the start answer, hello / run_started, end events, polling, the run list) in any
// order; a status only moves forward (queued -> running -> a final one), so a late answer
// never undoes a newer one.

import { LIVE_STATUSES } from "./api.js";

const RANK = { queued: 0, running: 1 };
const rank = (status) => RANK[status] ?? 2;

export class Session {
  constructor() {
    this.run = null; // {id, name, status}
    this.listeners = [];
  }

  onChange(fn) {
    this.listeners.push(fn);
  }

  get live() {
    return this.run !== null && LIVE_STATUSES.has(this.run.status);
  }

  /**
   * Merge what a source says about run `id`. Another id replaces the run: only the sources
   * that know what is live now (the start answer, hello, run_started, an end event) name
   * another run; polling and the run list speak of the followed one only.
   */
  update({ id, name, status }) {
    const prev = this.run;
    if (prev !== null && id === prev.id) {
      if (rank(status) < rank(prev.status)) return;
      if (status === prev.status && (name === undefined || name === prev.name)) return;
      this.run = { ...prev, status, name: name ?? prev.name };
    } else {
      this.run = { id, name: name ?? `run ${id}`, status };
    }
    for (const fn of this.listeners) fn(this.run, prev);
  }
}
