"""Sensor chain: the AD620 gain, the ADC's quantisation, noise levels, pick-up, ranges."""

from __future__ import annotations

import numpy as np
import pytest

from sim.params import Sensors
from sim.sensors import (
    adc,
    butterworth_coefficients,
    gauss_table,
    lowpass,
    measure_acceleration,
    measure_displacement,
    measure_force,
    new_rng,
    normals5,
    prime_lowpass,
    sensor_vector,
    uniform,
)

QUIET = Sensors(load_cell_noise_N=0.0, mains_pickup_N=0.0, transducer_noise_m=0.0,
                accelerometer_noise_m_per_s2=0.0)


def test_ad620_gain_and_volts_per_newton() -> None:
    s = Sensors()
    assert s.amplifier_gain == pytest.approx(1 + 49400 / 499)  # ≈ 100
    # 3 mV/V · 10 V over 1112 N (the LCCA-250 at 10 V excitation), times G (the AD620 at
    # RG = 499 Ω): ≈ 2.7 mV/N
    assert s.load_cell_V_per_N == pytest.approx(0.03 / 1112 * (1 + 49400 / 499))
    assert s.adc_lsb_V == pytest.approx(20 / 65536)


def test_adc_rounds_to_the_nearest_code_and_clips() -> None:
    v = sensor_vector(Sensors())
    lsb = 20 / 65536
    assert adc(3.4 * lsb, v) == pytest.approx(3 * lsb)
    assert adc(3.6 * lsb, v) == pytest.approx(4 * lsb)
    assert adc(50.0, v) == pytest.approx(32767 * lsb)
    assert adc(-50.0, v) == pytest.approx(-32768 * lsb)


def test_quiet_load_cell_reads_the_force_to_within_half_a_count() -> None:
    v = sensor_vector(QUIET)
    half_count_N = 0.5 * QUIET.adc_lsb_V / QUIET.load_cell_V_per_N  # ≈ 0.057 N
    for f in np.linspace(-300.0, 300.0, 101):
        assert abs(measure_force(f, 0.0, 1.0, v) - f) <= half_count_N + 1e-12


def test_generator_is_reproducible_and_normal() -> None:
    table = gauss_table()
    a, b = new_rng(7), new_rng(7)
    xs = np.array([normals5(a, table) for _ in range(8000)])
    ys = np.array([normals5(b, table) for _ in range(8000)])
    assert np.array_equal(xs, ys)
    assert abs(xs.mean()) < 0.02
    assert xs.std() == pytest.approx(1.0, rel=0.02)
    # the five values of one draw are uncorrelated with each other and with the next draw
    corr = np.corrcoef(np.column_stack([xs[:-1], xs[1:]]).T)
    assert np.max(np.abs(corr - np.eye(10))) < 0.05
    # the table is a normal distribution: unit variance, symmetric, 3.5 sigma tails
    assert np.mean(table**2) == pytest.approx(1.0)
    assert table[0] == pytest.approx(-table[-1])
    assert 3.3 < table[-1] < 3.7
    us = np.array([uniform(new_rng(s)) for s in range(2000)])
    assert us.min() > 0.0
    assert us.max() < 1.0
    assert abs(us.mean() - 0.5) < 0.03


def test_load_cell_noise_and_mains_pickup_have_their_set_levels() -> None:
    rate = 1000.0
    t = np.arange(20000) / rate
    noisy = Sensors(load_cell_noise_N=0.5, mains_pickup_N=0.0)
    v, rng, table = sensor_vector(noisy), new_rng(3), gauss_table()
    e = np.array([measure_force(10.0, ti, normals5(rng, table)[0], v) for ti in t]) - 10.0
    assert e.std() == pytest.approx(0.5, rel=0.05)
    mains = Sensors(load_cell_noise_N=0.0, mains_pickup_N=2.0, mains_frequency_hz=60.0)
    v = sensor_vector(mains)
    e = np.array([measure_force(0.0, ti, normals5(rng, table)[0], v) for ti in t])
    spectrum = np.abs(np.fft.rfft(e)) * 2 / len(e)
    freqs = np.fft.rfftfreq(len(e), 1 / rate)
    assert freqs[np.argmax(spectrum)] == pytest.approx(60.0)
    assert spectrum.max() == pytest.approx(2.0, rel=0.03)


def test_transducer_and_accelerometer_clip_at_their_ranges() -> None:
    v = sensor_vector(QUIET)
    assert measure_displacement(0.01, 1.0, v) == pytest.approx(0.01, abs=5e-6)
    assert measure_displacement(0.2, 1.0, v) == pytest.approx(0.0375, abs=5e-6)
    assert measure_displacement(-0.2, 1.0, v) == pytest.approx(-0.0375, abs=5e-6)
    assert measure_acceleration(5.0, 1.0, v) == pytest.approx(5.0, abs=2e-3)
    assert measure_acceleration(100.0, 1.0, v) == pytest.approx(19.62, abs=2e-3)
    noisy = sensor_vector(Sensors(transducer_noise_m=1e-3))
    assert measure_displacement(0.01, 2.0, noisy) == pytest.approx(0.012, abs=5e-6)


def test_butterworth_halves_power_at_the_corner_and_primes_without_transient() -> None:
    rate, fc = 1000.0, 50.0
    c = butterworth_coefficients(fc, rate)
    state = np.zeros(2)
    t = np.arange(4000) / rate
    y = np.array([lowpass(float(np.sin(2 * np.pi * fc * ti)), c, state) for ti in t])
    assert np.sqrt(np.mean(y[2000:] ** 2)) * np.sqrt(2) == pytest.approx(1 / np.sqrt(2), rel=0.01)
    state = np.zeros(2)
    prime_lowpass(c, state, 3.0)
    assert [lowpass(3.0, c, state) for _ in range(3)] == pytest.approx([3.0] * 3)
    off = butterworth_coefficients(None, rate)
    assert lowpass(1.25, off, np.zeros(2)) == 1.25
