// The run history (GET /api/runs), a page at a time: filters and pager (runfilters.js), the
// name, notes, controller and starting gains of each run, its CSV and JSON sidecar links, and
// edit/delete (runedit.js). Tick two or more runs, on any pages, to overlay a channel of
// their traces (their CSVs, parsed here: parsing is not physics) and to see all their metrics
// side by side. The table scrolls inside its box, both ways; the files-and-edit column stays
// at its right edge.

import { api, LIVE_STATUSES } from "./api.js";
import { el, fmt } from "./dom.js";
import { overlayPlot } from "./plots.js";
import { csvUrl, listRuns, metadataUrl } from "./runapi.js";
import { RunEditor } from "./runedit.js";
import { RunFilters } from "./runfilters.js";

/** Key metrics of the table: [metric, scale for display]. */
const KEY_METRICS = [["rms_acc_s", 1], ["rms_acc_s_wk", 1], ["peak_zsusp", 1000], ["rms_f_tire_rel", 1], ["peak_f_act", 1]];

/** CSV text of GET /api/runs/{id}/csv -> {columns, data: {name: Float64Array}, n}. */
export function parseCsv(text) {
  const lines = text.split("\n");
  while (lines.length > 0 && lines[lines.length - 1].trim() === "") lines.pop();
  if (lines.length === 0) return { columns: [], data: {}, n: 0 };
  const columns = lines[0].trim().split(",");
  const n = lines.length - 1;
  const cols = columns.map(() => new Float64Array(n));
  for (let i = 0; i < n; i++) {
    const cells = lines[i + 1].split(",");
    for (let c = 0; c < columns.length; c++) cols[c][i] = Number(cells[c]); // "nan" -> NaN
  }
  return { columns, data: Object.fromEntries(columns.map((c, i) => [c, cols[i]])), n };
}

function localTime(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return iso;
  const pad = (v) => String(v).padStart(2, "0");
  return `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())} ${pad(d.getHours())}:${pad(d.getMinutes())}:${pad(d.getSeconds())}`;
}

/** A loop's gains as short text: "kp 0.4 ki 40 kd 0", "ride-moderate", "K [−1080 158.9 …]". */
function loopText(gains) {
  if (gains === null || typeof gains !== "object") return String(gains);
  return Object.entries(gains).map(([k, v]) => {
    if (k === "weights") return String(v);
    if (Array.isArray(v)) return `${k} [${v.map((x) => fmt(x)).join(" ")}]`;
    return `${k.replace("derivative_filter_hz", "fd")} ${typeof v === "number" ? fmt(v) : v}`;
  }).join(" ");
}

/** The row's gains summary {loop: gains} as "force_pid: kp 0.4 … · lqr: ride-moderate"; "–" for none. */
export function gainsText(gains) {
  // the controller's own first, then the force loop under it
  const loops = Object.entries(gains ?? {}).sort(([a], [b]) => (a === "force_pid") - (b === "force_pid"));
  if (loops.length === 0) return "–";
  return loops.map(([loop, g]) => `${loop}: ${loopText(g)}`).join(" · ");
}

const $ = (id) => document.getElementById(id);

export class RunList {
  constructor(ui, uPlot, { units = () => ({}), onRuns = () => {} } = {}) {
    this.ui = ui;
    this.uPlot = uPlot;
    this.units = units;
    this.onRuns = onRuns;
    this.selected = new Set(); // run ids ticked, on any page
    this.runs = [];
    this.cache = new Map(); // run id -> parsed CSV (final runs only)
    this.compared = [];
    this.refreshing = null;
    this.again = false;
    this.plot = null;
    this.filters = new RunFilters({
      form: $("run-filters"), name: $("run-filter-name"), status: $("run-filter-status"),
      controller: $("run-filter-controller"), since: $("run-filter-since"), until: $("run-filter-until"),
      error: $("run-filter-error"), prev: $("run-page-prev"), next: $("run-page-next"),
      info: $("run-page-info"), size: $("run-page-size"),
    }, () => this.refresh());
    this.editor = new RunEditor({
      edit: $("run-edit"), form: $("run-edit-form"), title: $("run-edit-title"), name: $("run-edit-name"),
      notes: $("run-edit-notes"), nameErr: $("run-edit-name-err"), notesErr: $("run-edit-notes-err"),
      err: $("run-edit-err"), cancel: $("run-edit-cancel"), del: $("run-delete-dialog"),
      delWhat: $("run-delete-what"), delErr: $("run-delete-err"), delConfirm: $("run-delete-confirm"),
      delCancel: $("run-delete-cancel"),
    }, {
      onEdited: (run) => {
        for (const c of this.compared) if (c.run.id === run.id) Object.assign(c.run, run);
        this.refresh();
      },
      onDeleted: (id) => {
        this.selected.delete(id);
        this.cache.delete(id);
        this.refresh();
      },
    });
    ui.compare.addEventListener("click", () => this.compare());
    ui.refresh.addEventListener("click", () => this.refresh());
    ui.channel.addEventListener("change", () => this.drawOverlay());
  }

  /** One request at a time; a refresh asked meanwhile runs once after it. */
  refresh() {
    if (this.refreshing) {
      this.again = true;
      return this.refreshing;
    }
    this.refreshing = (async () => {
      try {
        let page = await listRuns(this.filters.query());
        if (!this.filters.showPage(page.runs.length, page.total)) { // past the end: the last page
          page = await listRuns(this.filters.query());
          this.filters.showPage(page.runs.length, page.total);
        }
        this.runs = page.runs;
        this.render();
        this.onRuns(this.runs);
      } catch (err) {
        if (err.status === 422) this.filters.showError(err);
        else this.ui.msg.textContent = `could not list the runs: ${err.message}`;
      } finally {
        this.refreshing = null;
        if (this.again) {
          this.again = false;
          this.refresh();
        }
      }
    })();
    return this.refreshing;
  }

  row(r) {
    const box = el("input", { type: "checkbox", "aria-label": `select run ${r.id} for comparison` });
    box.checked = this.selected.has(r.id);
    box.addEventListener("change", () => {
      if (box.checked) this.selected.add(r.id);
      else this.selected.delete(r.id);
      tr.classList.toggle("selected", box.checked);
      this.updateCompareButton();
    });
    const m = r.metrics ?? {};
    const live = LIVE_STATUSES.has(r.status);
    const edit = el("button", { type: "button", class: "small", "data-testid": "run-rename", title: "rename, notes", text: "Edit" });
    edit.addEventListener("click", () => this.editor.open(r));
    const del = el("button", {
      type: "button", class: "small danger", "data-testid": "run-delete", disabled: live,
      title: live ? "a queued or running run cannot be deleted: stop it first" : "delete this run", text: "Delete",
    });
    del.addEventListener("click", () => this.editor.askDelete(r));
    const notes = r.notes ?? "";
    const notesCell = el("td", { class: "run-notes", title: notes || "no notes: Edit to add some", text: notes || "–" });
    notesCell.addEventListener("dblclick", () => this.editor.open(r, "notes"));
    const gains = gainsText(r.gains);
    const tr = el("tr", { "data-run-id": r.id, class: this.selected.has(r.id) ? "selected" : "" },
      el("td", {}, box),
      el("td", { class: "num", text: r.id }),
      el("td", { class: "run-name", text: r.name, title: r.name }),
      el("td", {}, el("span", { class: `status status-${r.status}`, text: r.status })),
      el("td", { text: localTime(r.created_at) }),
      el("td", { class: "num", text: fmt(r.duration_s) }),
      el("td", { text: r.controller || "–" }),
      el("td", { class: "run-gains", text: gains, title: JSON.stringify(r.gains ?? {}) }),
      notesCell,
      ...KEY_METRICS.map(([k, s]) => el("td", { class: "num", text: m[k] === undefined || m[k] === null ? "–" : fmt(m[k] * s) })),
      el("td", { class: "run-actions" },
        el("a", { href: csvUrl(r.id), download: `run-${r.id}-${r.name}.csv`, "data-testid": "download-csv", text: "CSV" }),
        el("a", { href: metadataUrl(r.id), download: `run-${r.id}-${r.name}.json`, "data-testid": "download-meta", title: "the CSV's JSON sidecar: units, meanings, scenario, events", text: "JSON" }),
        edit, del));
    return tr;
  }

  render() {
    this.ui.body.replaceChildren(...this.runs.map((r) => this.row(r)));
    this.updateCompareButton();
  }

  updateCompareButton() {
    const n = this.selected.size;
    this.ui.compare.disabled = n < 2;
    this.ui.compare.textContent = n >= 2 ? `Compare ${n} runs` : "Compare selected";
  }

  async trace(run) {
    if (this.cache.has(run.id)) return this.cache.get(run.id);
    const parsed = parseCsv(await api.csv(run.id));
    if (!LIVE_STATUSES.has(run.status)) this.cache.set(run.id, parsed);
    return parsed;
  }

  async compare() {
    const ids = [...this.selected].sort((a, b) => a - b);
    if (ids.length < 2) return;
    this.ui.msg.textContent = `Reading ${ids.length} traces…`;
    let runs;
    try {
      runs = await Promise.all(ids.map((id) => api.run(id))); // ticked on any page: read each afresh
      const traces = await Promise.all(runs.map((r) => this.trace(r)));
      this.compared = runs.map((r, i) => ({ run: r, trace: traces[i] }));
    } catch (err) {
      this.ui.msg.textContent = `could not read the traces: ${err.message}`;
      return;
    }
    const columns = this.compared[0].trace.columns.filter((c) => c !== "t");
    const keep = this.ui.channel.value || "acc_s";
    this.ui.channel.replaceChildren(...columns.map((c) => new Option(c, c)));
    this.ui.channel.value = columns.includes(keep) ? keep : columns[0];
    this.ui.area.hidden = false;
    this.ui.msg.textContent = `Runs ${runs.map((r) => r.id).join(", ")}: ${this.compared.map((c) => c.trace.n).join(" / ")} samples.`;
    this.drawOverlay();
    this.renderMetrics();
  }

  drawOverlay() {
    if (this.compared.length < 2) return;
    const ch = this.ui.channel.value;
    const traces = this.compared
      .filter((c) => c.trace.data[ch])
      .map((c) => ({ id: c.run.id, name: c.run.name, t: c.trace.data.t, y: c.trace.data[ch] }));
    this.plot?.destroy();
    this.plot = null;
    if (this.uPlot === null) {
      this.ui.overlay.textContent = "uPlot missing: run ./run once";
      return;
    }
    this.plot = overlayPlot(this.uPlot, this.ui.overlay, traces, ch, this.units()[ch] ?? "");
  }

  renderMetrics() {
    const runs = this.compared.map((c) => c.run);
    const keys = [];
    for (const r of runs) for (const k of Object.keys(r.metrics ?? {})) if (!keys.includes(k)) keys.push(k);
    const head = el("tr", {}, el("th", { scope: "col", text: "metric" }),
      ...runs.map((r) => el("th", { scope: "col", class: "num", text: `run ${r.id} ${r.name}` })));
    const body = keys.map((k) => el("tr", {}, el("td", { text: k }),
      ...runs.map((r) => el("td", { class: "num", text: fmt(r.metrics?.[k]) }))));
    if (keys.length === 0) body.push(el("tr", {}, el("td", { colspan: runs.length + 1, text: "no metrics (runs still going, failed or interrupted)" })));
    this.ui.metrics.replaceChildren(el("thead", {}, head), el("tbody", {}, ...body));
  }
}
