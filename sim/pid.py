"""Discrete PID for the coil voltage: anti-windup, filtered derivative, bumpless gain changes.

At the control period T, with error e_k = r_k − y_k and measurement y_k:

    P_k = kp·e_k
    D_k = kd·d_k,   d_k = α·d_(k−1) − (1 − α)·(y_k − y_(k−1))/T,   α = τ/(τ + T)
          (derivative of the measurement, not the error: a reference step gives no kick;
           τ = 1/(2π·f_d) with f_d the derivative filter corner)
    u_k = s·(P_k + I_k + D_k),  clipped to ±u_max   (s = +1 force loop, −1 position loop)
    I_(k+1) = I_k + ki·T·e_k, except while u_k is clipped and the error pushes further
              into the clip (conditional integration: no wind-up)

I holds the integral term itself (not ∫e), so a change of ki does not move the output; on a
change of kp or kd, I absorbs the difference so that P + I + D is unchanged at that instant
(bumpless transfer).

Units: force loop e in N, u in V: kp [V/N], ki [V/(N·s)], kd [V·s/N]; position loop e in m:
kp [V/m], ki [V/(m·s)], kd [V·s/m].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import validate
from sim.jit import kernel

# Gains vector: kp, ki, kd, derivative filter α, output sign, output limit.
KP, KI, KD, ALPHA, SIGN, UMAX = range(6)
N_GAINS = 6
# State vector: integral term, filtered derivative, last measurement, last error, primed.
INTEGRAL, DERIV, LAST_Y, LAST_E, PRIMED = range(5)
N_PID_STATE = 5

GAIN_LIMIT = 1e6


@dataclass(frozen=True)
class PidGains:
    """kp, ki, kd of one loop (units in the module docstring) and its derivative corner."""

    kp: float
    ki: float
    kd: float
    derivative_filter_hz: float = 100.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            validate.number(name, getattr(self, name), 0.0, GAIN_LIMIT)
        validate.number("derivative_filter_hz", self.derivative_filter_hz, 0.0, 1e5,
                        lo_open=True)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], field: str) -> PidGains:
        validate.mapping(field, values)
        validate.no_unknown_keys(field, values, {"kp", "ki", "kd", "derivative_filter_hz"})
        gains = {}
        for name in ("kp", "ki", "kd"):
            gains[name] = validate.number(
                validate.join(field, name), values.get(name, 0.0), 0.0, GAIN_LIMIT
            )
        corner = validate.number(
            validate.join(field, "derivative_filter_hz"),
            values.get("derivative_filter_hz", 100.0), 0.0, 1e5, lo_open=True,
        )
        return cls(gains["kp"], gains["ki"], gains["kd"], corner)

    def to_mapping(self) -> dict[str, float]:
        return {"kp": self.kp, "ki": self.ki, "kd": self.kd,
                "derivative_filter_hz": self.derivative_filter_hz}


def gains_vector(g: PidGains, period_s: float, sign: float, limit: float) -> np.ndarray:
    """Pack gains for the compiled loop: [kp, ki, kd, α, sign, u_max]."""
    tau = 1.0 / (2.0 * math.pi * g.derivative_filter_hz)
    v = np.zeros(N_GAINS)
    v[:] = (g.kp, g.ki, g.kd, tau / (tau + period_s), sign, limit)
    return v


def change_gains(vector: np.ndarray, state: np.ndarray, new: PidGains, period_s: float) -> None:
    """Switch to ``new`` gains bumplessly: I absorbs the change of P and D at this instant."""
    old_kp, old_kd = vector[KP], vector[KD]
    tau = 1.0 / (2.0 * math.pi * new.derivative_filter_hz)
    if state[PRIMED] != 0.0:
        state[INTEGRAL] += (old_kp - new.kp) * state[LAST_E] + (old_kd - new.kd) * state[DERIV]
    vector[KP], vector[KI], vector[KD] = new.kp, new.ki, new.kd
    vector[ALPHA] = tau / (tau + period_s)


@kernel
def pid_update(
    reference: float, measurement: float, period: float, gains: np.ndarray, state: np.ndarray
) -> float:
    """One controller step: returns the clipped output u_k and advances the state."""
    e = reference - measurement
    if state[PRIMED] == 0.0:
        state[LAST_Y] = measurement
        state[PRIMED] = 1.0
    alpha = gains[ALPHA]
    state[DERIV] = alpha * state[DERIV] - (1.0 - alpha) * (measurement - state[LAST_Y]) / period
    state[LAST_Y] = measurement
    state[LAST_E] = e
    raw = gains[KP] * e + state[INTEGRAL] + gains[KD] * state[DERIV]
    u: float = gains[SIGN] * raw
    limit = gains[UMAX]
    clipped = u > limit or u < -limit
    if u > limit:
        u = limit
    elif u < -limit:
        u = -limit
    pushes_further = (raw > 0.0 and e > 0.0) or (raw < 0.0 and e < 0.0)
    if not (clipped and pushes_further):
        state[INTEGRAL] += gains[KI] * period * e
    return u
