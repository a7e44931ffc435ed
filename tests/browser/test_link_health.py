"""The dashboard's top bar on a network rig, in real Chromium against a real `quartercar
serve --rig udp://` and a real `quartercar agent --virtual`: the link's windowed round trip
and loss against the limits the server reports while a test runs, and a link trip's reason
after a lossy link ended one. Screenshots (1280×800) go to test-artifacts/."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from live_agent import Agent
from live_server import Server, serving

from sim.presets import preset

pytestmark = [pytest.mark.browser, pytest.mark.slow]

BAR = "[data-testid=loop-stats]"


def bump(duration_s: float) -> dict[str, Any]:
    scenario = preset("bump-lqr-actuator")
    scenario["duration_s"] = duration_s
    return scenario


@pytest.fixture
def page(open_page: Callable[..., Any]) -> Iterator[Any]:
    """A page of conftest's open_page; the test fails on an uncaught error in it."""
    tab = open_page()
    try:
        yield tab.page
        assert tab.uncaught == []
    finally:
        tab.page.context.close()


def rig_server(tmp_path: Path, *options: str) -> tuple[Agent, Iterator[Server]]:
    agent = Agent(*options)
    agent.start()
    return agent, serving(tmp_path / "data", rig=agent.url, rig_key=agent.key_file)


def test_the_top_bar_shows_the_link_against_its_limits(
        page: Any, tmp_path: Path, artifacts: Path) -> None:
    agent, serve = rig_server(tmp_path)
    try:
        with serve as server:
            page.goto(server.url + "/")
            page.wait_for_selector("[data-testid=connection][data-state=connected]")
            r = server.post("/api/runs", json={"scenario": bump(6.0)})
            assert r.status_code == 201, r.text
            # the preset gains are stable up to 6 periods: round trips under 6 ms
            page.wait_for_function(
                "(s) => document.querySelector(s).textContent.includes('(limit 6 ms)')", arg=BAR)
            text = page.text_content(BAR) or ""
            assert text.startswith("link rtt "), text
            assert "loss 0 % (limit 20 %)" in text or "loss – (limit 20 %)" in text, text
            assert "link trip" not in text
            title = page.get_attribute(BAR, "title") or ""
            assert "the gains are stable up to 6 periods" in title, title
            page.screenshot(path=str(artifacts / "dashboard-network-link.png"))
            server.post(f"/api/runs/{r.json()['id']}/stop")
    finally:
        agent.stop()


def test_the_top_bar_shows_a_link_trips_reason(
        page: Any, tmp_path: Path, artifacts: Path) -> None:
    agent, serve = rig_server(tmp_path, "--drop", "0.2", "--seed", "11")
    try:
        with serve as server:
            page.goto(server.url + "/")
            page.wait_for_selector("[data-testid=connection][data-state=connected]")
            r = server.post("/api/runs", json={"scenario": bump(10.0)})
            assert r.status_code == 201, r.text
            deadline = time.monotonic() + 30.0
            while server.get(f"/api/runs/{r.json()['id']}").json()["status"] in (
                    "queued", "running"):
                assert time.monotonic() < deadline
                time.sleep(0.1)
            page.wait_for_function(
                "(s) => document.querySelector(s).textContent.startsWith('link trip: ')",
                arg=BAR)
            text = page.text_content(BAR) or ""
            assert "link loss" in text and "exceeds link.max_loss_fraction = 20 %" in text, text
            assert "bad" in (page.get_attribute(BAR, "class") or "")
            page.screenshot(path=str(artifacts / "dashboard-network-link-trip.png"))
    finally:
        agent.stop()
