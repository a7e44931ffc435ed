"""Frequency responses to road velocity, passive and with LQR feedback (docs/physics.md §7,
eqs 3.19-3.21).

With road velocity żr as the input and x(jω) = (jω·I − Ac)⁻¹·L·żr(jω) on the linear model
(sim.linear), where Ac = A (passive, Fa = 0) or Ac = A − B·K (active, Fa = −K·x):

    H_A  = z̈s/żr        = (Ca − Da·K)·x/żr                       [1/s]   (eq 3.19)
    H_RS = (zs − zu)/żr  = −zsusp/żr                               [s]     (eq 3.20)
    H_TD = (zu − zr)/żr  = −zt/żr                                  [s]     (eq 3.21)

(K = 0 for passive; L's z̈s entry is 0 so road velocity does not reach z̈s directly.)
Because the input is a velocity, H·jω is the response to road displacement: at low
frequency H_A/(jω) → 1, H_RS/(jω) → −ms/ks and H_TD/(jω) → −(ms + mu)/kt (passive, b1 = b2 = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim import validate
from sim.errors import ParameterError
from sim.linear import FloatArray, LinearModel

ComplexArray = npt.NDArray[np.complex128]

F_MAX_HZ = 1e4
POINTS_MAX = 100_000


@dataclass(frozen=True, eq=False)
class FrequencyResponse:
    """Complex responses at ``freq_hz`` [Hz]; H_A in (m/s²)/(m/s), H_RS and H_TD in m/(m/s)."""

    freq_hz: FloatArray
    passive_H_A: ComplexArray
    passive_H_RS: ComplexArray
    passive_H_TD: ComplexArray
    active_H_A: ComplexArray
    active_H_RS: ComplexArray
    active_H_TD: ComplexArray


def log_frequencies(f_min_hz: float, f_max_hz: float, points: int) -> FloatArray:
    """``points`` log-spaced frequencies [Hz] from f_min_hz to f_max_hz, both included.

    Accepted: 0 < f_min_hz < f_max_hz <= 1e4, 2 <= points <= 100000.
    """
    f_min = validate.number("f_min_hz", f_min_hz, 0.0, F_MAX_HZ, lo_open=True, hi_open=True)
    f_max = validate.number("f_max_hz", f_max_hz, f_min, F_MAX_HZ, lo_open=True)
    n = validate.integer("points", points, 2, POINTS_MAX)
    return np.geomspace(f_min, f_max, n)


def _responses(
    model: LinearModel, K: FloatArray, s: ComplexArray
) -> tuple[ComplexArray, ComplexArray, ComplexArray]:
    """H_A, H_RS, H_TD at the Laplace points ``s`` for the loop Fa = −K·x."""
    Ac = model.A - np.outer(model.B, K)
    Cc = model.Ca - model.Da * K
    eye = np.eye(4)
    lhs = s[:, None, None] * eye - Ac  # (n, 4, 4)
    rhs = np.broadcast_to(model.L.astype(np.complex128)[:, None], (s.size, 4, 1))
    try:
        # (n, 4): the state per unit road velocity at each frequency
        x = np.asarray(np.linalg.solve(lhs, rhs)[:, :, 0], dtype=np.complex128)
    except np.linalg.LinAlgError as exc:
        raise ParameterError(
            "K", "the loop A − B·K has a pole on the imaginary axis at one of the frequencies"
        ) from exc
    H_A = np.asarray(x @ Cc + model.L[1], dtype=np.complex128)
    return H_A, -x[:, 0], -x[:, 2]


def frequency_response(
    model: LinearModel, K: npt.ArrayLike, freq_hz: npt.ArrayLike
) -> FrequencyResponse:
    """Passive and active (Fa = −K·x) H_A, H_RS, H_TD at ``freq_hz`` (module doc).

    K: gain (4,) in the state order of sim.linear.STATE_NAMES; freq_hz: 1-D, finite, >= 0.
    """
    gain = np.asarray(K, dtype=np.float64)
    if gain.shape != (4,) or not np.all(np.isfinite(gain)):
        raise ParameterError("K", "must be 4 finite numbers (N/m, N·s/m, N/m, N·s/m), got "
                             f"{validate.shown(K)}")
    f = np.array(freq_hz, dtype=np.float64)
    if f.ndim != 1 or f.size == 0 or not np.all(np.isfinite(f)) or np.any(f < 0.0):
        raise ParameterError("freq_hz", "must be a non-empty 1-D array of finite values >= 0")
    s = np.asarray(2j * math.pi * f, dtype=np.complex128)
    passive = _responses(model, np.zeros(4), s)
    active = _responses(model, gain, s)
    arrays = (f, *passive, *active)
    for array in arrays:
        array.setflags(write=False)
    return FrequencyResponse(f, *passive, *active)
