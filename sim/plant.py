"""Equations of motion of the rig and of the voice coil, and the RK4 step that integrates them.

State of the integrator, deviations from static equilibrium (docs/physics.md §1):

    x = [zsusp, żs, zt, żu, i]      zsusp = zu − zs,  zt = zr − zu,  i = coil current [A]

Nonlinear rig (docs/physics.md §3, Fa sign of eq 3.5). The static terms cancel exactly because
ks·zsusp0 = ms·g and kt·zt0 = (ms + mu)·g, so they are written as deviations:

    ms·z̈s =  ks·zsusp + Fd(żu − żs) − Ff2(żs) + Fa                       (eq 3.12)
    mu·z̈u = −ks·zsusp − Fd(żu − żs) − Ff1(żu) + Ft − Fa                  (eq 3.14)
    Ft = kt·zt,  or with tire lift-off  max(kt·zt, −(ms + mu)·g)         (tire never pulls)
    Fd(v) = Cd·tanh(ad·v/2) + cd·v,  Ff(v) = C·tanh(a·v/2) + d·v·|v|      (eqs 3.2-3.4)

(2/(1 + e^(−a·v)) − 1 = tanh(a·v/2), which cannot overflow for any v.)

Linear rig: ẋ[0:4] = A·x[0:4] + B·Fa + L·żr with A, B, L from `sim.linear.design_model`, the
single source of the design model.

Voice coil (docs/physics.md §9): L_c·di/dt = v_coil − R·i − Ke·(żs − żu),  Fa = Kf·i. With the ideal
actuator the force is given and held over the tick; the current stays 0.
"""

from __future__ import annotations

import math

import numpy as np

from sim.jit import kernel
from sim.params import Actuator, Mechanics
from sim.signalprogram import rate_at

# Layout of the mechanics vector handed to the compiled code (see `mechanics_vector`):
# inverse masses and half sigmoid slopes are stored so that the hot loop only multiplies.
(INV_MS, INV_MU, KS, KT, DAMP_C, DAMP_HALF_A, DAMP_V, FS_C, FS_HALF_A, FS_D, FU_C, FU_HALF_A,
 FU_D, LIFTOFF, STATIC_TIRE) = range(15)
N_MECH = 15

# Layout of the coil vector (see `coil_vector`).
KF, KE, RES, INV_IND, VSUP = range(5)
N_COIL = 5

N_STATE = 5
PLANT_NONLINEAR = 0
PLANT_LINEAR = 1


def mechanics_vector(m: Mechanics) -> np.ndarray:
    """Pack the mechanics for the compiled code, in the order of the index constants above."""
    v = np.zeros(N_MECH)
    v[INV_MS] = 1.0 / m.sprung_mass_kg
    v[INV_MU] = 1.0 / m.unsprung_mass_kg
    v[KS] = m.suspension_stiffness_N_per_m
    v[KT] = m.tire_stiffness_N_per_m
    v[DAMP_C] = m.damper_coulomb_N
    v[DAMP_HALF_A] = 0.5 * m.damper_slope_s_per_m
    v[DAMP_V] = m.damper_viscous_Ns_per_m
    v[FS_C] = m.sprung_friction_coulomb_N
    v[FS_HALF_A] = 0.5 * m.sprung_friction_slope_s_per_m
    v[FS_D] = m.sprung_friction_drag_Ns2_per_m2
    v[FU_C] = m.unsprung_friction_coulomb_N
    v[FU_HALF_A] = 0.5 * m.unsprung_friction_slope_s_per_m
    v[FU_D] = m.unsprung_friction_drag_Ns2_per_m2
    v[LIFTOFF] = 1.0 if m.tire_liftoff else 0.0
    v[STATIC_TIRE] = m.static_tire_load_N
    return v


def coil_vector(a: Actuator) -> np.ndarray:
    """Pack the voice coil and driver for the compiled code."""
    v = np.zeros(N_COIL)
    v[KF] = a.force_constant_N_per_A
    v[KE] = a.back_emf_V_s_per_m
    v[RES] = a.coil_resistance_ohm
    v[INV_IND] = 1.0 / a.coil_inductance_H
    v[VSUP] = a.supply_voltage_V
    return v


@kernel
def tire_force(zt: float, mech: np.ndarray) -> float:
    """Dynamic tire force kt·zt [N]; with lift-off never below −(ms + mu)·g (no pull)."""
    f: float = mech[KT] * zt
    if mech[LIFTOFF] != 0.0 and f < -mech[STATIC_TIRE]:
        f = -mech[STATIC_TIRE]
    return f


@kernel
def damper_force(v: float, mech: np.ndarray) -> float:
    """Fd(v) = Cd·tanh(ad·v/2) + cd·v [N], v = żu − żs compression rate (eq 3.4)."""
    f: float = mech[DAMP_C] * math.tanh(mech[DAMP_HALF_A] * v) + mech[DAMP_V] * v
    return f


@kernel
def rail_friction(v: float, coulomb: float, half_slope: float, drag: float) -> float:
    """Ff(v) = C·tanh(a·v/2) + d·v·|v| [N] (eqs 3.2, 3.3); half_slope = a/2."""
    return coulomb * math.tanh(half_slope * v) + drag * v * abs(v)


Derivative = tuple[float, float, float, float, float]
MechDerivative = tuple[float, float, float, float]


@kernel
def mechanics_rate(
    zsusp: float, vs: float, zt: float, vu: float, road_velocity: float, fa: float,
    plant: int, mech: np.ndarray, lin: np.ndarray,
) -> MechDerivative:
    """d/dt [zsusp, żs, zt, żu] for the actuator force fa [N] (module docstring)."""
    if plant == PLANT_LINEAR:
        d0 = lin[0, 0] * zsusp + lin[0, 1] * vs + lin[0, 2] * zt + lin[0, 3] * vu
        d1 = lin[1, 0] * zsusp + lin[1, 1] * vs + lin[1, 2] * zt + lin[1, 3] * vu
        d2 = lin[2, 0] * zsusp + lin[2, 1] * vs + lin[2, 2] * zt + lin[2, 3] * vu
        d3 = lin[3, 0] * zsusp + lin[3, 1] * vs + lin[3, 2] * zt + lin[3, 3] * vu
        d0 += lin[0, 4] * fa + lin[0, 5] * road_velocity
        d1 += lin[1, 4] * fa + lin[1, 5] * road_velocity
        d2 += lin[2, 4] * fa + lin[2, 5] * road_velocity
        d3 += lin[3, 4] * fa + lin[3, 5] * road_velocity
        return d0, d1, d2, d3
    spring = mech[KS] * zsusp
    fd = damper_force(vu - vs, mech)
    ff2 = rail_friction(vs, mech[FS_C], mech[FS_HALF_A], mech[FS_D])
    ff1 = rail_friction(vu, mech[FU_C], mech[FU_HALF_A], mech[FU_D])
    ft = tire_force(zt, mech)
    return (vu - vs, (spring + fd - ff2 + fa) * mech[INV_MS], road_velocity - vu,
            (-spring - fd - ff1 + ft - fa) * mech[INV_MU])


@kernel
def derivatives(
    x: Derivative,
    road_velocity: float,
    force: float,
    voltage: float,
    coil_on: bool,
    plant: int,
    mech: np.ndarray,
    lin: np.ndarray,
    coil: np.ndarray,
) -> Derivative:
    """ẋ = f(x, żr, Fa, v_coil): the right-hand side of the module docstring's equations.

    With ``coil_on`` the actuator force is Kf·i and ``voltage`` drives the current; otherwise
    ``force`` is the actuator force and the current stays 0. State and derivative are plain
    tuples so that the compiled loop keeps them in registers.
    """
    zsusp, vs, zt, vu, i = x
    fa = coil[KF] * i if coil_on else force
    d0, d1, d2, d3 = mechanics_rate(zsusp, vs, zt, vu, road_velocity, fa, plant, mech, lin)
    d4 = (voltage - coil[RES] * i - coil[KE] * (vs - vu)) * coil[INV_IND] if coil_on else 0.0
    return d0, d1, d2, d3, d4


@kernel
def rk4_step(
    x: np.ndarray,
    k1: Derivative,
    t: float,
    h: float,
    road_kind: int,
    road_par: np.ndarray,
    road_table: np.ndarray,
    force: float,
    voltage: float,
    coil_on: bool,
    plant: int,
    mech: np.ndarray,
    lin: np.ndarray,
    coil: np.ndarray,
) -> None:
    """Advance x (array of N_STATE) in place from t to t + h by one classical RK4 step.

    ``k1`` = f(x, t) is given (the tick computes it anyway for the trace). The road velocity
    is evaluated at t + h/2 and t + h; the force or voltage is held (zero-order hold). Without
    the coil only the four mechanical states are integrated (the current stays 0).
    """
    x0, x1, x2, x3, x4 = x[0], x[1], x[2], x[3], x[4]
    v2 = rate_at(road_kind, road_par, road_table, t + 0.5 * h)
    v4 = rate_at(road_kind, road_par, road_table, t + h)
    a = 0.5 * h
    b = h / 6.0
    if not coil_on:
        m2 = mechanics_rate(x0 + a * k1[0], x1 + a * k1[1], x2 + a * k1[2], x3 + a * k1[3],
                            v2, force, plant, mech, lin)
        m3 = mechanics_rate(x0 + a * m2[0], x1 + a * m2[1], x2 + a * m2[2], x3 + a * m2[3],
                            v2, force, plant, mech, lin)
        m4 = mechanics_rate(x0 + h * m3[0], x1 + h * m3[1], x2 + h * m3[2], x3 + h * m3[3],
                            v4, force, plant, mech, lin)
        x[0] = x0 + b * (k1[0] + 2.0 * m2[0] + 2.0 * m3[0] + m4[0])
        x[1] = x1 + b * (k1[1] + 2.0 * m2[1] + 2.0 * m3[1] + m4[1])
        x[2] = x2 + b * (k1[2] + 2.0 * m2[2] + 2.0 * m3[2] + m4[2])
        x[3] = x3 + b * (k1[3] + 2.0 * m2[3] + 2.0 * m3[3] + m4[3])
        return
    k2 = derivatives((x0 + a * k1[0], x1 + a * k1[1], x2 + a * k1[2], x3 + a * k1[3],
                      x4 + a * k1[4]), v2, force, voltage, coil_on, plant, mech, lin, coil)
    k3 = derivatives((x0 + a * k2[0], x1 + a * k2[1], x2 + a * k2[2], x3 + a * k2[3],
                      x4 + a * k2[4]), v2, force, voltage, coil_on, plant, mech, lin, coil)
    k4 = derivatives((x0 + h * k3[0], x1 + h * k3[1], x2 + h * k3[2], x3 + h * k3[3],
                      x4 + h * k3[4]), v4, force, voltage, coil_on, plant, mech, lin, coil)
    x[0] = x0 + b * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    x[1] = x1 + b * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    x[2] = x2 + b * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    x[3] = x3 + b * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
    x[4] = x4 + b * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])


@kernel
def state_of(x: np.ndarray) -> Derivative:
    """The state array as the tuple `derivatives` takes."""
    return x[0], x[1], x[2], x[3], x[4]
