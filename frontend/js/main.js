// The dashboard's wiring: builds the parts, connects the live stream to them and keeps the
// page's idea of the current run (session.js) up to date from every source.
//
//   api.js       the HTTP API            stream.js   the qcs1 WebSocket stream
//   live.js      the live plots          controls.js preset, editor, start/stop, e-stop
//   plots.js     overlay, Bode, helpers
//   editor.js    the scenario form       tuning.js   live gains
//   runs.js      history, CSV, overlay   analysis.js Bode, modes, LQR
//   health.js    loop statistics         session.js  the run being followed
//   reach.js     is the server there (up / down: banner, controls, status "unknown")
//   sidepanel.js the side panel's fold, remembered

import { api, END_EVENTS, requestToken, setTokenPrompt, storeToken } from "./api.js";
import { Analysis } from "./analysis.js";
import { Controls } from "./controls.js";
import { Health } from "./health.js";
import { LiveView } from "./live.js";
import { clock, Reach } from "./reach.js";
import { RunList } from "./runs.js";
import { Session } from "./session.js";
import { sidePanel } from "./sidepanel.js";
import { Stream } from "./stream.js";
import { Tuning } from "./tuning.js";

const $ = (id) => document.getElementById(id);
const UPLOT_MISSING = "uPlot missing: run ./run once";
const POLL_MS = 2000;

async function loadUplot() {
  try {
    const mod = await import("../vendor/uplot/uPlot.esm.js");
    return typeof mod.default === "function" ? mod.default : null;
  } catch {
    return null;
  }
}

function banner(text) {
  const b = $("banner");
  b.textContent = text;
  b.hidden = text === "";
}

let toastTimer = null;
function toast(text, bad = false) {
  const t = $("toast");
  t.textContent = text;
  t.className = bad ? "toast bad" : "toast";
  t.hidden = false;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => {
    t.hidden = true;
  }, bad ? 10000 : 4000);
}

const uPlot = await loadUplot();
const messages = new Set();
if (uPlot === null) messages.add(`${UPLOT_MISSING} (the plots are off; everything else works).`);
const showMessages = () => banner([...messages].join(" "));
showMessages();

const session = new Session();
const stream = new Stream();
const health = new Health($("loop-stats"));
const live = new LiveView($("live-plot"), uPlot, { windowS: 10 });
if (uPlot === null) $("live-plot").append(Object.assign(document.createElement("p"), { className: "plot-missing", textContent: UPLOT_MISSING }));

const controls = new Controls({
  preset: $("preset"), presetInfo: $("preset-info"), editorBox: $("editor-box"), form: $("editor"),
  edited: $("edited"), pace: $("pace"), paceError: $("pace-err"), start: $("start"), stop: $("stop"),
  estop: $("estop"), startError: $("start-error"),
}, session, toast);
// ---- editor: the road preview and the user presets (preview.js, userpresets.js via controls.js)
controls.extend(uPlot, {
  preview: $("preview"), previewStatus: $("preview-status"), save: $("preset-save"), del: $("preset-delete"),
  exportJson: $("preset-export"), importJson: $("preset-import"), msg: $("preset-msg"), form: $("preset-form"),
  formTitle: $("preset-form-title"), name: $("preset-name"), description: $("preset-description"),
  formError: $("preset-form-error"), cancel: $("preset-form-cancel"),
});

const tuning = new Tuning({
  loop: $("tune-loop"), kp: $("gain-kp"), ki: $("gain-ki"), kd: $("gain-kd"), weights: $("lqr-weights"),
  csky: $("c-sky"), msg: $("tune-msg"), log: $("gain-log"),
  units: { kp: $("unit-kp"), ki: $("unit-ki"), kd: $("unit-kd") },
});

const unitsByChannel = () => {
  const cur = stream.current;
  return cur ? Object.fromEntries(cur.channels.map((c, i) => [c, cur.units[i]])) : {};
};
const runs = new RunList({
  body: $("run-list"), compare: $("compare"), refresh: $("refresh-runs"), channel: $("overlay-channel"),
  msg: $("runs-msg"), area: $("compare-area"), overlay: $("overlay-plot"), metrics: $("compare-metrics"),
}, uPlot, {
  units: unitsByChannel,
  onRuns: (list) => {
    const mine = session.run && list.find((r) => r.id === session.run.id);
    if (mine) session.update({ id: mine.id, name: mine.name, status: mine.status });
  },
});

const analysis = new Analysis({
  form: $("analysis-form"), weights: $("an-weights"), custom: $("an-custom"), which: $("an-which"),
  q_rattle: $("an-q_rattle"), q_tire: $("an-q_tire"), r_force: $("an-r_force"), plot: $("bode-plot"),
  modes: $("modes"), lqr: $("lqr"),
  errors: { q_rattle: $("an-q_rattle-err"), q_tire: $("an-q_tire-err"), r_force: $("an-r_force-err"), all: $("an-err") },
}, uPlot);

// ---- frequency: the Analysis tab's "Recorded run" part (PSD, measured response), shown with the tab
const { FrequencyView } = await import("./frequency.js");
analysis.attach(new FrequencyView({
  section: $("recorded"), form: $("rec-form"), run: $("rec-run"), runId: $("rec-run-id"), refresh: $("rec-refresh"),
  channel: $("rec-channel"), segment: $("rec-segment"), detrend: $("rec-detrend"), response: $("rec-response"),
  source: $("rec-source"), responseGo: $("rec-response-go"), keep: $("rec-keep"), road: $("rec-road"),
  error: $("rec-err"), info: $("rec-info"),
  psdPlot: $("psd-plot"), responsePlot: $("response-plot"),
}, uPlot, { modesHz: () => analysis.modesHz() }));

// ---- tabs (arrow keys move between them, as the ARIA tabs pattern has it)
const tabs = [["tab-live", "view-live"], ["tab-runs", "view-runs"], ["tab-analysis", "view-analysis"]];
function selectTab(tabId, focus = false) {
  for (const [t, v] of tabs) {
    const on = t === tabId;
    $(t).setAttribute("aria-selected", String(on));
    $(t).tabIndex = on ? 0 : -1;
    $(v).hidden = !on;
  }
  if (focus) $(tabId).focus();
  if (tabId === "tab-live") live.shown();
  if (tabId === "tab-runs") runs.refresh();
  if (tabId === "tab-analysis") analysis.show();
}
tabs.forEach(([t], i) => {
  $(t).addEventListener("click", () => selectTab(t));
  $(t).addEventListener("keydown", (e) => {
    const step = e.key === "ArrowRight" ? 1 : e.key === "ArrowLeft" ? -1 : 0;
    if (step !== 0) selectTab(tabs[(i + step + tabs.length) % tabs.length][0], true);
  });
});

// ---- the side panel, folded away or shown by the top bar's button
sidePanel($("side-toggle"), () => {
  if (!$("view-analysis").hidden) analysis.show(); // redraw the Bode plot at the new width
});

// ---- live view: its toolbar (the backfill of a run joined mid-run is live.js's own: on
// the first frame of a run it did not see start, it fetches the samples before it)
live.bindToolbar({ window: $("window"), hold: $("hold"), follow: $("follow"), note: $("live-note") });
/** No run live and none drawn yet (a page opened after a run): draw the last run. */
async function showLastRun() {
  if (live.runId !== null) return;
  try {
    const [last] = await api.runs(1);
    if (last === undefined || live.runId !== null) return;
    const run = await api.run(last.id);
    live.showRun(run);
    run.events.filter((ev) => ev.kind in END_EVENTS).forEach(markEvent);
  } catch {
    // the server is away: the stream's reconnect brings the next hello
  }
}
stream.on("hello", (msg) => {
  if (msg.run) return;
  if (live.runId === null) showLastRun();
  else live.catchUp(); // its end may have come while the page was away
});

// ---- the operator token, asked once when the server wants one
setTokenPrompt(() => new Promise((resolve) => {
  const dialog = $("token-dialog");
  const form = $("token-form");
  const done = () => {
    storeToken($("token-input").value.trim());
    form.removeEventListener("submit", done);
    resolve();
    stream.reconnect();
  };
  form.addEventListener("submit", done);
  // not modal: the e-stop button stays usable while the dialog is open
  if (!dialog.open) dialog.show();
  $("token-input").focus();
}));

// ---- server reachability: while the server does not answer, say so, and disable what needs it
const reach = new Reach({ onAnswer: () => stream.hurry() });
function showReach() {
  const down = reach.down;
  document.body.dataset.server = down ? "down" : "up";
  const b = $("server-banner");
  b.textContent = down ? `Server unreachable since ${clock(reach.since)} — the rig's state is unknown; the e-stop button still tries` : "";
  b.hidden = !down;
  $("needs-server").disabled = down; // every control of the side panel, their own state kept
  for (const node of document.querySelectorAll("main [data-needs-server]")) node.inert = down;
  renderStatus(session.run);
}
reach.onChange(showReach);

// ---- the run being followed; "unknown" over it while the server does not answer
function renderStatus(run) {
  const node = $("run-status");
  const known = run === null ? "idle" : run.status;
  const word = reach.down ? "unknown" : known;
  const what = run === null ? "" : ` run ${run.id} · ${run.name}`;
  node.className = `pill st-${word}`;
  node.replaceChildren(Object.assign(document.createElement("b"), { className: "word", textContent: word }),
    reach.down && run !== null ? ` (last seen ${known}:${what})` : what);
  node.dataset.status = word;
  node.title = reach.down ? `The server does not answer: the rig's state is unknown. Last seen: ${known}${what}.`
    : `${known}${what}`;
}

session.onChange((run, prev) => {
  renderStatus(run);
  const isNew = prev === null || prev.id !== run.id;
  if (session.live && (isNew || !tuning.runId)) {
    tuning.load(run.id).then((events) => {
      for (const ev of events) markEvent(ev);
    });
  }
  if (!session.live) {
    tuning.end(run.status);
    runs.refresh();
  }
  if (isNew) runs.refresh();
});

function markEvent(ev) {
  if (ev.kind === "gain_change") {
    tuning.applyEvent(ev);
    live.addMarker(ev.index, tuning.label(ev), "#7c3aed");
  } else if (ev.kind in END_EVENTS) {
    live.addMarker(ev.index, ev.kind === "trip" ? `trip: ${ev.limit}` : ev.kind, ev.kind === "finished" ? "#047857" : "#b91c1c");
  }
}

async function checkRun() {
  const run = session.run;
  if (run === null) return;
  try {
    const r = await api.run(run.id);
    session.update({ id: r.id, name: r.name, status: r.status });
  } catch {
    // unreachable now; the stream's reconnect brings it back
  }
}

setInterval(() => {
  if (session.live) checkRun();
}, POLL_MS);

// ---- what the page needs from the server, again after it comes back
async function loadBasics() {
  try {
    if (!controls.loaded) await controls.loadPresets();
    api.params().then((p) => live.setLimits(p)).catch(() => {});
    api.stats().then((s) => health.update(s)).catch(() => {});
  } catch (err) {
    if (err.status === undefined) reach.suspect(); // no answer at all: is the server there?
  }
  showMessages();
  runs.refresh();
}

// ---- the stream
const connection = $("connection");
stream.on("state", ({ connected }) => {
  connection.textContent = connected ? "connected" : "disconnected: reconnecting…";
  connection.className = `pill ${connected ? "conn-ok" : "conn-down"}`;
  connection.dataset.state = connected ? "connected" : "disconnected";
  connection.dataset.hellos = String(stream.hellos);
  if (!connected) reach.lost(); // on the close event itself: a killed server is seen at once
});
stream.on("hello", (msg) => {
  let caughtUp = Promise.resolve();
  if (msg.run) {
    live.configure(msg);
    session.update({ id: msg.run.id, name: msg.run.name, status: "running" });
  } else if (session.live) {
    caughtUp = checkRun(); // it ended while we were away (or the server restarted: interrupted)
  }
  caughtUp.finally(() => {
    if (stream.connected) reach.found(); // up again with the server's word on the run
  });
  loadBasics();
});
stream.on("run_started", (msg) => {
  live.configure(msg);
  session.update({ id: msg.run.id, name: msg.run.name, status: "running" });
});
stream.on("event", (ev) => {
  if (session.run === null || ev.run === session.run.id) markEvent(ev);
  if (ev.kind in END_EVENTS) session.update({ id: ev.run, status: END_EVENTS[ev.kind] });
});
stream.on("stats", (msg) => health.update(msg));
stream.on("frame", (frame) => {
  live.push(frame);
  if (frame.gap > 0) health.setLost(stream.lostSamples);
});
stream.on("unauthorized", () => {
  requestToken().catch(() => {});
});
stream.on("protocol_error", ({ message }) => console.warn("stream:", message));

showReach(); // up: the page itself just came from the server
loadBasics();
stream.start();
