"""Benchmark of the dashboard's live view (frontend/js/live.js, docs/dashboard.md §Live tab):
its frame rate in real headless Chromium while a 1 kHz realtime test streams.

    .venv/bin/python bench/live_view_benchmark.py [--duration 20] [--window 30]

Starts `quartercar serve` on a free loopback port with a temporary data folder
(tests/live_server.py) and a system Chromium through Playwright (as the browser tests do,
1280×800), opens the dashboard with all five live panels shown, the window at `--window`
seconds (30 s: the whole run stays in view, so every draw decimates a growing span), then:

1. the reference: requestAnimationFrame callbacks per second of the same page, idle (no run),
   over 3 s;
2. the run: a `--duration` s realtime test at 1 kHz (a 5 mm, 2 Hz sine road, passive),
   started over REST; from its first sample to its end the page counts, in the page itself,
   requestAnimationFrame callbacks (their rate, and the 99th percentile and maximum of the
   interval between two), the live view's redraws (`data-draws` difference / elapsed) and
   long tasks (PerformanceObserver "longtask", > 50 ms), and the stream's sample frames it
   received (CDP Network.webSocketFrameReceived): the view redraws only when samples came,
   so its redraws per second are at most the frames per second the server sends;
3. Chromium's main-thread counters over the run (CDP Performance.getMetrics: task, script,
   layout and style time): busy % and milliseconds per redraw, the figures that do not
   depend on how loaded the machine is;
4. the draw alone: a page at the server's origin builds a LiveView, feeds it 30 s and then
   30 min of synthetic 1 kHz samples (a sine per channel: timing only) and times 60 forced
   redraws back to back (median and minimum, ms of script: decimation, uPlot's paths and
   canvas calls; rasterising is the browser's, at the next frame);
5. after the run: the kept samples and the samples drawn (`data-kept`, `data-samples`), which
   must equal the run's stored count.

The goal is ≥ 50 frames per second during the run (requestAnimationFrame callbacks: the
page keeps up with the display; headless Chromium gives at most 60); the idle reference
says what this machine gives at all. The redraws per second cannot exceed the stream's
frames per second (about 40 at 1 kHz), since a redraw needs new samples. A benchmark,
not a test: it prints the figures and exits 0 whatever they are.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from live_server import serving  # noqa: E402

CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync"]
LIVE = "[data-testid=live-plot]"
IDLE_JS = """(ms) => new Promise((resolve) => {
  let frames = 0;
  const t0 = performance.now();
  function tick(now) {
    frames += 1;
    if (now - t0 < ms) { requestAnimationFrame(tick); return; }
    resolve(frames / ((now - t0) / 1000));
  }
  requestAnimationFrame(tick);
})"""
RUN_JS = """() => new Promise((resolve) => {
  // from now until the run-status pill leaves "running"
  const plot = document.querySelector('[data-testid=live-plot]');
  const status = document.querySelector('[data-testid=run-status]');
  const draws0 = Number(plot.dataset.draws);
  const gaps = [];
  let longTasks = 0;
  let observer = null;
  try {
    observer = new PerformanceObserver((list) => { longTasks += list.getEntries().length; });
    observer.observe({ type: 'longtask', buffered: false });
  } catch (e) { observer = null; }
  const t0 = performance.now();
  let last = t0;
  function tick(now) {
    gaps.push(now - last);
    last = now;
    if (status.dataset.status === 'running') { requestAnimationFrame(tick); return; }
    if (observer) observer.disconnect();
    const s = (now - t0) / 1000;
    gaps.sort((a, b) => a - b);
    resolve({
      seconds: s, frames: gaps.length, fps: gaps.length / s,
      draws: Number(plot.dataset.draws) - draws0,
      drawsPerS: (Number(plot.dataset.draws) - draws0) / s,
      p99GapMs: gaps[Math.floor(0.99 * (gaps.length - 1))], maxGapMs: gaps[gaps.length - 1],
      longTasks: observer ? longTasks : null,
    });
  }
  requestAnimationFrame(tick);
})"""


DRAW_PAGE = """<!doctype html><html><head><meta charset="utf-8">
<link rel="stylesheet" href="vendor/uplot/uPlot.min.css">
<link rel="stylesheet" href="css/dashboard.css">
<link rel="stylesheet" href="css/live.css"></head><body><div class="content" style="width:950px">
<div id="live-plot" class="live" data-testid="live-plot"></div></div>
<script type="module">
// the draw alone: a LiveView fed `seconds` of synthetic 1 kHz samples (timing only, no
// physics: a sine per channel), then redrawn `repeats` times back to back
import uPlot from "./vendor/uplot/uPlot.esm.js";
import { LiveView } from "./js/live.js";
const params = new URLSearchParams(location.search);
const seconds = Number(params.get("seconds")), repeats = Number(params.get("repeats"));
const view = new LiveView(document.getElementById("live-plot"), uPlot, { windowS: Infinity });
view.configure({ run: { id: 1 }, channels: view.channels, rate_hz: 1000 });
const n = 50;
for (let i = 0; i < seconds * 1000; i += n) {
  const channels = view.channels.map((_, c) => Float32Array.from({ length: n },
    (_, j) => 0.01 * Math.sin(2 * Math.PI * (c + 1) * (i + j) / 1000)));
  view.push({ runId: 1, firstIndex: i, nSamples: n, channels });
}
const times = [];
for (let r = 0; r < repeats; r++) {
  view.dirty = true;
  view.forced = true;
  const t0 = performance.now();
  view.draw();
  times.push(performance.now() - t0);
}
times.sort((a, b) => a - b);
document.body.dataset.result = JSON.stringify({ median: times[times.length >> 1], min: times[0] });
</script></body></html>"""


def draw_cost(page: Any, url: str, seconds: int, repeats: int = 60) -> dict[str, float]:
    """Milliseconds of script (decimation, uPlot's path and canvas calls) per redraw of the
    five panels, whole-run span of `seconds` s at 1 kHz: median and minimum of `repeats`."""
    page.route(f"{url}/live-draw-bench.html*",
               lambda route: route.fulfill(body=DRAW_PAGE, content_type="text/html"))
    page.goto(f"{url}/live-draw-bench.html?seconds={seconds}&repeats={repeats}")
    page.wait_for_function("() => document.body.dataset.result !== undefined", timeout=120000)
    result: dict[str, float] = json.loads(str(page.get_attribute("body", "data-result")))
    return result


def chromium() -> str:
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    raise SystemExit("no Chromium found (install Debian's chromium)")


def metrics(cdp: Any) -> dict[str, float]:
    """Chromium's own counters of the page's main thread (CDP Performance.getMetrics):
    TaskDuration, ScriptDuration, LayoutDuration, RecalcStyleDuration in seconds of CPU."""
    return {m["name"]: float(m["value"]) for m in cdp.send("Performance.getMetrics")["metrics"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="run length [s]")
    parser.add_argument("--window", default="30", help="the live window: 2 … 30 or run")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    scenario = {"name": "live-view-benchmark",
                "road": {"kind": "sine", "amplitude_m": 0.005, "frequency_hz": 2.0},
                "duration_s": args.duration}
    with tempfile.TemporaryDirectory() as tmp, serving(Path(tmp) / "data") as server, \
            sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium(), args=CHROMIUM_ARGS)
        page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
        page.set_default_timeout(60000)
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(server.url + "/")
        page.wait_for_selector("[data-testid=connection][data-state=connected]")
        page.select_option("[data-testid=live-window]", args.window)
        page.wait_for_timeout(500)
        idle = float(page.evaluate(IDLE_JS, 3000))
        started = time.monotonic()
        r = server.post("/api/runs", json={"scenario": scenario, "pace": "realtime"})
        r.raise_for_status()
        run_id = int(r.json()["id"])
        page.wait_for_function(
            f"(id) => document.querySelector('{LIVE}').dataset.run === String(id) && "
            f"Number(document.querySelector('{LIVE}').dataset.kept) > 0", arg=run_id)
        cdp = page.context.new_cdp_session(page)
        cdp.send("Performance.enable")
        cdp.send("Network.enable")
        binary = [0]  # the stream's sample frames the page receives (WebSocket opcode 2)
        cdp.on("Network.webSocketFrameReceived",
               lambda e: binary.__setitem__(0, binary[0] + (e["response"]["opcode"] == 2)))
        before = metrics(cdp)
        run: dict[str, Any] = page.evaluate(RUN_JS)
        after = metrics(cdp)
        frames_in = binary[0]
        wall = time.monotonic() - started
        stored = int(server.get(f"/api/runs/{run_id}").json()["n_samples"])
        page.wait_for_function(
            f"(n) => Number(document.querySelector('{LIVE}').dataset.kept) === n", arg=stored)
        page.wait_for_timeout(300)
        kept = page.get_attribute(LIVE, "data-kept")
        drawn = page.get_attribute(LIVE, "data-samples")
        costs = {s: draw_cost(page, server.url, s) for s in (30, 1800)}
        browser.close()
    print(f"live view benchmark: {args.duration:g} s realtime test at 1 kHz, window "
          f"{args.window}, 5 panels, 1280x800 headless Chromium (wall {wall:.1f} s)")
    print(f"  reference, idle page:   {idle:6.1f} requestAnimationFrame callbacks/s")
    print(f"  during the run ({run['seconds']:.1f} s): {run['fps']:6.1f} callbacks/s, "
          f"{run['drawsPerS']:6.1f} live redraws/s ({run['draws']} redraws), "
          f"frame interval p99 {run['p99GapMs']:.1f} ms, max {run['maxGapMs']:.1f} ms, "
          f"long tasks {run['longTasks']}")
    busy = {k: after[k] - before[k] for k in ("TaskDuration", "ScriptDuration",
                                               "LayoutDuration", "RecalcStyleDuration")}
    draws = max(1, int(run["draws"]))
    print(f"  stream frames received during the run: {frames_in / run['seconds']:.1f}/s "
          f"(a redraw needs new samples: redraws/s is at most this)")
    share = 100 * busy["TaskDuration"] / run["seconds"]
    print(f"  page main thread during the run: busy {share:.0f} % of the time;"
          f" per redraw {1000 * busy['TaskDuration'] / draws:.2f} ms of tasks, "
          f"{1000 * busy['ScriptDuration'] / draws:.2f} ms script, "
          f"{1000 * (busy['LayoutDuration'] + busy['RecalcStyleDuration']) / draws:.2f} ms "
          f"layout and style")
    print(f"  after the run: kept {kept}, drawn {drawn}, stored {stored}; "
          f"page errors {len(errors)}")
    for seconds, cost in costs.items():
        print(f"  one redraw of the 5 panels alone, whole-run span of {seconds} s at 1 kHz "
              f"(synthetic samples): median {cost['median']:.2f} ms, min {cost['min']:.2f} ms "
              f"of script")
    incoming = frames_in / run["seconds"]
    print(f"  goal >= 50 frames/s during the run: "
          f"{'met' if run['fps'] >= 50 else 'NOT met'} ({run['fps']:.1f}/s); the view redrew "
          f"for {100 * run['drawsPerS'] / max(incoming, 1e-9):.0f} % of the stream frames "
          f"(several frames within one animation frame make one redraw)")


if __name__ == "__main__":
    main()
