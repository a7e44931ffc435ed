"""The live view (frontend/js/live*.js) in real headless Chromium against a real server.

First its pure modules on hand-derivable results (tests/browser/live_units.html, loaded at
the server's origin so it imports the page's own modules). Then one page, used in order:
a 3 s bump watched at a 2 s window and widened to 30 s draws the whole run; drag-zoom moves
every plot's x range together and stops following; the cursor readout gives the CSV's
values at the cursor's tick; the wheel scrolls back, double-click follows again; a fixed
scale too small marks the trace off scale, "auto" fits it; a hidden series stays hidden
after a reload; a page reloaded in the middle of a run ends with every sample of it (stopped
from the page), from index 0, none missing, and zoom and hold work while it streams.
Screenshots at 1280×800 and 1024×640 go to test-artifacts/live-*.png (look at them); the
bottom panel's time axis must be inside the viewport at both sizes.
"""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_server import Server

pytestmark = pytest.mark.browser
OpenPage = Callable[..., Any]

HERE = Path(__file__).resolve().parent
LIVE = "[data-testid=live-plot]"
READOUT = "[data-testid=cursor-readout]"
STATUS = "[data-testid=run-status]"
SMALL = {"width": 1024, "height": 640}
LARGE = {"width": 1280, "height": 800}
SINE_60S = {"name": "sine-60s-live", "road": {"kind": "sine", "amplitude_m": 0.004,
                                                "frequency_hz": 1.0},
            "duration_s": 60.0}
RED_PIXELS_JS = """([selector, rows]) => {
  // red (#dc2626-like) pixels in the top `rows` device pixels of the plot area
  const canvas = document.querySelector(selector);
  const ctx = canvas.getContext('2d');
  const px = ctx.getImageData(0, 0, canvas.width, rows).data;
  let n = 0;
  for (let i = 0; i < px.length; i += 4) {
    if (px[i] > 180 && px[i + 1] < 90 && px[i + 2] < 90) n += 1;
  }
  return n;
}"""


def live(page: Any, name: str) -> str:
    return str(page.get_attribute(LIVE, f"data-{name}"))


def wait_live(page: Any, condition: str, arg: Any = None, timeout_s: float = 30.0) -> None:
    """Wait until ``condition`` (a JS expression over `d`, the live plot's dataset) holds."""
    page.wait_for_function(
        f"(arg) => {{ const d = document.querySelector('{LIVE}').dataset; return {condition}; }}",
        arg=arg, timeout=timeout_s * 1000)


def wait_status(page: Any, word: str, timeout_s: float = 40.0) -> None:
    page.wait_for_function(
        f"(w) => document.querySelector('{STATUS}').dataset.status === w", arg=word,
        timeout=timeout_s * 1000)


def x_ranges(page: Any) -> list[tuple[float, float]]:
    ranges = page.eval_on_selector_all(
        f"{LIVE} [data-panel]", "els => els.map(e => [e.dataset.xMin, e.dataset.xMax])")
    return [(float(a), float(b)) for a, b in ranges]


def wait_x(page: Any, lo: float, hi: float) -> None:
    """Wait until every plot's x range is [lo, hi]."""
    page.wait_for_function(
        f"([lo, hi]) => [...document.querySelectorAll('{LIVE} [data-panel]')].every("
        "e => Number(e.dataset.xMin) === lo && Number(e.dataset.xMax) === hi)", arg=[lo, hi])


def csv_table(server: Server, run_id: int) -> dict[str, np.ndarray]:
    rows = list(csv.reader(io.StringIO(server.get(f"/api/runs/{run_id}/csv").text)))
    values = np.array([[float(v) for v in row] for row in rows[1:]])
    return {name: values[:, i] for i, name in enumerate(rows[0])}


def axis_inside_viewport(page: Any) -> tuple[float, float]:
    """(bottom of the last panel's canvas, viewport height) in CSS pixels."""
    bottom = page.eval_on_selector(f"{LIVE} [data-panel=coil] canvas",
                                   "c => c.getBoundingClientRect().bottom")
    return float(bottom), float(page.viewport_size["height"])


def shots(page: Any, artifacts: Path, name: str) -> None:
    """Screenshots at 1280×800 and 1024×640; the bottom time axis inside the viewport."""
    for size in (LARGE, SMALL):
        page.set_viewport_size(size)
        page.wait_for_timeout(400)  # the ResizeObserver and a frame
        page.screenshot(path=str(artifacts / f"live-{name}-{size['width']}x{size['height']}.png"))
        bottom, height = axis_inside_viewport(page)
        assert bottom <= height, (name, size, bottom, height)
    page.set_viewport_size(LARGE)
    page.wait_for_timeout(300)


@pytest.fixture(scope="module")
def tab(open_page: OpenPage, server: Server) -> Iterator[Any]:
    t = open_page()
    t.page.goto(server.url + "/")
    t.page.wait_for_selector("[data-testid=connection][data-state=connected]")
    t.page.wait_for_function(
        "() => document.querySelectorAll('[data-testid=preset-select] option').length > 10")
    yield t


def test_the_pure_modules_on_known_results(open_page: OpenPage, server: Server) -> None:
    t = open_page()
    page = t.page
    body = (HERE / "live_units.html").read_text()
    page.route(f"{server.url}/live-units.html",
               lambda route: route.fulfill(body=body, content_type="text/html"))
    page.goto(f"{server.url}/live-units.html")
    page.wait_for_selector("#results[data-done=true]", state="attached")
    checks = json.loads(str(page.text_content("#results")))
    assert len(checks) >= 14
    failed = [c for c in checks if not c["ok"]]
    assert failed == []
    assert t.errors == []


def test_widening_the_window_draws_the_whole_run(tab: Any, server: Server) -> None:
    page = tab.page
    page.select_option("[data-testid=live-window]", "2")
    page.select_option("[data-testid=preset-select]", "bump-passive")
    page.click("[data-testid=start-run]")
    wait_status(page, "finished")
    run_id = int(server.get("/api/runs?limit=1").json()[0]["id"])
    stored = int(server.get(f"/api/runs/{run_id}").json()["n_samples"])
    assert stored == 3001  # 3 s at 1 kHz, t = 0 … 3 s
    wait_live(page, "Number(d.kept) === arg", stored)
    assert live(page, "run") == str(run_id)
    assert live(page, "first-index") == "0"
    assert int(live(page, "samples")) == 2001  # the last 2 s: ticks 1000 … 3000
    page.select_option("[data-testid=live-window]", "30")
    wait_x(page, 0.0, 30.0)
    assert int(live(page, "samples")) == stored
    assert live(page, "following") == "true"
    page.select_option("[data-testid=live-window]", "run")
    wait_x(page, 0.0, 3.0)
    assert int(live(page, "samples")) == stored
    assert tab.errors == []


def test_drag_zoom_every_plot_and_the_cursor_readout(tab: Any, server: Server,
                                                     artifacts: Path) -> None:
    page = tab.page
    run_id = int(live(page, "run"))
    before = x_ranges(page)
    over = page.locator(f"{LIVE} [data-panel=acc] .u-over")
    box = over.bounding_box()
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + 0.3 * box["width"], y)
    page.mouse.down()
    page.mouse.move(box["x"] + 0.45 * box["width"], y, steps=5)
    page.mouse.move(box["x"] + 0.6 * box["width"], y, steps=5)
    page.mouse.up()
    wait_live(page, "d.following === 'false'")
    page.wait_for_function(
        "(b) => Number(document.querySelector('[data-panel=road]').dataset.xMin) !== b",
        arg=before[0][0])
    after = x_ranges(page)
    assert len(set(after)) == 1, after  # every plot together
    lo, hi = after[0]
    assert after[0] != before[0]
    assert lo == pytest.approx(0.3 * 3.0, abs=0.05) and hi == pytest.approx(0.6 * 3.0, abs=0.05)
    samples = int(live(page, "samples"))
    assert samples == pytest.approx((hi - lo) * 1000, abs=2)
    # the readout at the cursor: the values the CSV has at that tick
    page.mouse.move(box["x"] + 0.5 * box["width"], y)
    page.wait_for_selector(f"{READOUT}:not([hidden])")
    index = int(str(page.get_attribute(READOUT, "data-index")))
    t = float(str(page.get_attribute(READOUT, "data-t")))
    assert t == pytest.approx((lo + hi) / 2, abs=(hi - lo) / 50)
    assert index == round(t * 1000)
    table = csv_table(server, run_id)
    text = str(page.text_content(READOUT))
    assert f"t = {t:.3f} s" in text
    for ch, display, unit in (("acc_s", 1, "m/s²"), ("zr", 1000, "mm"), ("f_act", 1, "N"),
                              ("zsusp", 1000, "mm")):
        row = page.locator(f"{READOUT} [data-ch={ch}]")
        shown = float(str(row.get_attribute("data-value")))
        expected = float(table[ch][index])
        assert np.float32(shown) == np.float32(expected), ch  # the float32 the stream sent
        number = re.search(r"(-?[\d.]+(?:e-?\d+)?) " + re.escape(unit), str(row.text_content()))
        assert number is not None, row.text_content()
        assert float(number.group(1)) == pytest.approx(expected * display, rel=1e-4, abs=1e-9)
    shots(page, artifacts, "zoomed")
    # the wheel scrolls back by a tenth of the span; double-click follows again
    page.mouse.move(box["x"] + 0.5 * box["width"], y)
    page.mouse.wheel(0, -100)
    page.wait_for_function(
        "(b) => Number(document.querySelector('[data-panel=acc]').dataset.xMin) < b", arg=lo - 0.01)
    moved = x_ranges(page)[0]
    assert moved[0] == pytest.approx(lo - 0.1 * (hi - lo), abs=1e-6)
    assert moved[1] - moved[0] == pytest.approx(hi - lo, abs=1e-6)
    page.mouse.dblclick(box["x"] + 0.5 * box["width"], y)
    wait_live(page, "d.following === 'true'")
    wait_x(page, 0.0, 3.0)  # the whole run, as chosen
    page.click("[data-testid=live-follow]")
    assert live(page, "following") == "true"
    assert tab.errors == []


def test_off_scale_marker_and_auto_scale(tab: Any, server: Server, artifacts: Path) -> None:
    page = tab.page
    road = f"{LIVE} [data-panel=road]"
    page.select_option(f"{road} [data-testid=live-scale]", label="±5 mm")  # the bump is 20 mm
    page.wait_for_function(
        f"() => document.querySelector('{road} [data-testid=off-scale]').textContent.includes('▲')")
    assert "off scale" in str(page.text_content(f"{road} [data-testid=off-scale]"))
    assert page.evaluate(RED_PIXELS_JS, [f"{road} canvas", 20]) > 20  # the marks at the top
    page.screenshot(path=str(artifacts / "live-off-scale-1280x800.png"))
    page.select_option(f"{road} [data-testid=live-scale]", "auto")
    page.wait_for_function(
        f"() => document.querySelector('{road} [data-testid=off-scale]').textContent === ''")
    page.wait_for_function(f"() => Number(document.querySelector('{road}').dataset.yMax) > 0.02")
    y_max = float(str(page.get_attribute(road, "data-y-max")))
    assert 0.02 <= y_max <= 0.04  # the 20 mm bump with a margin, rounded up
    page.select_option(f"{road} [data-testid=live-scale]", label="±25 mm")
    assert tab.errors == []


def test_a_hidden_series_stays_hidden_after_a_reload(tab: Any) -> None:
    page = tab.page
    key = f"{LIVE} [data-panel=acc] button.key[data-ch=acc_s_meas]"
    page.click(key)
    assert page.get_attribute(key, "aria-pressed") == "false"
    page.reload()
    page.wait_for_selector("[data-testid=connection][data-state=connected]")
    assert page.get_attribute(key, "aria-pressed") == "false"
    # no run live: the page draws the last run, fetched whole from the server
    wait_live(page, "Number(d.kept) === 3001 && d.firstIndex === '0'")
    box = page.locator(f"{LIVE} [data-panel=acc] .u-over").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 3, box["y"] + box["height"] / 3)
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2, steps=3)
    page.wait_for_selector(f"{READOUT}:not([hidden])")
    assert page.locator(f"{READOUT} [data-ch=acc_s_meas]").count() == 0
    assert page.locator(f"{READOUT} [data-ch=acc_s]").count() == 1
    page.click(key)
    assert page.get_attribute(key, "aria-pressed") == "true"
    with page.expect_download() as download:
        page.click(f"{LIVE} [data-panel=acc] [data-testid=png-export]")
    assert download.value.suggested_filename == "live-acc.png"
    assert tab.errors == []


def test_a_page_reloaded_mid_run_gets_the_whole_run(tab: Any, server: Server,
                                                    artifacts: Path) -> None:
    page = tab.page
    r = server.post("/api/runs", json={"scenario": SINE_60S, "pace": "realtime"})
    assert r.status_code == 201, r.text
    run_id = int(r.json()["id"])
    wait_live(page, "d.run === String(arg) && Number(d.kept) > 2500", run_id)
    page.reload()
    page.wait_for_selector("[data-testid=connection][data-state=connected]")
    wait_live(page, "d.run === String(arg) && Number(d.kept) > 3000", run_id)
    wait_live(page, "d.firstIndex === '0'")  # the backfill joined
    page.select_option("[data-testid=live-window]", "run")
    shots(page, artifacts, "mid-run")
    # zoom while the run streams: the span stays put as samples come; double-click follows
    box = page.locator(f"{LIVE} [data-panel=road] .u-over").bounding_box()
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + 0.2 * box["width"], y)
    page.mouse.down()
    page.mouse.move(box["x"] + 0.5 * box["width"], y, steps=6)
    page.mouse.up()
    wait_live(page, "d.following === 'false'")
    zoomed = x_ranges(page)
    kept = int(live(page, "kept"))
    wait_live(page, "Number(d.kept) > arg + 500", kept)
    assert x_ranges(page) == zoomed and len(set(zoomed)) == 1
    page.mouse.dblclick(box["x"] + 0.5 * box["width"], y)
    wait_live(page, "d.following === 'true'")
    # hold: the picture stays while the samples are still kept; released, it follows again
    page.check("#hold")
    wait_live(page, "d.following === 'false'")
    held = x_ranges(page)
    kept = int(live(page, "kept"))
    wait_live(page, "Number(d.kept) > arg + 500", kept)
    assert x_ranges(page) == held
    page.uncheck("#hold")
    wait_live(page, "d.following === 'true'")
    page.wait_for_function(
        "(b) => Number(document.querySelector('[data-panel=road]').dataset.xMax) > b",
        arg=held[0][1])
    page.click("[data-testid=stop-run]")  # the end of the run, whenever it comes
    wait_status(page, "stopped")
    stored = int(server.get(f"/api/runs/{run_id}").json()["n_samples"])
    assert stored > 5000
    wait_live(page, "Number(d.kept) === arg && d.missing === '0'", stored)
    assert live(page, "first-index") == "0"
    assert int(live(page, "samples")) == stored
    # the values in the page at a few ticks, before and after the reload, equal the CSV's
    table = csv_table(server, run_id)
    box = page.locator(f"{LIVE} [data-panel=road] .u-over").bounding_box()
    for frac in (0.05, 0.2, 0.7):
        page.mouse.move(box["x"] + frac * box["width"], box["y"] + box["height"] / 2)
        page.wait_for_function(
            f"(i) => Number(document.querySelector('{READOUT}').dataset.index) > i",
            arg=int(frac * stored) - stored // 50)
        index = int(str(page.get_attribute(READOUT, "data-index")))
        shown = float(str(page.get_attribute(f"{READOUT} [data-ch=zr]", "data-value")))
        assert np.float32(shown) == np.float32(table["zr"][index]), index
    assert tab.errors == []
