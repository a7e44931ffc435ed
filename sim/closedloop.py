"""The closed loop of a test in discrete time, for the gain gate (sim.gate).

The closed loop is built in discrete time at the scenario's control period T on the linear
design model (sim.linear.design_model), with the controller and actuator of the scenario and
the order of operations of sim.kernel: measure at t_k, compute, hold over [t_k, t_k+1).
Saturation (duty clip, ideal force clip, anti-windup), noise and quantisation are left out:
a linear analysis.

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

A network rig (sim.rigloop, docs/rig-protocol.md) acts on the sample that answered an
earlier command: its duty comes d periods late, d = 1 when the round trip is shorter than a
period (the answer to command k is used at tick k + 1), more on a slow link
(sim.gate.delay_ticks_of). `delay_ticks=d` adds that delay, u_k = v_(k−d), as d more states holding
the inputs on their way (`_delayed`). Its Kalman estimate is taken as the state (the filter's
own dynamics are left out).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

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
from sim.linear import FloatArray, LinearModel, design_model
from sim.params import Actuator, Mechanics, RigConfig
from sim.pid import GAIN_LIMIT as PID_LIMIT
from sim.pid import PidGains
from sim.scenario import Scenario
from sim.sensors import butterworth_coefficients

ComplexArray = npt.NDArray[np.complex128]

MAX_DELAY_TICKS = 200
"""The longest actuation delay the model holds [control periods] (the matrix grows by one
row per tick of delay)."""


@dataclass(frozen=True)
class Loop:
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
class Plant:
    """Φ, Γ of the zero-order-held plant and the coil's force constant Kf [N/A]."""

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
def zoh_plant(mech: Mechanics, act: Actuator, period_s: float, coil: bool) -> Plant:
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
    return Plant(Phi, Gamma, act.force_constant_N_per_A if coil else 0.0)


@functools.lru_cache(maxsize=64)
def _filter(cutoff_hz: float | None, rate_hz: float) -> FloatArray:
    """The load-cell low-pass exactly as the simulator runs it (sim.sensors), remembered."""
    coef = butterworth_coefficients(cutoff_hz, rate_hz)
    coef.setflags(write=False)
    return coef


def loop_matrix(plant: Plant, g: Loop) -> FloatArray:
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


def spectral_radius(M: FloatArray) -> tuple[float, complex]:
    """ρ = max |eig M| and the eigenvalue that has it."""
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


def resolve_loop(scenario: Scenario, rig: RigConfig, lqr_K: Sequence[float] | FloatArray | None,
             c_sky: float | None, force_pid: PidGains | None,
             position_pid: PidGains | None, delay_ticks: int = 0) -> Loop:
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
        return Loop("position", ctrl, (0.0, 0.0, 0.0, 0.0), pid, rate, None, delay)
    if force_loop:
        pid = force_pid if force_pid is not None else scenario.actuator.force_pid
        return Loop("force", ctrl, K, pid, rate, scenario.actuator.filter_hz, delay)
    if ctrl in ("lqr", "skyhook"):
        return Loop("ideal", ctrl, K, None, rate, None, delay)
    return Loop("none", ctrl, (0.0, 0.0, 0.0, 0.0), None, rate, None)


def closed_loop_matrix(scenario: Scenario, rig: RigConfig, *,
                       lqr_K: Sequence[float] | FloatArray | None = None,
                       skyhook_c_sky_Nspm: float | None = None,
                       force_pid: PidGains | None = None,
                       position_pid: PidGains | None = None,
                       delay_ticks: int = 0) -> FloatArray:
    """M of z_(k+1) = M·z_k (module doc) for these gains; arguments as for check_gains."""
    g = resolve_loop(scenario, rig, lqr_K, skyhook_c_sky_Nspm, force_pid, position_pid,
                 delay_ticks)
    return loop_matrix(zoh_plant(rig.mechanics, rig.actuator, scenario.period_s,
                          scenario.actuator.coil), g)
