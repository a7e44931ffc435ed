"""Steady-state Kalman filter on the linear design model: the rig measures positions,
accelerations and force, not velocities (docs/physics.md §18).

Plant (sim.linear, state x = [zsusp, żs, zt, żu]): ẋ = A·x + B·Fa + L·żr, with the road
velocity żr taken as continuous white noise of intensity q_road [m²/s]
(E[żr(t)·żr(t')] = q_road·δ(t − t')). Fa is held over each control period T (zero-order
hold, as sim.kernel does), so, exactly,

    x_(k+1) = Ad·x_k + Bd·u_k + w_k,     [Ad Bd; 0 1] = expm([A B; 0 0]·T)
    Qd = cov w_k = ∫₀ᵀ e^(Aτ)·L·q_road·Lᵀ·e^(Aᵀτ) dτ   (Van Loan: expm of [−A, L·q·Lᵀ; 0, Aᵀ]·T)

u_k the force acting over [t_k, t_(k+1)). Measurements at t_k, as sim.kernel takes them (the
accelerometers see the force that acted until t_k, i.e. u_(k−1)):

    y_k = [zsusp, zt, z̈s, z̈u]_meas = C·x_k + D·u_(k−1) + v_k,   C = [e1; e3; A[1]; A[3]],
    D = [0, 0, B[1], B[3]],   R = cov v_k = diag(σx², σx², σa², σa²) + diag(lsb²/12)

σx = transducer_noise_m, σa = accelerometer_noise_m_per_s2, lsb the ADC's count in metres
(adc_lsb_V·range/excitation) or in m/s² (adc_lsb_V/sensitivity): the rounding to a count adds
lsb²/12. Clipping to the sensor ranges is left out, and so is tire damping's feed-through
bt/mu·żr into z̈u (bt = 0 by default): it would correlate v with w.

Gain: P, the a-priori error covariance, solves the discrete algebraic Riccati equation of the
dual problem,  P = Ad·P·Adᵀ − Ad·P·Cᵀ·(C·P·Cᵀ + R)⁻¹·C·P·Adᵀ + Qd
(scipy.linalg.solve_discrete_are(Adᵀ, Cᵀ, Qd, R)),  K = P·Cᵀ·(C·P·Cᵀ + R)⁻¹.

Filter, predictor-corrector ("current estimator": the estimate at t_k already uses y_k, so a
state feedback Fa = −K_lqr·x̂_k needs no extra delay):

    predict   x̂⁻_k = Ad·x̂_(k−1) + Bd·u_(k−1)
    correct   x̂_k  = x̂⁻_k + K·(y_k − C·x̂⁻_k − D·u_(k−1))

Error e_k = x_k − x̂_k obeys e_k = (I − K·C)·Ad·e_(k−1) + noise: `error_dynamics`.

With b1 = b2 = 0 (the defaults) C has rank 3: its rows obey ms·z̈s + mu·z̈u = kt·zt (Newton on
both masses; Fa cancels), so the common velocity is seen only through the dynamics. Hence as
R → 0 the gain does not tend to C⁻¹; what it tends to is C·K → I − R·N·(Nᵀ·R·N)⁻¹·Nᵀ, N
spanning the left null space of C (the corrected estimate reproduces noise-free measurements:
C·K·C → C). The tests check that limit.

The ZOH here is the augmented-matrix expm of sim.closedloop, which keeps its own, coil-aware
one (sim.closedloop.zoh_plant); the two are not shared yet.

Compiled: `pack` lays the filter out as one (4, 14) array [Ad | Bd | C | D | K] and
`estimate` is the update of `update` for the compiled ticks (sim.kernel, sim.rigloop), with u
the load cell's unfiltered force at t_k (the force that acted until t_k, as the accelerometers
see it; on a rig nothing better is known).

Nonlinear prediction (`estimate_nonlinear`, reference `update_nonlinear`): the gain K above,
but the prediction and the predicted measurement from the nonlinear rig (sim.plant, docs/physics.md
§3) with the road at rest:

    x̂⁻_k = RK4 of ẋ = f(x, u_(k−1), żr = 0) over T,    ŷ_k = [x̂⁻1, x̂⁻3, f2(x̂⁻, u), f4(x̂⁻, u)]
    x̂_k  = x̂⁻_k + K·(y_k − ŷ_k)

(one RK4 step per NONLINEAR_STEP_S or less). Why: the linear model's damper is its viscous
25 N·s/m, but the rig's damper Cd·tanh(ad·v/2) + cd·v has a slope of 550 N·s/m at v = 0, so
near rest the linear filter reads the Coulomb force in the accelerations as a velocity
(measured: docs/design/sim.md §The Kalman filter's prediction).
The tests check the linear filter on the linear plant and this one on the
nonlinear plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from sim import validate
from sim.jit import kernel
from sim.linear import FloatArray, design_model
from sim.params import Mechanics, Sensors
from sim.plant import PLANT_NONLINEAR, mechanics_rate

MEASUREMENT_NAMES: tuple[str, str, str, str] = ("zsusp_meas", "zt_meas", "acc_s_meas",
                                                "acc_u_meas")
"""The trace columns (sim.simulator.EXTRA_COLUMNS) that make y, in order: m, m, m/s², m/s²."""

Q_ROAD_MAX_M2_PER_S = 1e3
Q_ROAD_DEFAULT_M2_PER_S = 1e-3
"""ISO 8608 class C at 20 m/s (design_estimator's docstring): the filter of a test's
"state": "estimated" controller."""
PERIOD_MAX_S = 1.0
# Columns of the packed filter (pack): Ad 0-3, Bd 4, C 5-8, D 9, K 10-13.
PACK_AD, PACK_BD, PACK_C, PACK_D, PACK_K = 0, 4, 5, 9, 10
PACK_COLUMNS = 14
NONLINEAR_STEP_S = 1e-3
"""Longest RK4 step of the nonlinear prediction [s] (the rig's fastest mode, wheel hop at
88 rad/s, and the damper's 550 N·s/m slope are well inside RK4's stability at 1 ms)."""


def _readonly(a: FloatArray) -> FloatArray:
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class SteadyStateKalman:
    """x̂_k = x̂⁻_k + K·(y_k − C·x̂⁻_k − D·u_(k−1)),  x̂⁻_k = Ad·x̂_(k−1) + Bd·u_(k−1) (module doc).

    Ad (4, 4), Bd (4,) [per N], C (4, 4), D (4,) [per N], K (4, 4) the gain, Qd (4, 4) and
    R (4, 4) the process and measurement noise covariances, P (4, 4) the a-priori error
    covariance, period_s [s]. Arrays are read-only; equality is identity.
    """

    Ad: FloatArray
    Bd: FloatArray
    C: FloatArray
    D: FloatArray
    K: FloatArray
    Qd: FloatArray
    R: FloatArray
    P: FloatArray
    period_s: float

    @property
    def error_dynamics(self) -> FloatArray:
        """(I − K·C)·Ad: e_k = (I − K·C)·Ad·e_(k−1) + noise."""
        return np.asarray((np.eye(4) - self.K @ self.C) @ self.Ad)

    def update(self, x_hat: FloatArray, u: float, y: FloatArray) -> FloatArray:
        """x̂_k from x̂_(k−1), the force u = u_(k−1) [N] held over [t_(k−1), t_k) and y_k."""
        return update(self, x_hat, u, y)


def update(est: SteadyStateKalman, x_hat: FloatArray, u: float, y: FloatArray) -> FloatArray:
    """One predictor-corrector step (module doc); plain numpy, the reference for a compiled
    version."""
    x_pred = est.Ad @ x_hat + est.Bd * u
    innovation = y - est.C @ x_pred - est.D * u
    return np.asarray(x_pred + est.K @ innovation)


def zero_order_hold(A: FloatArray, B: FloatArray, L: FloatArray, q: float, period_s: float
                    ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Ad, Bd and Qd of ẋ = A·x + B·u + L·w, u held, w white of intensity q (module doc)."""
    n = A.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[0:n, 0:n] = A
    aug[0:n, n] = B
    ed = scipy.linalg.expm(aug * period_s)
    van = np.zeros((2 * n, 2 * n))
    van[0:n, 0:n] = -A
    van[0:n, n:] = q * np.outer(L, L)
    van[n:, n:] = A.T
    ev = scipy.linalg.expm(van * period_s)
    Qd = ev[n:, n:].T @ ev[0:n, n:]
    return np.array(ed[0:n, 0:n]), np.array(ed[0:n, n]), 0.5 * (Qd + Qd.T)


def measurement_covariance(sensors: Sensors) -> FloatArray:
    """R = diag(σx² + lsb_x²/12, same, σa² + lsb_a²/12, same) of y (module doc) [m², m/s²²]."""
    lsb_x = sensors.adc_lsb_V * sensors.transducer_range_m / sensors.transducer_excitation_V
    lsb_a = sensors.adc_lsb_V / sensors.accelerometer_sensitivity_V_per_m_per_s2
    var_x = sensors.transducer_noise_m**2 + lsb_x**2 / 12.0
    var_a = sensors.accelerometer_noise_m_per_s2**2 + lsb_a**2 / 12.0
    return np.diag([var_x, var_x, var_a, var_a])


def design_estimator(mech: Mechanics, sensors: Sensors, period_s: float, q_road: float
                     ) -> SteadyStateKalman:
    """The steady-state Kalman filter at control period ``period_s`` [s] in (0, 1] for a road
    velocity of white-noise intensity ``q_road`` [m²/s] in [0, 1e3] (module doc).

    A guide for q_road: an ISO 8608 road of waviness 2 has white slope, so at speed v its
    velocity has intensity 2π²·Gd(n0)·n0²·v (class C, Gd(n0) = 256e-6 m³, n0 = 0.1 /m,
    v = 20 m/s: 1.0e-3 m²/s). Larger values trust the measurements more.
    """
    period_s = validate.number("period_s", period_s, 0.0, PERIOD_MAX_S, lo_open=True)
    q_road = validate.number("q_road", q_road, 0.0, Q_ROAD_MAX_M2_PER_S)
    model = design_model(mech)
    Ad, Bd, Qd = zero_order_hold(model.A, model.B, model.L, q_road, period_s)
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], model.A[1], model.A[3]])
    D = np.array([0.0, 0.0, model.B[1], model.B[3]])
    R = measurement_covariance(sensors)
    P = scipy.linalg.solve_discrete_are(Ad.T, C.T, Qd, R)
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(C @ P @ C.T + R, C @ P).T  # P·Cᵀ·(C·P·Cᵀ + R)⁻¹, S symmetric
    return SteadyStateKalman(Ad=_readonly(Ad), Bd=_readonly(Bd), C=_readonly(C),
                             D=_readonly(D), K=_readonly(K), Qd=_readonly(Qd),
                             R=_readonly(R), P=_readonly(P), period_s=period_s)


def pack(est: SteadyStateKalman) -> np.ndarray:
    """[Ad | Bd | C | D | K], shape (4, 14), for `estimate`."""
    out = np.zeros((4, PACK_COLUMNS))
    out[:, PACK_AD:PACK_AD + 4] = est.Ad
    out[:, PACK_BD] = est.Bd
    out[:, PACK_C:PACK_C + 4] = est.C
    out[:, PACK_D] = est.D
    out[:, PACK_K:PACK_K + 4] = est.K
    return out


@kernel
def _dot4(packed: np.ndarray, row: int, col: int, a0: float, a1: float, a2: float,
          a3: float) -> float:
    """packed[row, col:col + 4] · (a0, a1, a2, a3)."""
    total: float = (packed[row, col] * a0 + packed[row, col + 1] * a1
                    + packed[row, col + 2] * a2 + packed[row, col + 3] * a3)
    return total


@kernel
def estimate(packed: np.ndarray, x_hat: np.ndarray, u: float, y0: float, y1: float, y2: float,
             y3: float) -> None:
    """x̂ ← x̂⁻ + K·(y − C·x̂⁻ − D·u),  x̂⁻ = Ad·x̂ + Bd·u, in place (`update`, compiled).

    u [N] the force held over the last period, y = [zsusp, zt, z̈s, z̈u] measured now.
    """
    x0, x1, x2, x3 = x_hat[0], x_hat[1], x_hat[2], x_hat[3]
    p0 = _dot4(packed, 0, PACK_AD, x0, x1, x2, x3) + packed[0, PACK_BD] * u
    p1 = _dot4(packed, 1, PACK_AD, x0, x1, x2, x3) + packed[1, PACK_BD] * u
    p2 = _dot4(packed, 2, PACK_AD, x0, x1, x2, x3) + packed[2, PACK_BD] * u
    p3 = _dot4(packed, 3, PACK_AD, x0, x1, x2, x3) + packed[3, PACK_BD] * u
    r0 = y0 - _dot4(packed, 0, PACK_C, p0, p1, p2, p3) - packed[0, PACK_D] * u
    r1 = y1 - _dot4(packed, 1, PACK_C, p0, p1, p2, p3) - packed[1, PACK_D] * u
    r2 = y2 - _dot4(packed, 2, PACK_C, p0, p1, p2, p3) - packed[2, PACK_D] * u
    r3 = y3 - _dot4(packed, 3, PACK_C, p0, p1, p2, p3) - packed[3, PACK_D] * u
    x_hat[0] = p0 + _dot4(packed, 0, PACK_K, r0, r1, r2, r3)
    x_hat[1] = p1 + _dot4(packed, 1, PACK_K, r0, r1, r2, r3)
    x_hat[2] = p2 + _dot4(packed, 2, PACK_K, r0, r1, r2, r3)
    x_hat[3] = p3 + _dot4(packed, 3, PACK_K, r0, r1, r2, r3)


@kernel
def predict(packed: np.ndarray, x_hat: np.ndarray, u: float) -> None:
    """x̂ ← Ad·x̂ + Bd·u in place: a tick without a fresh measurement (nothing to correct)."""
    x0, x1, x2, x3 = x_hat[0], x_hat[1], x_hat[2], x_hat[3]
    for i in range(4):
        x_hat[i] = _dot4(packed, i, PACK_AD, x0, x1, x2, x3) + packed[i, PACK_BD] * u


def update_nonlinear(est: SteadyStateKalman, x_hat: FloatArray, u: float, y: FloatArray,
                     mech: np.ndarray) -> FloatArray:
    """One step with the nonlinear prediction (module doc), written out plainly: the
    reference for `estimate_nonlinear`. mech: sim.plant.mechanics_vector of the rig."""
    lin = np.zeros((1, 1))

    def rate(x: FloatArray) -> FloatArray:
        return np.array(mechanics_rate(x[0], x[1], x[2], x[3], 0.0, u, PLANT_NONLINEAR, mech,
                                       lin))

    steps = max(1, math.ceil(est.period_s / NONLINEAR_STEP_S - 1e-9))
    h = est.period_s / steps
    x = np.array(x_hat, dtype=float)
    for _ in range(steps):
        k1 = rate(x)
        k2 = rate(x + 0.5 * h * k1)
        k3 = rate(x + 0.5 * h * k2)
        k4 = rate(x + h * k3)
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    d = rate(x)
    predicted = np.array([x[0], x[2], d[1], d[3]])
    return np.asarray(x + est.K @ (np.asarray(y, dtype=float) - predicted))


@kernel
def _nonlinear_predict(x_hat: np.ndarray, u: float, period: float,
                       mech: np.ndarray) -> tuple[float, float, float, float]:
    """x̂⁻ = RK4 of the nonlinear rig over period [s], force u [N], road at rest."""
    lin = np.zeros((1, 1))  # unused by the nonlinear plant
    x0, x1, x2, x3 = x_hat[0], x_hat[1], x_hat[2], x_hat[3]
    steps = max(1, math.ceil(period / NONLINEAR_STEP_S - 1e-9))
    h = period / steps
    for _ in range(steps):
        k1 = mechanics_rate(x0, x1, x2, x3, 0.0, u, PLANT_NONLINEAR, mech, lin)
        k2 = mechanics_rate(x0 + 0.5 * h * k1[0], x1 + 0.5 * h * k1[1], x2 + 0.5 * h * k1[2],
                            x3 + 0.5 * h * k1[3], 0.0, u, PLANT_NONLINEAR, mech, lin)
        k3 = mechanics_rate(x0 + 0.5 * h * k2[0], x1 + 0.5 * h * k2[1], x2 + 0.5 * h * k2[2],
                            x3 + 0.5 * h * k2[3], 0.0, u, PLANT_NONLINEAR, mech, lin)
        k4 = mechanics_rate(x0 + h * k3[0], x1 + h * k3[1], x2 + h * k3[2], x3 + h * k3[3],
                            0.0, u, PLANT_NONLINEAR, mech, lin)
        x0 += h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        x1 += h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        x2 += h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        x3 += h / 6.0 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
    return x0, x1, x2, x3


@kernel
def estimate_nonlinear(packed: np.ndarray, x_hat: np.ndarray, u: float, y0: float, y1: float,
                       y2: float, y3: float, period: float, mech: np.ndarray) -> None:
    """x̂ ← x̂⁻ + K·(y − ŷ) with the nonlinear prediction (module doc), in place."""
    p0, p1, p2, p3 = _nonlinear_predict(x_hat, u, period, mech)
    d = mechanics_rate(p0, p1, p2, p3, 0.0, u, PLANT_NONLINEAR, mech, np.zeros((1, 1)))
    r0 = y0 - p0
    r1 = y1 - p2
    r2 = y2 - d[1]
    r3 = y3 - d[3]
    x_hat[0] = p0 + _dot4(packed, 0, PACK_K, r0, r1, r2, r3)
    x_hat[1] = p1 + _dot4(packed, 1, PACK_K, r0, r1, r2, r3)
    x_hat[2] = p2 + _dot4(packed, 2, PACK_K, r0, r1, r2, r3)
    x_hat[3] = p3 + _dot4(packed, 3, PACK_K, r0, r1, r2, r3)


@kernel
def predict_nonlinear(x_hat: np.ndarray, u: float, period: float, mech: np.ndarray) -> None:
    """x̂ ← x̂⁻ of the nonlinear prediction: a tick without a fresh measurement."""
    p0, p1, p2, p3 = _nonlinear_predict(x_hat, u, period, mech)
    x_hat[0], x_hat[1], x_hat[2], x_hat[3] = p0, p1, p2, p3
