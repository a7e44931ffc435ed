"""The gain gate (SPEC 7, 10): new gains are checked on the linear model at the control rate
before they act; an unstable loop is refused with the reason.

The closed loop is built in discrete time at the scenario's control period T on the linear
design model (sim.linear.design_model), with the controller and actuator of the scenario and
the order of operations of sim.kernel: measure at t_k, compute, hold over [t_k, t_k+1).
Saturation (duty clip, ideal force clip, anti-windup), noise and quantisation are left out:
a linear analysis. stable ⇔ ρ = max |eig M| < 1 − 1e-9.

Plant, zero-order hold (exact, scipy expm of the augmented matrix):

    ideal actuator   ẋ = A·x + B·Fa,             x = [zsusp, żs, zt, żu]
    voice coil       ẋ = A·x + B·Kf·i,  L·di/dt = v − R·i − Ke·(żs − żu),  x = [.., i]
    x_(k+1) = Φ·x_k + Γ·u_k,   [Φ Γ; 0 1] = expm([A_c B_c; 0 0]·T)

Controllers (sim.kernel steps 1-3, sim.pid):

    ideal LQR        u_k = −K·x_k             M = Φ − Γ·K   (skyhook: K = [0, c_sky, 0, 0])
    force loop       y_k = F(Kf·i_k)  (2nd-order Butterworth F, direct form II transposed,
                     state s; or y_k = Kf·i_k),  r_k = −K·x_k (LQR, skyhook) or 0 (force
                     reference: an input, not part of the loop),  e_k = r_k − y_k
    position loop    y_k = zsusp_k,  r_k = 0,  e_k = −y_k,  output sign −1 (sim.simulator)
    PID (sim.pid)    d_k = α·d_(k−1) − (1 − α)·(y_k − y_(k−1))/T,   α = τ/(τ + T)
                     v_k = ±(kp·e_k + I_k + kd·d_k),   I_(k+1) = I_k + ki·T·e_k

so z = [x, s (if filtered), I (if ki > 0), d, y_(k−1) (if kd > 0)] obeys z_(k+1) = M·z_k. A
PID state that cannot act (I with ki = 0: a held constant; d with kd = 0) is left out, as it
would only add the eigenvalue 1 or α without being part of the loop.

Passive and open-loop tests have no gains: they are stable by the passive rig, and the
result reports the open-loop spectral radius.

A network rig (sim.rigloop, docs/rig-protocol.md) acts on the sample that answered an
earlier command: its duty comes d periods late, d = 1 when the round trip is shorter than a
period (the answer to command k is used at tick k + 1), more on a slow link
(`delay_ticks_of`). `delay_ticks=d` adds that delay, u_k = v_(k−d), as d more states holding
the inputs on their way (`_delayed`). Its Kalman estimate is taken as the state (the filter's
own dynamics are left out). `delay_margin` is the largest d at which the gains stay stable.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import scipy.linalg

# sensors.butterworth_coefficients imports scipy.signal on its first call, which takes about
# half a second: load it with the gate, so that the first gain change is fast too.
import scipy.signal

from sim import validate
from sim.controller import GAIN_LIMIT as K_LIMIT
from sim.controller import SKYHOOK_LIMIT_NSPM
from sim.errors import ParameterError
from sim.linear import STATE_NAMES, FloatArray, LinearModel, design_model
from sim.params import Actuator, Mechanics, RigConfig
from sim.pid import GAIN_LIMIT as PID_LIMIT
from sim.pid import PidGains
from sim.scenario import Scenario
from sim.sensors import butterworth_coefficients

ComplexArray = npt.NDArray[np.complex128]

STABILITY_MARGIN = 1e-9
"""stable ⇔ spectral radius < 1 − STABILITY_MARGIN."""

MAX_DELAY_TICKS = 200
"""The longest actuation delay the gate models [control periods] (the matrix grows by one
row per tick of delay)."""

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


@dataclass(frozen=True)
class _Loop:
    """Everything the closed loop depends on. loop: "ideal", "force", "position" or "none";
    controller: the scenario's controller kind; K: the outer state feedback (skyhook:
    [0, c_sky, 0, 0]); pid: the gains of the force or position loop."""

    loop: str
    controller: str
    K: tuple[float, float, float, float]
    pid: PidGains | None
    rate_hz: float
    filter_hz: float | None
    delay_ticks: int = 0


@dataclass(frozen=True, eq=False)
class _Plant:
    Phi: FloatArray
    Gamma: FloatArray
    force_constant_N_per_A: float


def continuous_closed_loop_poles(model: LinearModel, K: Sequence[float] | FloatArray
                                 ) -> ComplexArray:
    """Poles [1/s] of ẋ = (A − B·K)·x: the state feedback Fa = −K·x in continuous time, sorted."""
    gain = np.asarray(K, dtype=np.float64)
    poles = np.linalg.eigvals(model.A - np.outer(model.B, gain))
    return np.asarray(np.sort_complex(poles), dtype=np.complex128)


@functools.lru_cache(maxsize=64)
def _plant(mech: Mechanics, act: Actuator, period_s: float, coil: bool) -> _Plant:
    """Φ, Γ of the zero-order-held plant (module doc), remembered per rig and period."""
    model = design_model(mech)
    n = 5 if coil else 4
    aug = np.zeros((n + 1, n + 1))
    aug[0:4, 0:4] = model.A
    if coil:
        kf = act.force_constant_N_per_A
        ke = act.back_emf_V_s_per_m
        ind = act.coil_inductance_H
        aug[0:4, 4] = model.B * kf
        aug[4, 1] = -ke / ind
        aug[4, 3] = ke / ind
        aug[4, 4] = -act.coil_resistance_ohm / ind
        aug[4, 5] = 1.0 / ind
    else:
        aug[0:4, 4] = model.B
    ed = scipy.linalg.expm(aug * period_s)
    Phi = np.array(ed[0:n, 0:n])
    Gamma = np.array(ed[0:n, n])
    for array in (Phi, Gamma):
        array.setflags(write=False)
    return _Plant(Phi, Gamma, act.force_constant_N_per_A if coil else 0.0)


@functools.lru_cache(maxsize=64)
def _filter(cutoff_hz: float | None, rate_hz: float) -> FloatArray:
    """The load-cell low-pass exactly as the simulator runs it (sim.sensors), remembered."""
    coef = butterworth_coefficients(cutoff_hz, rate_hz)
    coef.setflags(write=False)
    return coef


def _matrix(plant: _Plant, g: _Loop) -> FloatArray:
    """M of z_(k+1) = M·z_k (module doc)."""
    Phi, Gamma = plant.Phi, plant.Gamma
    n = len(Gamma)
    K = np.zeros(n)
    K[0:4] = g.K
    if g.loop == "none":
        return np.array(Phi)
    if g.loop == "ideal":
        if g.delay_ticks:
            return _delayed(Phi, Gamma, np.zeros((n, n)), -K, g.delay_ticks)
        return np.asarray(Phi - np.outer(Gamma, K))
    pid = g.pid
    assert pid is not None  # _resolve sets it for the force and position loops
    period = 1.0 / g.rate_hz
    coef = _filter(g.filter_hz, g.rate_hz) if g.loop == "force" else None
    filtered = coef is not None and coef[0] != 0.0
    i_s = n
    i_i = i_s + (2 if filtered else 0)
    i_d = i_i + (1 if pid.ki != 0.0 else 0)
    size = i_d + (2 if pid.kd != 0.0 else 0)
    M = np.zeros((size, size))
    # the measured signal y_k and the error e_k = r_k − y_k as rows over z
    y = np.zeros(size)
    e = np.zeros(size)
    if g.loop == "force":
        u_f = np.zeros(size)
        u_f[4] = plant.force_constant_N_per_A  # the load cell reads Kf·i_k
        if filtered and coef is not None:
            b0, b1, b2, a1, a2 = coef[1:]
            y = b0 * u_f
            y[i_s] = 1.0
            M[i_s] = b1 * u_f - a1 * y
            M[i_s, i_s + 1] += 1.0
            M[i_s + 1] = b2 * u_f - a2 * y
        else:
            y = u_f
        e[0:n] = -K  # r_k = −K·x_k
        e -= y
        sign = 1.0
    else:
        y[0] = 1.0  # zsusp_k
        e = -y
        sign = -1.0
    v = pid.kp * e
    if pid.ki != 0.0:
        v[i_i] += 1.0
        M[i_i] = pid.ki * period * e
        M[i_i, i_i] += 1.0
    if pid.kd != 0.0:
        tau = 1.0 / (2.0 * math.pi * pid.derivative_filter_hz)
        alpha = tau / (tau + period)
        d = -(1.0 - alpha) / period * y
        d[i_d] += alpha
        d[i_d + 1] += (1.0 - alpha) / period
        v += pid.kd * d
        M[i_d] = d
        M[i_d + 1] = y
    v *= sign
    if g.delay_ticks:
        return _delayed(Phi, Gamma, M, v, g.delay_ticks)
    M[0:n, 0:n] = Phi
    M[0:n] += np.outer(Gamma, v)
    return M


def _delayed(Phi: FloatArray, Gamma: FloatArray, M: FloatArray, v: FloatArray,
             d: int) -> FloatArray:
    """The loop with the actuator d ≥ 1 periods late: the input u_k = v_(k−d), the inputs on
    their way held in d more states w_1 … w_d (a network rig acts on the sample that answered
    an earlier command):

        z' = [z, w_1, …, w_d],  x_(k+1) = Φ·x_k + Γ·w_d,k,
        w_1,(k+1) = v·z_k,  w_j,(k+1) = w_(j−1),k  (j = 2 … d);  the controller rows of M stay.
    """
    n, size = len(Gamma), len(v)
    out = np.zeros((size + d, size + d))
    out[0:size, 0:size] = M
    out[0:n, 0:n] = Phi
    out[0:n, n:size] = 0.0
    out[0:n, size + d - 1] = Gamma
    out[size, 0:size] = v
    for j in range(1, d):
        out[size + j, size + j - 1] = 1.0
    return out


def _radius(M: FloatArray) -> tuple[float, complex]:
    eig = np.linalg.eigvals(M)
    j = int(np.argmax(np.abs(eig)))
    return float(abs(eig[j])), complex(eig[j])


def _pid_checked(field: str, gains: object) -> PidGains:
    if not isinstance(gains, PidGains):
        raise ParameterError(field, f"must be PidGains (kp, ki, kd, derivative_filter_hz), "
                             f"got {validate.shown(gains)}")
    kp, ki, kd = (validate.number(f"{field}.{name}", getattr(gains, name), 0.0, PID_LIMIT)
                  for name in ("kp", "ki", "kd"))
    corner = validate.number(f"{field}.derivative_filter_hz", gains.derivative_filter_hz,
                             0.0, 1e5, lo_open=True)
    return PidGains(kp, ki, kd, corner)


def _number(value: object) -> object:
    return value.item() if isinstance(value, np.generic) else value


def _resolve(scenario: Scenario, rig: RigConfig, lqr_K: Sequence[float] | FloatArray | None,
             c_sky: float | None, force_pid: PidGains | None,
             position_pid: PidGains | None, delay_ticks: int = 0) -> _Loop:
    """Validate the new gains against the scenario; the loop they make with the rest."""
    ctrl = scenario.controller.kind
    coil = scenario.actuator.coil
    if lqr_K is not None:
        if ctrl != "lqr":
            raise ParameterError("lqr", f"this test's controller is {ctrl}: it has no LQR gain")
        try:
            items = list(lqr_K)
        except TypeError:
            items = []
        if len(items) != 4:
            raise ParameterError("lqr.K", f"must be 4 gains for x = [zsusp, żs, zt, żu], "
                                 f"got {validate.shown(lqr_K)}")
        checked = [validate.number(f"lqr.K[{i}]", _number(g), -K_LIMIT, K_LIMIT)
                   for i, g in enumerate(items)]
        K = (checked[0], checked[1], checked[2], checked[3])
    else:
        k = scenario.controller.gain(rig.mechanics)
        K = (float(k[0]), float(k[1]), float(k[2]), float(k[3]))
    if c_sky is not None:
        if ctrl != "skyhook":
            raise ParameterError("skyhook", f"this test's controller is {ctrl}: it has no "
                                 "skyhook gain")
        c_sky = validate.number("skyhook.c_sky_Nspm", _number(c_sky), 0.0, SKYHOOK_LIMIT_NSPM)
    if ctrl == "skyhook":
        K = (0.0, scenario.controller.c_sky_Nspm if c_sky is None else c_sky, 0.0, 0.0)
    force_loop = coil and ctrl in ("lqr", "skyhook", "force_pid")
    if force_pid is not None:
        if not force_loop:
            what = ("an ideal actuator" if not coil else
                    f"a {ctrl} controller that drives the coil without the force loop")
            raise ParameterError("force_pid", f"this test has {what}: no force loop to tune")
        force_pid = _pid_checked("force_pid", force_pid)
    if position_pid is not None:
        if ctrl != "position_pid":
            raise ParameterError("position_pid", f"this test's controller is {ctrl}: it has "
                                 "no position loop")
        position_pid = _pid_checked("position_pid", position_pid)
    rate = scenario.control_rate_hz
    delay = validate.integer("delay_ticks", delay_ticks, 0, MAX_DELAY_TICKS)
    if ctrl == "position_pid":
        pid = position_pid if position_pid is not None else scenario.controller.gains
        return _Loop("position", ctrl, (0.0, 0.0, 0.0, 0.0), pid, rate, None, delay)
    if force_loop:
        pid = force_pid if force_pid is not None else scenario.actuator.force_pid
        return _Loop("force", ctrl, K, pid, rate, scenario.actuator.filter_hz, delay)
    if ctrl in ("lqr", "skyhook"):
        return _Loop("ideal", ctrl, K, None, rate, None, delay)
    return _Loop("none", ctrl, (0.0, 0.0, 0.0, 0.0), None, rate, None)


def closed_loop_matrix(scenario: Scenario, rig: RigConfig, *,
                       lqr_K: Sequence[float] | FloatArray | None = None,
                       skyhook_c_sky_Nspm: float | None = None,
                       force_pid: PidGains | None = None,
                       position_pid: PidGains | None = None,
                       delay_ticks: int = 0) -> FloatArray:
    """M of z_(k+1) = M·z_k (module doc) for these gains; arguments as for check_gains."""
    g = _resolve(scenario, rig, lqr_K, skyhook_c_sky_Nspm, force_pid, position_pid,
                 delay_ticks)
    return _matrix(_plant(rig.mechanics, rig.actuator, scenario.period_s,
                          scenario.actuator.coil), g)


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
    g = _resolve(scenario, rig, lqr_K, skyhook_c_sky_Nspm, force_pid, position_pid,
                 delay_ticks)
    plant = _plant(rig.mechanics, rig.actuator, scenario.period_s, scenario.actuator.coil)
    rho, lam = _radius(_matrix(plant, g))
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
    one eigenvalue problem of size ~10 + d each, until the first unstable one (measured on
    the development VM: 0.8-2 ms for the coil presets, 3.5 ms for 21 delays of a position
    loop). None for a test without feedback gains (passive, open loop): no delay can make it
    unstable."""
    top = validate.integer("max_ticks", max_ticks, 1, MAX_DELAY_TICKS)
    g = _resolve(scenario, rig, lqr_K, skyhook_c_sky_Nspm, force_pid, position_pid, 1)
    if g.loop == "none":
        return None
    plant = _plant(rig.mechanics, rig.actuator, scenario.period_s, scenario.actuator.coil)
    for d in range(1, top + 1):
        if not _stable(plant, replace(g, delay_ticks=d)):
            return d - 1
    return top


# -- the reason text ----------------------------------------------------------------------

_Knob = tuple[str, str, float, Callable[[_Loop, float], _Loop]]
"""A gain to blame: label, unit, its value, and how to set it to value·s in a loop."""


def _knobs(g: _Loop, given: dict[str, bool]) -> list[_Knob]:
    """The gains to blame: the new ones, else all of the loop's."""
    out: list[_Knob] = []
    anything = any(given.values())
    if g.loop in ("ideal", "force") and (given["lqr"] or given["skyhook"] or not anything):
        skyhook = g.controller == "skyhook"
        for j in range(4):
            if g.K[j] != 0.0:
                def scale_k(loop: _Loop, s: float, j: int = j, value: float = g.K[j]) -> _Loop:
                    K = list(loop.K)
                    K[j] = value * s
                    return replace(loop, K=(K[0], K[1], K[2], K[3]))
                label = "the skyhook's c_sky" if skyhook else f"the LQR's K[{j}] ({STATE_NAMES[j]})"
                out.append((label, _K_UNITS[j], g.K[j], scale_k))
    if g.pid is not None and (given["pid"] or not anything):
        for name, unit in zip(("kp", "ki", "kd"), _PID_UNITS[g.loop], strict=True):
            value = float(getattr(g.pid, name))
            if value != 0.0:
                def scale_pid(loop: _Loop, s: float, name: str = name, value: float = value
                              ) -> _Loop:
                    assert loop.pid is not None  # a PID knob only exists with a PID
                    return replace(loop, pid=replace(loop.pid, **{name: value * s}))
                out.append((f"the {g.loop} loop's {name}", unit, value, scale_pid))
    return out


def _stable(plant: _Plant, g: _Loop) -> bool:
    return _radius(_matrix(plant, g))[0] < 1.0 - STABILITY_MARGIN


def _limit(plant: _Plant, make: Callable[[float], _Loop]) -> float:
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


def _culprit(plant: _Plant, g: _Loop, given: dict[str, bool]) -> str:
    """Which gain makes the loop unstable, and the value where it becomes stable again."""
    knobs = _knobs(g, given)
    blamed = []
    for label, unit, value, scale in knobs:
        def one(s: float, scale: Callable[[_Loop, float], _Loop] = scale) -> _Loop:
            return scale(g, s)
        if _stable(plant, one(0.0)):
            bound = value * _limit(plant, one)
            size = "high" if value > 0.0 else "large in magnitude"
            blamed.append(f"{label} = {value:.4g} {unit} is too {size} (stable up to about "
                          f"{bound:.4g} {unit} with the other gains as they are)")
    if blamed:
        return "; or ".join(blamed)
    if not knobs:
        return "the loop has no gain to lower"

    def every(s: float) -> _Loop:
        return functools.reduce(lambda loop, knob: knob[3](loop, s), knobs, g)

    names = ", ".join(knob[0].removeprefix("the ") for knob in knobs)
    if _stable(plant, every(0.0)):
        return (f"no single gain is to blame: with {names} all scaled by a factor below "
                f"about {_limit(plant, every):.4g} the loop is stable")
    return f"lowering {names} does not stabilise it: the other gains are at fault"


def _describe(g: _Loop) -> str:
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
