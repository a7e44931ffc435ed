// The Runs tab's filter bar and pager: what part of the run list GET /api/runs is asked for.
//
// Filters: name (a part of it, any case; sent 300 ms after the last key), status, controller,
// and a day range from–to in the browser's local time, sent as the UTC instants the server
// compares created_at with: since = the start of the "from" day, until = the start of the
// day after "to" (the server's until is exclusive), so both days are included. Any change
// goes back to the first page. The pager: page size 25/50/100, prev/next, and the text
// "runs 26–50 of 250" from the offset, the rows shown and the server's X-Total-Count.

const NAME_DELAY_MS = 300;
export const PAGE_SIZES = [25, 50, 100];

/** "2026-12-17" (a local day) plus `days` -> its local midnight as an ISO 8601 UTC instant; "" for none. */
export function localDayStart(day, days = 0) {
  const m = /^(\d{4})-(\d{2})-(\d{2})$/.exec(day ?? "");
  if (!m) return "";
  return new Date(Number(m[1]), Number(m[2]) - 1, Number(m[3]) + days).toISOString();
}

/** The pager's text: "runs 26–50 of 250", "runs 1–3 of 3", "no runs" (or "no runs match"). */
export function pageInfo(offset, shown, total, filtered) {
  if (total === 0) return filtered ? "no runs match the filters" : "no runs";
  if (shown === 0) return `no runs here (${total} in all)`;
  return `runs ${offset + 1}–${offset + shown} of ${total}`;
}

export class RunFilters {
  /** ui: {form, name, status, controller, since, until, clear, error, prev, next, info, size}; onChange() asks for a new list. */
  constructor(ui, onChange) {
    this.ui = ui;
    this.onChange = onChange;
    this.offset = 0;
    this.size = PAGE_SIZES[0];
    this.total = 0;
    this.timer = null;
    ui.form.addEventListener("submit", (e) => {
      e.preventDefault();
      this.changed();
    });
    ui.name.addEventListener("input", () => {
      clearTimeout(this.timer);
      this.timer = setTimeout(() => this.changed(), NAME_DELAY_MS);
    });
    for (const input of [ui.status, ui.controller, ui.since, ui.until]) input.addEventListener("change", () => this.changed());
    ui.form.addEventListener("reset", () => setTimeout(() => this.changed(), 0)); // after the form clears
    ui.size.addEventListener("change", () => {
      this.size = Number(ui.size.value);
      this.offset = 0;
      this.onChange();
    });
    ui.prev.addEventListener("click", () => this.goto(this.offset - this.size));
    ui.next.addEventListener("click", () => this.goto(this.offset + this.size));
  }

  changed() {
    clearTimeout(this.timer);
    this.offset = 0;
    this.onChange();
  }

  goto(offset) {
    this.offset = Math.max(0, offset);
    this.onChange();
  }

  /** The filters as GET /api/runs query parameters (empty ones left out by the caller). */
  filters() {
    const u = this.ui;
    return {
      name: u.name.value.trim(),
      status: u.status.value,
      controller: u.controller.value,
      since: localDayStart(u.since.value),
      until: localDayStart(u.until.value, 1),
    };
  }

  filtered() {
    return Object.values(this.filters()).some((v) => v !== "");
  }

  /** The query of the page to show: the filters, limit and offset. */
  query() {
    return { ...this.filters(), limit: this.size, offset: this.offset };
  }

  /** After an answer: `shown` rows of `total`. False when the page is past the end (after deletes): the caller asks again. */
  showPage(shown, total) {
    this.total = total;
    if (shown === 0 && this.offset > 0 && total > 0) {
      this.offset = Math.max(0, Math.floor((total - 1) / this.size) * this.size);
      return false;
    }
    this.ui.info.textContent = pageInfo(this.offset, shown, total, this.filtered());
    this.ui.prev.disabled = this.offset === 0;
    this.ui.next.disabled = this.offset + shown >= total;
    this.showError(null);
    return true;
  }

  /** A 422 of the list (ApiError) next to the filters, the field named; null clears it. */
  showError(err) {
    const u = this.ui;
    for (const input of [u.name, u.status, u.controller, u.since, u.until]) input.removeAttribute("aria-invalid");
    if (err === null) {
      u.error.textContent = "";
      return;
    }
    const fields = err.fieldErrors();
    const input = { name: u.name, status: u.status, controller: u.controller, since: u.since, until: u.until };
    for (const f of fields) input[f.path]?.setAttribute("aria-invalid", "true");
    u.error.textContent = fields.length > 0 ? fields.map((f) => f.msg).join("; ") : `could not list the runs: ${err.message}`;
  }
}
