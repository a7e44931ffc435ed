// The samples editor: two columns, t [s] and a value [unit], pasted into a textarea or read
// from a CSV/TXT file, for a samples road (t_s, zr_m) or waveform (t_s, values_N/values_V).
//
// parseSamples reads one point per line, the two numbers separated by white space, a comma
// or a semicolon; blank lines and lines starting with # are skipped, and the first line may
// be a header (e.g. "t_s,zr_m"). Anything else is a problem named by its line ("line 7: 'x'
// is not a number"). It only reads the text: whether the points make a valid signal (t
// strictly increasing, the value range, at most 200 000 points) is the server's to say.

import { el, fmt } from "./dom.js";

const SEPARATORS = /[\s,;]+/;
/** Beyond this many points the textarea is left empty (the points stay in the scenario). */
export const MAX_SHOWN_POINTS = 5000;

/**
 * Parse two columns: {t: number[], v: number[], header: string|null, problems: string[]}.
 * `problems` holds at most `maxProblems` messages "line N: …", the first problem first.
 */
export function parseSamples(text, maxProblems = 5) {
  const t = [];
  const v = [];
  const problems = [];
  let header = null;
  let seenData = false;
  const lines = text.split(/\r\n|\r|\n/);
  for (let i = 0; i < lines.length && problems.length < maxProblems; i++) {
    const line = lines[i].trim();
    if (line === "" || line.startsWith("#")) continue;
    const cells = line.split(SEPARATORS).filter((c) => c !== "");
    const numbers = cells.map((c) => Number(c));
    const bad = cells.findIndex((c, k) => !Number.isFinite(numbers[k]) || !/^[+-]?(\d|\.\d)/.test(c));
    if (!seenData && header === null && bad !== -1) {
      header = line; // a header line: only before the first point
      continue;
    }
    seenData = true;
    if (bad !== -1) {
      problems.push(`line ${i + 1}: '${cells[bad].slice(0, 20)}' is not a number`);
    } else if (cells.length !== 2) {
      problems.push(`line ${i + 1}: ${cells.length} value${cells.length === 1 ? "" : "s"}; give two, t [s] and the value`);
    } else {
      t.push(numbers[0]);
      v.push(numbers[1]);
    }
  }
  if (problems.length === 0 && t.length === 0) problems.push("no points: paste two columns, t [s] and the value");
  return { t, v, header, problems };
}

/** The points as the textarea shows them: a header, then "t value" per line. */
export function formatSamples(t, v, valueKey) {
  const rows = [`t_s ${valueKey}`];
  for (let i = 0; i < t.length; i++) rows.push(`${t[i]} ${v[i]}`);
  return rows.join("\n");
}

/** "5 points, t from 0 to 1.5 s" */
export function describe(t) {
  if (t.length === 0) return "no points";
  return `${t.length} point${t.length === 1 ? "" : "s"}, t from ${fmt(t[0])} to ${fmt(t[t.length - 1])} s`;
}

/**
 * The field: label, textarea, file button, summary and the error box. `current` holds the
 * scenario's arrays {t, v}; `onPoints(t, v)` is called with every good parse, `onProblem(msg)`
 * with a problem ("" when there is none).
 */
export function samplesField({ id, valueKey, unit, current, errorBox, onPoints, onProblem }) {
  const t0 = Array.isArray(current.t) ? current.t : [];
  const v0 = Array.isArray(current.v) ? current.v : [];
  const area = el("textarea", {
    id, rows: "6", spellcheck: "false", class: "samples-text", "data-testid": "samples-text",
    "aria-describedby": `${id}-summary ${errorBox.id}`,
    placeholder: `t_s ${valueKey}\n0 0\n0.5 0.01\n…`,
  });
  area.value = t0.length <= MAX_SHOWN_POINTS ? formatSamples(t0, v0, valueKey) : "";
  const summary = el("span", { id: `${id}-summary`, class: "hint samples-summary", "data-testid": "samples-summary", text: describe(t0) });
  if (t0.length > MAX_SHOWN_POINTS) summary.textContent += " (too many to show; paste or load a file to replace them)";
  const file = el("input", { id: `${id}-file`, type: "file", accept: ".csv,.txt,text/csv,text/plain", class: "samples-file", "data-testid": "samples-file" });
  const fileLabel = el("label", { for: `${id}-file`, class: "button-like", text: "Load CSV/TXT…" });

  const apply = (text, source) => {
    const { t, v, problems } = parseSamples(text);
    if (problems.length > 0) {
      summary.textContent = source ? `${source}: not read` : "not read";
      onProblem(problems.join("; "));
      return;
    }
    summary.textContent = `${describe(t)}${source ? ` from ${source}` : ""}`;
    onProblem("");
    onPoints(t, v);
  };
  area.addEventListener("input", () => apply(area.value, ""));
  file.addEventListener("change", async () => {
    const f = file.files?.[0];
    if (!f) return;
    const text = await f.text();
    const { t } = parseSamples(text);
    area.value = t.length <= MAX_SHOWN_POINTS ? text : "";
    apply(text, f.name);
  });
  const label = el("label", { for: id }, "samples: two columns, t ", el("span", { class: "unit", text: "[s]" }), ` and ${valueKey} `,
    el("span", { class: "unit", text: `[${unit}]` }));
  return { area, node: el("div", { class: "field samples" }, label, area, el("div", { class: "samples-bar" }, fileLabel, file, summary), errorBox) };
}
