"""LQR design (docs/physics.md §6): stability, the Riccati residual, optimality, limits,
validation."""

from __future__ import annotations

import itertools

import numpy as np
import numpy.typing as npt
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.errors import ParameterError
from sim.linear import LinearModel, design_model
from sim.lqr import WEIGHT_SETS, LqrWeights, cost_matrices, design_lqr, riccati_residual
from sim.params import Mechanics

MODEL = design_model(Mechanics())


def noise_cost(model: LinearModel, weights: LqrWeights, K: npt.NDArray[np.float64]) -> float:
    """E[z̈s² + q_rattle·zsusp² + q_tire·zt² + r_force·Fa²] for Fa = −K·x, road velocity white.

    Written from J's integrand directly, not from sim.lqr's Q, N, R:
    (A − BK)X + X(A − BK)ᵀ + L·Lᵀ = 0 and cost = trace(W·X), with
    W = (Ca − Da·K)ᵀ(Ca − Da·K) + diag(q_rattle, 0, q_tire, 0) + r_force·KᵀK.
    """
    Acl = model.A - np.outer(model.B, K)
    assert np.all(np.linalg.eigvals(Acl).real < 0)  # a test helper's precondition
    X = scipy.linalg.solve_continuous_lyapunov(Acl, -np.outer(model.L, model.L))
    c = model.Ca - model.Da * K
    W = np.outer(c, c) + np.diag([weights.q_rattle, 0.0, weights.q_tire, 0.0])
    W += weights.r_force * np.outer(K, K)
    return float(np.trace(W @ X))


@pytest.mark.parametrize("name", sorted(WEIGHT_SETS))
def test_named_sets_are_stable_and_solve_the_riccati_equation(name: str) -> None:
    weights = LqrWeights.named(name)
    design = design_lqr(MODEL, weights)
    assert np.all(design.closed_loop_poles.real < 0.0)
    assert riccati_residual(MODEL, weights, design.P) < 1e-9
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(MODEL.A - np.outer(MODEL.B, design.K))),
        design.closed_loop_poles,
        rtol=1e-9,
    )
    np.testing.assert_allclose(design.P, design.P.T, rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(design.P) > 0.0)


def test_weights_as_specified() -> None:
    assert WEIGHT_SETS == {
        "ride-heavy": (1e3, 1e4, 1e-4),
        "ride-moderate": (1e4, 1e5, 1e-4),
        "road-holding": (1e5, 1e6, 1e-4),
    }
    assert LqrWeights.named("road-holding") == LqrWeights(1e5, 1e6, 1e-4)


def test_residual_detects_a_wrong_P() -> None:
    weights = LqrWeights.named("ride-moderate")
    P = design_lqr(MODEL, weights).P
    assert riccati_residual(MODEL, weights, P * 1.01) > 1e-3
    assert riccati_residual(MODEL, weights, np.zeros((4, 4))) > 0.5


def test_cost_matrices_expand_the_acceleration_term() -> None:
    """xᵀQx + 2xᵀN·u + R·u² equals J's integrand at an arbitrary x, u."""
    weights = LqrWeights(3.0, 5.0, 0.7)
    Q, N, R = cost_matrices(MODEL, weights)
    x, u = np.array([0.01, -0.3, 0.002, 0.4]), -17.0
    acc_s = MODEL.Ca @ x + MODEL.Da * u
    integrand = acc_s**2 + 3.0 * x[0] ** 2 + 5.0 * x[2] ** 2 + 0.7 * u**2
    assert x @ Q @ x + 2.0 * (x @ N) * u + R * u**2 == pytest.approx(integrand, rel=1e-12)


@pytest.mark.parametrize("name", sorted(WEIGHT_SETS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gain_is_optimal(name: str, seed: int) -> None:
    """Any small change of K raises the white-noise cost; the first-order change vanishes."""
    weights = LqrWeights.named(name)
    K = design_lqr(MODEL, weights).K
    direction = np.random.default_rng(seed).standard_normal(4) * (np.abs(K) + 1.0)
    j0 = noise_cost(MODEL, weights, K)
    for eps in (1e-2, 1e-3):
        up = noise_cost(MODEL, weights, K + eps * direction)
        down = noise_cost(MODEL, weights, K - eps * direction)
        assert up > j0 and down > j0
        # gradient ≈ 0: the odd part is much smaller than the even (curvature) part
        assert abs(up - down) < 0.05 * (up + down - 2.0 * j0)


def test_a_passive_or_wrong_gain_costs_more() -> None:
    weights = LqrWeights.named("ride-moderate")
    K = design_lqr(MODEL, weights).K
    j0 = noise_cost(MODEL, weights, K)
    assert noise_cost(MODEL, weights, np.zeros(4)) > 1.05 * j0
    assert noise_cost(MODEL, weights, 0.8 * K) > j0


def test_expensive_force_tends_to_passive() -> None:
    """R·K → BᵀP0 + Nᵀ as r_force → ∞, with P0 of the Lyapunov equation AᵀP0 + P0A + Q = 0."""
    norms = []
    for r in (1e-4, 1e-2, 1.0, 1e3):
        weights = LqrWeights(1e4, 1e5, r)
        norms.append(float(np.linalg.norm(design_lqr(MODEL, weights).K)))
    assert all(a > b for a, b in itertools.pairwise(norms))
    weights = LqrWeights(1e4, 1e5, 1e3)
    Q, N, R = cost_matrices(MODEL, weights)
    P0 = scipy.linalg.solve_continuous_lyapunov(MODEL.A.T, -Q)
    K_limit = (MODEL.B @ P0 + N) / R
    design = design_lqr(MODEL, weights)
    np.testing.assert_allclose(design.K, K_limit, rtol=1e-3, atol=1e-3 * np.abs(K_limit).max())
    passive = np.sort_complex(np.linalg.eigvals(MODEL.A))
    np.testing.assert_allclose(design.closed_loop_poles, passive, rtol=1e-4)


@settings(max_examples=40, deadline=None)
@given(
    q_rattle=st.floats(0.0, 9.0).map(lambda e: 10.0**e - 1.0),
    q_tire=st.floats(0.0, 9.0).map(lambda e: 10.0**e - 1.0),
    r_force=st.floats(-9.0, 3.0).map(lambda e: 10.0**e),
)
def test_every_accepted_weight_set_gives_a_stable_accurate_design(
    q_rattle: float, q_tire: float, r_force: float
) -> None:
    weights = LqrWeights(q_rattle, q_tire, r_force)
    design = design_lqr(MODEL, weights)
    assert np.all(design.closed_loop_poles.real < 0.0)
    assert riccati_residual(MODEL, weights, design.P) < 1e-9


@pytest.mark.parametrize(
    ("args", "field", "accepted"),
    [
        ((-1.0, 1.0, 1.0), "q_rattle", ">= 0 and <= 1e+09"),
        ((1.0, 2e9, 1.0), "q_tire", ">= 0 and <= 1e+09"),
        ((1.0, 1.0, 0.0), "r_force", "> 0 and <= 1000"),
        ((1.0, 1.0, float("inf")), "r_force", "> 0 and <= 1000"),
        ((float("nan"), 1.0, 1.0), "q_rattle", ">= 0 and <= 1e+09"),
        (("abc", 1.0, 1.0), "q_rattle", ">= 0 and <= 1e+09"),
    ],
)
def test_weights_are_validated(args: tuple[object, ...], field: str, accepted: str) -> None:
    with pytest.raises(ParameterError, match=f"^{field}: ") as info:
        LqrWeights(*args)  # type: ignore[arg-type]
    assert info.value.field == field
    assert accepted in str(info.value)


def test_unknown_name_lists_the_names() -> None:
    with pytest.raises(ParameterError, match=r"^weights: ") as info:
        LqrWeights.named("comfy")
    for name in WEIGHT_SETS:
        assert name in str(info.value)


def test_from_mapping() -> None:
    weights = LqrWeights.from_mapping({"q_rattle": 1, "q_tire": 2.0, "r_force": 0.5})
    assert weights == LqrWeights(1.0, 2.0, 0.5)
    with pytest.raises(ParameterError, match=r"^controller\.r_force: is required"):
        LqrWeights.from_mapping({"q_rattle": 1, "q_tire": 2}, field="controller")
    with pytest.raises(ParameterError, match=r"^controller\.q_tire: must be a number"):
        LqrWeights.from_mapping({"q_rattle": 1, "q_tire": "x", "r_force": 1}, field="controller")
    with pytest.raises(ParameterError, match=r"^q_comfort: is not a known field"):
        LqrWeights.from_mapping({"q_rattle": 1, "q_tire": 2, "r_force": 1, "q_comfort": 1})
