// The run history (GET /api/runs): status, duration, key metrics, a CSV link per run; tick
// two or more to overlay a channel of their traces (their CSVs, parsed here: parsing is
// not physics) and to see all their metrics side by side.

import { api, LIVE_STATUSES } from "./api.js";
import { el, fmt } from "./dom.js";
import { overlayPlot } from "./plots.js";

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

export class RunList {
  constructor(ui, uPlot, { units = () => ({}), onRuns = () => {} } = {}) {
    this.ui = ui;
    this.uPlot = uPlot;
    this.units = units;
    this.onRuns = onRuns;
    this.selected = new Set();
    this.runs = [];
    this.cache = new Map(); // run id -> parsed CSV (final runs only)
    this.compared = [];
    this.refreshing = null;
    this.again = false;
    this.plot = null;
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
        this.runs = await api.runs(100);
        this.render();
        this.onRuns(this.runs);
      } catch (err) {
        this.ui.msg.textContent = `could not list the runs: ${err.message}`;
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

  render() {
    const rows = this.runs.map((r) => {
      const box = el("input", { type: "checkbox", "aria-label": `select run ${r.id} for comparison` });
      box.checked = this.selected.has(r.id);
      box.addEventListener("change", () => {
        if (box.checked) this.selected.add(r.id);
        else this.selected.delete(r.id);
        tr.classList.toggle("selected", box.checked);
        this.updateCompareButton();
      });
      const m = r.metrics ?? {};
      const tr = el("tr", { "data-run-id": r.id, class: this.selected.has(r.id) ? "selected" : "" },
        el("td", {}, box),
        el("td", { class: "num", text: r.id }),
        el("td", { text: r.name, title: r.name }),
        el("td", {}, el("span", { class: `status status-${r.status}`, text: r.status })),
        el("td", { text: localTime(r.created_at) }),
        el("td", { class: "num", text: fmt(r.duration_s) }),
        ...KEY_METRICS.map(([k, s]) => el("td", { class: "num", text: m[k] === undefined || m[k] === null ? "–" : fmt(m[k] * s) })),
        el("td", {}, el("a", { href: api.csvUrl(r.id), download: `run-${r.id}-${r.name}.csv`, "data-testid": "download-csv", text: "CSV" })));
      return tr;
    });
    this.ui.body.replaceChildren(...rows);
    const known = new Set(this.runs.map((r) => r.id));
    for (const id of this.selected) if (!known.has(id)) this.selected.delete(id);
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
    const runs = this.runs.filter((r) => this.selected.has(r.id)).sort((a, b) => a.id - b.id);
    if (runs.length < 2) return;
    this.ui.msg.textContent = `Reading ${runs.length} traces…`;
    try {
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
