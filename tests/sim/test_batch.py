"""The batch runner: a sweep expands to every combination and gives single-run numbers."""

from __future__ import annotations

import pytest

from sim.batch import run_batch, sweep_from_mapping
from sim.errors import ParameterError
from sim.scenario import scenario_from_mapping
from sim.simulator import simulate

BASE = {"road": {"kind": "sine", "amplitude_m": 0.002, "frequency_hz": 1.0}, "duration_s": 1.0}


def test_a_sweep_is_every_combination_of_its_axes() -> None:
    sweep = sweep_from_mapping({"base": BASE, "vary": {
        "road.frequency_hz": {"from": 1.0, "to": 9.0, "points": 3},
        "controller": {"values": [{"kind": "passive"}, {"kind": "skyhook", "c_sky_Nspm": 100}]},
    }})
    assert sweep.paths == ("road.frequency_hz", "controller")
    assert len(sweep.scenarios) == 6
    assert [c[0] for c in sweep.combinations] == [1.0, 1.0, 5.0, 5.0, 9.0, 9.0]
    assert sweep.scenarios[3].controller.kind == "skyhook"
    log = sweep_from_mapping({"base": BASE, "vary": {"road.frequency_hz": {
        "from": 1.0, "to": 100.0, "points": 3, "scale": "log"}}})
    assert [c[0] for c in log.combinations] == pytest.approx([1.0, 10.0, 100.0])


def test_batch_results_equal_single_runs_whatever_the_worker_count() -> None:
    sweep = sweep_from_mapping({"base": BASE, "vary": {
        "road.frequency_hz": {"from": 0.5, "to": 20.0, "points": 6}}})
    one = run_batch(sweep.scenarios, workers=1)
    two = run_batch(sweep.scenarios, workers=2)
    assert one == two
    _, single = simulate(sweep.scenarios[4])
    assert one[4] == {"status": "finished", **single}


def test_a_diverging_test_is_reported_and_the_others_still_run() -> None:
    bad = scenario_from_mapping({**BASE, "controller": {"kind": "lqr", "K": [5000.0, 0, 0, 0]},
                                 "duration_s": 3.0})
    good = scenario_from_mapping(BASE)
    results = run_batch([good, bad], workers=2)
    assert results[0]["status"] == "finished"
    assert results[1]["status"] in ("tripped", "diverged")
    assert "error" in results[1]


@pytest.mark.parametrize(("sweep", "message"), [
    ({"base": BASE, "vary": {}}, r"^vary: must name at least one field"),
    ({"base": BASE, "vary": {"road.frequency_hz": {"from": 1, "to": 2, "points": 0}}},
     r"^vary\.road\.frequency_hz\.points: must be an integer from 1"),
    ({"base": BASE, "vary": {"road.frequency_hz": {"from": "a", "to": 2}}},
     r"^vary\.road\.frequency_hz\.from: must be a number"),
    ({"base": BASE, "vary": {"road.frequency_hz": {"from": 0, "to": 2, "scale": "log"}}},
     r"^vary\.road\.frequency_hz\.from: must be > 0"),
    ({"base": BASE, "vary": {"road.frequency_hz": {"from": 1, "to": 600, "points": 2}}},
     r"^road\.frequency_hz: must be"),
    ({"base": BASE, "vary": {"plant.x": [1]}}, r"^vary\.plant\.x: the base scenario has no"),
    ({"vary": {"duration_s": [1]}}, r"^base: must be an object"),
])
def test_bad_sweeps_name_the_field(sweep: dict, message: str) -> None:
    with pytest.raises(ParameterError, match=message):
        sweep_from_mapping(sweep)
