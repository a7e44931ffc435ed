"""ISO 2631-1 Wk weighting: analog response, digital filter, time-domain weighting."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from sim.errors import ParameterError
from sim.weighting import RATE_MAX_HZ, RATE_MIN_HZ, weighted, wk_filter, wk_response

# ISO 2631-1:1997 Table 3, |Wk| at the one-third-octave centre frequencies.
ISO_WK = {
    0.5: 0.418, 1.0: 0.482, 2.0: 0.531, 4.0: 0.967, 6.3: 1.054,
    10.0: 0.988, 16.0: 0.769, 31.5: 0.405, 80.0: 0.132,
}


def sine_gain(rate_hz: float, f_hz: float) -> float:
    """Steady-state RMS ratio of weighted(sin) to sin: settle 20 s, measure 10 s."""
    t = np.arange(int(30 * rate_hz)) / rate_hz
    x = np.sin(2 * np.pi * f_hz * t)
    y = weighted(x, rate_hz)
    tail = slice(int(20 * rate_hz), None)  # 10 s: a whole number of periods at these f
    return math.sqrt(float(np.mean(y[tail] ** 2)) / float(np.mean(x[tail] ** 2)))


@pytest.mark.parametrize(("f_hz", "iso"), sorted(ISO_WK.items()))
def test_analog_magnitude_matches_iso_table(f_hz: float, iso: float) -> None:
    assert abs(wk_response(np.array([f_hz]))[0]) == pytest.approx(iso, rel=0.02)


def test_analog_is_zero_at_dc_and_keeps_shape() -> None:
    f = np.array([[0.0, 1.0], [6.3, 80.0]])
    h = wk_response(f)
    assert h.shape == (2, 2)
    assert h.dtype == np.complex128
    assert h[0, 0] == 0  # Hh has a double zero at s = 0


def test_analog_rejects_non_finite_frequency() -> None:
    with pytest.raises(ParameterError, match="f_hz"):
        wk_response(np.array([1.0, math.nan]))


@pytest.mark.parametrize(("f_hz", "iso"), [(1.0, 0.482), (6.3, 1.054), (80.0, 0.132)])
def test_digital_at_1000_hz_matches_iso_by_sine_rms(f_hz: float, iso: float) -> None:
    assert sine_gain(1000.0, f_hz) == pytest.approx(iso, rel=0.02)


@pytest.mark.parametrize("rate_hz", [500.0, 2000.0])
@pytest.mark.parametrize(("f_hz", "iso"), [(1.0, 0.482), (6.3, 1.054)])
def test_digital_at_other_rates_matches_iso_by_sine_rms(
    rate_hz: float, f_hz: float, iso: float
) -> None:
    assert sine_gain(rate_hz, f_hz) == pytest.approx(iso, rel=0.02)


def test_digital_at_2000_hz_holds_the_top_of_the_band() -> None:
    assert sine_gain(2000.0, 80.0) == pytest.approx(0.132, rel=0.02)


@pytest.mark.parametrize("rate_hz", [500.0, 1000.0, 2000.0])
def test_digital_tracks_analog_closely_up_to_16_hz(rate_hz: float) -> None:
    f = np.array([0.5, 1.0, 2.0, 4.0, 6.3, 10.0, 16.0])
    _, h = signal.sosfreqz(wk_filter(rate_hz), worN=f, fs=rate_hz)
    ha = wk_response(f)
    np.testing.assert_allclose(np.abs(h), np.abs(ha), rtol=1e-3)
    phase_error_deg = np.degrees(np.angle(h / ha))
    assert np.max(np.abs(phase_error_deg)) < 1.7 * (500.0 / rate_hz) ** 2 + 0.05


def test_section_above_nyquist_is_left_out() -> None:
    assert wk_filter(200.0).shape == (3, 6)  # f2 = 100 Hz is not below Nyquist
    assert wk_filter(201.0).shape == (4, 6)
    assert wk_filter(1000.0).shape == (4, 6)
    # Without Hl the band below Nyquist is still weighted: 1 Hz at a 100 Hz rate.
    _, h = signal.sosfreqz(wk_filter(100.0), worN=[1.0, 6.3], fs=100.0)
    np.testing.assert_allclose(np.abs(h), [0.482, 1.054], rtol=0.02)


@settings(max_examples=60, deadline=None)
@given(st.floats(RATE_MIN_HZ, RATE_MAX_HZ))
def test_digital_is_stable_and_blocks_dc_at_every_rate(rate_hz: float) -> None:
    sos = wk_filter(rate_hz)
    for row in sos:
        assert row[3] == 1.0
        assert np.all(np.abs(np.roots(row[3:])) < 1.0)
    _, h = signal.sosfreqz(sos, worN=[0.0, 1.0], fs=rate_hz)
    assert abs(h[0]) < 1e-9
    assert abs(h[1]) == pytest.approx(abs(wk_response(np.array([1.0]))[0]), rel=5e-4)


@pytest.mark.parametrize("bad", [0.0, -1000.0, 49.9, 100_001.0, math.nan, math.inf, "1000", True])
def test_rate_out_of_range_is_refused(bad: object) -> None:
    with pytest.raises(ParameterError, match=r"rate_hz.*>= 50"):
        wk_filter(bad)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="rate_hz"):
        weighted(np.zeros(10), bad)  # type: ignore[arg-type]


def test_filter_is_cached_and_the_cache_cannot_be_altered() -> None:
    a = wk_filter(1234.0)
    a[0, 0] = 99.0
    b = wk_filter(1234.0)
    assert b[0, 0] != 99.0
    np.testing.assert_array_equal(b, wk_filter(1234.0))


def test_weighted_is_linear_causal_and_blocks_a_constant() -> None:
    rate = 1000.0
    rng = np.random.default_rng(7)
    x = rng.standard_normal(4000)
    y = rng.standard_normal(4000)
    np.testing.assert_allclose(
        weighted(2.0 * x - 3.0 * y, rate), 2.0 * weighted(x, rate) - 3.0 * weighted(y, rate),
        atol=1e-12,
    )
    late = np.concatenate([np.zeros(1000), x[:3000]])
    assert np.all(weighted(late, rate)[:1000] == 0.0)  # from rest, nothing before the input
    step = weighted(np.ones(int(30 * rate)), rate)
    assert abs(step[-1]) < 1e-4 * np.max(np.abs(step))


def test_weighted_refuses_bad_input_and_keeps_empty() -> None:
    with pytest.raises(ParameterError, match="acc"):
        weighted(np.array([0.0, math.inf]), 1000.0)
    with pytest.raises(ParameterError, match="acc"):
        weighted(np.zeros((3, 3)), 1000.0)
    assert weighted(np.zeros(0), 1000.0).shape == (0,)
