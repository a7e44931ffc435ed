"""Frequency responses to road velocity (docs/physics.md §7, eqs 3.19-3.21)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.bode import frequency_response, log_frequencies
from sim.errors import ParameterError
from sim.linear import design_model
from sim.lqr import LqrWeights, design_lqr
from sim.modes import modes
from sim.params import Mechanics

MECH = Mechanics()
MODEL = design_model(MECH)
K_LQR = design_lqr(MODEL, LqrWeights.named("ride-moderate")).K


def direct_solve(
    mech: Mechanics, K: npt.NDArray[np.float64], f_hz: float
) -> tuple[complex, complex, complex]:
    """H_A, H_RS, H_TD from the second-order equations of motion at one frequency.

    Written here independently of sim.linear, for a unit road velocity żr = 1, zr = 1/(jω):
      −ω²·ms·Zs = ks·(Zu − Zs) + jω·bs·(Zu − Zs) − jω·b1·Zs + Fa
      −ω²·mu·Zu = −ks·(Zu − Zs) − jω·bs·(Zu − Zs) − jω·b2·Zu + kt·(Zr − Zu)
                  + bt·(1 − jω·Zu) − Fa
      Fa = −(K0·(Zu − Zs) + K1·jω·Zs + K2·(Zr − Zu) + K3·jω·Zu)
    """
    w = 2 * math.pi * f_hz
    jw = 1j * w
    ms, mu = mech.sprung_mass_kg, mech.unsprung_mass_kg
    ks, kt = mech.suspension_stiffness_N_per_m, mech.tire_stiffness_N_per_m
    bs, bt = mech.linear_damping_Ns_per_m, mech.tire_damping_Ns_per_m
    b1, b2 = mech.linear_sprung_friction_Ns_per_m, mech.linear_unsprung_friction_Ns_per_m
    Zr = 1 / jw
    k0, k1, k2, k3 = (float(k) for k in K)
    # Fa = fs·Zs + fu·Zu + fr, with
    fs, fu, fr = k0 - k1 * jw, -k0 + k2 - k3 * jw, -k2 * Zr
    c = ks + jw * bs
    M = np.array(
        [
            [-(w**2) * ms + c + jw * b1 - fs, -c - fu],
            [-c + fs, -(w**2) * mu + c + jw * b2 + kt + jw * bt + fu],
        ]
    )
    rhs = np.array([fr, kt * Zr + bt - fr])
    Zs, Zu = np.linalg.solve(M, rhs)
    return complex(-(w**2) * Zs), complex(Zs - Zu), complex(Zu - Zr)


@pytest.mark.parametrize("f_hz", [0.3, 1.97, 6.0, 14.0, 60.0])
@pytest.mark.parametrize("active", [False, True])
def test_against_the_second_order_equations(f_hz: float, active: bool) -> None:
    mech = Mechanics(
        linear_sprung_friction_Ns_per_m=3.0,
        linear_unsprung_friction_Ns_per_m=2.0,
        tire_damping_Ns_per_m=7.0,
    )
    model = design_model(mech)
    K = design_lqr(model, LqrWeights.named("ride-heavy")).K
    r = frequency_response(model, K, [f_hz])
    got = (
        (r.active_H_A, r.active_H_RS, r.active_H_TD)
        if active
        else (r.passive_H_A, r.passive_H_RS, r.passive_H_TD)
    )
    expected = direct_solve(mech, K if active else np.zeros(4), f_hz)
    for h, e in zip(got, expected, strict=True):
        assert h[0] == pytest.approx(e, rel=1e-10)


def test_passive_low_frequency_limits() -> None:
    """Road velocity input: H·jω is the displacement response; as ω → 0 the rig follows the
    road (z̈s → z̈r), the spring carries ms·z̈r (zs − zu = −ms·z̈r/ks) and the tire
    (ms + mu)·z̈r (zu − zr = −(ms + mu)·z̈r/kt); z̈r = jω·żr.
    """
    f = np.array([1e-6, 1e-5])  # the next-order terms are O(ω·bs/ks) ≈ 1e-5 here
    jw = 2j * math.pi * f
    r = frequency_response(MODEL, K_LQR, f)
    ms, mu = MECH.sprung_mass_kg, MECH.unsprung_mass_kg
    ks, kt = MECH.suspension_stiffness_N_per_m, MECH.tire_stiffness_N_per_m
    np.testing.assert_allclose(r.passive_H_A / jw, 1.0, rtol=1e-5)
    np.testing.assert_allclose(r.passive_H_RS / jw, -ms / ks, rtol=1e-5)
    np.testing.assert_allclose(r.passive_H_TD / jw, -(ms + mu) / kt, rtol=1e-5)


def test_zero_frequency_passive_and_active() -> None:
    """At ω = 0 (constant road velocity V) both masses move at V; passive: no deflection.
    Active: Fa = −K·x holds the spring at ks·zsusp = K0·zsusp + (K1 + K3)·V, zt = 0.
    """
    r = frequency_response(MODEL, K_LQR, [0.0])
    assert abs(r.passive_H_A[0]) < 1e-12 and abs(r.active_H_A[0]) < 1e-12
    assert abs(r.passive_H_RS[0]) < 1e-15 and abs(r.passive_H_TD[0]) < 1e-15
    k0, k1, _, k3 = K_LQR
    ks = MECH.suspension_stiffness_N_per_m
    assert r.active_H_RS[0] == pytest.approx(-(k1 + k3) / (ks - k0), rel=1e-10)
    assert abs(r.active_H_TD[0]) < 1e-12


def local_maxima(f: npt.NDArray[np.float64], h: npt.NDArray[np.complex128]) -> list[float]:
    a = np.abs(h)
    i = np.flatnonzero((a[1:-1] > a[:-2]) & (a[1:-1] > a[2:])) + 1
    return [float(x) for x in f[i]]


def test_passive_acceleration_peaks_at_the_natural_frequencies() -> None:
    f = log_frequencies(0.1, 100.0, 20000)
    r = frequency_response(MODEL, K_LQR, f)
    peaks = local_maxima(f, r.passive_H_A)
    assert len(peaks) == 2
    natural = modes(MECH).natural_frequencies_hz  # 1.965 and 13.986 Hz
    assert peaks[0] == pytest.approx(float(natural[0]), rel=0.01)
    assert peaks[1] == pytest.approx(float(natural[1]), rel=0.01)


def test_lqr_reduces_the_body_resonance() -> None:
    f = log_frequencies(1.0, 3.0, 201)
    r = frequency_response(MODEL, K_LQR, f)
    assert np.abs(r.active_H_A).max() < 0.5 * np.abs(r.passive_H_A).max()


def test_zero_gain_gives_the_passive_response() -> None:
    f = log_frequencies(0.1, 100.0, 50)
    r = frequency_response(MODEL, np.zeros(4), f)
    np.testing.assert_array_equal(r.active_H_A, r.passive_H_A)
    np.testing.assert_array_equal(r.active_H_TD, r.passive_H_TD)


def test_log_frequencies() -> None:
    f = log_frequencies(0.1, 100.0, 4)
    np.testing.assert_allclose(f, [0.1, 1.0, 10.0, 100.0], rtol=1e-14)
    assert log_frequencies(1.0, 2.0, 2.0).size == 2  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((0.0, 100.0, 10), "f_min_hz: must be > 0 and < 10000, got 0"),
        ((10.0, 10.0, 10), "f_max_hz: must be > 10 and <= 10000, got 10"),
        ((1.0, 2e4, 10), "f_max_hz: must be > 1 and <= 10000, got 20000"),
        ((0.1, 100.0, 0), "points: must be an integer from 2 to 100000, got 0"),
        ((0.1, 100.0, 100001), "points: must be an integer from 2 to 100000, got 100001"),
        ((0.1, 100.0, 2.5), "points: must be an integer from 2 to 100000, got 2.5"),
        ((float("nan"), 100.0, 10), "f_min_hz: must be finite"),
    ],
)
def test_log_frequencies_validation(args: tuple[float, float, int], message: str) -> None:
    with pytest.raises(ParameterError) as info:
        log_frequencies(*args)
    assert str(info.value).startswith(message)


@pytest.mark.parametrize(
    ("K", "freq", "field"),
    [
        (np.zeros(3), [1.0], "K"),
        ([0.0, np.inf, 0.0, 0.0], [1.0], "K"),
        (np.zeros(4), [-1.0], "freq_hz"),
        (np.zeros(4), [[1.0]], "freq_hz"),
        (np.zeros(4), [], "freq_hz"),
    ],
)
def test_frequency_response_validation(K: object, freq: object, field: str) -> None:
    with pytest.raises(ParameterError) as info:
        frequency_response(MODEL, K, freq)  # type: ignore[arg-type]
    assert info.value.field == field


@settings(max_examples=30, deadline=None)
@given(
    K=st.tuples(st.floats(-500, 1000), st.floats(0, 300), st.floats(-300, 300), st.floats(-50, 50)),
    f_hz=st.floats(0.05, 200.0),
)
def test_any_gain_matches_the_second_order_equations(
    K: tuple[float, float, float, float], f_hz: float
) -> None:
    gain = np.array(K)
    r = frequency_response(MODEL, gain, [f_hz])
    expected = direct_solve(MECH, gain, f_hz)
    for h, e in zip((r.active_H_A, r.active_H_RS, r.active_H_TD), expected, strict=True):
        assert h[0] == pytest.approx(e, rel=1e-8, abs=1e-15)
