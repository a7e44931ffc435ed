"""Spectra of recorded signals: the power spectral density, the H1 frequency-response
estimate with its coherence, and the response at one frequency from a sine fit
(docs/physics.md §19). Each is a function of sampled arrays and their rate f_s [Hz].

Welch's method (scipy.signal.welch, csd, coherence), the same for all three spectra: segments
of `segment` samples (nperseg), a Hann window w, 50 % overlap (noverlap = segment div 2),
each segment detrended ("constant": its mean removed; "linear": its least-squares line);
the segments' periodograms are averaged. One-sided:

    Pxx(f) = 2·E[|X_w(f)|²] / (f_s·Σw²)        [unit²/Hz]   (not doubled at 0 and f_s/2)
    Pxy(f) = 2·E[conj(X_w(f))·Y_w(f)] / (f_s·Σw²)

on the frequencies f_k = k·f_s/segment, k = 0 … segment div 2, Δf = f_s/segment. By
Parseval, rms = √(Σ_k Pxx(f_k)·Δf) is the rms of the detrended signal (the window-weighted
mean square of the segments, averaged): the rectangle rule, exact for the periodogram.

H1 estimate of the response y to the input x, and the coherence:

    H1(f) = Pxy(f)/Pxx(f)        [unit_y/unit_x]
    γ²(f) = |Pxy(f)|² / (Pxx(f)·Pyy(f))   in [0, 1]

H1 is unbiased by noise on y (not on x); γ² = 1 where y is a noise-free linear response of
x, lower where noise, nonlinearity or leakage (a response longer than a segment) enter.

The sine point: x and y are both fitted by a·sin ωt + b·cos ωt + c at the known frequency
f over the steady part of the arrays (the last whole periods in their second half, the
window of sim.sinefit), and

    H(f) = (A_y/A_x)·e^{j(φ_y − φ_x)}   from A·sin(ωt + φ) = a·sin ωt + b·cos ωt

with the residual of each fit (its rms relative to the fitted sine's rms) as the quality.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.signal

from sim.errors import ParameterError
from sim.sinefit import SineFit

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

MIN_SEGMENT = 256
"""Fewest samples in a Welch segment (also the fewest a spectrum needs)."""
DEFAULT_SEGMENT_S = 4.0
"""The default segment is at most this long [s] (module docstring of `default_segment`)."""
DETRENDS = ("constant", "linear")
WINDOW = "hann"


@dataclass(frozen=True, eq=False)
class Psd:
    """One-sided power spectral density `psd` [unit²/Hz] at `f_hz` [Hz]; `rms` [unit] its
    integral's root; `segment` samples a segment, `n_segments` averaged."""

    f_hz: FloatArray
    psd: FloatArray
    rms: float
    segment: int
    n_segments: int


@dataclass(frozen=True, eq=False)
class FrequencyResponseEstimate:
    """H1 = Pxy/Pxx (complex, unit_y/unit_x) and the coherence γ² [1] at `f_hz` [Hz]."""

    f_hz: FloatArray
    H: ComplexArray
    coherence: FloatArray
    segment: int
    n_segments: int


@dataclass(frozen=True)
class SinePoint:
    """The response y/x at `frequency_hz` from sine fits: `gain` = A_y/A_x [unit_y/unit_x],
    `phase_deg` = φ_y − φ_x [°] in (−180, 180]; `residual_x`, `residual_y` [1]: each fit's
    residual rms over its sine's rms; over `samples` samples (`periods` whole periods)."""

    frequency_hz: float
    gain: float
    phase_deg: float
    residual_x: float
    residual_y: float
    samples: int
    periods: int

    @property
    def H(self) -> complex:
        """gain·e^{j·phase}."""
        return complex(self.gain * np.exp(1j * math.radians(self.phase_deg)))


def default_segment(n: int, rate_hz: float) -> int:
    """The largest power of two <= min(n/8, DEFAULT_SEGMENT_S·rate_hz), at least MIN_SEGMENT.

    Eight segments (15 averaged with the overlap) trade variance against resolution; more than
    4 s a segment (0.25 Hz resolution) is not needed for a suspension's 1-20 Hz.
    """
    limit = min(n / 8.0, DEFAULT_SEGMENT_S * rate_hz)
    if limit < MIN_SEGMENT:
        return MIN_SEGMENT
    return int(2 ** math.floor(math.log2(limit)))


def check_segment(n: int, rate_hz: float, segment: int | None) -> int:
    """`segment` (or the default) checked against n samples: MIN_SEGMENT <= segment <= n.

    ParameterError "samples" for fewer than MIN_SEGMENT samples, "segment" for one out of
    range (callers that take seconds name their own field, see `segment_range_text`).
    """
    if n < MIN_SEGMENT:
        raise ParameterError("samples", f"a spectrum needs at least {MIN_SEGMENT} samples, got {n}")
    chosen = default_segment(n, rate_hz) if segment is None else int(segment)
    if not MIN_SEGMENT <= chosen <= n:
        raise ParameterError("segment", f"must be >= {MIN_SEGMENT} and <= {n} samples, got "
                             f"{chosen}")
    return chosen


def _signal(field: str, values: npt.ArrayLike) -> FloatArray:
    a = np.asarray(values, dtype=np.float64)
    if a.ndim != 1:
        raise ParameterError(field, f"must be a 1-D array, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise ParameterError(field, f"has {bad} non-finite sample(s) of {a.size}")
    return a


@dataclass(frozen=True)
class _Welch:
    """Welch's settings for n samples at rate_hz (module docstring)."""

    rate_hz: float
    segment: int
    detrend: str

    @classmethod
    def of(cls, n: int, rate_hz: float, segment: int | None, detrend: str) -> _Welch:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ParameterError("rate_hz", f"must be finite and > 0, got {rate_hz!r}")
        if detrend not in DETRENDS:
            raise ParameterError("detrend", f"must be one of {', '.join(DETRENDS)}, got "
                                 f"{detrend!r}")
        return cls(float(rate_hz), check_segment(n, rate_hz, segment), detrend)

    def welch(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        f, p = scipy.signal.welch(x, fs=self.rate_hz, window=WINDOW, nperseg=self.segment,
                                  noverlap=self.segment // 2, detrend=self.detrend)
        return np.asarray(f, dtype=np.float64), np.asarray(p, dtype=np.float64)

    def csd(self, x: FloatArray, y: FloatArray) -> ComplexArray:
        _, p = scipy.signal.csd(x, y, fs=self.rate_hz, window=WINDOW, nperseg=self.segment,
                                noverlap=self.segment // 2, detrend=self.detrend)
        return np.asarray(p, dtype=np.complex128)

    def coherence(self, x: FloatArray, y: FloatArray) -> FloatArray:
        _, c = scipy.signal.coherence(x, y, fs=self.rate_hz, window=WINDOW,
                                      nperseg=self.segment, noverlap=self.segment // 2,
                                      detrend=self.detrend)
        return np.nan_to_num(np.asarray(c, dtype=np.float64), nan=0.0)


def _segments(n: int, segment: int) -> int:
    """How many segments of `segment` samples at 50 % overlap Welch averages over n samples."""
    step = segment - segment // 2
    return (n - segment // 2) // step


def psd(x: npt.ArrayLike, rate_hz: float, segment: int | None = None,
        detrend: str = "constant") -> Psd:
    """Welch's one-sided PSD of x sampled at rate_hz (module docstring); segment in samples
    (None: `default_segment`). ParameterError for non-finite or too few samples."""
    a = _signal("x", x)
    w = _Welch.of(a.size, rate_hz, segment, detrend)
    f, p = w.welch(a)
    rms = math.sqrt(float(np.sum(p)) * w.rate_hz / w.segment)
    return Psd(f, p, rms, w.segment, _segments(a.size, w.segment))


def h1_estimate(x: npt.ArrayLike, y: npt.ArrayLike, rate_hz: float,
                segment: int | None = None, detrend: str = "constant"
                ) -> FrequencyResponseEstimate:
    """H1 = Pxy/Pxx and γ² of the response y to the input x (module docstring), both sampled
    at rate_hz, of equal length. Where Pxx = 0 (no input power) H is NaN."""
    a, b = _signal("x", x), _signal("y", y)
    if a.size != b.size:
        raise ParameterError("y", f"must have as many samples as x ({a.size}), got {b.size}")
    w = _Welch.of(a.size, rate_hz, segment, detrend)
    f, pxx = w.welch(a)
    pxy = w.csd(a, b)
    h = np.full(f.size, np.nan + 0j, dtype=np.complex128)
    powered = pxx > 0.0
    h[powered] = pxy[powered] / pxx[powered]
    return FrequencyResponseEstimate(f, h, w.coherence(a, b), w.segment,
                                     _segments(a.size, w.segment))


def sine_point(x: npt.ArrayLike, y: npt.ArrayLike, rate_hz: float,
               frequency_hz: float) -> SinePoint:
    """The response y/x at frequency_hz from sine fits over the steady part of the arrays
    (module docstring; sim.sinefit's window: the last whole periods in the second half).

    ParameterError "frequency_hz" outside (0, rate_hz/2); "samples" when there is not one
    whole period in the second half, or no fit (x has no amplitude at that frequency, or y
    has none so that its phase means nothing).
    """
    a, b = _signal("x", x), _signal("y", y)
    if a.size != b.size:
        raise ParameterError("y", f"must have as many samples as x ({a.size}), got {b.size}")
    if not 0.0 < frequency_hz < rate_hz / 2.0:
        raise ParameterError("frequency_hz", f"must be > 0 and < rate_hz/2 = {rate_hz / 2.0:g} "
                             f"Hz, got {frequency_hz:g}")
    fit = SineFit(frequency_hz, rate_hz, a.size)
    fit.add(0, a, b)
    result, residuals = fit.result(), fit.residuals()
    periods = math.floor((a.size // 2) * frequency_hz / rate_hz + 1e-9)
    if result is None or result[1] is None or residuals is None:
        raise ParameterError("samples", (
            f"no sine fit at {frequency_hz:g} Hz: {a.size} samples at {rate_hz:g} Hz give "
            f"{periods} whole period(s) in their second half, and both signals need an "
            "amplitude there"))
    ratio, lag = result[0], result[1]
    window = min(a.size // 2, round(periods * rate_hz / frequency_hz))
    return SinePoint(float(frequency_hz), ratio, 180.0 - (180.0 + lag) % 360.0,
                     residuals[0], residuals[1], int(window), periods)
