"""Scenario validation: every error names its field and range; defaults; round trip."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.errors import ParameterError
from sim.presets import presets
from sim.scenario import COIL_STEP_S, DEFAULT_STEP_S, scenario_from_mapping

BUMP = {"kind": "bump"}


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"road": {"kind": "bump", "speed_mps": 0}}, r"^road\.speed_mps: must be > 0"),
        ({"duration_s": -1.0}, r"^duration_s: must be > 0 and <= 3600, got -1"),
        ({"duration_s": "long"}, r"^duration_s: must be a number"),
        ({"road": {"kind": "pothole"}}, r"^road\.kind: .*bump.*got 'pothole'"),
        ({"plant": "quantum"}, r"^plant: must be one of nonlinear, linear"),
        ({"control_rate_hz": 5}, r"^control_rate_hz: must be >= 10 and <= 20000, got 5"),
        ({"duration_s": 3600, "control_rate_hz": 20000}, r"^duration_s: must be <= 1000 s"),
        ({"colour": "red"}, r"^colour: is not a known field"),
        ({"controller": {"kind": "lqr", "weights": "comfy"}},
         r"^controller\.weights: must be one of ride-heavy, ride-moderate, road-holding"),
        ({"controller": {"kind": "lqr", "K": [1, 2, 3]}}, r"^controller\.K: must be a list of 4"),
        ({"controller": {"kind": "lqr", "r_force": 0}}, r"^controller\.r_force: must be > 0"),
        ({"controller": {"kind": "skyhook", "c_sky_Nspm": -5}},
         r"^controller\.c_sky_Nspm: must be >= 0"),
        ({"controller": {"kind": "force_pid"}, "actuator": {"kind": "voice_coil"}},
         r"^controller\.reference: is required"),
        ({"controller": {"kind": "open_loop", "voltage": {"kind": "sine", "amplitude_V": 5,
                                                          "frequency_hz": 1}}},
         r"^actuator\.kind: must be voice_coil for a open_loop controller"),
        ({"actuator": {"kind": "voice_coil", "filter_hz": 600}},
         r"^actuator\.filter_hz: must be > 0 and <= 450, got 600"),
        ({"actuator": {"kind": "voice_coil", "force_pid": {"kp": -1}}},
         r"^actuator\.force_pid\.kp: must be >= 0"),
        ({"actuator": {"kind": "ideal", "force_limit_N": 0}},
         r"^actuator\.force_limit_N: must be > 0"),
        ({"seed": 1.5}, r"^seed: must be an integer"),
        ({"name": ""}, r"^name: must be a text of 1 to 200 characters"),
    ],
)
def test_bad_scenarios_name_the_field_and_the_range(values: dict[str, Any], message: str) -> None:
    with pytest.raises(ParameterError, match=message):
        scenario_from_mapping({"road": BUMP, **values})


def test_defaults_follow_spec_4_and_the_actuator() -> None:
    s = scenario_from_mapping({})
    assert (s.plant, s.duration_s, s.control_rate_hz, s.seed) == ("nonlinear", 3.0, 1000.0, 0)
    assert s.road.kind == "bump"
    assert s.controller.kind == "passive"
    assert s.physics_step_s == DEFAULT_STEP_S
    assert s.substeps == 1
    assert s.ticks == 3001
    coil = scenario_from_mapping({"actuator": {"kind": "voice_coil"}})
    assert coil.physics_step_s == COIL_STEP_S
    assert coil.substeps == 4
    slow = scenario_from_mapping({"control_rate_hz": 100})
    assert slow.substeps == 10  # the physics step stays 1 ms at a 10 ms control period


def test_every_preset_round_trips_through_to_mapping() -> None:
    for p in presets():
        s = scenario_from_mapping(p["scenario"])
        again = scenario_from_mapping(s.to_mapping())
        assert again.to_mapping() == s.to_mapping()


@settings(max_examples=40, deadline=None)
@given(duration=st.floats(1e-3, 100.0), rate=st.sampled_from([100.0, 250.0, 1000.0, 2000.0]))
def test_ticks_cover_the_duration_exactly(duration: float, rate: float) -> None:
    road = {"kind": "sine", "amplitude_m": 0.001, "frequency_hz": 1.0}
    s = scenario_from_mapping({"road": road, "duration_s": duration, "control_rate_hz": rate})
    assert (s.ticks - 1) / rate <= duration + 1e-9
    assert s.ticks / rate > duration - 1e-9


def test_an_lqr_controller_takes_one_way_of_giving_its_gain() -> None:
    with pytest.raises(ParameterError, match=r"^controller\.weights: give one of K, weights"):
        scenario_from_mapping({"controller": {"kind": "lqr", "K": [1, 2, 3, 4],
                                              "weights": "ride-heavy"}})
    with pytest.raises(ParameterError, match=r"^controller\.q_rattle: give one of"):
        scenario_from_mapping({"controller": {"kind": "lqr", "weights": "ride-heavy",
                                              "q_rattle": 10.0}})
