"""Spectra of recorded signals (sim/spectrum.py, docs/physics.md §19) on hand-derivable cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from sim.errors import ParameterError
from sim.sinefit import SineFit
from sim.spectrum import (
    MIN_SEGMENT,
    default_segment,
    h1_estimate,
    psd,
    sine_point,
)

FS = 1000.0


def times(n: int, rate_hz: float = FS) -> np.ndarray:
    return np.arange(n) / rate_hz


@pytest.mark.parametrize(("amplitude", "f_hz", "segment"),
                         [(1.5, 7.3, None), (0.002, 1.0, 8192), (40.0, 123.4, None)])
def test_psd_of_a_sine_integrates_to_half_its_amplitude_squared(
        amplitude: float, f_hz: float, segment: int | None) -> None:
    """∫ PSD df = A²/2 (Parseval); a Hann window leaks, but keeps the power: the integral is
    the window-weighted mean square of each detrended segment, A²/2 up to a ripple from the
    non-integer number of periods a segment: < 0.5 % for segments of 8 periods or more
    (1.4 periods, e.g. 0.7 Hz in 2 s segments, is 23 % off: docs/physics.md §19)."""
    x = amplitude * np.sin(2 * np.pi * f_hz * times(80_000))
    p = psd(x, FS, segment=segment)
    assert p.rms**2 == pytest.approx(amplitude**2 / 2, rel=5e-3)
    assert p.rms == pytest.approx(float(np.std(x)), rel=5e-3)
    peak = p.f_hz[int(np.argmax(p.psd))]
    assert abs(peak - f_hz) <= FS / p.segment  # the peak is within one bin of f


def test_psd_of_white_noise_is_flat_at_two_sigma_squared_over_fs() -> None:
    """One-sided PSD of white noise of variance σ²: 2σ²/f_s at every f but 0 and f_s/2.
    The mean over ~1000 bins of ~190 averaged segments has a spread of ~0.3 %; each band's
    mean (200 bins) ~0.7 %."""
    sigma = 0.3
    x = np.random.default_rng(7).normal(0.0, sigma, 200_000)
    p = psd(x, FS)
    inner = p.psd[1:-1]
    flat = 2 * sigma**2 / FS
    assert float(np.mean(inner)) == pytest.approx(flat, rel=0.02)
    for band in np.array_split(inner, 5):  # flat: every fifth of the band at the same level
        assert float(np.mean(band)) == pytest.approx(flat, rel=0.04)
    assert p.rms == pytest.approx(sigma, rel=0.01)


def test_h1_of_a_first_order_low_pass_matches_its_freqz_where_coherent() -> None:
    """y = lfilter(b, a, x) of white x: H1 = the filter's frequency response. The error at a
    bin comes from Welch's variance ~ √((1 − γ²)/(2·K·γ²)) with K ≈ 390 segments (≈ 0 here:
    the filter is exact) and the leakage of the filter's impulse response (time constant
    ~8 ms, against 1 s segments): below 2 % where γ² > 0.9."""
    x = np.random.default_rng(3).normal(0.0, 1.0, 200_000)
    b, a = scipy.signal.butter(1, 20.0, fs=FS)
    y = scipy.signal.lfilter(b, a, x)
    est = h1_estimate(x, y, FS, segment=1024)
    _, expected = scipy.signal.freqz(b, a, worN=est.f_hz, fs=FS)
    coherent = est.coherence > 0.9
    assert coherent.sum() > 0.9 * est.f_hz.size
    np.testing.assert_allclose(np.abs(est.H[coherent]), np.abs(expected[coherent]), rtol=0.02)
    np.testing.assert_allclose(np.angle(est.H[coherent] / expected[coherent]), 0.0,
                               atol=0.02)
    assert est.n_segments == (x.size - 512) // 512


def test_h1_with_output_noise_keeps_its_gain_and_loses_coherence() -> None:
    """Noise on y alone: H1 stays unbiased, γ² = S_yy,signal/(S_yy,signal + S_nn) drops."""
    rng = np.random.default_rng(11)
    x = rng.normal(0.0, 1.0, 100_000)
    y = 2.0 * x + rng.normal(0.0, 2.0, x.size)  # |H| = 2, signal power 4 = noise power 4
    est = h1_estimate(x, y, FS, segment=512)
    assert float(np.median(np.abs(est.H))) == pytest.approx(2.0, rel=0.03)
    assert float(np.median(est.coherence)) == pytest.approx(0.5, abs=0.05)


@pytest.mark.parametrize(("gain", "phase_deg", "f_hz"),
                         [(2.5, 40.0, 3.0), (0.01, -170.0, 14.7), (7.0, 179.0, 0.5),
                          (1.0, 0.0, 123.0)])
def test_sine_point_recovers_gain_and_phase_of_a_noise_free_sine(gain: float, phase_deg: float,
                                                                 f_hz: float) -> None:
    t = times(12_000)
    x = 0.002 * np.sin(2 * np.pi * f_hz * t + 0.3) + 0.001  # an offset is fitted away
    y = gain * 0.002 * np.sin(2 * np.pi * f_hz * t + 0.3 + math.radians(phase_deg)) - 5.0
    point = sine_point(x, y, FS, f_hz)
    assert point.gain == pytest.approx(gain, rel=1e-9)
    assert point.phase_deg == pytest.approx(phase_deg, abs=1e-9)
    assert point.residual_x < 1e-9 and point.residual_y < 1e-9
    assert point.periods == math.floor(6000 * f_hz / FS + 1e-9)
    expected = gain * complex(math.cos(math.radians(phase_deg)), math.sin(math.radians(phase_deg)))
    assert abs(point.H - expected) <= 1e-9 * gain


def test_sine_point_residual_measures_what_the_sine_leaves() -> None:
    """y = sine of rms 1/√2 plus a 3rd harmonic of amplitude 0.1 (rms 0.1/√2, orthogonal
    over whole periods): the response's relative residual is 0.1."""
    t = times(10_000)
    x = np.sin(2 * np.pi * 5.0 * t)
    y = np.sin(2 * np.pi * 5.0 * t) + 0.1 * np.sin(2 * np.pi * 15.0 * t)
    point = sine_point(x, y, FS, 5.0)
    assert point.residual_y == pytest.approx(0.1, rel=1e-6)
    assert point.residual_x < 1e-9
    assert point.gain == pytest.approx(1.0, rel=1e-9)


def test_sine_fit_residuals_are_none_without_a_fit() -> None:
    fit = SineFit(5.0, FS, 10_000)
    assert fit.residuals() is None  # nothing fed yet
    fit.add(0, np.sin(2 * np.pi * 5.0 * times(10_000)), np.zeros(10_000))
    assert fit.residuals() is None  # the response has no amplitude


def test_default_segment_is_a_power_of_two_within_bounds() -> None:
    assert default_segment(100_000, 1000.0) == 2048  # 4 s × 1000 Hz caps it (4096 > 4000)
    assert default_segment(200_000, 4000.0) == 8192  # 16000 caps it (16384 > 16000)
    assert default_segment(10_000, 1000.0) == 1024  # n/8 = 1250
    assert default_segment(1000, 1000.0) == MIN_SEGMENT  # n/8 = 125 → at least 256
    assert default_segment(10**6, 100.0) == 256  # 4 s × 100 Hz = 400


def test_bad_inputs_name_their_field() -> None:
    x = np.zeros(1000)
    with pytest.raises(ParameterError, match="samples: a spectrum needs at least 256"):
        psd(np.zeros(100), FS)
    with pytest.raises(ParameterError, match=r"segment: must be >= 256 and <= 1000"):
        psd(x, FS, segment=2000)
    with pytest.raises(ParameterError, match="detrend: must be one of constant, linear"):
        psd(x, FS, detrend="quadratic")
    with pytest.raises(ParameterError, match="x: has 1 non-finite"):
        psd(np.r_[x, np.nan], FS)
    with pytest.raises(ParameterError, match="y: must have as many samples as x"):
        h1_estimate(x, np.zeros(999), FS)
    with pytest.raises(ParameterError, match=r"frequency_hz: must be > 0 and < rate_hz/2"):
        sine_point(x, x, FS, 600.0)
    with pytest.raises(ParameterError, match=r"samples: no sine fit at 0\.1 Hz"):
        sine_point(np.sin(np.arange(1000.0)), x, FS, 0.1)  # no whole period in 0.5 s


def test_linear_detrend_removes_a_ramp() -> None:
    t = times(20_000)
    x = 3.0 * t + 0.5 * np.sin(2 * np.pi * 10.0 * t)
    assert psd(x, FS, detrend="linear").rms == pytest.approx(0.5 / math.sqrt(2), rel=0.01)
    assert psd(x, FS, detrend="constant").rms > 0.8  # the ramp inside each segment stays
