"""The dashboard while its server is gone (docs/dashboard.md §Server unreachable), in real
Chromium against a real `quartercar serve`: a long realtime run goes, the server process is
killed (SIGKILL, as a crash); the page must say the rig's state is unknown, show the banner,
disable what needs the server and keep the e-stop; a server restarted on the same port and
data folder brings it back, the run then "interrupted".

The time from the kill to the pill saying "unknown" is recorded, not asserted, in
test-artifacts/server-down.txt; the wait's bound (DOWN_BOUND_S) only stops a stuck test.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from live_server import Server

pytestmark = pytest.mark.browser

DOWN_BOUND_S = 5.0
"""Bound of the wait for the page to see the server gone (it reacts to the stream's close)."""
OFFLINE = re.compile(r"ERR_CONNECTION_REFUSED|WebSocket connection to .* failed|"
                     r"ERR_CONNECTION_RESET|ERR_EMPTY_RESPONSE")
"""What a browser logs for requests while the server is away."""
PILL = "[data-testid=run-status]"
BANNER = "[data-testid=server-banner]"

STATE_JS = """() => {
  const q = (s) => document.querySelector(s);
  const off = (s) => q(s).matches(':disabled');
  const banner = q('[data-testid=server-banner]');
  return {
    server: document.body.dataset.server,
    status: q('[data-testid=run-status]').dataset.status,
    pill: q('[data-testid=run-status]').textContent,
    banner: banner.hidden ? null : banner.textContent,
    stop: off('[data-testid=stop-run]'), start: off('[data-testid=start-run]'),
    preset: off('[data-testid=preset-select]'),
    kp: off('[data-testid=gain-kp]'), ki: off('[data-testid=gain-ki]'),
    estop: off('[data-testid=estop]'),
    refreshInert: q('#refresh-runs').closest('[inert]') !== null,
    analysisInert: q('#analysis-form').closest('[inert]') !== null,
    fieldset: q('#needs-server').disabled,
  };
}"""


def state(page: Any) -> dict[str, Any]:
    return dict(page.evaluate(STATE_JS))


def test_a_killed_server_is_shown_unknown_then_back_after_a_restart(
        open_page: Callable[..., Any], tmp_path: Path, artifacts: Path) -> None:
    data = tmp_path / "data"
    first = Server(data)
    first.start()
    tab = open_page()
    page = tab.page
    try:
        page.goto(first.url + "/")
        page.wait_for_selector("[data-testid=connection][data-state=connected]")
        assert page.get_attribute("body", "data-server") == "up"
        r = first.post("/api/runs", json={"preset": "tune-force-sine-0.5hz"})  # 30 s, realtime
        assert r.status_code == 201, r.text
        run_id = r.json()["id"]
        page.wait_for_selector(f"{PILL}[data-status=running]")
        page.wait_for_function("() => !document.querySelector('[data-testid=gain-kp]').disabled")
        before = state(page)
        assert before["banner"] is None
        assert not before["stop"] and not before["kp"] and not before["estop"]
        mark = len(tab.errors)

        killed = time.monotonic()
        first.kill()  # SIGKILL: no goodbye; the kernel closes its sockets
        page.wait_for_selector(f"{PILL}[data-status=unknown]", timeout=DOWN_BOUND_S * 1000)
        seen_after_s = time.monotonic() - killed
        down = state(page)
        page.screenshot(path=str(artifacts / "server-down.png"))
        assert down["server"] == "down"
        assert "unknown" in down["pill"] and f"run {run_id}" in down["pill"]
        assert down["banner"] is not None
        assert re.fullmatch(r"Server unreachable since \d\d:\d\d:\d\d — the rig's state is "
                            r"unknown; the e-stop button still tries", down["banner"])
        assert down["fieldset"] and down["stop"] and down["kp"] and down["ki"]
        assert down["start"] and down["preset"]
        assert down["refreshInert"] and down["analysisInert"]
        assert not down["estop"]
        # the e-stop still tries, and says it did not get through
        page.click("[data-testid=estop]")
        page.wait_for_function(
            "() => document.querySelector('#toast').textContent.includes('DID NOT REACH')")

        second = Server(data, port=first.port)  # the same port and data folder
        second.start()
        try:
            page.wait_for_selector("body[data-server=up]", timeout=30000)
            back = state(page)
            page.screenshot(path=str(artifacts / "server-back.png"))
            assert back["status"] == "interrupted", back
            assert back["banner"] is None
            assert not back["fieldset"] and not back["start"] and not back["preset"]
            assert not back["refreshInert"] and not back["analysisInert"]
            assert back["stop"] and back["kp"]  # nothing runs now: their own state
            assert second.get(f"/api/runs/{run_id}").json()["status"] == "interrupted"
        finally:
            second.stop()
        assert tab.uncaught == []
        assert tab.errors_since(mark, allow=OFFLINE) == []
        (artifacts / "server-down.txt").write_text(
            f"server killed (SIGKILL) during a realtime run: the page showed the status "
            f"'unknown' {seen_after_s:.3f} s after the kill (the wait's bound: "
            f"{DOWN_BOUND_S:g} s)\n")
    finally:
        first.stop()
