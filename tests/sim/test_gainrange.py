"""sim.gainrange: each live gain's stable interval against the gate's own verdict at its
edges, against a hand-derived limit, with the bound as the edge (None), and for every
controller kind."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest

from sim.controller import CONTROLLER_KINDS
from sim.errors import ParameterError
from sim.gainrange import gain_limits, stable_interval, tunable
from sim.gate import check_gains
from sim.params import RigConfig
from sim.pid import PidGains
from sim.presets import preset
from sim.scenario import Scenario, scenario_from_mapping

RIG = RigConfig()
FLAT = {"kind": "sine", "amplitude_m": 0.0, "frequency_hz": 1.0}
RESOLUTION = 2.0**-13
"""Twice the bisection's relative resolution (2^-14 of the bracket, itself below the edge)."""
FORCE_REF = {"kind": "step", "height_N": 1.0, "start_s": 0.01, "rise_s": 0.001}
POSITION_REF = {"kind": "step", "height_m": 0.001, "start_s": 0.01, "rise_s": 0.01}
VOLTAGE = {"kind": "sine", "amplitude_V": 1.0, "frequency_hz": 1.0}


def scenario(controller: dict[str, Any], actuator: dict[str, Any] | None = None,
             **extra: Any) -> Scenario:
    return scenario_from_mapping({"road": FLAT, "controller": controller,
                                  "actuator": actuator or {"kind": "ideal"}, **extra})


COIL = {"kind": "voice_coil"}
EVERY_KIND: dict[str, Scenario] = {
    "passive": scenario({"kind": "passive"}),
    "lqr": scenario({"kind": "lqr"}),
    "lqr-coil": scenario({"kind": "lqr"}, COIL),
    "skyhook": scenario({"kind": "skyhook", "c_sky_Nspm": 500.0}),
    "skyhook-coil": scenario({"kind": "skyhook", "c_sky_Nspm": 500.0}, COIL),
    "force_pid": scenario({"kind": "force_pid", "reference": FORCE_REF}, COIL),
    "position_pid": scenario({"kind": "position_pid", "reference": POSITION_REF,
                              "gains": {"kp": 600.0, "ki": 3000.0, "kd": 20.0}}, COIL),
    "open_loop": scenario({"kind": "open_loop", "voltage": VOLTAGE}, COIL),
}
TUNABLE = {"passive": {}, "lqr": {}, "open_loop": {},
           "lqr-coil": {"force_pid": ("kp", "ki", "kd")},
           "skyhook": {"skyhook": ("c_sky_Nspm",)},
           "skyhook-coil": {"force_pid": ("kp", "ki", "kd"), "skyhook": ("c_sky_Nspm",)},
           "force_pid": {"force_pid": ("kp", "ki", "kd")},
           "position_pid": {"position_pid": ("kp", "ki", "kd")}}


def verdict(sc: Scenario, loop: str, name: str, value: float,
            active: dict[str, Any] | None = None, delay_ticks: int = 0,
            rig: RigConfig = RIG) -> bool:
    """The gate's own verdict with this one gain set to value."""
    kwargs = dict(active or {})
    if loop == "skyhook":
        kwargs["skyhook_c_sky_Nspm"] = value
    else:
        base = kwargs.get(loop) or (sc.actuator.force_pid if loop == "force_pid"
                                    else sc.controller.gains)
        kwargs[loop] = replace(base, **{name: value})
    return check_gains(sc, rig, delay_ticks=delay_ticks, **kwargs).stable


def test_every_controller_kind_is_covered_and_has_its_gains() -> None:
    kinds = {sc.controller.kind for sc in EVERY_KIND.values()}
    assert kinds == set(CONTROLLER_KINDS)
    for label, sc in EVERY_KIND.items():
        assert tunable(sc) == TUNABLE[label], label


@pytest.mark.parametrize("label", sorted(EVERY_KIND))
def test_each_edge_is_where_the_gate_changes_its_verdict(label: str) -> None:
    sc = EVERY_KIND[label]
    for loop, names in TUNABLE[label].items():
        for name in names:
            found = stable_interval(sc, RIG, loop, name)
            assert found is not None, (label, loop, name)
            lo, hi = found
            assert hi is not None, (label, loop, name)  # every one of these has a limit
            assert verdict(sc, loop, name, hi), (label, name, hi)
            assert not verdict(sc, loop, name, hi * (1.0 + RESOLUTION)), (label, name, hi)
            assert lo == 0.0 and verdict(sc, loop, name, 0.0)
            # inside: stable (the interval is connected on these points)
            for f in (0.1, 0.5, 0.9):
                assert verdict(sc, loop, name, hi * f), (label, name, f)


def test_kinds_without_ranged_gains_refuse_with_the_field_named() -> None:
    for label in ("passive", "lqr", "open_loop"):
        assert gain_limits(EVERY_KIND[label], RIG) == []
        with pytest.raises(ParameterError, match=r"loop: .*no force_pid gains"):
            stable_interval(EVERY_KIND[label], RIG, "force_pid", "kp")
    with pytest.raises(ParameterError, match=r"gain: .*kp, ki, kd, got 'kq'"):
        stable_interval(EVERY_KIND["force_pid"], RIG, "force_pid", "kq")


def test_skyhook_limit_is_the_hand_derived_two_ms_over_T() -> None:
    """On the ideal actuator, Fa = −c·żs held over T: the body's velocity obeys about
    v_(k+1) = (1 − c·T/ms)·v_k, unstable once c·T/ms > 2, i.e. c > 2·ms/T (the suspension's
    coupling moves it a little)."""
    ms = RIG.mechanics.sprung_mass_kg
    for rate in (1000.0, 100.0):
        sc = scenario({"kind": "skyhook", "c_sky_Nspm": 500.0}, control_rate_hz=rate)
        found = stable_interval(sc, RIG, "skyhook", "c_sky_Nspm")
        assert found is not None
        assert found[1] == pytest.approx(2.0 * ms * rate, rel=0.01)


def test_no_instability_within_the_bound_gives_none() -> None:
    """With a 100 kg body the skyhook's limit 2·ms/T = 2e5 N·s/m lies beyond its bound
    1e5 N·s/m: stable up to the bound, hi None."""
    heavy = replace(RIG, mechanics=replace(RIG.mechanics, sprung_mass_kg=100.0))
    sc = EVERY_KIND["skyhook"]
    assert stable_interval(sc, heavy, "skyhook", "c_sky_Nspm") == (0.0, None)
    assert check_gains(sc, heavy, skyhook_c_sky_Nspm=1e5).stable


def test_the_interval_follows_the_active_gains_and_the_delay() -> None:
    """kp's limit with ki lowered, and one period late (a network rig), is the gate's."""
    sc = scenario_from_mapping(preset("bump-lqr-actuator"))
    base = stable_interval(sc, RIG, "force_pid", "kp")
    assert base is not None and base[1] is not None
    active = {"force_pid": PidGains(0.4, 10.0, 0.0, 100.0)}
    for delay in (0, 1):
        found = stable_interval(sc, RIG, "force_pid", "kp", active, delay)
        assert found is not None and found[1] is not None
        hi = found[1]
        assert verdict(sc, "force_pid", "kp", hi, active, delay)
        assert not verdict(sc, "force_pid", "kp", hi * (1.0 + RESOLUTION), active, delay)
    late = stable_interval(sc, RIG, "force_pid", "kp", delay_ticks=1)
    assert late is not None and late[1] is not None and late[1] < base[1]


def test_an_interval_away_from_zero_and_an_unstable_active_value() -> None:
    """A position loop with ki = 30000 and no kd is unstable; kd alone makes it stable
    between two edges, both where the gate's verdict changes; no kp does."""
    sc = scenario({"kind": "position_pid", "reference": POSITION_REF,
                   "gains": {"kp": 600.0, "ki": 30000.0, "kd": 0.0}}, COIL)
    assert not check_gains(sc, RIG).stable
    found = stable_interval(sc, RIG, "position_pid", "kd")
    assert found is not None
    lo, hi = found
    assert hi is not None and 0.0 < lo < hi
    assert verdict(sc, "position_pid", "kd", lo)
    assert not verdict(sc, "position_pid", "kd", lo * (1.0 - RESOLUTION))
    assert verdict(sc, "position_pid", "kd", hi)
    assert not verdict(sc, "position_pid", "kd", hi * (1.0 + RESOLUTION))
    assert stable_interval(sc, RIG, "position_pid", "kp") is None
    limits = {lim.name: lim for lim in gain_limits(sc, RIG)}
    assert not limits["kd"].active_stable
    assert (limits["kp"].stable_min, limits["kp"].stable_max) == (None, None)
    assert (limits["kd"].stable_min, limits["kd"].stable_max) == (lo, hi)


def test_gain_limits_carry_units_active_values_and_bounds() -> None:
    limits = gain_limits(EVERY_KIND["skyhook-coil"], RIG)
    assert [(lim.loop, lim.name, lim.unit) for lim in limits] == [
        ("force_pid", "kp", "V/N"), ("force_pid", "ki", "V/(N·s)"),
        ("force_pid", "kd", "V·s/N"), ("skyhook", "c_sky_Nspm", "N·s/m")]
    assert [lim.active for lim in limits] == [0.4, 40.0, 0.0, 500.0]
    assert [lim.bound for lim in limits] == [1e6, 1e6, 1e6, 1e5]
    units = [lim.unit for lim in gain_limits(EVERY_KIND["position_pid"], RIG)]
    assert units == ["V/m", "V/(m·s)", "V·s/m"]
