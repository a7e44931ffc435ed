"""The steady-state Kalman filter: stable error dynamics, tracking on the simulated linear
plant, the zero-noise limit of the gain, rest, and the refusals."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.errors import ParameterError
from sim.estimator import (
    MEASUREMENT_NAMES,
    PACK_COLUMNS,
    Q_ROAD_DEFAULT_M2_PER_S,
    SteadyStateKalman,
    design_estimator,
    estimate,
    measurement_covariance,
    pack,
    update,
    update_nonlinear,
)
from sim.linear import STATE_NAMES, design_model
from sim.params import Mechanics, RigConfig, Sensors
from sim.plant import mechanics_vector
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import Simulator, simulate

RIG = RigConfig()
PERIOD_S = 1e-3
# The road-velocity intensity used for the tracking runs: of the decades 1e-6 … 1 m²/s tried,
# 1e-4 m²/s tracks both velocities best on the bump and the 15 Hz sine (vu's error grows to
# ~0.6-0.8 of its RMS at 1e-2 … 1, vs's to ~0.4-0.5 at 1e-6).
Q_ROAD = 1e-4
BUMP = {"kind": "bump", "height_m": 0.02, "length_m": 0.30, "speed_mps": 20.0, "start_s": 0.5}
SINE = {"kind": "sine", "amplitude_m": 0.002, "frequency_hz": 15.0}


def filtered(est: SteadyStateKalman, road: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(true states, estimates) of a passive linear-plant run, default sensor noise."""
    scenario = scenario_from_mapping({"road": road, "controller": {"kind": "passive"},
                                      "actuator": {"kind": "ideal"}, "plant": "linear",
                                      "duration_s": 3.0, "control_rate_hz": 1000})
    trace = Simulator(scenario, RIG).run()
    x = np.column_stack([trace.column(name) for name in STATE_NAMES])
    y = np.column_stack([trace.column(name) for name in MEASUREMENT_NAMES])
    f_act = trace.column("f_act")
    x_hat = np.zeros(4)
    estimates = np.empty_like(x)
    held = 0.0  # the force acting until t_k: the row before's f_act
    for k in range(len(x)):
        x_hat = update(est, x_hat, held, y[k])
        estimates[k] = x_hat
        held = float(f_act[k])
    return x, estimates


def rms(a: np.ndarray) -> np.ndarray:
    return np.asarray(np.sqrt(np.mean(a * a, axis=0)))


def test_error_dynamics_are_stable() -> None:
    for q_road in (1e-6, 1e-4, 1e-2, 1.0):
        est = design_estimator(RIG.mechanics, RIG.sensors, PERIOD_S, q_road)
        rho = max(abs(np.linalg.eigvals(est.error_dynamics)))
        # Stable, but barely: a rising road with the whole car rising along with it reads
        # the same as rest (zsusp, zt, accelerations unchanged), so the common velocity is
        # seen only through the drift it gives zt against the white road velocity.
        assert rho < 1.0
        assert rho > 0.999


def test_riccati_residual_and_gain_formula() -> None:
    est = design_estimator(RIG.mechanics, RIG.sensors, PERIOD_S, Q_ROAD)
    Ad, C, P, R = est.Ad, est.C, est.P, est.R
    S = C @ P @ C.T + R
    residual = Ad @ P @ Ad.T - Ad @ P @ C.T @ np.linalg.solve(S, C @ P @ Ad.T) + est.Qd - P
    assert np.abs(residual).max() <= 1e-9 * np.abs(P).max()
    np.testing.assert_allclose(est.K @ S, P @ C.T, rtol=1e-9, atol=1e-12 * np.abs(P).max())


def test_discretisation_matches_independent_references() -> None:
    from scipy.integrate import quad_vec
    from scipy.linalg import expm
    from scipy.signal import cont2discrete

    model = design_model(RIG.mechanics)
    est = design_estimator(RIG.mechanics, RIG.sensors, PERIOD_S, Q_ROAD)
    A, B, L = model.A, model.B, model.L
    Ad, Bd, _, _, _ = cont2discrete((A, B[:, None], np.eye(4), np.zeros((4, 1))), PERIOD_S,
                                    method="zoh")
    np.testing.assert_allclose(est.Ad, Ad, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(est.Bd, Bd[:, 0], rtol=1e-10, atol=1e-16)
    # Qd = ∫₀ᵀ e^(Aτ)·L·q·Lᵀ·e^(Aᵀτ) dτ by adaptive quadrature
    Qd, _ = quad_vec(lambda tau: Q_ROAD * np.outer(expm(A * tau) @ L, expm(A * tau) @ L),
                     0.0, PERIOD_S, epsabs=1e-16, epsrel=1e-12)
    np.testing.assert_allclose(est.Qd, Qd, rtol=1e-8, atol=1e-20)
    np.testing.assert_array_equal(est.C[2:], np.array([model.A[1], model.A[3]]))
    np.testing.assert_array_equal(est.D, [0.0, 0.0, model.B[1], model.B[3]])


def test_measurement_covariance_adds_the_quantisation() -> None:
    s = Sensors()
    R = measurement_covariance(s)
    lsb_x = s.adc_lsb_V * s.transducer_range_m / s.transducer_excitation_V
    lsb_a = s.adc_lsb_V / s.accelerometer_sensitivity_V_per_m_per_s2
    assert R[0, 0] == pytest.approx(2e-5**2 + lsb_x**2 / 12.0, rel=1e-12)
    assert R[2, 2] == pytest.approx(0.02**2 + lsb_a**2 / 12.0, rel=1e-12)
    quiet = measurement_covariance(Sensors(transducer_noise_m=0.0,
                                           accelerometer_noise_m_per_s2=0.0))
    assert quiet[1, 1] == pytest.approx(lsb_x**2 / 12.0, rel=1e-12) and quiet[1, 1] > 0.0


@pytest.mark.parametrize(("road", "bound_vs", "bound_vu"), [(BUMP, 0.12, 0.16),
                                                             (SINE, 0.20, 0.16)])
def test_tracks_the_velocities_of_the_linear_plant(road: dict[str, Any], bound_vs: float,
                                                    bound_vu: float) -> None:
    est = design_estimator(RIG.mechanics, RIG.sensors, PERIOD_S, Q_ROAD)
    x, x_hat = filtered(est, road)
    rel = rms(x_hat - x) / rms(x)
    # Measured when written: bump vs 0.086, vu 0.117; 15 Hz sine vs 0.145, vu 0.118, the
    # same to 3 digits for seeds 0-5: the error comes from the road (a deterministic żr, not
    # the white noise of the model) more than from the sensor noise. The bounds leave ~35 %
    # headroom, far below 1, what a filter that ignores the measurements (x̂ ≡ 0) gives.
    assert rel[1] < bound_vs, rel
    assert rel[3] < bound_vu, rel
    # zsusp is measured (noise 2e-5 m), yet lags the road too: 0.126 (bump), 0.160 (sine)
    assert rel[0] < 0.25, rel


def test_follows_a_forced_transient_exactly_with_the_right_force_timing() -> None:
    # Flat road and quiet sensors: the model is exact, so from the true initial state the
    # estimate follows an LQR transient (ideal actuator) up to the simulator's RK4 error and
    # the 24-bit ADC. u must be the force held over [t_(k−1), t_k) (the row before's f_act):
    # the force of row k instead gives errors of 2-5 % in the velocities.
    rig = RigConfig(sensors=Sensors(transducer_noise_m=0.0, accelerometer_noise_m_per_s2=0.0,
                                    adc_bits=24.0))
    est = design_estimator(rig.mechanics, rig.sensors, PERIOD_S, Q_ROAD)
    scenario = scenario_from_mapping({
        "road": {"kind": "sine", "amplitude_m": 0.0, "frequency_hz": 1.0},
        "controller": {"kind": "lqr", "weights": "ride-moderate"},
        "actuator": {"kind": "ideal"}, "plant": "linear", "duration_s": 1.0,
        "control_rate_hz": 1000})
    sim = Simulator(scenario, rig)
    x0 = np.array([0.005, 0.05, 0.001, -0.1])
    sim.set_initial_state(x0)
    trace = sim.run()
    x = np.column_stack([trace.column(name) for name in STATE_NAMES])
    y = np.column_stack([trace.column(name) for name in MEASUREMENT_NAMES])
    f_act = trace.column("f_act")
    assert np.abs(f_act).max() > 1.0  # the force does act
    x_hat = x0
    worst = np.zeros(4)
    for k in range(1, len(x)):
        x_hat = est.update(x_hat, float(f_act[k - 1]), y[k])
        worst = np.maximum(worst, np.abs(x_hat - x[k]))
    # measured when written: ≤ 9e-6 of each state's peak
    assert np.all(worst < 1e-4 * np.abs(x).max(axis=0)), worst / np.abs(x).max(axis=0)


def test_zero_measurement_noise_limit() -> None:
    # ms·z̈s + mu·z̈u = kt·zt: n = [0, −kt, ms, mu] spans the left null space of C, so as
    # R → 0, R^(−½)·C·K·R^(½) → I − m·mᵀ/(mᵀm), m = R^(½)·n (module doc of sim.estimator).
    mech = Mechanics()
    n = np.array([0.0, -mech.tire_stiffness_N_per_m, mech.sprung_mass_kg,
                  mech.unsprung_mass_kg])

    def distance(sensors: Sensors) -> float:
        est = design_estimator(mech, sensors, PERIOD_S, Q_ROAD)
        assert np.abs(n @ est.C).max() < 1e-9 * mech.tire_stiffness_N_per_m
        h = np.sqrt(np.diag(est.R))
        m = h * n
        limit = np.eye(4) - np.outer(m, m) / (m @ m)
        whitened = (est.C @ est.K) * h[None, :] / h[:, None]
        if sensors.adc_bits == 24.0:  # the corrected estimate reproduces the measurements
            np.testing.assert_allclose(est.C @ est.K @ est.C, est.C, rtol=0.0,
                                       atol=1e-4 * np.abs(est.C).max())
        return float(np.abs(whitened - limit).max())

    # noise off; the ADC's lsb²/12 stays, so shrink it by more bits (beyond ~26 bits the
    # Riccati solver loses the digits: R is 1e-19 m² there)
    far = distance(Sensors())
    near = [distance(Sensors(transducer_noise_m=0.0, accelerometer_noise_m_per_s2=0.0,
                             adc_bits=bits)) for bits in (16.0, 20.0, 24.0)]
    assert far > 0.5
    assert near[0] > near[1] > near[2]
    assert near[2] < 1e-2


def test_unbiased_at_rest() -> None:
    est = design_estimator(RIG.mechanics, RIG.sensors, PERIOD_S, Q_ROAD)
    x_hat = np.zeros(4)
    for _ in range(1000):
        x_hat = est.update(x_hat, 0.0, np.zeros(4))
    np.testing.assert_array_equal(x_hat, np.zeros(4))


def test_arrays_are_read_only() -> None:
    est = design_estimator(RIG.mechanics, RIG.sensors, PERIOD_S, Q_ROAD)
    with pytest.raises(ValueError, match="read-only"):
        est.K[0, 0] = 1.0


@pytest.mark.parametrize(("period", "q", "field"), [(0.0, 1e-4, "period_s"),
                                                     (1e-3, -1.0, "q_road"),
                                                     (1e-3, float("nan"), "q_road")])
def test_refuses_bad_arguments(period: float, q: float, field: str) -> None:
    with pytest.raises(ParameterError, match=field):
        design_estimator(RIG.mechanics, RIG.sensors, period, q)


# -- the compiled filter, and controllers acting on the estimate ------------------------------


def reference_filter(packed: np.ndarray) -> SteadyStateKalman:
    """The numpy filter with the matrices of a packed one (Qd, R, P are not used by update)."""
    unused = np.zeros((4, 4))
    return SteadyStateKalman(Ad=packed[:, 0:4], Bd=packed[:, 4], C=packed[:, 5:9],
                             D=packed[:, 9], K=packed[:, 10:14], Qd=unused, R=unused,
                             P=unused, period_s=PERIOD_S)


finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), x=st.lists(finite, min_size=4, max_size=4), u=finite,
       y=st.lists(finite, min_size=4, max_size=4))
def test_compiled_estimate_is_the_numpy_update(seed: int, x: list[float], u: float,
                                                y: list[float]) -> None:
    # a random packed filter: every entry of [Ad | Bd | C | D | K] non-zero, so a column
    # taken from the wrong place cannot hide behind a zero of the designed filter
    packed = np.random.default_rng(seed).normal(size=(4, PACK_COLUMNS))
    expected = update(reference_filter(packed), np.array(x), u, np.array(y))
    got = np.array(x)
    estimate(packed, got, u, y[0], y[1], y[2], y[3])
    # the size of the terms summed, for a rounding bound that cancellation cannot defeat
    a = np.abs(packed)
    pred = a[:, 0:4] @ np.abs(x) + a[:, 4] * abs(u)
    size = pred + a[:, 10:14] @ (np.abs(y) + a[:, 5:9] @ pred + a[:, 9] * abs(u))
    assert np.all(np.abs(got - expected) <= 1e-12 * size), (got, expected)


def test_pack_layout() -> None:
    est = design_estimator(RIG.mechanics, RIG.sensors, PERIOD_S, Q_ROAD)
    packed = pack(est)
    assert packed.shape == (4, PACK_COLUMNS) == (4, 14)
    for name, block in (("Ad", packed[:, 0:4]), ("Bd", packed[:, 4]), ("C", packed[:, 5:9]),
                        ("D", packed[:, 9]), ("K", packed[:, 10:14])):
        np.testing.assert_array_equal(block, getattr(est, name), err_msg=name)


def estimated_preset(name: str, **changes: Any) -> dict[str, Any]:
    values = preset(name)
    values["controller"]["state"] = "estimated"
    values.update(changes)
    return values


@pytest.mark.parametrize("values", [
    estimated_preset("bump-lqr"),
    # the coil's test without its load-cell filter: f_meas is then the raw force, the u
    # the tick's filter takes (with filter_hz the trace holds only the filtered one)
    estimated_preset("bump-lqr-actuator", actuator={"kind": "voice_coil"}),
    estimated_preset("bump-lqr", controller={"kind": "skyhook", "c_sky_Nspm": 300.0,
                                      "state": "estimated"}),
    estimated_preset("bump-lqr", plant="linear"),
], ids=["lqr-ideal", "lqr-coil-unfiltered", "skyhook-ideal", "lqr-linear-plant"])
def test_the_tick_runs_the_filter_on_the_measured_channels(values: dict[str, Any]) -> None:
    scenario = scenario_from_mapping(values)
    assert scenario.actuator.filter_hz is None  # f_meas is the load cell unfiltered
    sim = Simulator(scenario, RIG)
    assert sim.estimated
    trace = sim.run()
    est = design_estimator(RIG.mechanics, RIG.sensors, scenario.period_s,
                           Q_ROAD_DEFAULT_M2_PER_S)
    y = np.column_stack([trace.column(name) for name in MEASUREMENT_NAMES])
    u = trace.column("f_meas")  # the force that acted until t_k, as the load cell saw it
    x_hat = np.zeros(4)
    estimates = np.empty((len(u), 4))
    mech = mechanics_vector(RIG.mechanics)
    for k in range(len(u)):  # the plant's own model predicts: nonlinear or linear
        x_hat = (update(est, x_hat, float(u[k]), y[k]) if scenario.plant == "linear" else
                 update_nonlinear(est, x_hat, float(u[k]), y[k], mech))
        estimates[k] = x_hat
    scale = np.abs(estimates).max(axis=0)
    assert np.all(np.abs(sim.estimate - estimates[-1]) <= 1e-11 * scale)
    if scenario.controller.kind == "lqr":
        f_cmd = -estimates @ sim.gain
    else:
        f_cmd = -scenario.controller.c_sky_Nspm * estimates[:, 1]
    # measured: 3.6e-15 N of a 7.7 N peak (LQR, ideal)
    assert np.abs(f_cmd).max() > 2.0
    np.testing.assert_allclose(trace.column("f_cmd"), f_cmd, rtol=0,
                               atol=1e-11 * np.abs(f_cmd).max())


def test_the_true_state_leaves_the_estimate_alone() -> None:
    sim = Simulator(scenario_from_mapping(preset("bump-lqr")), RIG)
    assert not sim.estimated
    sim.run()
    np.testing.assert_array_equal(sim.estimate, np.zeros(4))


@pytest.mark.parametrize("name", ["bump-lqr", "bump-lqr-actuator"])
def test_lqr_on_the_estimate_rides_as_on_the_true_state(name: str) -> None:
    metrics = {}
    for state in ("true", "estimated"):
        values = preset(name)
        values["controller"]["state"] = state
        _, metrics[state] = simulate(scenario_from_mapping(values), RIG)
    true, est = metrics["true"], metrics["estimated"]
    # measured: bump-lqr 0.009229 vs 0.009170 m, 0.5973 vs 0.6041 m/s²;
    # bump-lqr-actuator 0.008753 vs 0.008709 m, 0.6614 vs 0.6737 m/s²
    assert est["peak_zsusp"] == pytest.approx(true["peak_zsusp"], rel=0.05)
    assert est["rms_acc_s"] == pytest.approx(true["rms_acc_s"], rel=0.10)
    assert est["rms_acc_s"] != true["rms_acc_s"]  # the two runs do differ


@pytest.mark.parametrize(("plant", "bound"), [("linear", 0.3), ("nonlinear", 0.4)])
def test_the_tick_estimate_follows_the_sprung_velocity_on_a_bump(plant: str,
                                                                 bound: float) -> None:
    sim = Simulator(scenario_from_mapping(estimated_preset("bump-lqr", plant=plant)), RIG)
    rows, estimates = [], []
    while not sim.done:
        rows.append(sim.step())
        estimates.append(sim.estimate)
    t, vs = np.array(rows)[:, 0], np.array(rows)[:, 4]
    vs_hat = np.array(estimates)[:, 1]
    window = (t >= 0.5) & (t < 1.0)  # the bump and one body period after it
    rel = float(np.sqrt(np.mean((vs_hat - vs)[window] ** 2) / np.mean(vs[window] ** 2)))
    # Measured, seeds 0-3: linear plant 0.17-0.23 (the linear filter); nonlinear plant
    # 0.31-0.33 with the nonlinear prediction (0.68-0.69 when the linear model predicted:
    # its 25 N·s/m damper misreads the Coulomb damper's 550 N·s/m slope near rest).
    # x̂ ≡ 0 would give 1.
    assert rel < bound, rel


# -- the "state" option of the controllers -----------------------------------------------------


@pytest.mark.parametrize("controller", [
    {"kind": "lqr"}, {"kind": "lqr", "weights": "ride-heavy"},
    {"kind": "lqr", "K": [400.0, 70.0, -170.0, -2.0]}, {"kind": "lqr", "q_rattle": 1e3},
    {"kind": "skyhook"}, {"kind": "skyhook", "c_sky_Nspm": 200.0},
])
@pytest.mark.parametrize("state", [None, "true", "estimated"])
def test_state_is_an_option_of_lqr_and_skyhook(controller: dict[str, Any],
                                                state: str | None) -> None:
    values = {"controller": dict(controller) if state is None else {**controller,
                                                                      "state": state}}
    s = scenario_from_mapping(values)
    assert s.controller.state == state
    # left out: the true state in simulation, the estimate on a rig
    assert s.controller.estimated() == (state == "estimated")
    assert s.controller.estimated(default=True) == (state != "true")
    assert Simulator(s, RIG).estimated == (state == "estimated")
    mapping = s.to_mapping()
    assert mapping["controller"].get("state") == state
    assert ("state" in mapping["controller"]) == (state is not None)
    assert scenario_from_mapping(mapping) == s


@pytest.mark.parametrize("controller", [
    {"kind": "passive"},
    {"kind": "force_pid", "reference": {"kind": "sine", "amplitude_N": 5.0,
                                        "frequency_hz": 1.0}},
    {"kind": "position_pid", "reference": {"kind": "sine", "amplitude_m": 0.001,
                                           "frequency_hz": 1.0}},
    {"kind": "open_loop", "voltage": {"kind": "sine", "amplitude_V": 1.0,
                                      "frequency_hz": 1.0}},
])
def test_state_is_refused_for_other_controllers(controller: dict[str, Any]) -> None:
    values = {"controller": {**controller, "state": "estimated"},
              "actuator": {"kind": "voice_coil"}}
    with pytest.raises(ParameterError, match="is not a known field") as err:
        scenario_from_mapping(values)
    assert err.value.field == "controller.state"


@pytest.mark.parametrize("kind", ["lqr", "skyhook"])
@pytest.mark.parametrize("bad", ["estimate", "True", "", True, 1, None])
def test_a_bad_state_names_the_field(kind: str, bad: object) -> None:
    with pytest.raises(ParameterError) as err:
        scenario_from_mapping({"controller": {"kind": kind, "state": bad}})
    assert err.value.field == "controller.state"
    assert "true, estimated" in str(err.value)
