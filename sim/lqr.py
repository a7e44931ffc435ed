"""LQR state feedback on the linear design model (docs/physics.md §6; thesis §4.2, Hrovat's form).

Minimise, on ẋ = A·x + B·Fa + L·żr (sim.linear),

    J = ∫ ( z̈s² + q_rattle·zsusp² + q_tire·zt² + r_force·Fa² ) dt

z̈s = Ca·x + Da·Fa depends on Fa, so J = ∫ (xᵀQx + 2·xᵀN·Fa + R·Fa²) dt with

    Q = Caᵀ·Ca + diag(q_rattle, 0, q_tire, 0),   N = Caᵀ·Da,   R = Da² + r_force

and the control is Fa = −K·x with K = R⁻¹·(Bᵀ·P + Nᵀ), P ≥ 0 solving the continuous
algebraic Riccati equation with cross term

    Aᵀ·P + P·A − (P·B + N)·R⁻¹·(Bᵀ·P + Nᵀ) + Q = 0.

Units: q_rattle, q_tire [1/s⁴] (they weigh m² against (m/s²)²), r_force [1/kg²] (N² against
(m/s²)²); K [N/m, N·s/m, N/m, N·s/m] in the state order of sim.linear.STATE_NAMES.

scipy is imported by design_lqr when it first runs, so the weight names and LqrWeights cost
no scipy import (the command line's `modes` stays fast).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Self

import numpy as np
import numpy.typing as npt

from sim import validate
from sim.errors import ParameterError
from sim.linear import FloatArray, LinearModel

ComplexArray = npt.NDArray[np.complex128]

WEIGHT_SETS: dict[str, tuple[float, float, float]] = {
    "ride-heavy": (1e3, 1e4, 1e-4),
    "ride-moderate": (1e4, 1e5, 1e-4),
    "road-holding": (1e5, 1e6, 1e-4),
}
"""Named (q_rattle [1/s⁴], q_tire [1/s⁴], r_force [1/kg²]) sets of docs/physics.md §6 (our
choice)."""

DEFAULT_WEIGHTS = "ride-moderate"

Q_MAX = 1e9
R_MAX = 1e3
_RESIDUAL_LIMIT = 1e-8


def _check_weight(field: str, name: str, value: object) -> float:
    """q_rattle, q_tire in [0, Q_MAX]; r_force in (0, R_MAX]; all finite."""
    if name == "r_force":
        return validate.number(field, value, 0.0, R_MAX, lo_open=True)
    return validate.number(field, value, 0.0, Q_MAX)


@dataclass(frozen=True)
class LqrWeights:
    """Weights of J (docs/physics.md §6): q_rattle, q_tire [1/s⁴] in [0, 1e9]; r_force [1/kg²]
    in (0, 1e3]."""

    q_rattle: float
    q_tire: float
    r_force: float

    def __post_init__(self) -> None:
        for name in ("q_rattle", "q_tire", "r_force"):
            object.__setattr__(self, name, _check_weight(name, name, getattr(self, name)))

    @classmethod
    def named(cls, name: str) -> Self:
        """One of WEIGHT_SETS; an unknown name raises ParameterError listing the names."""
        validate.choice("weights", name, tuple(WEIGHT_SETS))
        return cls(*WEIGHT_SETS[name])

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], field: str = "") -> Self:
        """Build from {"q_rattle": …, "q_tire": …, "r_force": …}, all three required.

        Messages name ``field``.q_rattle etc., for scenario and CLI input.
        """
        validate.mapping(field, values)
        names = ("q_rattle", "q_tire", "r_force")
        validate.no_unknown_keys(field, values, set(names))
        checked = []
        for name in names:
            path = validate.join(field, name)
            if name not in values:
                raise ParameterError(path, "is required with the other LQR weights")
            checked.append(_check_weight(path, name, values[name]))
        return cls(*checked)


@dataclass(frozen=True, eq=False)
class LqrDesign:
    """K (4,) with Fa = −K·x; P (4, 4) of the Riccati equation; poles of A − B·K, sorted."""

    K: FloatArray
    P: FloatArray
    closed_loop_poles: ComplexArray


def cost_matrices(model: LinearModel, weights: LqrWeights) -> tuple[FloatArray, FloatArray, float]:
    """Q (4, 4), N (4,), R of J = ∫ (xᵀQx + 2·xᵀN·Fa + R·Fa²) dt (module doc)."""
    Q = np.outer(model.Ca, model.Ca)
    Q[0, 0] += weights.q_rattle
    Q[2, 2] += weights.q_tire
    N = model.Ca * model.Da
    R = model.Da**2 + weights.r_force
    return Q, N, R


def riccati_residual(model: LinearModel, weights: LqrWeights, P: FloatArray) -> float:
    """‖AᵀP + PA − (PB + N)R⁻¹(BᵀP + Nᵀ) + Q‖_F divided by the sum of the terms' norms.

    0 for an exact solution; about machine precision for a good numerical one.
    """
    Q, N, R = cost_matrices(model, weights)
    A = model.A
    g = P @ model.B + N
    terms = (A.T @ P, P @ A, -np.outer(g, g) / R, Q)
    scale = sum(float(np.linalg.norm(t)) for t in terms)
    residual = float(np.linalg.norm(sum(terms)))
    return residual / scale if scale > 0.0 else residual


def design_lqr(model: LinearModel, weights: LqrWeights) -> LqrDesign:
    """Solve the Riccati equation of the module doc; K = R⁻¹(BᵀP + Nᵀ), Fa = −K·x.

    Raises ParameterError ("weights") if the solver fails or its solution does not satisfy
    the equation to a relative 1e-8 (ill-conditioned weights).
    """
    import scipy.linalg  # deferred: see the module doc

    Q, N, R = cost_matrices(model, weights)
    B = model.B[:, None]
    try:
        P = scipy.linalg.solve_continuous_are(
            model.A, B, Q, np.array([[R]]), s=N[:, None], balanced=True
        )
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ParameterError(
            "weights", f"the Riccati equation has no stabilising solution for {weights}: {exc}"
        ) from exc
    P = 0.5 * (P + P.T)
    residual = riccati_residual(model, weights, P)
    if not residual < _RESIDUAL_LIMIT:
        raise ParameterError(
            "weights",
            f"the Riccati solution is inaccurate for {weights} (relative residual "
            f"{residual:.1e} > {_RESIDUAL_LIMIT:g}); bring the weights closer together",
        )
    K = (model.B @ P + N) / R
    poles = np.asarray(
        np.sort_complex(np.linalg.eigvals(model.A - np.outer(model.B, K))), dtype=np.complex128
    )
    for array in (K, P, poles):
        array.setflags(write=False)
    return LqrDesign(K=K, P=P, closed_loop_poles=poles)
