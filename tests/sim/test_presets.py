"""The thesis's qualitative findings, reproduced on the presets (thesis ch. 4-6,
docs/physics.md §15)."""

from __future__ import annotations

from functools import cache

import pytest

from sim.errors import ParameterError
from sim.presets import preset, presets
from sim.scenario import scenario_from_mapping
from sim.simulator import simulate


@cache
def metrics(name: str) -> dict[str, float]:
    trace, m = simulate(scenario_from_mapping(preset(name)))
    assert trace.status == "finished", (name, trace.trip)
    return m


def test_every_preset_is_a_valid_scenario_that_runs_to_the_end() -> None:
    names = [p["name"] for p in presets()]
    assert len(names) == len(set(names))
    for required in ("bump-passive", "bump-lqr", "bump-lqr-actuator", "sine-15hz-passive",
                     "sine-15hz-lqr", "sine-15hz-lqr-actuator", "sine-0.5hz-passive",
                     "sine-0.5hz-lqr", "sine-0.5hz-lqr-actuator", "open-loop-0.1hz",
                     "open-loop-5hz", "position-step", "position-sine-0.16hz",
                     "position-sine-1hz", "position-sine-5hz", "force-sine-0.5hz",
                     "force-sine-0.5hz-filtered", "force-track-bump-lqr"):
        assert required in names
    for name in names:
        assert metrics(name)["duration_s"] > 0


def test_ideal_lqr_lowers_body_acceleration_against_passive_at_low_frequency() -> None:
    passive, lqr = metrics("sine-0.5hz-passive"), metrics("sine-0.5hz-lqr")
    assert lqr["rms_acc_s"] < 0.95 * passive["rms_acc_s"]
    assert lqr["rms_acc_s_wk"] < passive["rms_acc_s_wk"]


def test_position_tracking_amplitude_ratio_falls_as_the_frequency_rises() -> None:
    ratios = [metrics(f"position-sine-{f}hz")["amplitude_ratio"] for f in ("0.16", "1", "5")]
    assert ratios[0] > ratios[1] > ratios[2]
    assert ratios[0] == pytest.approx(1.0, abs=0.1)  # slow sine: tracked
    assert ratios[2] < 0.5  # 5 Hz: the coil cannot follow


def test_realistic_force_tracking_degrades_above_10_hz() -> None:
    slow, fast = metrics("force-sine-0.5hz-filtered"), metrics("force-sine-15hz")
    assert slow["amplitude_ratio"] == pytest.approx(1.0, abs=0.05)
    assert fast["amplitude_ratio"] < 0.85
    assert fast["tracking_rms_error"] > 3 * slow["tracking_rms_error"]


def test_unknown_preset_lists_the_known_names() -> None:
    with pytest.raises(ParameterError, match=r"preset: must be one of bump-passive, .*got 'x'"):
        preset("x")
