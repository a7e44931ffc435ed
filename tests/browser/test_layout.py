"""The dashboard's layout at 1280×800 and at a lab laptop's 1024×640 (docs/dashboard.md
§Layout), in real Chromium against a real `quartercar serve` with a run going and a history:
for each tab (Live, Runs, Analysis), with the side panel open and folded away, nothing is
wider than the window (the page does not scroll sideways, and no element reaches past the
right edge but inside a box that scrolls), the live view's bottom panel with its time axis can
be brought into the window by the content's own scroll, the top bar's statistics wrap rather
than being cut, and the folded side panel is remembered. Screenshots of every case go to
test-artifacts/layout-<tab>-<w>x<h>[-collapsed].png (look at them).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from live_server import Server

pytestmark = pytest.mark.browser

SIZES = [(1280, 800), (1024, 640)]
TABS = ["Live", "Runs", "Analysis"]

OVERFLOW_JS = """() => {
  // elements whose right edge is past the window, but those inside a box that scrolls (or
  // clips) sideways and itself ends inside the window; the two columns (the side panel and
  // the views) scroll up and down only: sideways scrolling there is an overflow too
  const w = window.innerWidth;
  const columns = [...document.querySelectorAll('main.content, aside.side')];
  const clipped = (e) => {
    for (let p = e.parentElement; p !== null && p !== document.body; p = p.parentElement) {
      if (columns.includes(p)) continue;
      const ox = getComputedStyle(p).overflowX;
      if (ox !== 'visible') return p.getBoundingClientRect().right <= w + 0.5;
    }
    return false;
  };
  const out = [];
  for (const e of document.querySelectorAll('body *')) {
    const r = e.getBoundingClientRect();
    if (r.width === 0 || r.height === 0 || r.right <= w + 0.5) continue;
    const name = `${e.tagName.toLowerCase()}#${e.id}.${e.className}`;
    if (!clipped(e)) out.push(`${name} right ${Math.round(r.right)}`);
  }
  for (const c of columns) {
    if (c.clientWidth > 0 && c.scrollWidth > c.clientWidth + 1) {
      out.push(`${c.tagName.toLowerCase()} scrolls sideways: ${c.scrollWidth} > ${c.clientWidth}`);
    }
  }
  return {scrollWidth: document.documentElement.scrollWidth, innerWidth: w, over: out.slice(0, 10)};
}"""
BOTTOM_PANEL_JS = """() => {
  // the last live panel (coil, with the time axis), scrolled into view by its scroll box
  const panel = document.querySelector('[data-testid=live-plot] [data-panel=coil]');
  panel.scrollIntoView({block: 'end'});
  const r = panel.getBoundingClientRect();
  const canvas = panel.querySelector('canvas').getBoundingClientRect();
  const content = document.querySelector('main.content');
  return {top: r.top, bottom: r.bottom, left: r.left, right: r.right, canvasBottom: canvas.bottom,
          innerHeight: window.innerHeight, innerWidth: window.innerWidth,
          pageScrollY: window.scrollY, contentScrollTop: content.scrollTop};
}"""
STATS_JS = """() => {
  const s = document.querySelector('[data-testid=loop-stats]');
  const box = s.getBoundingClientRect();
  const parts = [...s.querySelectorAll('.part')].map((p) => p.getBoundingClientRect());
  return {fits: s.scrollHeight <= s.clientHeight + 1, parts: parts.length,
          firstInside: parts.length > 0 && parts[0].bottom <= box.bottom + 0.5
            && parts[0].right <= box.right + 0.5,
          bar: document.querySelector('header.bar').getBoundingClientRect().height};
}"""


@pytest.fixture(scope="module")
def history(server: Server) -> Iterator[Server]:
    """Two finished runs in the history, and a 30 s realtime run going."""
    for name in ("bump-passive", "bump-lqr-actuator"):
        r = server.post("/api/runs", json={"preset": name, "pace": "fast"})
        assert r.status_code == 201, r.text
        wait_finished(server, int(r.json()["id"]))
    r = server.post("/api/runs", json={"preset": "tune-sine-2hz-skyhook-actuator"})
    assert r.status_code == 201, r.text
    yield server
    server.post("/api/estop")


def wait_finished(server: Server, run_id: int) -> None:
    from waiting import wait_until

    wait_until(lambda: server.get(f"/api/runs/{run_id}").json()["status"] not in
               ("queued", "running"), f"run {run_id} ends")


def show_tab(page: Any, name: str) -> None:
    page.get_by_role("tab", name=name).click()
    if name == "Live":
        page.wait_for_function("() => Number(document.querySelector('[data-testid=live-plot]')"
                               ".dataset.samples) > 100")
    elif name == "Runs":
        page.wait_for_function("() => document.querySelectorAll('[data-testid=run-list] tr')"
                               ".length >= 3")
    else:
        page.wait_for_function("() => Number(document.querySelector('[data-testid=bode-plot]')"
                               ".dataset.series) > 0")
    page.wait_for_timeout(300)  # the plots' resize after the tab's first layout


def set_side(page: Any, open_: bool) -> None:
    want = "open" if open_ else "collapsed"
    if page.get_attribute("body", "data-side") != want:
        page.click("[data-testid=side-toggle]")
    page.wait_for_selector(f"body[data-side={want}]")
    assert page.get_attribute("[data-testid=side-toggle]", "aria-expanded") == str(open_).lower()
    assert page.is_visible("aside.side") == open_


@pytest.mark.parametrize(("width", "height"), SIZES, ids=[f"{w}x{h}" for w, h in SIZES])
def test_nothing_overflows_and_the_live_view_fits(
        open_page: Callable[..., Any], history: Server, artifacts: Path, width: int,
        height: int) -> None:
    tab = open_page()
    page = tab.page
    page.set_viewport_size({"width": width, "height": height})
    page.goto(history.url + "/")
    page.wait_for_selector("[data-testid=connection][data-state=connected]")
    page.wait_for_selector("[data-testid=run-status][data-status=running]")
    assert page.get_attribute("body", "data-side") == "open"  # the default at any width
    for open_ in (True, False):
        set_side(page, open_)
        for name in TABS:
            show_tab(page, name)
            suffix = "" if open_ else "-collapsed"
            page.screenshot(path=str(artifacts / f"layout-{name.lower()}-{width}x{height}"
                                     f"{suffix}.png"))
            where = f"{name} at {width}x{height}, side {'open' if open_ else 'collapsed'}"
            found = page.evaluate(OVERFLOW_JS)
            assert found["scrollWidth"] <= found["innerWidth"], (where, found)
            assert found["over"] == [], (where, found)
            if name == "Live":
                box = page.evaluate(BOTTOM_PANEL_JS)
                assert box["pageScrollY"] == 0, (where, box)  # the content scrolled, not the page
                assert box["top"] >= 0 and box["bottom"] <= box["innerHeight"] + 0.5, (where, box)
                assert box["canvasBottom"] <= box["innerHeight"] + 0.5, (where, box)
                assert box["left"] >= 0 and box["right"] <= box["innerWidth"] + 0.5, (where, box)
                page.evaluate("() => { document.querySelector('main.content').scrollTop = 0; }")
            stats = page.evaluate(STATS_JS)
            assert stats["parts"] >= 3 and stats["firstInside"], (where, stats)
            if width >= 1280:
                assert stats["fits"], (where, stats)  # every figure shown, none cut
    status = page.get_attribute("[data-testid=run-status]", "title") or ""
    assert "tune-sine-2hz-skyhook-actuator" in status  # the full text, however narrow the pill
    assert tab.errors == []


def test_the_folded_side_panel_is_remembered(open_page: Callable[..., Any],
                                             history: Server) -> None:
    tab = open_page()
    page = tab.page
    page.goto(history.url + "/")
    page.wait_for_selector("[data-testid=connection][data-state=connected]")
    set_side(page, False)
    page.reload()
    page.wait_for_selector("[data-testid=connection][data-state=connected]")
    assert page.get_attribute("body", "data-side") == "collapsed"
    assert not page.is_visible("[data-testid=start-run]")
    page.focus("[data-testid=side-toggle]")
    page.keyboard.press("Enter")  # a button: the keyboard opens it too
    page.wait_for_selector("body[data-side=open]")
    assert page.is_visible("[data-testid=start-run]")
    page.reload()
    page.wait_for_selector("[data-testid=connection][data-state=connected]")
    assert page.get_attribute("body", "data-side") == "open"
    assert tab.errors == []
