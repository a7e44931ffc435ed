"""POST /api/preview through FastAPI's TestClient, with the app's real analysis pool: every
road kind, the reference series, the same 422s as POST /api/runs, and the bound on samples."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings
from sim.iso8608 import Iso8608
from sim.presets import preset
from sim.preview import MAX_POINTS
from sim.scenario import scenario_from_mapping


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    data = tmp_path_factory.mktemp("data")
    with TestClient(create_app(Settings(data=data, max_run_samples=100_000))) as c:
        yield c


ROADS: dict[str, dict[str, Any]] = {
    "bump": {"kind": "bump", "height_m": 0.02, "start_s": 0.5},
    "sine": {"kind": "sine", "amplitude_m": 0.002, "frequency_hz": 15.0},
    "step": {"kind": "step", "height_m": 0.01, "start_s": 0.5},
    "chirp": {"kind": "chirp", "amplitude_m": 0.002, "f0_hz": 0.5, "f1_hz": 20.0},
    "iso8608": {"kind": "iso8608", "road_class": "C", "speed_mps": 20.0, "seed": 7},
    "samples": {"kind": "samples", "t_s": [0.0, 1.0, 1.5, 3.0], "zr_m": [0.0, 0.01, -0.005, 0.0]},
}


@pytest.mark.parametrize("kind", list(ROADS))
def test_every_road_kind_previews_its_road(client: TestClient, kind: str) -> None:
    scenario = {"name": f"p-{kind}", "road": ROADS[kind], "duration_s": 3.0}
    r = client.post("/api/preview", json={"scenario": scenario})
    assert r.status_code == 200, r.text
    doc = r.json()
    assert (doc["rate_hz"], doc["duration_s"], doc["ticks"]) == (1000.0, 3.0, 3001)
    assert doc["decimated"] and len(doc["t_s"]) <= MAX_POINTS
    (zr,) = doc["series"]
    assert (zr["name"], zr["unit"]) == ("zr", "m")
    road = scenario_from_mapping(scenario).road
    t = np.arange(3001) / 1000.0
    # an iso8608 road is its sum of cosines (sim/preview.py), the others their evaluate
    full = road.profile(t)[0] if isinstance(road, Iso8608) else road.evaluate(t)[0]
    values = np.array(zr["values"])
    assert values.size == len(doc["t_s"])
    assert values.max() == pytest.approx(full.max(), abs=1e-12)
    assert values.min() == pytest.approx(full.min(), abs=1e-12)
    if kind == "samples":
        assert values.max() == 0.01 and values.min() == -0.005


def test_a_short_test_is_not_decimated_and_a_preset_by_name(client: TestClient) -> None:
    r = client.post("/api/preview", json={"preset": "force-sine-15hz"})
    assert r.status_code == 200, r.text
    doc = r.json()
    assert (doc["ticks"], doc["decimated"]) == (2001, True)
    r = client.post("/api/preview", json={"scenario": {**preset("position-step"),
                                                       "duration_s": 1.0}})
    doc = r.json()
    assert (doc["ticks"], doc["decimated"], len(doc["t_s"])) == (1001, False, 1001)
    assert doc["t_s"][:3] == [0.0, 0.001, 0.002]
    names = [(s["name"], s["unit"]) for s in doc["series"]]
    assert names == [("zr", "m"), ("zsusp_ref", "m")]
    ref = doc["series"][1]["values"]
    assert ref[499] == 0.0 and ref[-1] == pytest.approx(0.01)


@pytest.mark.parametrize(("name", "series", "unit"), [
    ("force-sine-0.5hz", "f_ref", "N"), ("open-loop-5hz", "v_ref", "V")])
def test_the_command_of_force_and_open_loop_tests(client: TestClient, name: str, series: str,
                                                  unit: str) -> None:
    doc = client.post("/api/preview", json={"preset": name}).json()
    assert (doc["series"][1]["name"], doc["series"][1]["unit"]) == (series, unit)


def same_422(client: TestClient, body: dict[str, Any]) -> dict[str, Any]:
    """The preview's 422, checked to be POST /api/runs's for the same body."""
    r = client.post("/api/preview", json=body)
    assert r.status_code == 422, r.text
    run = client.post("/api/runs", json=body)
    assert run.status_code == 422, run.text
    assert r.json() == run.json()
    detail: dict[str, Any] = r.json()["detail"][0]
    return detail


def test_a_bad_scenario_gets_the_runs_422(client: TestClient) -> None:
    d = same_422(client, {"scenario": {"road": {"kind": "sine", "amplitude_m": 0.002,
                                                "frequency_hz": 2000}}})
    assert d["loc"] == ["body", "road", "frequency_hz"]
    assert d["msg"] == "road.frequency_hz: must be > 0 and <= 500, got 2000"
    d = same_422(client, {"scenario": {"road": {"kind": "samples", "t_s": [0, 1, 1],
                                                "zr_m": [0, 0, 0]}}})
    assert d["loc"] == ["body", "road", "t_s[2]"]
    d = same_422(client, {"scenario": {"road": {"kind": "iso8608", "road_class": "Z",
                                                "speed_mps": 20}}})
    assert d["loc"] == ["body", "road", "road_class"]
    d = same_422(client, {"preset": "nope"})
    assert d["loc"] == ["body", "preset"]
    d = same_422(client, {})
    assert d["msg"] == "scenario: give exactly one of scenario or preset"
    r = client.post("/api/preview", json={"scenario": {}, "colour": 1})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "colour"]


def test_the_servers_cap_on_samples_bounds_the_work(client: TestClient) -> None:
    """duration_s x control_rate_hz is bounded by the scenario (20 M ticks) and by the
    server's max_run_samples (here 100 000): the preview refuses what a run would."""
    d = same_422(client, {"scenario": {"duration_s": 101.0}})
    assert d["loc"] == ["body", "duration_s"] and "max_run_samples = 100000" in d["msg"]
    d = same_422(client, {"scenario": {"duration_s": 3600.0, "control_rate_hz": 20000}})
    assert "20000000 ticks" in d["msg"]
    r = client.post("/api/preview", json={"scenario": {"duration_s": 100.0}})
    assert r.status_code == 200 and r.json()["ticks"] == 100_001
