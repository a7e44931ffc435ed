"""The thesis's qualitative findings, reproduced on the presets (thesis ch. 4-6,
docs/physics.md §15); the tuning presets' length and the gain limits their descriptions give,
against the safety gate."""

from __future__ import annotations

from functools import cache

import pytest

from sim.errors import ParameterError
from sim.gate import check_gains
from sim.params import RigConfig
from sim.pid import PidGains
from sim.presets import TUNING_LIMITS, preset, presets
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


def test_the_tuning_presets_last_30_s_and_name_their_gain_limits() -> None:
    tuning = {p["name"]: p for p in presets() if p["name"].startswith("tune-")}
    assert set(tuning) == set(TUNING_LIMITS)
    assert len(tuning) >= 3
    for name, p in tuning.items():
        assert p["scenario"]["duration_s"] >= 30.0, name
        for gain, unit, limit in TUNING_LIMITS[name]:
            short = gain.split(".")[1].removesuffix("_Nspm")
            assert f"{short} < {limit:g} {unit}" in p["description"], (name, gain)


def gate_verdict(name: str, gain: str, value: float) -> bool:
    """The safety gate on preset `name` with `gain` set to `value`, the others as given."""
    mapping = preset(name)
    scenario, rig = scenario_from_mapping(mapping), RigConfig()
    group, key = gain.split(".")
    if group == "skyhook":
        return check_gains(scenario, rig, skyhook_c_sky_Nspm=value).stable
    if group == "force_pid":
        gains = PidGains(**{**mapping["actuator"]["force_pid"], key: value})
        return check_gains(scenario, rig, force_pid=gains).stable
    gains = PidGains(**{**mapping["controller"]["gains"], key: value})
    return check_gains(scenario, rig, position_pid=gains).stable


@pytest.mark.parametrize("name,gain,limit", [
    (name, gain, limit) for name, rows in TUNING_LIMITS.items() for gain, _, limit in rows])
def test_the_tuning_limits_are_the_gates(name: str, gain: str, limit: float) -> None:
    """Just below the limit the gate finds the loop stable, a little above unstable (the
    limits are the gate's, rounded down to three significant digits)."""
    assert gate_verdict(name, gain, 0.98 * limit)
    assert gate_verdict(name, gain, 0.5 * limit)
    assert not gate_verdict(name, gain, 1.02 * limit)


def test_skyhook_through_the_coil_cuts_the_body_acceleration_at_resonance() -> None:
    """The skyhook tuning preset's description: c_sky 1500 N·s/m cuts the rms body
    acceleration on its road to about a quarter of passive."""
    base = preset("tune-sine-2hz-skyhook-actuator")
    passive = dict(base, controller={"kind": "passive"}, actuator={"kind": "ideal"})
    strong = dict(base, controller={"kind": "skyhook", "c_sky_Nspm": 1500.0})
    rms = {k: simulate(scenario_from_mapping(s))[1]["rms_acc_s"]
           for k, s in (("passive", passive), ("given", base), ("strong", strong))}
    assert rms["strong"] < rms["given"] < rms["passive"]
    assert 0.2 * rms["passive"] < rms["strong"] < 0.3 * rms["passive"]
