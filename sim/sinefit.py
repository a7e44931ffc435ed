"""A sine fitted to a tracking test's reference and response, fed block by block.

Over a window of whole periods starting at sample s0 of a run at rate f_s, with
θ_j = ω·(j − s0) and ω = 2π·f/f_s [rad per sample], least squares fits

    x_j ≈ a·sin θ_j + b·cos θ_j + c        to the reference r and the response y,

and a·sin θ + b·cos θ = A·sin(θ + φ) gives amplitude_ratio = A_y/A_r [1] and
phase_lag_deg = φ_r − φ_y [°], wrapped into (−180, 180] (positive when the response lags).

The window (docs/physics.md §14): the last whole number of periods that fits in the second
half of the planned run of N samples,

    p = ⌊(N div 2)·f/f_s + 1e-9⌋,   m = min(N div 2, round(p·f_s/f)),   s0 = N − m.

A run that ends early, at n < N samples, is fitted over the whole periods from s0 it reached:
[s0, b_k) for the largest period boundary b_k = s0 + round(k·f_s/f) ≤ n (b_p = N). Samples
from N on are not fitted.

No sample is kept: the rows [sin θ, cos θ, 1, y, r] are reduced to the 5 × 5 upper-triangular
R of their QR decomposition, one block at a time (R ← R of QR([R; rows])). R holds what least
squares needs: R11·coef = R12 (its 3 × 3 and 3 × 2 blocks), and R11 has the singular values
of the design matrix, for numpy.linalg.lstsq's rank test (σ_i > eps·max(m, 3)·σ_1).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from sim.errors import ParameterError

NEGLIGIBLE = 1e-9
"""A fitted amplitude below this fraction of the window's largest |value| counts as none."""

_Array = NDArray[np.float64]
_WIDTH = 5  # sin θ, cos θ, 1, response, reference


def _r_factor(a: _Array) -> _Array:
    """R of the QR decomposition of a (min(rows, 5) × 5, upper triangular)."""
    r: _Array = scipy.linalg.qr(a, mode="r", check_finite=False)[0]
    return r[: min(a.shape[0], _WIDTH)]


class _Rows:
    """The QR-reduced rows of a stretch of the window, and what the fit checks about them."""

    def __init__(self) -> None:
        self.r: _Array = np.empty((0, _WIDTH))
        self.count = 0
        self.finite = True
        self.peak_ref = 0.0
        self.peak_resp = 0.0

    def add(self, theta: _Array, ref: _Array, resp: _Array) -> None:
        if not self.finite:
            return
        if not (np.all(np.isfinite(ref)) and np.all(np.isfinite(resp))):
            self.finite = False
            return
        block = np.column_stack((np.sin(theta), np.cos(theta), np.ones(theta.size), resp, ref))
        self.r = _r_factor(np.vstack((self.r, block)))
        self.count += theta.size
        self.peak_ref = max(self.peak_ref, float(np.max(np.abs(ref))))
        self.peak_resp = max(self.peak_resp, float(np.max(np.abs(resp))))

    def merge(self, other: _Rows) -> None:
        if not (self.finite and other.finite):
            self.finite = False
            return
        if other.count:
            self.r = _r_factor(np.vstack((self.r, other.r)))
            self.count += other.count
            self.peak_ref = max(self.peak_ref, other.peak_ref)
            self.peak_resp = max(self.peak_resp, other.peak_resp)


class SineFit:
    """The sine fit of a run of ``planned_samples`` at ``rate_hz``, fed in consecutive blocks.

    ``frequency_hz`` in (0, rate_hz/2). `add(first, ref, resp)` takes the samples first …
    first + len − 1 of both columns; `result()` gives (amplitude_ratio, phase_lag_deg) over
    the whole periods fed so far (module docstring), the lag None when the response has no
    amplitude, or None when there is no fit (no whole period, a non-finite sample in the
    window, a rank-deficient design, a reference of no amplitude).
    """

    def __init__(self, frequency_hz: float, rate_hz: float, planned_samples: int) -> None:
        if not 0.0 < frequency_hz < rate_hz / 2.0:
            raise ParameterError(
                "tracking.frequency_hz",
                f"must be > 0 and < rate_hz/2 = {rate_hz / 2.0:g} Hz, got {frequency_hz:g}",
            )
        self._samples_per_period = rate_hz / frequency_hz
        self._omega = 2.0 * math.pi * frequency_hz / rate_hz
        n = planned_samples
        half = n // 2
        self._periods = math.floor(half * frequency_hz / rate_hz + 1e-9)
        m = min(half, round(self._periods * self._samples_per_period))
        self._start = n - m
        self._end = n
        self._k = 1
        self._next = self._boundary(1)
        self._committed = _Rows()
        self._pending = _Rows()

    def _boundary(self, k: int) -> int:
        """b_k, the end of the window's k-th whole period (b_p = N); past the run beyond p."""
        if k > self._periods:
            return self._end + 1
        if k == self._periods:
            return self._end
        return self._start + round(k * self._samples_per_period)

    def add(self, first: int, ref: _Array, resp: _Array) -> None:
        """Samples first … first + len(ref) − 1 of the reference and the response."""
        lo, hi = max(first, self._start), min(first + ref.size, self._end)
        while lo < hi:
            end = min(hi, self._next)
            part = slice(lo - first, end - first)
            theta = self._omega * np.arange(lo - self._start, end - self._start, dtype=np.float64)
            self._pending.add(theta, ref[part], resp[part])
            lo = end
            if lo == self._next:
                self._committed.merge(self._pending)
                self._pending = _Rows()
                self._k += 1
                self._next = self._boundary(self._k)

    def result(self) -> tuple[float, float | None] | None:
        """(amplitude_ratio [1], phase_lag_deg [°] or None), or None (class docstring)."""
        rows = self._committed
        if rows.count == 0 or not rows.finite or rows.r.shape[0] < 3:
            return None
        r11, r12 = rows.r[:3, :3], rows.r[:3, 3:]
        sv = np.linalg.svd(r11, compute_uv=False)
        if sv[-1] <= np.finfo(np.float64).eps * max(rows.count, 3) * sv[0]:
            return None
        coef = scipy.linalg.solve_triangular(r11, r12)
        amp_y, amp_r = math.hypot(coef[0, 0], coef[1, 0]), math.hypot(coef[0, 1], coef[1, 1])
        if amp_r <= NEGLIGIBLE * rows.peak_ref:
            return None
        ratio = amp_y / amp_r
        if amp_y <= NEGLIGIBLE * rows.peak_resp:
            return ratio, None
        lag = math.degrees(math.atan2(coef[1, 1], coef[0, 1]) - math.atan2(coef[1, 0], coef[0, 0]))
        return ratio, 180.0 - (180.0 - lag) % 360.0

    def residuals(self) -> tuple[float, float] | None:
        """(reference, response): the rms of what the fitted sine leaves of each column over
        the window, relative to the fitted sine's own rms A/√2 [1] (0 for a pure sine plus
        an offset); None when `result()` is None or the response has no amplitude.

        From R alone: the response's residual sum of squares is R₃₃², the reference's
        R₃₄² + R₄₄² (its part outside the span of sin θ, cos θ, 1).
        """
        fitted = self.result()
        rows = self._committed
        if fitted is None or fitted[1] is None or rows.r.shape[0] < _WIDTH:
            return None
        r = rows.r
        coef = scipy.linalg.solve_triangular(r[:3, :3], r[:3, 3:])
        amp_y, amp_r = math.hypot(coef[0, 0], coef[1, 0]), math.hypot(coef[0, 1], coef[1, 1])
        ssr_y, ssr_r = r[3, 3] ** 2, r[3, 4] ** 2 + r[4, 4] ** 2
        scale = math.sqrt(rows.count / 2.0)  # rms of a sine of unit amplitude, times √count
        return math.sqrt(ssr_r) / (amp_r * scale), math.sqrt(ssr_y) / (amp_y * scale)
