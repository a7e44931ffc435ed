"""Natural frequencies and mass-normalised mode shapes (docs/physics.md §5, eqs 4.1-4.4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.linear import design_model, mass_stiffness
from sim.modes import modes
from sim.params import Mechanics

mechanics = st.builds(
    Mechanics,
    sprung_mass_kg=st.floats(0.5, 500.0),
    unsprung_mass_kg=st.floats(0.1, 100.0),
    suspension_stiffness_N_per_m=st.floats(100.0, 1e5),
    tire_stiffness_N_per_m=st.floats(1e3, 1e6),
)


def test_default_frequencies() -> None:
    result = modes(Mechanics())
    w = result.natural_frequencies_rad_s
    assert round(float(w[0]), 3) == 12.346
    assert round(float(w[1]), 3) == 87.877
    np.testing.assert_allclose(result.natural_frequencies_hz, w / (2 * math.pi), rtol=1e-15)
    assert result.natural_frequencies_hz == pytest.approx([1.965, 13.986], abs=1e-3)


def test_the_decoupled_approximations_are_near_but_not_equal() -> None:
    """Eqs 4.7, 4.8 (kt >> ks): √(ks/ms) = 12.78, √(kt/mu) ≈ 84.9 rad/s."""
    mech = Mechanics()
    w = modes(mech).natural_frequencies_rad_s
    w1_approx = math.sqrt(mech.suspension_stiffness_N_per_m / mech.sprung_mass_kg)
    w2_approx = math.sqrt(mech.tire_stiffness_N_per_m / mech.unsprung_mass_kg)
    assert w1_approx == pytest.approx(12.78, abs=0.005)
    assert w2_approx == pytest.approx(84.9, abs=0.05)
    assert 0.3 < w1_approx - w[0] < 0.5  # the coupled body mode is lower
    assert 2.5 < w[1] - w2_approx < 3.5  # the coupled wheel hop is higher


@settings(max_examples=100, deadline=None)
@given(mech=mechanics)
def test_mass_normalised_and_diagonalising(mech: Mechanics) -> None:
    """PᵀMP = I and PᵀKP = Λ (eqs 4.3, 4.4); ω² solve det(K − ω²M) = 0 (eq 4.1)."""
    M, K = mass_stiffness(mech)
    result = modes(mech)
    P, w = result.mode_shapes, result.natural_frequencies_rad_s
    np.testing.assert_allclose(P.T @ M @ P, np.eye(2), rtol=0, atol=1e-12)
    Lam = P.T @ K @ P
    scale = float(w[1] ** 2)
    np.testing.assert_allclose(Lam, np.diag(w**2), rtol=1e-10, atol=1e-12 * scale)
    for wi in w:
        det = float(np.linalg.det(K - wi**2 * M))
        assert abs(det) <= 1e-9 * float(K[1, 1] * (K[0, 0] + wi**2 * M[0, 0]))
    # closed form of the quadratic in ω²: ms·mu·ω⁴ − (ms·(ks + kt) + mu·ks)·ω² + ks·kt = 0
    ms, mu = mech.sprung_mass_kg, mech.unsprung_mass_kg
    ks, kt = mech.suspension_stiffness_N_per_m, mech.tire_stiffness_N_per_m
    b = ms * (ks + kt) + mu * ks
    root = math.sqrt(b * b - 4.0 * ms * mu * ks * kt)
    w1_sq = 2.0 * ks * kt / (b + root)  # the small root, written to avoid cancellation
    w2_sq = (b + root) / (2.0 * ms * mu)
    np.testing.assert_allclose(w**2, [w1_sq, w2_sq], rtol=1e-10)


@settings(max_examples=50, deadline=None)
@given(mech=mechanics)
def test_sign_convention(mech: Mechanics) -> None:
    """zs entry positive; the body mode moves both masses together, wheel hop against."""
    P = modes(mech).mode_shapes
    assert P[0, 0] > 0 and P[0, 1] > 0
    assert P[1, 0] > 0 > P[1, 1]


def test_default_mode_shapes() -> None:
    P = modes(Mechanics()).mode_shapes
    # body bounce is mostly the sprung mass, wheel hop mostly the unsprung mass
    assert abs(P[1, 0] / P[0, 0]) < 0.1
    assert abs(P[0, 1] / P[1, 1]) < 0.05


def test_frequencies_are_the_undamped_state_space_eigenvalues() -> None:
    """The linear model (sim.linear) without damping oscillates at ±j·ωᵢ."""
    mech = Mechanics(linear_damping_Ns_per_m=0.0)
    eig = np.linalg.eigvals(design_model(mech).A)
    np.testing.assert_allclose(eig.real, 0.0, atol=1e-9)
    np.testing.assert_allclose(
        np.sort(np.abs(eig.imag)),
        np.repeat(modes(mech).natural_frequencies_rad_s, 2),
        rtol=1e-12,
    )
