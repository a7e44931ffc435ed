"""The linear design model: matrix entries, signs, statics and damping (docs/physics.md §1, §3)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.errors import ParameterError
from sim.linear import STATE_NAMES, LinearModel, design_model, mass_stiffness
from sim.params import Mechanics

MS, MU, KS, KT, BS = 7.088, 2.305, 1157.25, 16618.0, 25.0

mechanics = st.builds(
    Mechanics,
    sprung_mass_kg=st.floats(0.5, 500.0),
    unsprung_mass_kg=st.floats(0.1, 100.0),
    suspension_stiffness_N_per_m=st.floats(100.0, 1e5),
    tire_stiffness_N_per_m=st.floats(1e3, 1e6),
    linear_damping_Ns_per_m=st.floats(1.0, 5e3),
    linear_sprung_friction_Ns_per_m=st.floats(0.0, 100.0),
    linear_unsprung_friction_Ns_per_m=st.floats(0.0, 100.0),
    tire_damping_Ns_per_m=st.floats(0.0, 500.0),
)


def test_state_names_follow_eq_3_10() -> None:
    assert STATE_NAMES == ("zsusp", "vs", "zt", "vu")


def test_matrices_with_the_thesis_defaults() -> None:
    model = design_model(Mechanics())
    expected_A = np.array(
        [
            [0.0, -1.0, 0.0, 1.0],  # żsusp = żu − żs (docs/physics.md §1: zsusp = zu − zs)
            [KS / MS, -BS / MS, 0.0, BS / MS],
            [0.0, 0.0, 0.0, -1.0],  # żt = żr − żu
            [-KS / MU, BS / MU, KT / MU, -BS / MU],
        ]
    )
    np.testing.assert_allclose(model.A, expected_A, rtol=1e-15, atol=0.0)
    # a few entries written out as numbers: ks/ms, kt/mu, −ks/mu
    assert model.A[1, 0] == pytest.approx(163.2690, abs=1e-4)
    assert model.A[3, 2] == pytest.approx(7209.544, abs=1e-3)
    assert model.A[3, 0] == pytest.approx(-502.0607, abs=1e-4)
    # eq 3.5 sign: Fa > 0 pushes the sprung mass up, the unsprung mass down
    np.testing.assert_array_equal(model.B, [0.0, 1.0 / MS, 0.0, -1.0 / MU])
    np.testing.assert_array_equal(model.L, [0.0, 0.0, 1.0, 0.0])
    np.testing.assert_array_equal(model.Ca, model.A[1])
    assert model.Da == 1.0 / MS


def test_friction_and_tire_damping_entries() -> None:
    b1, b2, bt = 3.0, 2.0, 7.0
    mech = Mechanics(
        linear_sprung_friction_Ns_per_m=b1,
        linear_unsprung_friction_Ns_per_m=b2,
        tire_damping_Ns_per_m=bt,
    )
    model = design_model(mech)
    assert model.A[1, 1] == pytest.approx(-(BS + b1) / MS, rel=1e-15)
    assert model.A[1, 3] == pytest.approx(BS / MS, rel=1e-15)
    assert model.A[3, 1] == pytest.approx(BS / MU, rel=1e-15)
    assert model.A[3, 3] == pytest.approx(-(BS + b2 + bt) / MU, rel=1e-15)
    # tire damping: bt·(żr − żu) reaches the unsprung mass from the road velocity as well
    np.testing.assert_allclose(model.L, [0.0, 0.0, 1.0, bt / MU], rtol=1e-15)


def test_accelerations_match_the_force_balance_of_the_brief() -> None:
    """One arbitrary state, input and road velocity, against the two force equations."""
    mech = Mechanics(
        linear_sprung_friction_Ns_per_m=3.0,
        linear_unsprung_friction_Ns_per_m=2.0,
        tire_damping_Ns_per_m=7.0,
    )
    model = design_model(mech)
    zsusp, vs, zt, vu, fa, vr = 0.01, -0.2, -0.003, 0.5, 12.0, 0.8
    xdot = model.A @ [zsusp, vs, zt, vu] + model.B * fa + model.L * vr
    acc_s = (KS * zsusp + BS * (vu - vs) - 3.0 * vs + fa) / MS
    acc_u = (-KS * zsusp - BS * (vu - vs) - 2.0 * vu + KT * zt + 7.0 * (vr - vu) - fa) / MU
    np.testing.assert_allclose(xdot, [vu - vs, acc_s, vr - vu, acc_u], rtol=1e-13)
    assert model.Ca @ [zsusp, vs, zt, vu] + model.Da * fa == pytest.approx(acc_s, rel=1e-13)


@settings(max_examples=50, deadline=None)
@given(mech=mechanics, force_N=st.floats(-500.0, 500.0))
def test_a_constant_force_pushes_the_masses_apart_and_leaves_the_tire(
    mech: Mechanics, force_N: float
) -> None:
    """Steady state of A·x + B·F = 0: zsusp = −F/ks, zt = 0 (internal force), at rest."""
    model = design_model(mech)
    x = np.linalg.solve(model.A, -model.B * force_N)
    ks = mech.suspension_stiffness_N_per_m
    scale = abs(force_N) / ks + 1e-300
    assert x[0] == pytest.approx(-force_N / ks, rel=1e-9, abs=1e-12 * scale)
    assert abs(x[2]) <= 1e-9 * scale
    assert abs(x[1]) <= 1e-9 * scale and abs(x[3]) <= 1e-9 * scale


def test_the_default_model_is_damped() -> None:
    eig = np.linalg.eigvals(design_model(Mechanics()).A)
    assert np.all(eig.real < 0.0)
    # lightly damped: two oscillating pairs near the undamped 12.35 and 87.88 rad/s
    assert sorted(np.abs(eig.imag)) == pytest.approx([12.278, 12.278, 87.493, 87.493], abs=1e-3)


@settings(max_examples=50, deadline=None)
@given(mech=mechanics)
def test_any_damped_model_is_stable(mech: Mechanics) -> None:
    assert np.all(np.linalg.eigvals(design_model(mech).A).real < 0.0)


def test_mass_and_stiffness_of_eq_3_6() -> None:
    M, K = mass_stiffness(Mechanics())
    np.testing.assert_array_equal(M, [[MS, 0.0], [0.0, MU]])
    np.testing.assert_array_equal(K, [[KS, -KS], [-KS, KS + KT]])


def test_model_arrays_are_read_only_copies() -> None:
    model = design_model(Mechanics())
    with pytest.raises(ValueError, match="read-only"):
        model.A[0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        model.B[1] = 1.0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"A": np.zeros((3, 4))}, "A"),
        ({"B": np.zeros(5)}, "B"),
        ({"L": [0.0, 0.0, np.nan, 0.0]}, "L"),
        ({"Da": "heavy"}, "Da"),
    ],
)
def test_model_refuses_bad_arrays(kwargs: dict[str, object], field: str) -> None:
    good: dict[str, object] = {
        "A": np.zeros((4, 4)),
        "B": np.zeros(4),
        "L": np.zeros(4),
        "Ca": np.zeros(4),
        "Da": 1.0,
    }
    with pytest.raises(ParameterError, match=f"^{field}: ") as info:
        LinearModel(**{**good, **kwargs})  # type: ignore[arg-type]
    assert info.value.field == field
