"""The Analysis tab's "Recorded run" part in real Chromium against a real server
(frontend/js/frequency.js, docs/dashboard.md): a run's PSD, a sine run's and a chirp run's
measured response over the model's Bode curve, a refusal shown in one line, and PNG export
of the plots (the Bode plot, the PSD, the response, the runs overlay). Screenshots:
test-artifacts/frequency-*.png at 1280×800 and 1024×640."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from conftest import OpenPage
from live_server import Server
from rig_runs import start, wait_end

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MIN_PNG_BYTES = 8_000
"""A chart of 1000 px × 200 px with axes, grid and a curve is tens of kB; a blank or
title-only canvas a few hundred bytes."""
ANALYSIS_WAIT_MS = 60_000
"""The bound on a plot's answer: the analysis worker runs at a lower priority (nice 10), so
on a busy machine a request may wait seconds for it."""
SIZES = {"1280": {"width": 1280, "height": 800}, "1024": {"width": 1024, "height": 640}}


@dataclass
class Runs:
    sine: int
    chirp: int
    bump: int
    sine_10hz: int


@pytest.fixture(scope="module")
def runs(server: Server) -> Runs:
    """Runs made over REST at pace fast: a passive sine on the linear plant, a chirp, a
    bump, another sine."""
    ids = []
    for scenario in (
        {"name": "freq-sine-5hz", "road": {"kind": "sine", "amplitude_m": 0.0005,
                                           "frequency_hz": 5.0},
         "duration_s": 6.0, "plant": "linear"},
        {"name": "freq-chirp", "road": {"kind": "chirp", "amplitude_m": 0.0005, "f0_hz": 1.0,
                                        "f1_hz": 20.0}, "duration_s": 20.0, "plant": "linear"},
        {"name": "freq-bump", "road": {"kind": "bump"}, "duration_s": 1.0},
        {"name": "freq-sine-10hz", "road": {"kind": "sine", "amplitude_m": 0.0005,
                                            "frequency_hz": 10.0},
         "duration_s": 3.0, "plant": "linear"},
    ):
        run_id = start(server, scenario, pace="fast")
        assert wait_end(server, run_id)["status"] == "finished"
        ids.append(run_id)
    return Runs(*ids)


@pytest.fixture(scope="module")
def page(open_page: OpenPage, server: Server, runs: Runs) -> Iterator[Any]:
    tab = open_page()
    tab.page.goto(server.url + "/")
    tab.page.get_by_role("tab", name="Analysis").click()
    tab.page.wait_for_selector("[data-testid=bode-plot] canvas")
    tab.page.wait_for_selector(f"[data-testid=rec-run] option[value='{runs.sine}']",
                               state="attached")
    yield tab.page
    assert tab.uncaught == [], tab.uncaught
    # the 422 of the bump run's response is shown in the page; the browser logs its status
    rest = [e for e in tab.errors if "status of 422" not in e]
    assert rest == [], rest


def drawn(page: Any, selector: str) -> Any:
    """The element once `selector` (a plot's canvas) is visible, waiting for the server."""
    return page.wait_for_selector(selector, timeout=ANALYSIS_WAIT_MS)


def choose(page: Any, run_id: int) -> None:
    page.select_option("[data-testid=rec-run]", str(run_id))
    page.wait_for_function(
        "(id) => document.querySelector('[data-testid=rec-info]').textContent"
        ".startsWith(`run ${id} `)", arg=run_id)


def shots(page: Any, artifacts: Path, name: str, locator: str) -> None:
    """The part at both sizes, scrolled into view; back to 1280×800 after."""
    for label, size in SIZES.items():
        page.set_viewport_size(size)
        page.wait_for_timeout(300)  # the tab redraws at the new width on the next show
        page.get_by_role("tab", name="Runs").click()
        page.get_by_role("tab", name="Analysis").click()
        page.locator(locator).scroll_into_view_if_needed()
        page.screenshot(path=str(artifacts / f"frequency-{name}-{label}.png"))
    page.set_viewport_size(SIZES["1280"])


def test_the_psd_of_a_run_is_drawn_log_log_with_its_rms(page: Any, server: Server,
                                                         runs: Runs, artifacts: Path) -> None:
    choose(page, runs.sine)
    page.select_option("[data-testid=rec-channel]", "acc_s")
    page.click("[data-testid=rec-psd]")
    box = drawn(page, "[data-testid=psd-plot][data-series='1'] canvas")
    assert box is not None
    psd = server.get(f"/api/runs/{runs.sine}/psd", params={"channel": "acc_s"}).json()
    plot = page.locator("[data-testid=psd-plot]")
    assert int(plot.get_attribute("data-points") or 0) == len(psd["f_hz"]) - 1  # not 0 Hz
    assert float(plot.get_attribute("data-rms") or 0) == pytest.approx(psd["rms"], rel=1e-12)
    info = str(page.text_content("[data-testid=rec-info]"))
    assert "rms" in info and "m/s²" in info
    assert "(m/s²)²/Hz" in str(plot.text_content())  # the legend carries the unit
    shots(page, artifacts, "psd", "[data-testid=psd-plot]")


def test_a_sine_runs_response_is_drawn_over_the_model(page: Any, server: Server,
                                                      runs: Runs, artifacts: Path) -> None:
    choose(page, runs.sine)
    page.select_option("#rec-response", "H_A")
    page.click("[data-testid=rec-response]")
    drawn(page, "[data-testid=response-plot][data-kind='sine'] canvas")
    plot = page.locator("[data-testid=response-plot]")
    assert plot.get_attribute("data-series") == "2"  # model curve + measured point
    assert plot.get_attribute("data-points") == "1"
    assert page.locator("[data-testid=response-plot] canvas").count() == 2  # magnitude, phase
    doc = server.get(f"/api/runs/{runs.sine}/response").json()
    info = str(page.text_content("[data-testid=rec-info]"))
    assert f"measured {float(doc['magnitude'][0]):.4g}" in info
    shots(page, artifacts, "response-sine", "[data-testid=response-plot]")


def test_sine_points_of_several_runs_are_collected(page: Any, server: Server,
                                                  runs: Runs, artifacts: Path) -> None:
    """With "collect sine points" on, each sine run drawn adds its point (a sweep from
    several runs), in frequency order; off, a run draws its own point alone."""
    page.check("[data-testid=rec-keep]")
    for run_id in (runs.sine_10hz, runs.sine):
        choose(page, run_id)
        page.click("[data-testid=rec-response]")
        drawn(page, f"[data-testid=response-plot][data-run*='{run_id}'] canvas")
    plot = page.locator("[data-testid=response-plot]")
    assert plot.get_attribute("data-points") == "2"
    assert plot.get_attribute("data-run") == f"{runs.sine},{runs.sine_10hz}"  # 5 Hz first
    assert "2 sine points collected" in str(page.text_content("[data-testid=rec-info]"))
    magnitudes = [server.get(f"/api/runs/{r}/response").json()["magnitude"][0]
                  for r in (runs.sine, runs.sine_10hz)]
    assert all(m > 0 for m in magnitudes)
    shots(page, artifacts, "response-sine-points", "[data-testid=response-plot]")
    page.uncheck("[data-testid=rec-keep]")
    page.click("[data-testid=rec-response]")
    drawn(page, f"[data-testid=response-plot][data-run='{runs.sine}'] canvas")
    assert plot.get_attribute("data-points") == "1"


def test_a_chirp_runs_response_has_its_coherence(page: Any, runs: Runs,
                                                 artifacts: Path) -> None:
    choose(page, runs.chirp)
    page.click("[data-testid=rec-response]")
    drawn(page, "[data-testid=response-plot][data-kind='chirp'] canvas")
    assert page.locator("[data-testid=response-plot] canvas").count() == 3  # + coherence
    assert int(page.get_attribute("[data-testid=response-plot]", "data-points") or 0) > 20
    assert "γ² > 0.9 at" in str(page.text_content("[data-testid=rec-info]"))
    shots(page, artifacts, "response-chirp", "[data-testid=response-plot]")


def test_a_refusal_is_shown_in_one_line(page: Any, runs: Runs) -> None:
    choose(page, runs.sine)
    page.fill("#rec-segment", "100")
    page.click("[data-testid=rec-psd]")
    page.wait_for_function("() => document.querySelector('[data-testid=rec-error]')"
                           ".textContent.includes('segment_s: must be >= 0.256 s')")
    assert page.get_attribute("#rec-segment", "aria-invalid") == "true"
    page.fill("#rec-segment", "")
    choose(page, runs.bump)
    assert page.locator("[data-testid=rec-response]").is_disabled()
    assert "bump road" in str(page.text_content("#rec-road"))


def download(page: Any, button: Any, tmp_path: Path) -> bytes:
    with page.expect_download() as info:
        button.click()
    target = tmp_path / info.value.suggested_filename
    info.value.save_as(target)
    return target.read_bytes()


def test_png_export_of_the_bode_psd_response_and_overlay(page: Any, runs: Runs,
                                                         tmp_path: Path, artifacts: Path) -> None:
    choose(page, runs.sine)
    page.click("[data-testid=rec-psd]")
    drawn(page, "[data-testid=psd-plot] canvas")
    page.click("[data-testid=rec-response]")
    drawn(page, "[data-testid=response-plot][data-kind='sine'] canvas")
    for selector, name in (
        ("[data-testid=bode-plot] [data-plot='bode-H_A-magnitude']", "bode-H_A-magnitude.png"),
        ("[data-testid=psd-plot] [data-testid=png-export]", None),
        ("[data-testid=response-plot] [data-testid=png-export]", None),
    ):
        button = page.locator(selector).first
        data = download(page, button, tmp_path)
        assert data[:8] == PNG_SIGNATURE, selector
        assert len(data) > MIN_PNG_BYTES, (selector, len(data))
        if name:
            assert (tmp_path / name).exists()
    page.get_by_role("tab", name="Runs").click()
    for run_id in (runs.sine, runs.chirp):
        page.locator(f"[data-testid=run-list] tr[data-run-id='{run_id}'] input[type=checkbox]"
                     ).check()
    page.click("#compare")
    page.wait_for_selector("[data-testid=overlay-plot][data-series='2'] canvas")
    data = download(page, page.locator("[data-testid=overlay-plot] [data-testid=png-export]"),
                    tmp_path)
    assert data[:8] == PNG_SIGNATURE and len(data) > MIN_PNG_BYTES
    page.locator("[data-testid=overlay-plot]").scroll_into_view_if_needed()
    page.screenshot(path=str(artifacts / "frequency-overlay-png-1280.png"))
    page.get_by_role("tab", name="Analysis").click()


def test_the_analysis_tables_fit_their_boxes(page: Any, artifacts: Path) -> None:
    """At both sizes neither table of modes and LQR gain is wider than its column."""
    for label, size in SIZES.items():
        page.set_viewport_size(size)
        page.get_by_role("tab", name="Runs").click()
        page.get_by_role("tab", name="Analysis").click()
        page.wait_for_selector("#lqr tbody tr")
        overflow = page.evaluate("""() => ['modes', 'lqr'].map((id) => {
            const t = document.getElementById(id);
            const box = t.parentElement.getBoundingClientRect();
            const rows = [...t.querySelectorAll('tr')].map((r) => r.getBoundingClientRect().right);
            return {id, box: box.right, table: t.getBoundingClientRect().right,
                    rows: Math.max(...rows), scroll: t.scrollWidth - t.clientWidth};
        })""")
        for o in overflow:  # neither wider than its column, nor scrolling inside it
            assert o["table"] <= o["box"] + 0.5 and o["scroll"] <= 0, (label, o)
        page.locator("#lqr").scroll_into_view_if_needed()
        page.screenshot(path=str(artifacts / f"frequency-tables-{label}.png"))
    page.set_viewport_size(SIZES["1280"])
