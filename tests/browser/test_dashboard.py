"""The dashboard (frontend/) in real headless Chromium against a real `quartercar serve`.

One server and one page for the module, used in order as an operator would: load the page,
run the bump test and watch it draw, find it in the history and download its CSV, tune a
live force loop (and have the safety gate refuse a gain), e-stop by button and by Escape,
overlay two runs, draw the Bode plot, see the server's 422 next to the field, measure the
frame rate while a 1 kHz test streams, and survive a server restart. Then, each on its own:
the page's frame decoder and CSV parser against the server's, the page without uPlot, and
a server with an operator token. Screenshots go to test-artifacts/ (look at them: a test
cannot see an ugly page); the frame rate to test-artifacts/frame-rate.txt.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from live_server import Server
from waiting import wait_until

from server.frontend import UPLOT_MISSING, mount_frontend
from sim.simulator import COLUMNS
from wire import qcs1 as protocol

pytestmark = pytest.mark.browser
OpenPage = Callable[..., Any]
"""conftest's open_page: a new page of its own context (a Tab: .page, .errors, .uncaught)."""

STATUS = "[data-testid=run-status]"
LIVE = "[data-testid=live-plot]"
FPS_JS = """() => new Promise((resolve) => {
  const plot = document.querySelector('[data-testid=live-plot]');
  const draws0 = Number(plot.dataset.draws);
  let frames = 0;
  const t0 = performance.now();
  function tick(now) {
    frames += 1;
    if (now - t0 < 3000) { requestAnimationFrame(tick); return; }
    const s = (now - t0) / 1000;
    resolve({fps: frames / s, redraws: (Number(plot.dataset.draws) - draws0) / s});
  }
  requestAnimationFrame(tick);
})"""
SATURATED_PIXELS_JS = """(selector) => {
  // pixels of a plotted line: coloured, unlike the white background and the grey grid
  const canvas = document.querySelector(selector);
  const {width, height} = canvas;
  const px = canvas.getContext('2d').getImageData(0, 0, width, height).data;
  let n = 0;
  for (let i = 0; i < px.length; i += 4) {
    const hi = Math.max(px[i], px[i + 1], px[i + 2]), lo = Math.min(px[i], px[i + 1], px[i + 2]);
    if (px[i + 3] > 0 && hi - lo > 60) n += 1;
  }
  return n;
}"""
# what a browser logs while the server is away, or for an answer that is an error by design
OFFLINE = re.compile(r"ERR_CONNECTION_REFUSED|WebSocket connection to .* failed|"
                     r"ERR_CONNECTION_RESET|ERR_EMPTY_RESPONSE")
HTTP_4XX = re.compile(r"Failed to load resource: the server responded with a status of 4\d\d")


@dataclass
class Dash:
    page: Any
    server: Server
    shots: Path
    errors: list[str] = field(default_factory=list)

    def shot(self, name: str) -> None:
        self.page.screenshot(path=str(self.shots / f"dashboard-{name}.png"))

    def errors_since(self, mark: int, allow: re.Pattern[str] | None = None) -> list[str]:
        return [e for e in self.errors[mark:] if allow is None or not allow.search(e)]

    def status_text(self) -> str:
        return str(self.page.text_content(STATUS))

    def wait_status(self, word: str, timeout_s: float = 20.0) -> None:
        self.page.wait_for_function(
            "(w) => document.querySelector('[data-testid=run-status]').textContent.includes(w)",
            arg=word, timeout=timeout_s * 1000)

    def wait_run_status(self, run_id: int, status: str) -> None:
        """The stored run's status becomes `status` (the bound only stops a stuck test)."""
        wait_until(lambda: self.run(run_id)["status"] == status,
                   f"run {run_id} stored as {status}")

    def start(self, preset: str) -> int:
        self.tab("Live")
        self.page.select_option("[data-testid=preset-select]", preset)
        self.page.click("[data-testid=start-run]")
        self.wait_status("running")
        runs = self.server.get("/api/runs?limit=1").json()
        assert runs[0]["name"] == preset
        return int(runs[0]["id"])

    def tab(self, name: str) -> None:
        self.page.get_by_role("tab", name=name).click()

    def run(self, run_id: int) -> dict[str, Any]:
        return dict(self.server.get(f"/api/runs/{run_id}").json())


@pytest.fixture(scope="module")
def dash(open_page: OpenPage, server: Server, artifacts: Path) -> Iterator[Dash]:
    tab = open_page()
    tab.page.goto(server.url + "/")
    yield Dash(tab.page, server, artifacts, tab.errors)


def test_the_page_loads_connected_without_console_errors(dash: Dash) -> None:
    page = dash.page
    page.wait_for_selector("[data-testid=connection][data-state=connected]")
    page.wait_for_function(
        "() => document.querySelectorAll('[data-testid=preset-select] option').length > 10")
    assert page.is_visible("[data-testid=estop]")
    assert "Esc" in str(page.text_content("[data-testid=estop]"))
    assert "idle" in dash.status_text()
    assert page.locator(f"{LIVE} canvas").count() == 5
    for hook in ("preset-select", "start-run", "stop-run", "estop", "run-status", "live-plot",
                 "gain-kp", "gain-ki", "gain-kd", "run-list", "bode-plot", "loop-stats"):
        assert page.locator(f"[data-testid={hook}]").count() == 1, hook
    page.wait_for_timeout(500)  # late module errors
    dash.shot("01-loaded")
    assert dash.errors == []


def test_the_bump_preset_draws_live_and_finishes(dash: Dash) -> None:
    page = dash.page
    mark = len(dash.errors)
    run_id = dash.start("bump-lqr-actuator")
    page.wait_for_function(f"() => Number(document.querySelector('{LIVE}').dataset.samples) > 800")
    first = int(page.get_attribute(LIVE, "data-samples") or 0)
    page.wait_for_function(  # the window fills
        f"(n) => Number(document.querySelector('{LIVE}').dataset.samples) > n", arg=first)
    dash.shot("02-bump-running")
    acc_canvas = f"{LIVE} [data-panel=acc] canvas"
    assert page.evaluate(SATURATED_PIXELS_JS, acc_canvas) > 200
    dash.wait_status("finished")
    assert f"run {run_id}" in dash.status_text()
    page.wait_for_function(  # every sample of the 3 s run at 1 kHz, the last one included
        f"() => Number(document.querySelector('{LIVE}').dataset.samples) === 3001")
    dash.shot("03-bump-finished")
    assert dash.errors_since(mark) == []


def test_the_run_is_listed_with_a_csv_that_parses(dash: Dash) -> None:
    page = dash.page
    run_id = dash.server.get("/api/runs?limit=1").json()[0]["id"]
    dash.tab("Runs")
    row = page.locator(f"[data-testid=run-list] tr[data-run-id='{run_id}']")
    row.wait_for()
    assert "finished" in str(row.text_content())
    link = row.locator("[data-testid=download-csv]")
    href = link.get_attribute("href")
    assert href is not None and href.endswith(f"/runs/{run_id}/csv")
    text = page.evaluate("(href) => fetch(href).then((r) => r.text())", href)
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0][:len(COLUMNS)] == list(COLUMNS)
    assert len(rows) - 1 == 3001
    assert float(rows[-1][0]) == pytest.approx(3.0)
    dash.shot("04-runs")


def test_the_pages_frame_and_csv_readers_agree_with_the_server(dash: Dash) -> None:
    """stream.js decodes what wire.qcs1 encodes; runs.js parses the CSV download."""
    rows = np.array([[0.0, -12.5, np.nan], [1.001, 3.25, np.nan], [2.5e-7, -1e30, 7.0]])
    frame = protocol.encode_frame(7, 2**40 + 3, rows)
    out = dash.page.evaluate("""async (hex) => {
      const { decodeFrame } = await import('/js/stream.js');
      const bytes = new Uint8Array(hex.match(/../g).map((h) => parseInt(h, 16)));
      const f = decodeFrame(bytes.buffer);
      return {runId: f.runId, first: f.firstIndex, n: f.nSamples, c: f.nChannels,
              values: f.channels.map((a) => Array.from(a, (v) => (Number.isNaN(v) ? null : v)))};
    }""", frame.hex())
    assert (out["runId"], out["first"], out["n"], out["c"]) == (7, 2**40 + 3, 3, 3)
    expected = rows.astype(np.float32).T
    got = np.array([[np.nan if v is None else v for v in ch] for ch in out["values"]])
    np.testing.assert_array_equal(got, expected)

    run_id = dash.server.get("/api/runs?limit=1").json()[-1]["id"]
    text = dash.server.get(f"/api/runs/{run_id}/csv").text
    parsed = dash.page.evaluate("""async (text) => {
      const { parseCsv } = await import('/js/runs.js');
      const p = parseCsv(text);
      return {columns: p.columns, n: p.n, acc: Array.from(p.data.acc_s.subarray(0, 3001)),
              ref: Array.from(p.data.zsusp_ref.subarray(0, 3), (v) => Number.isNaN(v))};
    }""", text)
    table = list(csv.reader(io.StringIO(text)))
    assert parsed["columns"] == table[0]
    assert parsed["n"] == len(table) - 1
    column = table[0].index("acc_s")
    assert parsed["acc"] == [float(r[column]) for r in table[1:]]
    assert parsed["ref"] == [True, True, True]  # "nan" cells


def test_live_gains_change_refusal_and_estop_button(dash: Dash) -> None:
    page = dash.page
    mark = len(dash.errors)
    run_id = dash.start("tune-force-sine-0.5hz")  # 30 s: it cannot end before the e-stop
    kp = page.locator("[data-testid=gain-kp]")
    page.wait_for_function("() => !document.querySelector('[data-testid=gain-kp]').disabled")
    assert kp.input_value() == "0.4"
    page.wait_for_timeout(500)  # the view has something to show at the change

    kp.fill("0.5")
    kp.press("Enter")
    page.wait_for_function(
        "() => document.getElementById('tune-msg').textContent.startsWith('Applied')")
    events = [e for e in dash.run(run_id)["events"] if e["kind"] == "gain_change"]
    assert len(events) == 1
    assert events[0]["loop"] == "force_pid"
    assert events[0]["gains"]["kp"] == 0.5
    page.wait_for_function("() => document.querySelectorAll('#gain-log li').length === 1")

    # the safety gate refuses an unstable loop: reason shown, the refused value kept marked
    kp.fill("5")
    kp.press("Enter")
    page.wait_for_function(
        "() => document.getElementById('tune-msg').textContent.startsWith('Refused')")
    assert "unstable" in str(page.text_content("#tune-msg"))
    assert kp.input_value() == "5"
    assert kp.get_attribute("aria-invalid") == "true"
    assert len([e for e in dash.run(run_id)["events"] if e["kind"] == "gain_change"]) == 1
    dash.shot("05-gain-change")

    page.click("[data-testid=estop]")
    dash.wait_status("estopped")  # the e-stop's answer; the record follows the loop's end
    dash.wait_run_status(run_id, "estopped")
    page.wait_for_timeout(200)
    dash.shot("06-estopped")
    assert dash.errors_since(mark, allow=HTTP_4XX) == []  # the 409 is logged as a resource error


def test_frame_rate_while_1khz_streams_and_escape_is_the_estop_key(dash: Dash) -> None:
    page = dash.page
    run_id = dash.start("tune-sine-2hz-lqr-actuator")  # 30 s at 1 kHz
    page.wait_for_timeout(300)
    # the frame rate while 1 kHz streams (figures in test-artifacts/frame-rate.txt)
    rate = page.evaluate(FPS_JS)
    (dash.shots / "frame-rate.txt").write_text(
        f"requestAnimationFrame callbacks per second with the live view open while a "
        f"1 kHz test streams: {rate['fps']:.1f}; live-plot redraws per second: "
        f"{rate['redraws']:.1f}\n")
    print(f"\nframe rate: {rate['fps']:.1f} fps, live redraws {rate['redraws']:.1f}/s")
    # the rates themselves are figures (written above), not asserted: a loaded machine
    # draws fewer frames; that it draws while data comes is the test's point
    assert rate["fps"] > 0 and rate["redraws"] > 0
    page.locator("[data-testid=preset-select]").focus()  # a key anywhere on the page
    page.keyboard.press("Escape")
    dash.wait_status("estopped")  # the e-stop's answer; the record follows the loop's end
    dash.wait_run_status(run_id, "estopped")
    events = dash.run(run_id)["events"]
    assert events[-1]["kind"] == "estop"


def test_two_runs_overlay_and_compare(dash: Dash) -> None:
    page = dash.page
    dash.tab("Runs")
    ids = [r["id"] for r in dash.server.get("/api/runs").json()][:2]
    for run_id in ids:
        page.locator(f"[data-testid=run-list] tr[data-run-id='{run_id}'] input[type=checkbox]"
                     ).check()
    page.click("#compare")
    page.wait_for_selector("[data-testid=overlay-plot][data-series='2'] canvas")
    assert page.locator("[data-testid=overlay-plot] .u-legend .u-series").count() == 3  # t + 2
    header = page.locator("#compare-metrics thead th")
    assert header.count() == 3
    assert page.locator("#compare-metrics tbody tr").count() > 10
    page.select_option("#overlay-channel", "f_act")
    page.wait_for_selector("[data-testid=overlay-plot][data-series='2'] canvas")
    page.locator("#compare-area").scroll_into_view_if_needed()
    dash.shot("07-overlay")


def test_bode_plot_and_modes(dash: Dash) -> None:
    page = dash.page
    dash.tab("Analysis")
    page.wait_for_selector("[data-testid=bode-plot] canvas")
    assert int(page.get_attribute("[data-testid=bode-plot]", "data-series") or 0) == 2
    assert page.locator("[data-testid=bode-plot] canvas").count() == 2  # magnitude, phase
    rows = page.locator("#modes tbody tr")
    assert rows.count() == 2
    assert "1.965" in str(rows.nth(0).text_content())  # 12.346 rad/s, from /api/modes
    page.select_option("#an-which", "H_TD")
    page.wait_for_selector("[data-testid=bode-plot] canvas")
    dash.shot("08-bode")


def test_the_servers_422_is_shown_next_to_the_field(dash: Dash) -> None:
    page = dash.page
    dash.tab("Live")
    page.select_option("[data-testid=preset-select]", "sine-15hz-passive")
    page.locator("#editor-box summary").click()
    page.fill("[data-path='road.frequency_hz']", "2000")
    page.click("[data-testid=start-run]")
    error = page.locator("[data-error-for='road.frequency_hz']")
    error.wait_for()
    page.wait_for_function(
        "() => document.querySelector(\"[data-error-for='road.frequency_hz']\").textContent")
    assert "road.frequency_hz" in str(error.text_content())
    assert page.get_attribute("[data-path='road.frequency_hz']", "aria-invalid") == "true"
    assert dash.server.get("/api/runs?limit=1").json()[0]["name"] != "sine-15hz-passive"
    dash.shot("09-422")
    page.select_option("[data-testid=preset-select]", "bump-passive")  # back to a clean form
    page.locator("#editor-box summary").click()


def test_lqr_on_the_estimated_state_can_be_chosen(dash: Dash) -> None:
    page = dash.page
    dash.tab("Live")
    page.select_option("[data-testid=preset-select]", "bump-lqr")
    page.locator("#editor-box summary").click()
    page.select_option("[data-path='controller.state']", "estimated")
    page.select_option("#sc-lqr-mode", "custom")  # another design keeps the choice
    assert page.input_value("[data-path='controller.state']") == "estimated"
    page.click("[data-testid=start-run]")
    dash.wait_status("finished")
    run = dash.server.get("/api/runs?limit=1").json()[0]
    scenario = dash.server.get(f"/api/runs/{run['id']}").json()["scenario"]
    assert scenario["controller"]["state"] == "estimated"
    page.select_option("[data-testid=preset-select]", "bump-passive")  # back to a clean form
    page.locator("#editor-box summary").click()


def test_the_page_survives_a_server_restart(dash: Dash) -> None:
    page = dash.page
    mark = len(dash.errors)
    hellos = int(page.get_attribute("[data-testid=connection]", "data-hellos") or 0)
    dash.server.stop()
    page.wait_for_selector("[data-testid=connection][data-state=disconnected]", timeout=15000)
    assert "disconnected" in str(page.text_content("[data-testid=connection]"))
    dash.shot("10-disconnected")
    dash.server.start()  # the same port and data folder
    page.wait_for_selector("[data-testid=connection][data-state=connected]", timeout=20000)
    page.wait_for_function(
        f"() => Number(document.querySelector('[data-testid=connection]').dataset.hellos)"
        f" > {hellos}")
    # and it works: a new run streams into the same page, and stops from it
    run_id = dash.start("bump-passive")
    page.wait_for_function(f"() => document.querySelector('{LIVE}').dataset.run === '{run_id}'")
    page.wait_for_function(f"() => Number(document.querySelector('{LIVE}').dataset.samples) > 600")
    page.click("[data-testid=stop-run]")
    dash.wait_status("stopped")
    assert dash.run(run_id)["status"] == "stopped"
    dash.shot("11-after-restart-stopped")
    assert dash.errors_since(mark, allow=OFFLINE) == []


def test_without_uplot_the_page_says_so(tmp_path: Path, dash: Dash, open_page: OpenPage
                                       ) -> None:
    """The server side: a frontend without node_modules still serves the page and a stub
    module; the page side: with that stub the page loads and names the fix."""
    (tmp_path / "index.html").write_text("<!doctype html><title>t</title>")
    app = FastAPI()
    mount_frontend(app, tmp_path)
    client = TestClient(app)
    assert client.get("/").status_code == 200
    stub = client.get("/vendor/uplot/uPlot.esm.js")
    assert stub.status_code == 200
    assert stub.headers["content-type"].startswith("text/javascript")
    assert "export default null" in stub.text
    assert client.get("/vendor/uplot/uPlot.min.css").status_code == 200

    tab = open_page()
    page = tab.page
    page.route("**/vendor/uplot/uPlot.esm.js",
               lambda route: route.fulfill(status=200, body=stub.text,
                                           content_type="text/javascript"))
    try:
        page.goto(dash.server.url + "/")
        page.wait_for_selector("#banner:not([hidden])")
        assert UPLOT_MISSING in str(page.text_content("#banner"))
        assert UPLOT_MISSING in str(page.text_content(LIVE))
        page.wait_for_selector("[data-testid=connection][data-state=connected]")
        page.screenshot(path=str(dash.shots / "dashboard-12-no-uplot.png"))
        assert tab.uncaught == []
    finally:
        page.context.close()


def test_with_an_operator_token_the_page_asks_for_it_once(
        open_page: OpenPage, server_class: type[Server], tmp_path: Path, artifacts: Path
) -> None:
    token = "lab-token-0123456789"
    guarded = server_class(tmp_path / "data", token=token)
    guarded.start()
    tab = open_page()
    page, context = tab.page, tab.page.context
    try:
        page.goto(guarded.url + "/")
        page.wait_for_selector("#token-dialog[open]")
        page.screenshot(path=str(artifacts / "dashboard-13-token.png"))
        page.fill("#token-input", token)
        page.click("#token-dialog button[type=submit]")
        page.wait_for_selector("[data-testid=connection][data-state=connected]")
        page.wait_for_function(
            "() => document.querySelectorAll('[data-testid=preset-select] option').length > 10")
        assert not page.is_visible("#token-dialog")
        cookies = {c["name"]: c["value"] for c in context.cookies()}
        assert cookies.get("quartercar_token") == token
        assert tab.uncaught == []
    finally:
        context.close()
        guarded.stop()
