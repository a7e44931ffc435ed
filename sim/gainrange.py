"""The stable range of each live gain: the interval of one gain over which the gate
(sim.gate) judges the closed loop stable, the other gains held at their active values.

For a gain g of the test's PID loop (kp [V/N | V/m], ki [V/(N·s) | V/(m·s)], kd [V·s/N |
V·s/m]) or its skyhook damping c_sky [N·s/m], with the loop M(g) of sim.closedloop (the
linear design model zero-order held at the control period, the actuator d periods late on a
network rig) and stable(g) ⇔ ρ(M(g)) = max |eig M(g)| < 1 − STABILITY_MARGIN:

    stable_interval = [lo, hi] ∋ g_active,   stable(g) for every g of the interval

(the connected piece of the stable set around the active value). Each edge is found from the
active value outwards: on the points g_j = g_active + (edge − g_active)·2^(j − 60),
j = 0 … 60, which double their distance each step, the first unstable one brackets the edge,
then sim.gate.stability_limit bisects the bracket to a relative 2^-14 of its width; the
edge given is the stable side, so hi is stable and hi·(1 + 2^-13) is not (an unstable band
narrower than the grid's step would be missed). An upper edge
that is the gain's bound (sim.pid.GAIN_LIMIT = 1e6, sim.controller.SKYHOOK_LIMIT_NSPM = 1e5)
and still stable is None: no instability within the bounds. With the active value itself
unstable (a scenario started with unstable gains), the interval is the one around the stable
value nearest to it (on a log scale), and None when no value of this gain makes the loop
stable with the others as they are.

The active gains are given as sim.gate.check_gains takes them (keyword names force_pid,
position_pid, lqr_K, skyhook_c_sky_Nspm); what is not given keeps the scenario's value.
Cost: one eigenvalue problem of size about 10 + d per point, about 80 per edge.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

from sim.closedloop import Loop, Plant, loop_matrix, resolve_loop, spectral_radius, zoh_plant
from sim.controller import SKYHOOK_LIMIT_NSPM
from sim.errors import ParameterError
from sim.gate import STABILITY_MARGIN, stability_limit
from sim.params import RigConfig
from sim.pid import GAIN_LIMIT as PID_LIMIT
from sim.scenario import Scenario

__all__ = ["BASIS", "PID_GAINS", "SKYHOOK_GAIN", "UNITS", "GainLimit", "gain_limits",
           "stable_interval", "tunable"]

PID_GAINS = ("kp", "ki", "kd")
SKYHOOK_GAIN = "c_sky_Nspm"
UNITS: Mapping[str, Mapping[str, str]] = {
    "force_pid": {"kp": "V/N", "ki": "V/(N·s)", "kd": "V·s/N"},
    "position_pid": {"kp": "V/m", "ki": "V/(m·s)", "kd": "V·s/m"},
    "skyhook": {SKYHOOK_GAIN: "N·s/m"},
}
"""The unit of each gain of each loop."""
BASIS = ("linear model at the control rate (saturation, noise and quantisation ignored), "
         "one gain varied, the others held at their active values")
_STEPS = 60  # the grid from the active value to an edge: distances 2^-60 … 1 of the way


@dataclass(frozen=True)
class GainLimit:
    """One gain's stable range: active value, [stable_min, stable_max] (stable_max None:
    stable up to the gain's bound; both None: no stable value), whether the active value
    is stable, its unit and its loop (force_pid, position_pid, skyhook)."""

    loop: str
    name: str
    active: float
    stable_min: float | None
    stable_max: float | None
    active_stable: bool
    unit: str
    bound: float


def tunable(scenario: Scenario) -> dict[str, tuple[str, ...]]:
    """The live gains with a stable range the test has, by loop: its PID loop (force_pid:
    a voice coil under an LQR, skyhook or force_pid controller; position_pid) → kp, ki, kd;
    a skyhook controller → c_sky_Nspm. Empty for passive and open-loop tests and an LQR on
    the ideal actuator (whose K is tuned as a weight set, not one number)."""
    ctrl = scenario.controller.kind
    out: dict[str, tuple[str, ...]] = {}
    if ctrl == "position_pid":
        out["position_pid"] = PID_GAINS
    elif scenario.actuator.coil and ctrl in ("lqr", "skyhook", "force_pid"):
        out["force_pid"] = PID_GAINS
    if ctrl == "skyhook":
        out["skyhook"] = (SKYHOOK_GAIN,)
    return out


def stable_interval(scenario: Scenario, rig: RigConfig, loop: str, gain_name: str,
                    active_gains: Mapping[str, Any] | None = None, delay_ticks: int = 0
                    ) -> tuple[float, float | None] | None:
    """(lo, hi) of the gain gain_name of loop (force_pid, position_pid: kp, ki, kd;
    skyhook: c_sky_Nspm) over which the loop is stable, the other gains at active_gains
    (check_gains' keyword arguments; the scenario's where not given) and the actuator
    delay_ticks periods late (module doc). hi None: stable up to the gain's bound; None:
    no stable value. ParameterError for a gain the test does not have."""
    return _interval(_setup(scenario, rig, loop, gain_name, active_gains, delay_ticks))


def gain_limits(scenario: Scenario, rig: RigConfig,
                active_gains: Mapping[str, Any] | None = None, delay_ticks: int = 0
                ) -> list[GainLimit]:
    """The stable range of every gain `tunable` lists, in its order."""
    out = []
    for loop, names in tunable(scenario).items():
        for name in names:
            gain = _setup(scenario, rig, loop, name, active_gains, delay_ticks)
            found = _interval(gain)
            lo, hi = found if found is not None else (None, None)
            out.append(GainLimit(loop, name, gain.value, lo, hi, gain.stable(gain.value),
                                 UNITS[loop][name], gain.bound))
    return out


@dataclass(frozen=True, eq=False)
class _Gain:
    """One gain of one loop: the loop with it set to x, its active value and bound."""

    plant: Plant
    make: Callable[[float], Loop]
    value: float
    bound: float

    def stable(self, x: float) -> bool:
        return spectral_radius(loop_matrix(self.plant, self.make(x)))[0] < 1.0 - STABILITY_MARGIN


def _setup(scenario: Scenario, rig: RigConfig, loop: str, gain_name: str,
           active_gains: Mapping[str, Any] | None, delay_ticks: int) -> _Gain:
    """The gain, with its loop as the active gains and the delay make it."""
    names = tunable(scenario).get(loop)
    if names is None:
        have = ", ".join(tunable(scenario)) or "none"
        raise ParameterError("loop", f"this test ({scenario.controller.kind} controller, "
                             f"{scenario.actuator.kind} actuator) has no {loop} gains to range; "
                             f"it has: {have}")
    if gain_name not in names:
        raise ParameterError("gain", f"{loop} has the gains {', '.join(names)}, "
                             f"got {gain_name!r}")
    given = dict(active_gains or {})
    unknown = set(given) - {"force_pid", "position_pid", "lqr_K", "skyhook_c_sky_Nspm"}
    if unknown:
        raise ParameterError("active_gains", f"unknown keys {sorted(unknown)}")
    g = resolve_loop(scenario, rig, given.get("lqr_K"), given.get("skyhook_c_sky_Nspm"),
                     given.get("force_pid"), given.get("position_pid"), delay_ticks)
    plant = zoh_plant(rig.mechanics, rig.actuator, scenario.period_s, scenario.actuator.coil)
    if loop == "skyhook":
        def sky(x: float) -> Loop:
            return replace(g, K=(0.0, x, 0.0, 0.0))
        return _Gain(plant, sky, g.K[1], SKYHOOK_LIMIT_NSPM)
    pid = g.pid
    assert pid is not None  # resolve_loop gives a PID loop its gains

    def pid_gain(x: float) -> Loop:
        return replace(g, pid=replace(pid, **{gain_name: x}))
    return _Gain(plant, pid_gain, float(getattr(pid, gain_name)), PID_LIMIT)


def _interval(gain: _Gain) -> tuple[float, float | None] | None:
    start = gain.value if gain.stable(gain.value) else _nearest_stable(gain)
    if start is None:
        return None
    lo = _edge(gain, start, 0.0)
    return (0.0 if lo is None else lo), _edge(gain, start, gain.bound)


def _edge(gain: _Gain, start: float, end: float) -> float | None:
    """The last stable value going from start (stable) towards end: None when every grid
    point on the way is stable, end included (module doc)."""
    if start == end:
        return None
    prev = start
    for j in range(_STEPS + 1):
        x = start + (end - start) * 2.0 ** (j - _STEPS)
        if not gain.stable(x):
            return _bisect(gain, prev, x)
        prev = x
    return None


def _bisect(gain: _Gain, a: float, b: float) -> float:
    """The edge between a (stable) and b (not), on its stable side (sim.gate's bisection)."""
    s = stability_limit(gain.plant, lambda s: gain.make(a + s * (b - a)))
    return a + s * (b - a)


def _nearest_stable(gain: _Gain) -> float | None:
    """The stable value nearest to the active one on a log scale among 0 and bound·2^-k
    (k = 0 … 79), or None."""
    points = [gain.bound * 2.0 ** -k for k in range(80)]
    floor = points[-1]

    def distance(x: float) -> float:
        return abs(math.log2(max(x, floor) / max(gain.value, floor)))

    for x in sorted([*points, 0.0], key=distance):
        if gain.stable(x):
            return x
    return None
