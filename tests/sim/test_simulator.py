"""The stepping simulator against hand results and a tight-tolerance reference solution."""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from sim.errors import DivergenceError, ParameterError
from sim.linear import design_model
from sim.params import Limits, Mechanics, RigConfig
from sim.pid import PidGains
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import COLUMNS, Simulator, simulate

BUMP = {"kind": "bump", "height_m": 0.02, "length_m": 0.30, "speed_mps": 20.0, "start_s": 0.5}
SINE_15 = {"kind": "sine", "amplitude_m": 0.002, "frequency_hz": 15.0}
SINE_05 = {"kind": "sine", "amplitude_m": 0.010, "frequency_hz": 0.5}
FLAT = {"kind": "sine", "amplitude_m": 0.0, "frequency_hz": 1.0}


def scenario(road: dict[str, Any], duration_s: float, **extra: Any) -> Any:
    return scenario_from_mapping({"road": road, "duration_s": duration_s, **extra})


# -- an independent statement of docs/physics.md §3 for the reference solution -----------

def rig_rhs(m: Mechanics, road_velocity: Any, force: float = 0.0) -> Any:
    ms, mu, ks, kt = m.sprung_mass_kg, m.unsprung_mass_kg, m.suspension_stiffness_N_per_m, \
        m.tire_stiffness_N_per_m
    g = m.gravity_m_per_s2
    zsusp0, zt0 = ms * g / ks, (ms + mu) * g / kt

    def sigmoid(a: float, v: float) -> float:
        return 2.0 / (1.0 + math.exp(-a * v)) - 1.0 if abs(a * v) < 700 else math.copysign(1, v)

    def f(t: float, x: np.ndarray) -> list[float]:
        zsusp, vs, zt, vu = x
        v = vu - vs
        fd = 10.5 * sigmoid(100.0, v) + 25.0 * v
        ff2 = 8.0 * sigmoid(10.0, vs) + 1.25 * vs * vs * np.sign(vs)
        ff1 = 5.0 * sigmoid(10.0, vu) + 1.25 * vu * vu * np.sign(vu)
        ft = kt * (zt + zt0)
        acc_s = (ks * (zsusp + zsusp0) + fd - ff2 + force - ms * g) / ms
        acc_u = (-ks * (zsusp + zsusp0) - fd - ff1 + ft - force - mu * g) / mu
        return [vu - vs, acc_s, road_velocity(t) - vu, acc_u]

    return f


def reference(sc: Any, edges: list[float], K: np.ndarray | None = None) -> np.ndarray:
    """State rows [zsusp, vs, zt, vu] at every tick by DOP853 (rtol 1e-10), split at edges,
    or tick by tick with the zero-order-held force −K·x when K is given."""
    m = Mechanics()
    t = np.arange(sc.ticks) * sc.period_s

    def vr(tt: float) -> float:
        return float(sc.road.evaluate(np.array([tt]))[1][0])

    x = np.zeros(4)
    rows = np.zeros((len(t), 4))
    if K is None:
        points = [0.0, *[e for e in edges if 0 < e < t[-1]], t[-1] + sc.period_s]
        for a, b in itertools.pairwise(points):
            sol = solve_ivp(rig_rhs(m, vr), (a, b), x, method="DOP853", rtol=1e-10,
                            atol=1e-12, dense_output=True)
            inside = (t >= a) & (t < b)
            rows[inside] = sol.sol(t[inside]).T
            x = sol.y[:, -1]
        return rows
    for i, ti in enumerate(t):
        rows[i] = x
        force = -float(K @ x)
        sol = solve_ivp(rig_rhs(m, vr, force), (ti, ti + sc.period_s), x, method="DOP853",
                        rtol=1e-10, atol=1e-12)
        x = sol.y[:, -1]
    return rows


CASES = [
    ("bump", BUMP, 1.5, [0.5, 0.515]),
    ("sine 15 Hz", SINE_15, 1.0, []),
    ("sine 0.5 Hz", SINE_05, 2.0, []),
]


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["passive", "lqr"])
@pytest.mark.parametrize(("label", "road", "duration", "edges"), CASES)
def test_fixed_step_run_is_within_half_a_percent_of_peak_of_dop853(
    label: str, road: dict, duration: float, edges: list[float], controller: str
) -> None:
    ctrl = {"kind": "lqr", "weights": "ride-moderate"} if controller == "lqr" else {
        "kind": "passive"}
    sc = scenario(road, duration, controller=ctrl)
    sim = Simulator(sc)
    trace = sim.run()
    K = sim.gain if controller == "lqr" else None
    ref = reference(sc, edges, K)
    m = Mechanics()
    t = trace.column("t")
    acc = np.array([
        rig_rhs(m, lambda tt: float(sc.road.evaluate(np.array([tt]))[1][0]),
                0.0 if K is None else -float(K @ x))(ti, x)[1]
        for ti, x in zip(t, ref, strict=True)
    ])
    ref = np.column_stack([ref, acc])
    names = ("zsusp", "vs", "zt", "vu", "acc_s")
    ours = np.column_stack([trace.column(c) for c in names])
    for i, name in enumerate(names):
        peak = np.max(np.abs(ref[:, i]))
        err = np.max(np.abs(ours[:, i] - ref[:, i]))
        assert err <= 0.005 * peak, f"{label} {controller} {name}: {err / peak:.2%} of peak"


def test_step_and_run_give_the_same_numbers_to_the_last_bit() -> None:
    sc = scenario_from_mapping(preset("bump-lqr-actuator"))
    whole = Simulator(sc).run().data
    live = Simulator(sc)
    rows = []
    while not live.done:
        rows.append(live.step())
    np.testing.assert_array_equal(np.array(rows), whole)
    assert whole.shape == (sc.ticks, len(COLUMNS))


def test_rest_on_a_flat_road_stays_at_rest() -> None:
    trace, metrics = simulate(scenario(FLAT, 1.0))
    for name in ("zs", "zu", "vs", "vu", "zsusp", "zt", "acc_s", "acc_u", "f_tire"):
        assert np.all(trace.column(name) == 0.0), name
    assert metrics["rms_acc_s"] == 0.0


def energy(trace: Any, m: Mechanics) -> np.ndarray:
    """E = ½ms·żs² + ½mu·żu² + ½ks·zsusp² + ½kt·zt² (gravity cancels in deviations)."""
    return 0.5 * (m.sprung_mass_kg * trace.column("vs") ** 2
                  + m.unsprung_mass_kg * trace.column("vu") ** 2
                  + m.suspension_stiffness_N_per_m * trace.column("zsusp") ** 2
                  + m.tire_stiffness_N_per_m * trace.column("zt") ** 2)


def energy_gain_bound(plant: str, m: Mechanics, h: float, steps: int) -> float:
    """The largest relative energy gain RK4 can make in `steps` steps of h on a passive rig.

    In energy coordinates y = W·x, W = diag(√ks, √ms, √kt, √mu), E = ½|y|² and the linear
    rig is ẏ = S·y with S = W·A·W⁻¹. The exact step y* = e^(hS)·y0 has |y*| ≤ |y0| (the rig
    is passive); RK4's step is P(hS)·y0 with P(z) = 1 + z + z²/2 + z³/6 + z⁴/24, the Taylor
    polynomial of e^z, so its error is the series' tail:

        |P(hS)·y0 − y*| ≤ τ·|y0|,   τ = e^(hρ) − P(hρ) ≈ (hρ)⁵/120,   ρ = ‖S‖₂,

    hence |y1| ≤ (1 + τ)·|y0| and E1 ≤ (1 + τ)²·E0: a gain of at most 2τ + τ² per step,
    (1 + τ)^(2·steps) − 1 over `steps` steps. ρ is the norm, not the spectral radius: S is
    not normal (damping); at the default rig ρ = 93.9 s⁻¹ (largest |eigenvalue| 87.7 s⁻¹),
    so at h = 1 ms τ = 6.2e-8.

    The nonlinear rig's friction sigmoids are steepest at zero velocity, where its Jacobian
    is A with bs = Cd·ad/2 + cd, b1 = C2·a2/2, b2 = C1·a1/2 (ρ = 343.9 s⁻¹, τ = 4.3e-5).
    There the same formula is a model of the bound, not a proof (RK4's error also holds
    the sigmoids' higher derivatives, which scale as further powers of a·C/m): the test
    and a run of 3000 drawn cases (docs/design/sim.md §The energy test) check it holds.
    """
    if plant == "nonlinear":
        m = dataclasses.replace(
            m, linear_damping_Ns_per_m=m.damper_coulomb_N * m.damper_slope_s_per_m / 2
            + m.damper_viscous_Ns_per_m,
            linear_sprung_friction_Ns_per_m=m.sprung_friction_coulomb_N
            * m.sprung_friction_slope_s_per_m / 2,
            linear_unsprung_friction_Ns_per_m=m.unsprung_friction_coulomb_N
            * m.unsprung_friction_slope_s_per_m / 2)
    w = np.sqrt([m.suspension_stiffness_N_per_m, m.sprung_mass_kg, m.tire_stiffness_N_per_m,
                 m.unsprung_mass_kg])
    rho = float(np.linalg.norm(np.diag(w) @ design_model(m).A @ np.diag(1.0 / w), 2))
    z = h * rho
    tau = math.exp(z) - (1.0 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)
    return float((1.0 + tau) ** (2 * steps) - 1.0)


@settings(max_examples=60)
@given(
    plant=st.sampled_from(["nonlinear", "linear"]),
    zsusp=st.floats(-0.03, 0.03), vs=st.floats(-1.0, 1.0), zt=st.floats(-0.005, 0.005),
    vu=st.floats(-1.0, 1.0),
)
@example(plant="linear", zsusp=0.0, vs=0.75, zt=0.0003, vu=0.75)  # once failed at 1e-12·E0
def test_a_flat_road_never_adds_energy_to_the_passive_rig(
    plant: str, zsusp: float, vs: float, zt: float, vu: float
) -> None:
    # Per tick the energy may rise only by RK4's own error (energy_gain_bound), and by the
    # rounding of E itself (a few ulp); a model that added energy would gain O(h) per tick.
    sc = scenario(FLAT, 2.0, plant=plant)
    sim = Simulator(sc)
    sim.set_initial_state([zsusp, vs, zt, vu])
    e = energy(sim.run(), Mechanics())
    h = sc.period_s / sc.substeps
    bound = energy_gain_bound(plant, Mechanics(), h, sc.substeps) + 8 * np.finfo(float).eps
    assert np.all(np.diff(e) <= bound * e[:-1])
    assert e[-1] <= e[0]


def test_the_passive_rig_dissipates_a_release_from_a_deflection() -> None:
    sim = Simulator(scenario(FLAT, 3.0))
    sim.set_initial_state([0.01, -0.3, 0.002, 0.5])
    e = energy(sim.run(), Mechanics())
    assert e[0] > 0.5
    assert e[-1] < 0.01 * e[0]


def samples_road(t: np.ndarray, z: np.ndarray) -> dict[str, Any]:
    return {"kind": "samples", "t_s": t.tolist(), "zr_m": z.tolist()}


@pytest.mark.parametrize("controller", [{"kind": "passive"},
                                        {"kind": "lqr", "weights": "ride-heavy"}])
def test_the_linear_model_obeys_superposition(controller: dict) -> None:
    t = np.linspace(0.0, 2.0, 401)
    a = 0.01 * np.sin(2 * np.pi * 1.3 * t)
    b = np.where((t > 0.5) & (t < 0.6), 0.02 * np.sin(np.pi * (t - 0.5) / 0.1) ** 2, 0.0)

    def states(z: np.ndarray) -> np.ndarray:
        tr, _ = simulate(scenario(samples_road(t, z), 2.0, plant="linear",
                                  controller=controller))
        return np.column_stack([tr.column(c) for c in ("zsusp", "vs", "zt", "vu", "f_act")])

    xa, xb, xab, x2a = states(a), states(b), states(a + b), states(-2.5 * a)
    scale = np.max(np.abs(xab), axis=0)
    np.testing.assert_allclose(xa + xb, xab, rtol=0, atol=1e-9 * scale.max())
    np.testing.assert_allclose(-2.5 * xa, x2a, rtol=0, atol=1e-9 * scale.max())


def test_tire_liftoff_reports_airborne_time_and_never_pulls() -> None:
    rig = RigConfig(mechanics=Mechanics(tire_liftoff=True))
    trace, metrics = simulate(scenario(BUMP, 2.0), rig)
    assert np.all(trace.column("f_tire") >= -rig.mechanics.static_tire_load_N - 1e-9)
    assert metrics["airborne_s"] > 0.0
    stiff = RigConfig(mechanics=Mechanics(tire_liftoff=False))
    trace2, _ = simulate(scenario(BUMP, 2.0), stiff)
    assert trace2.column("f_tire").min() < -stiff.mechanics.static_tire_load_N


def test_a_limit_breach_trips_the_run_with_the_reason() -> None:
    rig = RigConfig(limits=Limits(force_limit_N=5.0))
    sc = scenario_from_mapping(preset("bump-lqr"))
    trace, _ = simulate(sc, rig)
    assert trace.status == "tripped"
    assert trace.trip is not None
    assert "limits.force_limit_N" in trace.trip["reason"]
    assert trace.column("f_act")[-1] == 0.0
    assert len(trace.data) < sc.ticks


def test_an_unstable_gain_diverges_with_a_clear_error() -> None:
    rig = RigConfig(limits=Limits(force_limit_N=1e5, suspension_travel_limit_m=1.0))
    sc = scenario(BUMP, 3.0, controller={"kind": "lqr", "K": [5000.0, 0.0, 0.0, 0.0]})
    with pytest.raises(DivergenceError, match=r"diverged at t = .* s \(tick \d+\): a "):
        simulate(sc, rig)


def test_estop_zeroes_the_actuator_from_the_next_tick() -> None:
    sim = Simulator(scenario_from_mapping(preset("bump-lqr")))
    sim.advance(510)
    assert sim.step()[COLUMNS.index("f_act")] != 0.0
    index = sim.estop()
    row = sim.step()
    assert row[COLUMNS.index("t")] == pytest.approx(index * 1e-3)
    assert row[COLUMNS.index("f_act")] == 0.0
    assert sim.events[-1]["kind"] == "estop"


def test_live_gain_change_acts_from_the_next_tick_and_is_an_event() -> None:
    sim = Simulator(scenario_from_mapping(preset("force-sine-0.5hz")))
    sim.advance(1000)
    index = sim.set_force_pid(PidGains(kp=0.8, ki=40.0, kd=0.0))
    assert index == 1000
    assert sim.events[-1] == {"kind": "gain_change", "index": 1000, "t": 1.0,
                              "loop": "force_pid", "gains": {"kp": 0.8, "ki": 40.0, "kd": 0.0,
                                                             "derivative_filter_hz": 100.0}}
    with pytest.raises(ParameterError, match="position_pid: this test has no position loop"):
        sim.set_position_pid(PidGains(1.0, 0.0, 0.0))


def test_estop_opens_the_coil_driver_so_the_force_is_zero_at_once() -> None:
    sim = Simulator(scenario_from_mapping(preset("bump-lqr-actuator")))
    sim.advance(520)  # inside the bump's response, the coil carries current
    assert abs(sim.step()[COLUMNS.index("i_coil")]) > 0.01
    sim.estop()
    rows = sim.advance(50)
    assert np.all(rows[:, COLUMNS.index("f_act")] == 0.0)
    assert np.all(rows[:, COLUMNS.index("i_coil")] == 0.0)
    assert np.all(rows[:, COLUMNS.index("v_coil")] == 0.0)
