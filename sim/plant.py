"""Equations of motion of the rig and of the voice coil, and the RK4 step that integrates them.

State of the integrator, deviations from static equilibrium (SPEC 1.2):

    x = [zsusp, żs, zt, żu, i]      zsusp = zu − zs,  zt = zr − zu,  i = coil current [A]

Nonlinear rig (SPEC 1.3, Fa sign of eq 3.5). The static terms cancel exactly because
ks·zsusp0 = ms·g and kt·zt0 = (ms + mu)·g, so they are written as deviations:

    ms·z̈s =  ks·zsusp + Fd(żu − żs) − Ff2(żs) + Fa                       (eq 3.12)
    mu·z̈u = −ks·zsusp − Fd(żu − żs) − Ff1(żu) + Ft − Fa                  (eq 3.14)
    Ft = kt·zt,  or with tire lift-off  max(kt·zt, −(ms + mu)·g)         (tire never pulls)
    Fd(v) = Cd·tanh(ad·v/2) + cd·v,  Ff(v) = C·tanh(a·v/2) + d·v·|v|      (eqs 3.2-3.4)

(2/(1 + e^(−a·v)) − 1 = tanh(a·v/2), which cannot overflow for any v.)

Linear rig: ẋ[0:4] = A·x[0:4] + B·Fa + L·żr with A, B, L from `sim.linear.design_model`, the
single source of the design model.

Voice coil (SPEC 3): L_c·di/dt = v_coil − R·i − Ke·(żs − żu),  Fa = Kf·i. With the ideal
actuator the force is given and held over the tick; the current stays 0.
"""

from __future__ import annotations

import math

import numpy as np

from sim.jit import kernel
from sim.params import Actuator, Mechanics
from sim.road import signal_at

# Layout of the mechanics vector handed to the compiled code (see `mechanics_vector`).
MS, MU, KS, KT, DAMP_C, DAMP_A, DAMP_V, FS_C, FS_A, FS_D, FU_C, FU_A, FU_D, LIFTOFF, STATIC_TIRE = (
    range(15)
)
N_MECH = 15

# Layout of the coil vector (see `coil_vector`).
KF, KE, RES, IND, VSUP = range(5)
N_COIL = 5

N_STATE = 5
PLANT_NONLINEAR = 0
PLANT_LINEAR = 1


def mechanics_vector(m: Mechanics) -> np.ndarray:
    """Pack the mechanics for the compiled code, in the order of the index constants above."""
    v = np.zeros(N_MECH)
    v[MS] = m.sprung_mass_kg
    v[MU] = m.unsprung_mass_kg
    v[KS] = m.suspension_stiffness_N_per_m
    v[KT] = m.tire_stiffness_N_per_m
    v[DAMP_C] = m.damper_coulomb_N
    v[DAMP_A] = m.damper_slope_s_per_m
    v[DAMP_V] = m.damper_viscous_Ns_per_m
    v[FS_C] = m.sprung_friction_coulomb_N
    v[FS_A] = m.sprung_friction_slope_s_per_m
    v[FS_D] = m.sprung_friction_drag_Ns2_per_m2
    v[FU_C] = m.unsprung_friction_coulomb_N
    v[FU_A] = m.unsprung_friction_slope_s_per_m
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
    v[IND] = a.coil_inductance_H
    v[VSUP] = a.supply_voltage_V
    return v


@kernel
def tire_force(zt: float, mech: np.ndarray) -> float:
    """Dynamic tire force kt·zt [N]; with lift-off never below −(ms + mu)·g (no pull)."""
    f = mech[KT] * zt
    if mech[LIFTOFF] != 0.0 and f < -mech[STATIC_TIRE]:
        return -mech[STATIC_TIRE]
    return f


@kernel
def damper_force(v: float, mech: np.ndarray) -> float:
    """Fd(v) = Cd·tanh(ad·v/2) + cd·v [N], v = żu − żs compression rate (eq 3.4)."""
    return mech[DAMP_C] * math.tanh(0.5 * mech[DAMP_A] * v) + mech[DAMP_V] * v


@kernel
def rail_friction(v: float, coulomb: float, slope: float, drag: float) -> float:
    """Ff(v) = C·tanh(a·v/2) + d·v·|v| [N] (eqs 3.2, 3.3)."""
    return coulomb * math.tanh(0.5 * slope * v) + drag * v * abs(v)


@kernel
def derivatives(
    x: np.ndarray,
    road_velocity: float,
    force: float,
    voltage: float,
    coil_on: bool,
    plant: int,
    mech: np.ndarray,
    lin: np.ndarray,
    coil: np.ndarray,
    dx: np.ndarray,
) -> None:
    """dx = f(x, żr, Fa, v_coil): the right-hand side of the module docstring's equations.

    With ``coil_on`` the actuator force is Kf·i and ``voltage`` drives the current; otherwise
    ``force`` is the actuator force and the current derivative is 0.
    """
    vs = x[1]
    vu = x[3]
    fa = coil[KF] * x[4] if coil_on else force
    if plant == PLANT_LINEAR:
        for r in range(4):
            acc = lin[r, 4] * fa + lin[r, 5] * road_velocity
            for c in range(4):
                acc += lin[r, c] * x[c]
            dx[r] = acc
    else:
        spring = mech[KS] * x[0]
        fd = damper_force(vu - vs, mech)
        ff2 = rail_friction(vs, mech[FS_C], mech[FS_A], mech[FS_D])
        ff1 = rail_friction(vu, mech[FU_C], mech[FU_A], mech[FU_D])
        ft = tire_force(x[2], mech)
        dx[0] = vu - vs
        dx[1] = (spring + fd - ff2 + fa) / mech[MS]
        dx[2] = road_velocity - vu
        dx[3] = (-spring - fd - ff1 + ft - fa) / mech[MU]
    if coil_on:
        dx[4] = (voltage - coil[RES] * x[4] - coil[KE] * (vs - vu)) / coil[IND]
    else:
        dx[4] = 0.0


@kernel
def rk4_step(
    x: np.ndarray,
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
    work: np.ndarray,
) -> None:
    """Advance x in place from t to t + h by one classical Runge-Kutta step.

    The road velocity is evaluated at the stage times t, t + h/2, t + h; the force or
    voltage is held (zero-order hold over the control tick). ``work`` is (5, N_STATE) scratch.
    """
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xt = work[4]
    v1 = signal_at(road_kind, road_par, road_table, t)[1]
    v2 = signal_at(road_kind, road_par, road_table, t + 0.5 * h)[1]
    v4 = signal_at(road_kind, road_par, road_table, t + h)[1]
    derivatives(x, v1, force, voltage, coil_on, plant, mech, lin, coil, k1)
    for q in range(N_STATE):
        xt[q] = x[q] + 0.5 * h * k1[q]
    derivatives(xt, v2, force, voltage, coil_on, plant, mech, lin, coil, k2)
    for q in range(N_STATE):
        xt[q] = x[q] + 0.5 * h * k2[q]
    derivatives(xt, v2, force, voltage, coil_on, plant, mech, lin, coil, k3)
    for q in range(N_STATE):
        xt[q] = x[q] + h * k3[q]
    derivatives(xt, v4, force, voltage, coil_on, plant, mech, lin, coil, k4)
    for q in range(N_STATE):
        x[q] += h / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
