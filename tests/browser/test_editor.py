"""The scenario editor in real Chromium against a real `quartercar serve`: every road kind
edits and runs with that road, the edited name, the samples editor (paste, file, problems,
the server's 422), every waveform kind of the controllers, the road preview from the
server, and the user presets (save, reload, start, export, import, delete). Screenshots go
to test-artifacts/editor-*.png at 1280×800 and 1024×640."""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx2 as httpx
import pytest
from live_server import Server
from waiting import wait_until

pytestmark = pytest.mark.browser
OpenPage = Callable[..., Any]

PRESET = "[data-testid=preset-select]"
PREVIEW = "[data-testid=preview-plot]"
SAMPLES = "[data-testid=samples-text]"
PASTED = "t_s;zr_m\n0;0\n0.25;0.004\n0.5;0.012\n0.75,0.002\n1.0 0\n"
PASTED_T = [0.0, 0.25, 0.5, 0.75, 1.0]
PASTED_ZR = [0.0, 0.004, 0.012, 0.002, 0.0]
# the browser's log line for an answer that is an error by design (a 422, a 409)
HTTP_4XX = re.compile(r"Failed to load resource: the server responded with a status of 4\d\d")


@dataclass
class Editor:
    page: Any
    server: Server
    errors: list[str]
    shots: Path

    def errors_since(self, mark: int) -> list[str]:
        """The page's errors after the first ``mark``, but the log lines of a 4xx answer."""
        return [e for e in self.errors[mark:] if not HTTP_4XX.search(e)]

    def shot(self, name: str, size: tuple[int, int] = (1280, 800), show: str = PREVIEW) -> None:
        """A screenshot at ``size`` with the element ``show`` scrolled into view."""
        self.page.set_viewport_size({"width": size[0], "height": size[1]})
        self.page.wait_for_timeout(300)  # the preview's ResizeObserver
        self.page.locator(show).scroll_into_view_if_needed()
        self.page.screenshot(path=str(self.shots / f"editor-{name}-{size[0]}.png"))
        self.page.set_viewport_size({"width": 1280, "height": 800})

    def pick(self, preset: str) -> None:
        """Select a preset and open the editor on it; wait for its preview."""
        draws = self.draws()
        self.page.select_option(PRESET, preset)
        if not self.page.locator("#editor-box").evaluate("d => d.open"):
            self.page.locator("#editor-box summary").click()
        self.wait_draw(draws)

    def draws(self) -> int:
        return int(self.page.get_attribute(PREVIEW, "data-draws") or 0)

    def wait_draw(self, after: int) -> None:
        self.page.wait_for_function(
            "(n) => { const p = document.querySelector('[data-testid=preview-plot]');"
            " return Number(p.dataset.draws) > n && p.dataset.state === 'ok'; }", arg=after)

    def last_run_id(self) -> int:
        runs = self.server.get("/api/runs?limit=1").json()
        return int(runs[0]["id"]) if runs else 0

    def start(self) -> dict[str, Any]:
        """Start (pace fast), wait for the run to end, and return it over REST."""
        before = self.last_run_id()
        self.page.select_option("#pace", "fast")
        self.page.click("[data-testid=start-run]")
        wait_until(lambda: self.last_run_id() > before, "the run is stored")
        run_id = self.last_run_id()
        wait_until(lambda: self.server.get(f"/api/runs/{run_id}").json()["status"]
                   not in ("queued", "running"), "the run ends")
        run: dict[str, Any] = self.server.get(f"/api/runs/{run_id}").json()
        self.page.wait_for_function(
            "() => !document.querySelector('[data-testid=start-run]').disabled")
        return run


@pytest.fixture(scope="module")
def editor(open_page: OpenPage, server: Server, artifacts: Path) -> Iterator[Editor]:
    tab = open_page()
    tab.page.goto(server.url + "/")
    tab.page.wait_for_selector("[data-testid=connection][data-state=connected]")
    tab.page.wait_for_selector(f"{PREVIEW}[data-state=ok]")
    yield Editor(tab.page, server, tab.errors, artifacts)


def test_the_preview_draws_from_the_server_and_follows_edits(editor: Editor) -> None:
    page = editor.page
    editor.pick("position-step")
    assert page.get_attribute(PREVIEW, "data-series") == "2"  # zr and the position reference
    assert page.get_attribute(PREVIEW, "data-points") == "1502"  # 3001 ticks, 751 buckets
    assert page.locator(f"{PREVIEW} canvas").count() == 1
    assert "zsusp ref" in str(page.text_content(PREVIEW))
    draws = editor.draws()
    page.fill("[data-path='duration_s']", "1.5")
    editor.wait_draw(draws)
    assert page.get_attribute(PREVIEW, "data-points") == "1501"  # not decimated
    assert "1.5 s at 1000 Hz: 1501 ticks" in str(page.text_content("[data-testid=preview-status]"))
    page.fill("[data-path='controller.reference.height_m']", "2")  # beyond 1 m: refused
    page.wait_for_selector(f"{PREVIEW}[data-state=refused]")
    assert "controller.reference.height_m" in str(page.text_content("[data-testid=preview-status]"))
    field = "[data-path='controller.reference.height_m']"  # and next to the field, at once
    assert page.get_attribute(field, "aria-invalid") == "true"
    assert page.text_content("[data-error-for='controller.reference.height_m']") == \
        "controller.reference.height_m: must be >= -1 and <= 1, got 2"
    draws = editor.draws()
    page.fill("[data-path='controller.reference.height_m']", "0.02")
    editor.wait_draw(draws)
    assert page.get_attribute(field, "aria-invalid") is None
    editor.shot("preview")
    editor.shot("preview", (1024, 640))
    assert editor.errors_since(0) == []


ROAD_EDITS: dict[str, Callable[[Any], None]] = {
    "bump": lambda page: page.fill("[data-path='road.height_m']", "0.015"),
    "sine": lambda page: page.fill("[data-path='road.frequency_hz']", "3"),
    "step": lambda page: page.fill("[data-path='road.height_m']", "0.005"),
    "chirp": lambda page: page.fill("[data-path='road.f1_hz']", "12"),
    "iso8608": lambda page: page.click("[data-testid=new-seed]"),
    "samples": lambda page: page.fill(SAMPLES, PASTED),
}


@pytest.mark.parametrize("kind", list(ROAD_EDITS))
def test_each_road_kind_edits_and_runs_with_that_road(editor: Editor, kind: str) -> None:
    page = editor.page
    mark = len(editor.errors)
    editor.pick("bump-passive")
    draws = editor.draws()
    page.select_option("[data-path='road.kind']", "bump" if kind != "bump" else "sine")
    page.select_option("[data-path='road.kind']", kind)
    page.fill("[data-path='duration_s']", "1")
    ROAD_EDITS[kind](page)
    editor.wait_draw(draws)
    assert page.input_value("[data-testid=scenario-name]") == "bump-passive-edited"
    assert page.is_visible("#edited")
    if kind == "samples":
        assert page.text_content("[data-testid=samples-summary]") == "5 points, t from 0 to 1 s"
        editor.shot("samples", show=SAMPLES)
        editor.shot("samples", (1024, 640), show=SAMPLES)
    run = editor.start()
    assert run["name"] == "bump-passive-edited"
    assert run["status"] == "finished", run
    road = run["scenario"]["road"]
    assert road["kind"] == kind
    if kind == "samples":
        assert (road["t_s"], road["zr_m"]) == (PASTED_T, PASTED_ZR)
    if kind == "iso8608":
        seed = int(page.input_value("[data-path='road.seed']"))
        assert road["seed"] == seed and road["road_class"] == "C"
    if kind == "bump":
        assert road["height_m"] == 0.015
    assert editor.errors_since(mark) == []


def test_a_typed_name_is_kept(editor: Editor) -> None:
    page = editor.page
    editor.pick("sine-15hz-passive")
    page.fill("[data-testid=scenario-name]", "my own name")
    page.fill("[data-path='duration_s']", "0.5")
    assert page.input_value("[data-testid=scenario-name]") == "my own name"
    run = editor.start()
    assert run["name"] == "my own name"
    assert run["scenario"]["road"]["frequency_hz"] == 15.0


def test_samples_from_a_file_and_their_problems(editor: Editor) -> None:
    page = editor.page
    mark = len(editor.errors)
    editor.pick("bump-passive")
    page.select_option("[data-path='road.kind']", "samples")
    page.fill(SAMPLES, "t zr\n0 0\n0.5 oops\n1 0")
    error = "[data-error-for='road.t_s']"
    page.wait_for_function(f"() => document.querySelector(\"{error}\").textContent.length > 0")
    assert page.text_content(error) == "line 3: 'oops' is not a number"
    assert page.get_attribute(SAMPLES, "aria-invalid") == "true"
    before = editor.last_run_id()
    page.click("[data-testid=start-run]")
    assert "Not started: line 3" in str(page.text_content("#start-error"))
    page.set_input_files("[data-testid=samples-file]", files=[{
        "name": "road.csv", "mimeType": "text/csv",
        "buffer": b"t_s,zr_m\r\n0,0\r\n0.4,0.006\r\n0.8,0\r\n"}])
    page.wait_for_function(
        "() => document.querySelector('[data-testid=samples-summary]').textContent"
        ".includes('road.csv')")
    assert page.text_content("[data-testid=samples-summary]") == \
        "3 points, t from 0 to 0.8 s from road.csv"
    assert page.text_content(error) == ""
    page.fill(SAMPLES, "0 0\n1 0.01\n1 0\n")  # t not increasing: the server says so
    page.click("[data-testid=start-run]")
    page.wait_for_function(f"() => document.querySelector(\"{error}\").textContent.length > 0")
    assert "t_s[2]: must be > t_s[1] = 1" in str(page.text_content(error))
    assert page.get_attribute(SAMPLES, "aria-invalid") == "true"
    assert editor.last_run_id() == before  # nothing ran
    assert editor.errors_since(mark) == []


@pytest.mark.parametrize(("preset", "path", "unit"), [
    ("force-sine-0.5hz", "controller.reference", "N"),
    ("position-step", "controller.reference", "m"),
    ("open-loop-5hz", "controller.voltage", "V")])
def test_every_waveform_kind_of_the_references(editor: Editor, preset: str, path: str,
                                               unit: str) -> None:
    page = editor.page
    mark = len(editor.errors)
    editor.pick(preset)
    value_key = "zr_m" if unit == "m" else f"values_{unit}"
    expect = {"sine": f"amplitude_{unit}", "step": f"height_{unit}", "bump": f"height_{unit}",
              "samples": None}
    for kind, key in expect.items():
        draws = editor.draws()
        page.select_option(f"[data-path='{path}.kind']", kind)
        editor.wait_draw(draws)
        if key is not None:
            assert page.input_value(f"[data-path='{path}.{key}']") != ""
        else:
            assert page.locator(f"[data-path='{path}.t_s']").count() == 1
            assert value_key in str(page.input_value(SAMPLES))
        assert page.get_attribute(PREVIEW, "data-series") == "2"
    if unit == "m":  # one of them runs: the pasted reference is the run's
        page.fill("[data-path='duration_s']", "1")
        page.fill(SAMPLES, "t_s zsusp\n0 0\n0.5 0.004\n1 0\n")
        run = editor.start()
        ref = run["scenario"]["controller"]["reference"]
        assert (ref["kind"], ref["t_s"], ref["zr_m"]) == ("samples", [0, 0.5, 1], [0, 0.004, 0])
        assert run["name"] == f"{preset}-edited"
    assert editor.errors_since(mark) == []


def test_user_presets_save_reload_start_export_import_delete(editor: Editor,
                                                             tmp_path: Path) -> None:
    page = editor.page
    mark = len(editor.errors)
    editor.pick("bump-passive")
    page.fill("[data-path='road.height_m']", "0.012")
    page.fill("[data-path='duration_s']", "1")
    page.click("[data-testid=preset-save]")
    assert page.input_value("[data-testid=preset-name]") == "bump-passive-edited"
    page.fill("[data-testid=preset-name]", "bump-passive")  # a built-in's name: 409
    page.click("[data-testid=preset-form-save]")
    page.wait_for_function(
        "() => document.querySelector('[data-testid=preset-form-error]').textContent")
    assert "built-in preset" in str(page.text_content("[data-testid=preset-form-error]"))
    editor.shot("save-form", (1024, 640), show="[data-testid=preset-form]")
    page.fill("[data-testid=preset-name]", "my-bump")
    page.fill("[data-testid=preset-description]", "a 12 mm bump, 1 s")
    page.click("[data-testid=preset-form-save]")
    page.wait_for_function("() => document.querySelector('[data-testid=preset-select]').value"
                           " === 'my-bump'")
    assert page.is_hidden("[data-testid=preset-form]")
    saved = editor.server.get("/api/user-presets/my-bump").json()
    assert saved["description"] == "a 12 mm bump, 1 s"
    assert saved["scenario"]["road"]["height_m"] == 0.012
    assert saved["scenario"]["name"] == "my-bump"

    page.reload()
    page.wait_for_selector(f"{PREVIEW}[data-state=ok]")
    group = page.locator(f"{PRESET} optgroup[label='Saved on this server'] option")
    assert group.all_text_contents() == ["my-bump"]
    editor.pick("my-bump")
    assert page.text_content("#preset-info") == "a 12 mm bump, 1 s"
    assert page.input_value("[data-path='road.height_m']") == "0.012"
    assert page.is_hidden("#edited") and page.is_enabled("[data-testid=preset-delete]")
    run = editor.start()
    assert run["name"] == "my-bump" and run["scenario"]["road"]["height_m"] == 0.012

    page.fill("[data-path='road.speed_mps']", "15")  # replacing a preset is asked first
    page.click("[data-testid=preset-save]")
    page.fill("[data-testid=preset-name]", "my-bump")
    page.click("[data-testid=preset-form-save]")
    assert "A user preset my-bump exists: press Save again" in str(
        page.text_content("[data-testid=preset-form-error]"))
    before = editor.server.get("/api/user-presets/my-bump").json()
    assert before["scenario"]["road"]["speed_mps"] == 20  # not replaced yet
    # an empty description takes the replaced preset's
    assert page.input_value("[data-testid=preset-description]") == "a 12 mm bump, 1 s"
    page.click("[data-testid=preset-form-save]")
    page.wait_for_selector("[data-testid=preset-form]", state="hidden")
    saved = editor.server.get("/api/user-presets/my-bump").json()
    assert saved["scenario"]["road"]["speed_mps"] == 15
    assert saved["description"] == "a 12 mm bump, 1 s"

    with page.expect_download() as got:
        page.click("[data-testid=preset-export]")
    exported = tmp_path / "exported.json"
    got.value.save_as(exported)
    assert got.value.suggested_filename == "my-bump.json"
    doc = json.loads(exported.read_text(encoding="utf-8"))
    assert doc == saved

    page.set_input_files("[data-testid=preset-import]", str(exported))
    assert page.input_value("[data-testid=preset-name]") == "my-bump"
    page.fill("[data-testid=preset-name]", "my-bump-copy")
    page.click("[data-testid=preset-form-save]")
    page.wait_for_function("() => document.querySelector('[data-testid=preset-select]').value"
                           " === 'my-bump-copy'")
    copy = editor.server.get("/api/user-presets/my-bump-copy").json()
    assert copy["scenario"] == {**saved["scenario"], "name": "my-bump-copy"}
    assert copy["description"] == saved["description"]
    assert group.all_text_contents() == ["my-bump", "my-bump-copy"]
    editor.shot("user-presets")

    page.click("[data-testid=preset-delete]")  # asks first
    assert "Delete my-bump-copy?" in str(page.text_content("[data-testid=preset-delete]"))
    page.click("[data-testid=preset-delete]")
    page.wait_for_function("() => document.querySelector('[data-testid=preset-select]').value"
                           " === 'bump-passive'")
    assert group.all_text_contents() == ["my-bump"]
    assert editor.server.get("/api/user-presets/my-bump-copy").status_code == 404
    httpx.delete(f"{editor.server.url}/api/user-presets/my-bump", timeout=10.0)
    assert editor.errors_since(mark) == []


PARSE_JS = """async (text) => {
  const m = await import('./js/samplesfield.js');
  return m.parseSamples(text);
}"""


@pytest.mark.parametrize(("text", "t", "v", "problems"), [
    ("t_s,zr_m\n0,0\n0.5,0.01\n", [0, 0.5], [0, 0.01], []),
    ("# a comment\r\n\r\n0 1e-3\r\n2\t-4\r\n", [0, 2], [0.001, -4], []),
    ("t;v\n0;0\n1;oops\n2;0\n", [0, 2], [0, 0], ["line 3: 'oops' is not a number"]),
    ("0 0\n1\n2 0 5\n", [0], [0], ["line 2: 1 value; give two, t [s] and the value",
                                   "line 3: 3 values; give two, t [s] and the value"]),
    ("0 0\nt v\n", [0], [0], ["line 2: 't' is not a number"]),  # a header only comes first
    ("header only\n", [], [], ["no points: paste two columns, t [s] and the value"]),
    ("0 0\n1 Infinity\n", [0], [0], ["line 2: 'Infinity' is not a number"]),
])
def test_the_samples_parser(editor: Editor, text: str, t: list[float], v: list[float],
                            problems: list[str]) -> None:
    """The page's parser of pasted columns, run in the page itself, on hand-made texts."""
    got = editor.page.evaluate(PARSE_JS, text)
    assert (got["t"], got["v"], got["problems"]) == (t, v, problems)
