"""The Live tuning box (frontend/js/tuning.js, gainfield.js) in real Chromium against a real
`quartercar serve`, on a 60 s force-loop run started over REST that the page follows:

- typing a gain one key a second, pausing and leaving the field change nothing in the loop
  (the run's events over REST, the page's log) until Enter; then exactly one gain_change;
- ArrowUp held on kd never makes a value at or above the stable maximum the route gives;
- a value above the limit typed and applied is refused with a headline and the server's
  text, stays in the field marked invalid, and no gain_change with it exists; the e-stop
  (Escape) discards the pending edit.

Each test starts its run and stops it at its end. Screenshots of the box at 1280×800 and
1024×640 go to test-artifacts/tuning-*.png.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from live_server import Server
from waiting import wait_until

from sim.presets import preset

pytestmark = pytest.mark.browser
OpenPage = Callable[..., Any]

KP, KI, KD = "[data-testid=gain-kp]", "[data-testid=gain-ki]", "[data-testid=gain-kd]"
LOG = "[data-testid=gain-log] li"
MSG = "[data-testid=tune-msg]"
BOX = "[data-testid=tuning]"
HTTP_4XX = re.compile(r"Failed to load resource: the server responded with a status of 4\d\d")
SIZES = ((1280, 800), (1024, 640))
DURATION_S = 60.0
"""Long enough to type in on a loaded machine; each test stops its run."""


class Live:
    """The page following one live force-loop run, and the run over REST."""

    def __init__(self, tab: Any, server: Server, shots: Path,
                 scenario: dict[str, Any] | None = None, ready: str = "gain-kd") -> None:
        self.tab = tab
        self.page = tab.page
        self.server = server
        self.shots = shots
        if scenario is None:
            scenario = {**preset("force-sine-0.5hz"), "name": "tuning-force",
                        "duration_s": DURATION_S}
        r = server.post("/api/runs", json={"scenario": scenario, "pace": "realtime"})
        assert r.status_code == 201, r.text
        self.run_id = int(r.json()["id"])
        # the page follows the run the stream announces; the range comes from the route
        self.page.wait_for_function(
            "(id) => document.querySelector('[data-testid=run-status]').textContent"
            ".includes(`run ${id}`)", arg=self.run_id)
        self.page.wait_for_function(
            "(t) => !document.querySelector(`[data-testid=${t}]`).disabled", arg=ready)
        if ready == "lqr-weights":
            self.page.wait_for_function(
                "() => !document.querySelector('[data-testid=lqr-weights]').disabled")
        else:
            self.page.wait_for_function(
                "(t) => document.querySelector(`[data-testid=${t}-range]`).dataset.stableMax",
                arg=ready)

    def gain_changes(self) -> list[dict[str, Any]]:
        run = self.server.get(f"/api/runs/{self.run_id}").json()
        return [e for e in run["events"] if e["kind"] == "gain_change"]

    def limits(self) -> dict[str, Any]:
        r = self.server.get(f"/api/runs/{self.run_id}/gain-limits")
        assert r.status_code == 200, r.text
        gains: dict[str, Any] = r.json()["gains"]
        return gains

    def log_count(self) -> int:
        return int(self.page.locator(LOG).count())

    def shoot(self, name: str) -> None:
        """The box at each size; where it is taller than the window, the window as the
        operator sees it, scrolled to the box's last message (an element's picture would
        be cut at the window's edge)."""
        for w, h in SIZES:
            self.page.set_viewport_size({"width": w, "height": h})
            self.page.wait_for_timeout(150)
            path = str(self.shots / f"tuning-{name}-{w}x{h}.png")
            box = self.page.locator(BOX).bounding_box()
            if box is not None and box["height"] <= h - 60:
                self.page.locator(BOX).screenshot(path=path)
            else:
                self.page.locator("[data-testid=tune-apply]").scroll_into_view_if_needed()
                self.page.screenshot(path=path)
        self.page.set_viewport_size({"width": SIZES[0][0], "height": SIZES[0][1]})

    def stop(self) -> None:
        self.server.post(f"/api/runs/{self.run_id}/stop")  # 409 once it has ended: fine
        self.page.wait_for_function(
            "() => !['queued', 'running'].includes(document.querySelector("
            "'[data-testid=run-status]').dataset.status)")


@pytest.fixture()
def follow(open_page: OpenPage, server: Server, artifacts: Path
           ) -> Iterator[Callable[..., Live]]:
    """follow(scenario=None, ready=...): a new page following a new live run (by default
    the force loop's); the run is stopped and the page closed after the test."""
    made: list[tuple[Any, Live]] = []

    def make(scenario: dict[str, Any] | None = None, ready: str = "gain-kd") -> Live:
        tab = open_page()
        tab.page.goto(server.url + "/")
        tab.page.wait_for_function(
            "() => document.querySelector('[data-testid=connection]').dataset.state"
            " === 'connected'")
        run = Live(tab, server, artifacts, scenario, ready)
        made.append((tab, run))
        return run

    yield make
    errors = []
    for tab, run in made:
        run.stop()
        errors += tab.errors
        tab.page.context.close()  # a page left open would follow (and draw) the next run
    assert errors == [e for e in errors if HTTP_4XX.search(e)]  # only the 409s


@pytest.fixture()
def live(follow: Callable[..., Live]) -> Live:
    return follow()


def test_typing_one_key_a_second_changes_nothing_until_enter(live: Live) -> None:
    page = live.page
    kp = page.locator(KP)
    assert kp.input_value() == "0.4"
    assert kp.get_attribute("type") == "text" and kp.get_attribute("inputmode") == "decimal"
    assert "stable 0 – " in str(page.text_content("[data-testid=gain-kp-range]"))
    kp.click()
    kp.press("Control+a")
    for key in "0.55":
        page.keyboard.type(key)
        page.wait_for_timeout(1000)  # longer than any pause the old page applied on
        assert live.gain_changes() == []
        assert live.log_count() == 0
    assert kp.get_attribute("data-pending") == "true"
    assert "pending" in str(kp.get_attribute("class"))
    assert page.text_content("[data-testid=gain-kp-state]") == "pending: 0.55 (active 0.4)"
    assert page.locator("[data-testid=tune-apply]").is_enabled()
    # leaving the field (a `change` event) applies nothing either
    page.click("#h-tune")
    page.wait_for_timeout(1000)
    assert live.gain_changes() == []
    live.shoot("pending")

    kp.press("Enter")
    page.wait_for_function(
        "() => document.querySelector('[data-testid=tune-msg]').textContent.startsWith('Applied')")
    changes = live.gain_changes()
    assert len(changes) == 1
    assert changes[0]["loop"] == "force_pid"
    assert (changes[0]["gains"]["kp"], changes[0]["gains"]["ki"],
            changes[0]["gains"]["kd"]) == (0.55, 40.0, 0.0)
    page.wait_for_function("(sel) => document.querySelectorAll(sel).length === 1", arg=LOG)
    assert "kp 0.55 ki 40 kd 0" in str(page.text_content(LOG))
    assert kp.get_attribute("data-pending") == "false"
    assert page.text_content("[data-testid=gain-kp-state]") == "active 0.55 V/N"
    # the ranges are refreshed for the new kp: ki's limit is the route's for kp 0.55
    ki_max = live.limits()["ki"]["stable_max"]
    page.wait_for_function(
        "(m) => document.querySelector('[data-testid=gain-ki-range]').dataset.stableMax"
        " === String(m)", arg=ki_max)
    page.wait_for_timeout(1500)
    assert len(live.gain_changes()) == 1  # exactly one
    live.shoot("applied")


def test_arrow_up_on_kd_never_reaches_the_stable_maximum(live: Live) -> None:
    page = live.page
    kd = page.locator(KD)
    kd.fill("0.0002")
    stable_max = float(live.limits()["kd"]["stable_max"])
    assert 0.9 * stable_max > 0.0002
    values = []
    for i in range(40):  # 1.1^36 · 2^4 ≈ 500 times the start: far past the limit
        kd.press("Shift+ArrowUp" if i % 10 == 9 else "ArrowUp")
        values.append(float(kd.input_value()))
    assert values[0] == pytest.approx(0.00022)  # ×1.1
    assert all(b >= a for a, b in itertools.pairwise(values)), values
    assert max(values) < stable_max
    assert max(values) <= 0.9 * stable_max
    assert max(values) > 0.85 * stable_max  # it got there and stopped
    assert kd.get_attribute("data-clamped") == "true"
    state = str(page.text_content("[data-testid=gain-kd-state]"))
    assert "stopped at 0.9 × the stable max" in state
    assert float(page.get_attribute("[data-testid=gain-kd-range]", "data-stable-max") or 0) \
        == stable_max
    assert kd.get_attribute("data-pending") == "true"
    live.shoot("clamped")
    # the steps edited the field only
    page.wait_for_timeout(800)
    assert live.gain_changes() == []
    assert live.log_count() == 0
    # ArrowDown divides; Revert puts the active value back
    before = float(kd.input_value())
    kd.press("ArrowDown")
    assert float(kd.input_value()) == pytest.approx(before / 1.1, rel=1e-3)
    page.click("[data-testid=tune-revert]")
    assert kd.input_value() == "0"
    assert kd.get_attribute("data-pending") == "false"
    assert live.gain_changes() == []


def test_a_value_above_the_limit_is_refused_and_never_reaches_the_loop(live: Live) -> None:
    page = live.page
    kp = page.locator(KP)
    kp_max = float(live.limits()["kp"]["stable_max"])
    kp.fill("2.5")
    assert kp_max < 2.5
    page.click("[data-testid=tune-apply]")
    page.wait_for_function(
        "() => document.querySelector('[data-testid=tune-msg]').dataset.kind === 'refused'")
    headline = page.text_content(f"{MSG} .tune-headline")
    assert headline == "Refused: kp 2.5 V/N makes the force loop unstable"
    details = page.locator(f"{MSG} details")
    assert details.get_attribute("open") is None  # the full text on demand
    assert "closed loop unstable at 1000 Hz" in str(details.text_content())
    details.locator("summary").click()
    assert details.get_attribute("open") is not None
    assert kp.input_value() == "2.5"
    assert kp.get_attribute("aria-invalid") == "true"
    assert page.locator(KI).get_attribute("aria-invalid") is None
    live.shoot("refused")
    assert [e for e in live.gain_changes() if e["gains"]["kp"] == 2.5] == []
    assert live.gain_changes() == []
    assert live.log_count() == 0

    # Escape is still the page's e-stop, from inside the field; the pending edit goes
    kp.focus()
    page.keyboard.press("Escape")
    page.wait_for_function(
        "() => document.querySelector('[data-testid=run-status]').dataset.status === 'estopped'")
    # the e-stop's answer turns the page; the stored record follows the loop's end
    wait_until(lambda: live.server.get(f"/api/runs/{live.run_id}").json()["status"]
               == "estopped", "the run stored as estopped")
    run = live.server.get(f"/api/runs/{live.run_id}").json()
    assert [e["kind"] for e in run["events"]] == ["estop"]
    assert kp.input_value() == "0.4"
    assert kp.get_attribute("data-pending") == "false"
    assert kp.is_disabled()


def test_skyhook_c_sky_has_its_range_and_applies_on_enter_only(
        follow: Callable[..., Live]) -> None:
    scenario = {"name": "tuning-skyhook", "road": {"kind": "sine", "amplitude_m": 0.002,
                                                   "frequency_hz": 1.5},
                "controller": {"kind": "skyhook", "c_sky_Nspm": 500.0},
                "duration_s": DURATION_S}
    live = follow(scenario, ready="c-sky")
    page = live.page
    sky = page.locator("[data-testid=c-sky]")
    assert sky.input_value() == "500"
    assert page.locator(KP).is_disabled()  # no PID loop on the ideal actuator
    limit = live.limits()["c_sky_Nspm"]
    assert str(page.text_content("[data-testid=c-sky-range]")).startswith("stable 0 – ")
    assert float(page.get_attribute("[data-testid=c-sky-range]", "data-stable-max") or 0) \
        == limit["stable_max"]
    for _ in range(3):
        sky.press("Shift+ArrowUp")  # 500 → 1000 → 2000 → 4000
    assert sky.input_value() == "4000"
    assert sky.get_attribute("data-pending") == "true"
    page.wait_for_timeout(1000)
    assert live.gain_changes() == []
    sky.press("Enter")
    page.wait_for_function(
        "() => document.querySelector('[data-testid=tune-msg]').textContent.startsWith('Applied')")
    changes = live.gain_changes()
    assert [(e["loop"], e["gains"]) for e in changes] == [("skyhook", {"c_sky_Nspm": 4000.0})]
    page.wait_for_function("(sel) => document.querySelectorAll(sel).length === 1", arg=LOG)
    assert "c_sky 4000" in str(page.text_content(LOG))
    assert page.text_content("[data-testid=c-sky-state]") == "active 4000 N·s/m"


def test_the_lqr_weight_set_is_pending_until_apply(follow: Callable[..., Live]) -> None:
    scenario = {**preset("sine-0.5hz-lqr"), "name": "tuning-lqr", "duration_s": DURATION_S}
    live = follow(scenario, ready="lqr-weights")
    page = live.page
    weights = page.locator("[data-testid=lqr-weights]")
    assert weights.input_value() == "ride-moderate"
    weights.select_option("road-holding")
    assert weights.get_attribute("data-pending") == "true"
    assert page.text_content("[data-testid=lqr-weights-state]") == \
        "pending: road-holding (active ride-moderate)"
    page.wait_for_timeout(1000)
    assert live.gain_changes() == []
    page.click("[data-testid=tune-apply]")
    page.wait_for_function(
        "() => document.querySelector('[data-testid=tune-msg]').textContent.startsWith('Applied')")
    changes = live.gain_changes()
    assert len(changes) == 1 and changes[0]["loop"] == "lqr"
    assert weights.get_attribute("data-pending") == "false"
    assert page.text_content("[data-testid=lqr-weights-state]") == "active road-holding"
    page.wait_for_function("(sel) => document.querySelectorAll(sel).length === 1", arg=LOG)
    assert "LQR road-holding" in str(page.text_content(LOG))


STEPS_JS = """async () => {
  const m = await import('./js/gainfield.js');
  const s = (v, up, big, max) => {
    const r = m.stepValue(v, up, big, max);
    return [r.value, r.clamped];
  };
  return {
    up: s(0.4, true, false, 1.7), down: s(0.44, false, false, 1.7),
    shiftUp: s(0.4, true, true, 1.7),
    shiftDown: s(0.4, false, true, 1.7), capped: s(1.5, true, false, 1.7),
    aboveCap: s(5, false, false, 1.7), zero: s(0, true, false, 1.7),
    zeroUnbounded: s(0, true, false, null), zeroDown: s(0, false, false, 1.7),
    unbounded: s(2e5, true, true, null),
    parse: ['0.55', ' 1e-4 ', '0,5', '', 'abc', '0x10', '-1', '1.2.3', '.5'].map(m.parseGain),
    roundDown: [m.roundDown(1.53), m.roundDown(0.00057529), m.roundDown(1.5999999)],
  };
}"""


def test_the_steps_on_hand_values(open_page: OpenPage, server: Server) -> None:
    """gainfield.js's arrow steps and parsing in the page: ×1.1 and ÷1.1, Shift ×2 and ÷2,
    stopped at 0.9 × stable_max (1.7 → 1.53), from 0 to 1 % of stable_max or 1e-4, the
    cap's value rounded down to 4 digits."""
    tab = open_page()
    tab.page.goto(server.url + "/")
    got = tab.page.evaluate(STEPS_JS)
    assert got["up"] == [0.44, False]
    assert got["down"] == [0.4, False]
    assert got["shiftUp"] == [0.8, False]
    assert got["shiftDown"] == [0.2, False]
    assert got["capped"] == [1.53, True]
    assert got["aboveCap"] == [1.53, True]  # a typed value above the cap steps down to it
    assert got["zero"] == [0.017, False]
    assert got["zeroUnbounded"] == [1e-4, False]
    assert got["zeroDown"] == [0, False]
    assert got["unbounded"] == [4e5, False]
    assert got["parse"] == [0.55, 1e-4, 0.5, None, None, None, None, None, 0.5]
    assert got["roundDown"] == [1.53, 0.0005752, 1.599]
    tab.page.context.close()
    assert tab.errors == []
