"""The steady-state Kalman filter: stable error dynamics, tracking on the simulated linear
plant, the zero-noise limit of the gain, rest, and the refusals."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from sim.errors import ParameterError
from sim.estimator import (
    MEASUREMENT_NAMES,
    SteadyStateKalman,
    design_estimator,
    measurement_covariance,
    update,
)
from sim.linear import STATE_NAMES, design_model
from sim.params import Mechanics, RigConfig, Sensors
from sim.scenario import scenario_from_mapping
from sim.simulator import Simulator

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
