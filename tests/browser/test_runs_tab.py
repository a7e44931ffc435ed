"""The Runs tab in real Chromium against a real `quartercar serve` with 250 runs: paging
through them, filtering by status and by name, renaming and annotating a run and deleting
one from the page (each read back over REST), a live run's delete refused, ticking runs on
two pages to overlay them, and the layout at 1024×640 (nothing wider than the window, the
CSV link within reach inside the table's own scroll box). Screenshots:
test-artifacts/runs-*.png."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from live_server import Server
from rig_runs import start, wait_end, wait_status

from server.store import Store
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import COLUMNS

pytestmark = pytest.mark.browser

HTTP_4XX = re.compile(r"Failed to load resource: the server responded with a status of 4\d\d")
PRESETS = ("bump-passive", "bump-lqr", "bump-lqr-actuator", "sine-15hz-lqr", "position-step")
ENDS = ("finished", "stopped", "tripped", "failed", "estopped")
ROWS = "[data-testid=run-list] tr[data-run-id]"
INFO = "[data-testid=run-page-info]"
PARAMETERS = {"rig": [{"name": "sprung_mass_kg", "value": 7.088, "unit": "kg"}]}


def _seed(folder: Path, n: int) -> None:
    """n ended runs made through the Store: "seed-i <preset>", "Bump" in the name when
    i % 6 == 0, the scenarios of PRESETS in turn (controller and gains), statuses ENDS."""
    with Store(folder) as store:
        for i in range(n):
            name = PRESETS[i % len(PRESETS)]
            scenario = scenario_from_mapping(preset(name))
            label = f"seed-{i} {'Bump ' if i % 6 == 0 else ''}{name}"
            run_id = store.create_run(label, scenario, PARAMETERS, COLUMNS, 1000.0, "fast")
            store.mark_running(run_id)
            store.finish(run_id, ENDS[i % len(ENDS)], {"rms_acc_s": 0.1 + i / 1000})


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """A server whose oldest run (1) and newest run (250) are real fast runs with traces, and
    248 stored runs between them."""
    data = tmp_path_factory.mktemp("runs") / "data"
    server = Server(data)
    server.start()
    try:
        wait_end(server, start(server, preset("bump-passive"), pace="fast"))
    finally:
        server.stop()
    _seed(data, 248)
    server.start()
    try:
        wait_end(server, start(server, preset("bump-lqr"), pace="fast"))
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def tab(open_page: Any, rig: Server) -> Any:
    t = open_page()
    t.page.goto(rig.url + "/")
    t.page.get_by_role("tab", name="Runs").click()
    t.page.wait_for_selector(ROWS)
    return t


def rest_ids(server: Server, **query: Any) -> tuple[list[int], int]:
    r = server.get("/api/runs", params=query)
    assert r.status_code == 200, r.text
    return [row["id"] for row in r.json()], int(r.headers["X-Total-Count"])


def page_ids(page: Any) -> list[int]:
    return [int(v) for v in page.eval_on_selector_all(ROWS, "rs => rs.map(r => r.dataset.runId)")]


def wait_info(page: Any, text: str) -> None:
    page.wait_for_function("([s, t]) => document.querySelector(s).textContent === t",
                           arg=[INFO, text])


def no_errors(tab: Any, allow: re.Pattern[str] | None = None) -> None:
    errors = [e for e in tab.errors if allow is None or not allow.search(e)]
    assert errors == [], errors


def test_paging_through_250_runs(tab: Any, rig: Server, artifacts: Path) -> None:
    page = tab.page
    wait_info(page, "runs 1–25 of 250")
    assert page_ids(page) == rest_ids(rig, limit=25)[0] == list(range(250, 225, -1))
    page.click("[data-testid=run-page-next]")
    wait_info(page, "runs 26–50 of 250")
    assert page_ids(page) == rest_ids(rig, limit=25, offset=25)[0]
    page.select_option("[data-testid=run-page-size]", "100")
    wait_info(page, "runs 1–100 of 250")
    assert len(page_ids(page)) == 100
    for text in ("runs 101–200 of 250", "runs 201–250 of 250"):
        page.click("[data-testid=run-page-next]")
        wait_info(page, text)
    assert page_ids(page) == list(range(50, 0, -1))
    assert page.is_disabled("[data-testid=run-page-next]")
    assert not page.is_disabled("[data-testid=run-page-prev]")
    row = page.locator(f"{ROWS}[data-run-id='1']")
    assert "passive" in str(row.text_content())
    page.screenshot(path=str(artifacts / "runs-1280-last-page.png"))
    page.select_option("[data-testid=run-page-size]", "25")
    wait_info(page, "runs 1–25 of 250")
    no_errors(tab)


def test_filter_by_status_and_by_name(tab: Any, rig: Server, artifacts: Path) -> None:
    page = tab.page
    page.select_option("[data-testid=run-filter-status]", "tripped")
    ids, total = rest_ids(rig, status="tripped", limit=25)
    assert total == 50  # i % 5 == 2 of the 248 seeded (i = 2, 7, …, 247)
    wait_info(page, f"runs 1–25 of {total}")
    assert page_ids(page) == ids
    statuses = page.eval_on_selector_all(f"{ROWS} .status", "s => s.map(x => x.textContent)")
    assert set(statuses) == {"tripped"}
    page.fill("[data-testid=run-filter-name]", "BUMP bump-LQR")
    ids, total = rest_ids(rig, status="tripped", name="BUMP bump-LQR", limit=25)
    assert total == 8  # i % 6 == 0 and i % 5 == 2: i = 12, 42, …, 222
    wait_info(page, f"runs 1–{total} of {total}")
    assert page_ids(page) == ids
    page.screenshot(path=str(artifacts / "runs-1280-filtered.png"))
    page.click("[data-testid=run-filter-clear]")
    wait_info(page, "runs 1–25 of 250")
    # days, in the page's local time: every run was made today
    today = page.evaluate("() => { const d = new Date(); return [d.getFullYear(), "
                          "String(d.getMonth() + 1).padStart(2, '0'), "
                          "String(d.getDate()).padStart(2, '0')].join('-'); }")
    page.fill("[data-testid=run-filter-since]", today)
    page.fill("[data-testid=run-filter-until]", today)
    wait_info(page, "runs 1–25 of 250")
    page.fill("[data-testid=run-filter-since]", "2999-01-01")
    page.fill("[data-testid=run-filter-until]", "")
    wait_info(page, "no runs match the filters")
    assert page_ids(page) == [] and page.is_disabled("[data-testid=run-page-next]")
    page.click("[data-testid=run-filter-clear]")
    wait_info(page, "runs 1–25 of 250")
    no_errors(tab)


def test_the_pure_helpers_of_the_runs_tab(browser: Any, rig: Server) -> None:
    """runfilters.js and runs.js helpers, in a page whose time zone is Berlin (UTC+1 in
    December): a day's start is 23:00 UTC the day before."""
    context = browser.new_context(timezone_id="Europe/Berlin")
    try:
        page = context.new_page()
        page.goto(rig.url + "/")
        got = page.evaluate("""async () => {
          const f = await import('/js/runfilters.js');
          const r = await import('/js/runs.js');
          return [f.localDayStart('2026-12-17'), f.localDayStart('2026-12-17', 1),
                  f.localDayStart('2026-07-01'), f.localDayStart(''),
                  f.pageInfo(25, 25, 250, false), f.pageInfo(200, 50, 250, true),
                  f.pageInfo(0, 0, 0, false), f.pageInfo(0, 0, 0, true),
                  r.gainsText({force_pid: {kp: 0.4, ki: 40, kd: 0, derivative_filter_hz: 100},
                               lqr: {weights: 'ride-moderate'}}),
                  r.gainsText({lqr: {K: [-1080.06, 158.9, 1145.7, -52.74]}}), r.gainsText({})];
        }""")
    finally:
        context.close()
    assert got == [
        "2026-12-16T23:00:00.000Z", "2026-12-17T23:00:00.000Z", "2026-06-30T22:00:00.000Z", "",
        "runs 26–50 of 250", "runs 201–250 of 250", "no runs", "no runs match the filters",
        "lqr: ride-moderate · force_pid: kp 0.4 ki 40 kd 0 fd 100",
        "lqr: K [-1080 158.9 1146 -52.74]", "–"]


def test_rename_and_notes_persist(tab: Any, rig: Server, artifacts: Path) -> None:
    page = tab.page
    row = page.locator(f"{ROWS}[data-run-id='249']")
    row.locator("[data-testid=run-rename]").click()
    page.wait_for_selector("[data-testid=run-edit][open]")
    page.fill("[data-testid=run-edit-name]", "")
    page.click("[data-testid=run-edit-save]")  # the server's 422, next to the field
    err = page.locator("[data-testid=run-edit-name-error]")
    err.wait_for()
    assert "at least 1 character" in str(err.text_content())
    assert page.get_attribute("[data-testid=run-edit-name]", "aria-invalid") == "true"
    page.screenshot(path=str(artifacts / "runs-1280-edit-error.png"))
    page.fill("[data-testid=run-edit-name]", "bump, tire at 2.1 bar")
    page.fill("[data-testid=run-edit-notes]", "second try\nnew damper, 15 °C")
    page.click("[data-testid=run-edit-save]")
    page.wait_for_selector("[data-testid=run-edit]:not([open])", state="attached")
    stored = rig.get("/api/runs/249").json()
    assert (stored["name"], stored["notes"]) == ("bump, tire at 2.1 bar",
                                                 "second try\nnew damper, 15 °C")
    page.wait_for_function("() => document.querySelector(\"tr[data-run-id='249'] .run-name\")"
                           ".textContent === 'bump, tire at 2.1 bar'")
    notes = row.locator(".run-notes")
    assert notes.get_attribute("title") == "second try\nnew damper, 15 °C"
    no_errors(tab, HTTP_4XX)


def test_delete_from_the_page(tab: Any, rig: Server) -> None:
    page = tab.page
    before = rest_ids(rig)[1]
    row = page.locator(f"{ROWS}[data-run-id='248']")
    row.locator("[data-testid=run-delete]").click()
    page.wait_for_selector("[data-testid=run-delete-dialog][open]")
    page.click("[data-testid=run-delete-confirm]")
    row.wait_for(state="detached")
    assert rig.get("/api/runs/248").status_code == 404
    assert rest_ids(rig)[1] == before - 1
    wait_info(page, f"runs 1–25 of {before - 1}")
    no_errors(tab, HTTP_4XX)


def test_a_live_runs_delete_is_disabled_and_the_servers_409_shown(tab: Any,
                                                                  rig: Server) -> None:
    page = tab.page
    run_id = start(rig, {**preset("bump-passive"), "duration_s": 60.0}, pace="realtime")
    try:
        wait_status(rig, run_id, {"running"})
        page.click("#refresh-runs")
        button = page.locator(f"{ROWS}[data-run-id='{run_id}'] [data-testid=run-delete]")
        button.wait_for()
        assert button.is_disabled()
        button.evaluate("b => { b.disabled = false; }")  # as a page out of date would have it
        button.click()
        page.click("[data-testid=run-delete-confirm]")
        err = page.locator("[data-testid=run-delete-error]")
        page.wait_for_function("() => document.querySelector("
                               "'[data-testid=run-delete-error]').textContent !== ''")
        assert f"run {run_id} is running" in str(err.text_content())
        page.click("#run-delete-cancel")
        assert rig.get(f"/api/runs/{run_id}").status_code == 200
    finally:
        rig.post(f"/api/runs/{run_id}/stop")
        wait_end(rig, run_id)
    no_errors(tab, HTTP_4XX)


def test_runs_ticked_on_two_pages_overlay(tab: Any, rig: Server) -> None:
    page = tab.page
    page.click("#refresh-runs")
    page.locator(f"{ROWS}[data-run-id='250'] input[type=checkbox]").check()
    page.select_option("[data-testid=run-page-size]", "100")
    for _ in range(2):
        page.click("[data-testid=run-page-next]")
    page.locator(f"{ROWS}[data-run-id='1']").wait_for()
    page.locator(f"{ROWS}[data-run-id='1'] input[type=checkbox]").check()
    assert page.text_content("#compare") == "Compare 2 runs"
    page.click("#compare")
    page.wait_for_selector("[data-testid=overlay-plot][data-series='2'] canvas")
    head = page.eval_on_selector_all("#compare-metrics thead th", "s => s.map(x => x.textContent)")
    assert head[1:] == ["run 1 bump-passive", "run 250 bump-lqr"]
    page.select_option("[data-testid=run-page-size]", "25")
    no_errors(tab, HTTP_4XX)


@pytest.mark.parametrize("size", [(1280, 800), (1024, 640)])
def test_nothing_is_cut_off(tab: Any, artifacts: Path, size: tuple[int, int]) -> None:
    page = tab.page
    page.set_viewport_size({"width": size[0], "height": size[1]})
    page.evaluate("() => window.scrollTo(0, 0)")
    page.locator("[data-testid=run-page-size]").wait_for()
    wait_info(page, page.text_content(INFO) or "")
    fits = page.evaluate("() => [document.documentElement.scrollWidth, window.innerWidth]")
    assert fits[0] <= fits[1], fits
    box = page.locator("[data-testid=runs-scroll]")
    link = page.locator(f"{ROWS} [data-testid=download-csv]").first
    meta = page.locator(f"{ROWS} [data-testid=download-meta]").first
    inside = """([box, link]) => {
      const b = box.getBoundingClientRect(), l = link.getBoundingClientRect();
      return l.left >= b.left && l.right <= b.right && l.top >= b.top && l.bottom <= b.bottom
        && l.right <= window.innerWidth && l.bottom <= window.innerHeight;
    }"""
    link.scroll_into_view_if_needed()
    assert page.evaluate(inside, [box.element_handle(), link.element_handle()])
    assert page.evaluate(inside, [box.element_handle(), meta.element_handle()])
    if size[0] == 1024:  # the table is wider than its box there: the box scrolls, not the page
        assert box.evaluate("b => b.scrollWidth > b.clientWidth")
    page.screenshot(path=str(artifacts / f"runs-{size[0]}x{size[1]}.png"))
    page.set_viewport_size({"width": 1280, "height": 800})
    no_errors(tab, HTTP_4XX)
