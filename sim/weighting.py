"""ISO 2631-1 frequency weighting Wk for vertical whole-body vibration.

The analog weighting (ISO 2631-1:1997 Annex A; docs/physics.md §14), with ωᵢ = 2π·fᵢ and
s = j·2π·f:

    Hh = s² / (s² + √2·ω1·s + ω1²)                                   f1 = 0.4 Hz   high-pass
    Hl = ω2² / (s² + √2·ω2·s + ω2²)                                  f2 = 100 Hz   low-pass
    Ht = (1 + s/ω3) / (1 + s/(Q4·ω4) + s²/ω4²)                       f3 = f4 = 12.5 Hz, Q4 = 0.63
    Hs = (ω5/ω6)²·(1 + s/(Q5·ω5) + s²/ω5²) / (1 + s/(Q6·ω6) + s²/ω6²)
                                              f5 = 2.37 Hz, Q5 = 0.91, f6 = 3.35 Hz, Q6 = 0.91
    Wk = Hh·Hl·Ht·Hs                                                  dimensionless

Hh and Hl are the band limits, Ht·Hs the acceleration-velocity transition and upward step.
|Wk| at 1, 6.3 and 80 Hz is 0.482, 1.054 and 0.132.

The digital filter discretises each biquad by the bilinear transform pre-warped at that
section's characteristic frequency fp, s → (ωp / tan(ωp·T/2))·(1 − z⁻¹)/(1 + z⁻¹), so each
section is exact in magnitude and phase at fp and the trace is filtered causally from rest.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from sim import validate
from sim.errors import ParameterError

RATE_MIN_HZ = 50.0
"""Lowest sample rate: Nyquist must be at least twice the 12.5 Hz corner of Ht."""
RATE_MAX_HZ = 100_000.0
"""Highest sample rate: above it the 0.4 Hz poles crowd z = 1 and lose precision."""

_F1_HZ, _F2_HZ = 0.4, 100.0
_F3_HZ, _F4_HZ, _Q4 = 12.5, 12.5, 0.63
_F5_HZ, _Q5, _F6_HZ, _Q6 = 2.37, 0.91, 3.35, 0.91

_Poly = tuple[float, float, float]
"""Coefficients of c2·s² + c1·s + c0, highest power first, s in rad/s."""


def _sections() -> list[tuple[_Poly, _Poly, float]]:
    """(numerator, denominator, characteristic frequency in Hz) of Hh, Hl, Ht, Hs."""
    w1, w2, w3, w4, w5, w6 = (
        2.0 * math.pi * f for f in (_F1_HZ, _F2_HZ, _F3_HZ, _F4_HZ, _F5_HZ, _F6_HZ)
    )
    r2 = math.sqrt(2.0)
    g = (w5 / w6) ** 2
    return [
        ((1.0, 0.0, 0.0), (1.0, r2 * w1, w1 * w1), _F1_HZ),
        ((0.0, 0.0, w2 * w2), (1.0, r2 * w2, w2 * w2), _F2_HZ),
        ((0.0, 1.0 / w3, 1.0), (1.0 / w4**2, 1.0 / (_Q4 * w4), 1.0), _F4_HZ),
        (
            (g / w5**2, g / (_Q5 * w5), g),
            (1.0 / w6**2, 1.0 / (_Q6 * w6), 1.0),
            math.sqrt(_F5_HZ * _F6_HZ),  # geometric centre of the zero and pole pairs
        ),
    ]


def wk_response(f_hz: NDArray[np.floating] | float) -> NDArray[np.complex128]:
    """Complex analog Wk(j·2π·f), dimensionless, at frequencies ``f_hz`` [Hz], same shape."""
    f = np.asarray(f_hz, dtype=np.float64)
    if not np.all(np.isfinite(f)):
        raise ParameterError("f_hz", "must be finite frequencies in Hz")
    s = 2j * np.pi * f
    h = np.ones_like(s)
    for num, den, _ in _sections():
        h *= np.polyval(num, s) / np.polyval(den, s)
    return h


def _bilinear_biquad(num: _Poly, den: _Poly, fp_hz: float, rate_hz: float) -> list[float]:
    """One sos row [b0, b1, b2, 1, a1, a2] of num(s)/den(s), bilinear pre-warped at fp_hz.

    With k = ωp / tan(ωp·T/2) and x = z⁻¹, multiplying through by (1 + x)²:
        c2·s² + c1·s + c0 → (c2·k² + c1·k + c0) + 2·(c0 − c2·k²)·x + (c2·k² − c1·k + c0)·x².
    """
    wp = 2.0 * math.pi * fp_hz
    k = wp / math.tan(wp / (2.0 * rate_hz))

    def z_poly(c: _Poly) -> tuple[float, float, float]:
        c2, c1, c0 = c
        return (c2 * k * k + c1 * k + c0, 2.0 * (c0 - c2 * k * k), c2 * k * k - c1 * k + c0)

    b = z_poly(num)
    a = z_poly(den)
    return [b[0] / a[0], b[1] / a[0], b[2] / a[0], 1.0, a[1] / a[0], a[2] / a[0]]


@lru_cache(maxsize=64)
def _sos(rate_hz: float) -> NDArray[np.float64]:
    nyquist_hz = rate_hz / 2.0
    rows = [
        _bilinear_biquad(num, den, fp, rate_hz)
        for num, den, fp in _sections()
        if fp < nyquist_hz
    ]
    sos = np.array(rows, dtype=np.float64)
    sos.flags.writeable = False
    return sos


def wk_filter(rate_hz: float) -> NDArray[np.float64]:
    """Second-order sections (scipy ``sos``, rows [b0, b1, b2, 1, a1, a2]) of a digital Wk.

    Each analog biquad is discretised by the bilinear transform pre-warped at its own
    characteristic frequency: f1 for Hh, f2 for Hl, f4 for Ht and √(f5·f6) for Hs.

    A section whose characteristic frequency is not below Nyquist (only Hl, f2 = 100 Hz, at
    rates ≤ 200 Hz) is left out: pre-warping is undefined there, and as rate falls to 2·f2
    the pre-warped section's response below Nyquist tends to 1 anyway, so leaving it out is
    the continuous limit. The sampled signal holds nothing above Nyquist to be band-limited.

    Its accuracy against the analog Wk, per rate: docs/design/sim.md §The Wk filter.

    ``rate_hz`` in [50, 100000] Hz. The design is cached per rate; each call returns a
    fresh copy (24 numbers), so a caller cannot alter the cache.
    """
    rate = validate.number("rate_hz", rate_hz, RATE_MIN_HZ, RATE_MAX_HZ)
    return _sos(rate).copy()


def weighted(acc: NDArray[np.floating], rate_hz: float) -> NDArray[np.float64]:
    """a_w(t): ``acc`` [m/s², uniform samples at ``rate_hz``] through the digital Wk [m/s²].

    Causal, from rest (zero initial state), as a real-time weighting meter would measure.
    """
    sos = wk_filter(rate_hz)
    a = np.asarray(acc, dtype=np.float64)
    if a.ndim != 1:
        raise ParameterError("acc", f"must be a one-dimensional series, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError("acc", "must hold only finite accelerations in m/s²")
    if a.size == 0:
        return a.copy()
    out: NDArray[np.float64] = signal.sosfilt(sos, a)
    return out
