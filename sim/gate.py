"""The gain gate (docs/api.md, docs/safety.md): new gains are checked on the linear model
at the control rate before they act; an unstable loop is refused with the reason.

The closed loop z_(k+1) = M·z_k is sim.closedloop's (the linear design model with the
test's controller and actuator, zero-order held at the control period, and a network rig's
actuation delay). stable ⇔ ρ = max |eig M| < 1 − STABILITY_MARGIN. An unstable verdict names
the gain to blame and the value where the loop becomes stable again (bisection on that gain,
the others as they are).

Passive and open-loop tests have no gains: they are stable by the passive rig, and the
result reports the open-loop spectral radius.

`delay_margin` is the largest actuation delay d [periods] at which the gains stay stable;
`delay_ticks_of` is the d a round trip makes.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from sim import validate
from sim.closedloop import (
    MAX_DELAY_TICKS,
    Loop,
    Plant,
    continuous_closed_loop_poles,
    loop_matrix,
    resolve_loop,
    spectral_radius,
    zoh_plant,
)
from sim.linear import STATE_NAMES, FloatArray, design_model
from sim.params import RigConfig
from sim.pid import PidGains
from sim.scenario import Scenario

__all__ = ["MAX_DELAY_TICKS", "STABILITY_MARGIN", "GateResult", "check_gains", "delay_margin",
           "delay_ticks_of", "stability_limit"]

STABILITY_MARGIN = 1e-9
"""stable ⇔ spectral radius < 1 − STABILITY_MARGIN."""

_HALVINGS = 60  # a gain up to 2^60 times its stability limit still gets the limit named
_BISECTIONS = 14  # relative resolution 2^-14 of the stability limit named in the reason
_K_UNITS = ("N/m", "N·s/m", "N/m", "N·s/m")
_PID_UNITS = {"force": ("V/N", "V/(N·s)", "V·s/N"), "position": ("V/m", "V/(m·s)", "V·s/m")}
_LINEAR = "linear model; saturation, noise and quantisation ignored"


@dataclass(frozen=True)
class GateResult:
    """The gate's verdict: stable ⇔ spectral_radius < 1 − 1e-9; reason explains it."""

    stable: bool
    spectral_radius: float
    reason: str


def check_gains(scenario: Scenario, rig: RigConfig, *,
                lqr_K: Sequence[float] | FloatArray | None = None,
                skyhook_c_sky_Nspm: float | None = None,
                force_pid: PidGains | None = None,
                position_pid: PidGains | None = None,
                delay_ticks: int = 0) -> GateResult:
    """Judge the scenario's closed loop with these gains; what is not given keeps the
    scenario's value. Raises ParameterError (naming the field) for a gain out of its bounds
    or of a kind the test does not have (force_pid with an ideal actuator, lqr_K on a
    skyhook test). delay_ticks = d: the actuator acts d periods late (a network rig,
    `delay_ticks_of`), 0 ≤ d ≤ MAX_DELAY_TICKS."""
    g = resolve_loop(scenario, rig, lqr_K, skyhook_c_sky_Nspm, force_pid, position_pid,
                 delay_ticks)
    plant = zoh_plant(rig.mechanics, rig.actuator, scenario.period_s, scenario.actuator.coil)
    rho, lam = spectral_radius(loop_matrix(plant, g))
    rate = f"{g.rate_hz:g} Hz"
    if g.loop == "none":
        return GateResult(True, rho, f"nothing to check: the {scenario.controller.kind} "
                          f"controller has no feedback gains; the passive rig's spectral radius "
                          f"at {rate} is {rho:.6g} ({_decay(rho, g.rate_hz)})")
    loops = _describe(g)
    if rho < 1.0 - STABILITY_MARGIN:
        return GateResult(True, rho, f"closed loop stable at {rate}: spectral radius "
                          f"{rho:.6g} < 1, margin 1 − ρ = {1.0 - rho:.3g} "
                          f"({_decay(rho, g.rate_hz)}); {loops}; {_LINEAR}")
    given = {"lqr": lqr_K is not None, "skyhook": skyhook_c_sky_Nspm is not None,
             "pid": force_pid is not None or position_pid is not None}
    culprit = _culprit(plant, g, given)
    extra = ""
    if g.loop == "ideal":
        poles = continuous_closed_loop_poles(design_model(rig.mechanics), g.K)
        worst = poles[int(np.argmax(poles.real))]
        extra = (f"; the continuous-time loop is unstable too (pole {_complex(worst)} 1/s)"
                 if worst.real >= 0.0 else
                 f"; the continuous-time loop is stable (poles down to "
                 f"{_complex(poles[int(np.argmin(poles.real))])} 1/s): {rate} is too slow "
                 "for these gains")
    return GateResult(False, rho, f"closed loop unstable at {rate}: spectral radius "
                      f"{rho:.6g} ≥ 1 (eigenvalue {_complex(lam)}, {_motion(lam, g.rate_hz)}); "
                      f"{culprit}{extra}; {loops}; {_LINEAR}")


def delay_ticks_of(round_trip_s: float, period_s: float) -> int:
    """The actuation delay d [periods] of a network rig whose round trip is round_trip_s:

        d = ⌊rtt/T⌋ + 1

    Command k leaves early in tick k (at t_k plus the tick's computing time); the sample
    that answers it (the rig's state at its arrival) comes back rtt later and is used at the
    first tick after that, tick k + ⌊rtt/T⌋ + 1, whose duty acts from its arrival at the rig:
    the duty acting now comes from the state d periods ago. d = 1 for any round trip shorter
    than a period (the loop of docs/rig-protocol.md §Timing). Stated for a command sent
    within the first T − (rtt mod T) of its tick; a later one would be a period later still.
    """
    rtt = validate.number("round_trip_s", round_trip_s, 0.0, 1e3)
    period = validate.number("period_s", period_s, 0.0, 10.0, lo_open=True)
    return math.floor(rtt / period) + 1


def delay_margin(scenario: Scenario, rig: RigConfig, *, max_ticks: int,
                 lqr_K: Sequence[float] | FloatArray | None = None,
                 skyhook_c_sky_Nspm: float | None = None,
                 force_pid: PidGains | None = None,
                 position_pid: PidGains | None = None) -> int | None:
    """The largest delay d ≤ max_ticks [periods] such that the loop with these gains (as for
    check_gains) is stable with every actuation delay 1 … d; 0 when it is unstable already
    one period late. A round trip rtt keeps the loop stable while delay_ticks_of(rtt, T) ≤ d,
    i.e. rtt < d·T. Each delay is checked (stability need not be monotonic in the delay),
    one eigenvalue problem of size ~10 + d each, until the first unstable one (timings:
    docs/design/sim.md §The gain gate).
    None for a test without feedback gains (passive, open loop): no delay can make it
    unstable."""
    top = validate.integer("max_ticks", max_ticks, 1, MAX_DELAY_TICKS)
    g = resolve_loop(scenario, rig, lqr_K, skyhook_c_sky_Nspm, force_pid, position_pid, 1)
    if g.loop == "none":
        return None
    plant = zoh_plant(rig.mechanics, rig.actuator, scenario.period_s, scenario.actuator.coil)
    for d in range(1, top + 1):
        if not _stable(plant, replace(g, delay_ticks=d)):
            return d - 1
    return top


# -- the reason text ----------------------------------------------------------------------

_Knob = tuple[str, str, float, Callable[[Loop, float], Loop]]
"""A gain to blame: label, unit, its value, and how to set it to value·s in a loop."""


def _knobs(g: Loop, given: dict[str, bool]) -> list[_Knob]:
    """The gains to blame: the new ones, else all of the loop's."""
    out: list[_Knob] = []
    anything = any(given.values())
    if g.loop in ("ideal", "force") and (given["lqr"] or given["skyhook"] or not anything):
        skyhook = g.controller == "skyhook"
        for j in range(4):
            if g.K[j] != 0.0:
                def scale_k(loop: Loop, s: float, j: int = j, value: float = g.K[j]) -> Loop:
                    K = list(loop.K)
                    K[j] = value * s
                    return replace(loop, K=(K[0], K[1], K[2], K[3]))
                label = "the skyhook's c_sky" if skyhook else f"the LQR's K[{j}] ({STATE_NAMES[j]})"
                out.append((label, _K_UNITS[j], g.K[j], scale_k))
    if g.pid is not None and (given["pid"] or not anything):
        for name, unit in zip(("kp", "ki", "kd"), _PID_UNITS[g.loop], strict=True):
            value = float(getattr(g.pid, name))
            if value != 0.0:
                def scale_pid(loop: Loop, s: float, name: str = name, value: float = value
                              ) -> Loop:
                    assert loop.pid is not None  # a PID knob only exists with a PID
                    return replace(loop, pid=replace(loop.pid, **{name: value * s}))
                out.append((f"the {g.loop} loop's {name}", unit, value, scale_pid))
    return out


def _stable(plant: Plant, g: Loop) -> bool:
    return spectral_radius(loop_matrix(plant, g))[0] < 1.0 - STABILITY_MARGIN


def stability_limit(plant: Plant, make: Callable[[float], Loop]) -> float:
    """The scale s in (0, 1) where the loop make(s) loses stability (make(0) is stable, make(1)
    not): halve s until stable, then bisect that octave to a relative 2^-_BISECTIONS."""
    lo = 0.5
    for _ in range(_HALVINGS):
        if _stable(plant, make(lo)):
            break
        lo *= 0.5
    else:
        return 0.0
    hi = 2.0 * lo
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _stable(plant, make(mid)) else (lo, mid)
    return lo


def _culprit(plant: Plant, g: Loop, given: dict[str, bool]) -> str:
    """Which gain makes the loop unstable, and the value where it becomes stable again."""
    knobs = _knobs(g, given)
    blamed = []
    for label, unit, value, scale in knobs:
        def one(s: float, scale: Callable[[Loop, float], Loop] = scale) -> Loop:
            return scale(g, s)
        if _stable(plant, one(0.0)):
            bound = value * stability_limit(plant, one)
            size = "high" if value > 0.0 else "large in magnitude"
            blamed.append(f"{label} = {value:.4g} {unit} is too {size} (stable up to about "
                          f"{bound:.4g} {unit} with the other gains as they are)")
    if blamed:
        return "; or ".join(blamed)
    if not knobs:
        return "the loop has no gain to lower"

    def every(s: float) -> Loop:
        return functools.reduce(lambda loop, knob: knob[3](loop, s), knobs, g)

    names = ", ".join(knob[0].removeprefix("the ") for knob in knobs)
    if _stable(plant, every(0.0)):
        return (f"no single gain is to blame: with {names} all scaled by a factor below "
                f"about {stability_limit(plant, every):.4g} the loop is stable")
    return f"lowering {names} does not stabilise it: the other gains are at fault"


def _describe(g: Loop) -> str:
    """The gains of the loop in words, with their units."""
    parts = []
    if g.pid is not None:
        units = _PID_UNITS[g.loop]
        p = g.pid
        corner = f", derivative corner {p.derivative_filter_hz:g} Hz" if p.kd != 0.0 else ""
        filt = (f", load cell low-passed at {g.filter_hz:g} Hz" if g.filter_hz is not None
                else ", load cell unfiltered" if g.loop == "force" else "")
        parts.append(f"{g.loop} loop kp = {p.kp:.4g} {units[0]}, ki = {p.ki:.4g} {units[1]}, "
                     f"kd = {p.kd:.4g} {units[2]}{corner}{filt}")
    if g.controller == "skyhook":
        where = "on the ideal actuator" if g.loop == "ideal" else "as the force demand"
        parts.append(f"skyhook c_sky = {g.K[1]:.4g} N·s/m {where}")
    elif g.loop in ("ideal", "force") and any(g.K):
        gains = ", ".join(f"{k:.4g}" for k in g.K)
        where = "on the ideal actuator" if g.loop == "ideal" else "as the force demand"
        parts.append(f"state feedback K = [{gains}] (N/m, N·s/m, N/m, N·s/m) {where}")
    if g.delay_ticks:
        late = ("one period" if g.delay_ticks == 1 else f"{g.delay_ticks} periods")
        parts.append(f"the actuator {late} late (a network rig; its state estimate is "
                     "taken as the state)")
    return "; ".join(parts)


def _complex(z: complex) -> str:
    if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.4g}"
    return f"{z.real:.4g}±{abs(z.imag):.4g}j"


def _motion(lam: complex, rate_hz: float) -> str:
    """How the mode of a discrete eigenvalue moves: drift, or an oscillation at f [Hz]."""
    angle = abs(math.atan2(lam.imag, lam.real))
    if angle < 1e-12:
        return "a non-oscillating drift"
    return f"an oscillation at {angle * rate_hz / (2.0 * math.pi):.4g} Hz"


def _decay(rho: float, rate_hz: float) -> str:
    if rho <= 0.0:
        return "every mode dies out within a few ticks"
    return f"the slowest mode decays as e^(−{-math.log(rho) * rate_hz:.3g}·t)"
