"""The compiled control tick: sensors, controller, actuator, limits, physics, trace row.

`advance` runs n ticks; `sim.simulator.Simulator.step()` calls it with n = 1 and the offline
run with n = all, so a live run and an offline run execute the very same compiled code and
give the same numbers to the last bit.

One tick k, at t_k = k·T (T the control period):
 1. road zr, żr at t_k; the sensors read the state at t_k (accelerations with the force that
    acted until t_k), in a fixed order so that the noise sequence is reproducible;
 2. the outer controller gives the force demand f_cmd (LQR: −K·x, skyhook: −c_sky·żs, a
    force reference) or, for position PID and open loop, the coil voltage; LQR and skyhook
    act on the true state x or (CTRL_ESTIMATED) on the steady-state Kalman estimate x̂ from
    the measured channels (sim.estimator; the prediction from the plant's own model, the
    linear one or the nonlinear one);
 3. the actuator: ideal applies f_cmd exactly (optionally clipped) over [t_k, t_(k+1)); the
    voice coil closes the force PID on the measured force and drives duty·V_supply;
 4. limits and e-stop: past a limit the actuator goes to zero at once and the run trips; an
    e-stop or trip opens the coil's driver (its current is interrupted in that tick);
 5. the row of the trace is written (docs/physics.md §17 columns, then the measured channels);
 6. the physics is integrated over the tick by `substeps` RK4 steps with the force or the
    voltage held (zero-order hold), and checked for divergence.
"""

from __future__ import annotations

import math

import numpy as np

from sim.estimator import estimate, estimate_nonlinear
from sim.jit import kernel
from sim.pid import pid_update
from sim.plant import (
    INV_IND,
    INV_MS,
    INV_MU,
    KF,
    KT,
    N_STATE,
    PLANT_LINEAR,
    STATIC_TIRE,
    VSUP,
    derivatives,
    rk4_step,
    state_of,
    tire_force,
)
from sim.sensors import (
    lowpass,
    measure_acceleration,
    measure_displacement,
    measure_force,
    normals5,
)
from sim.signalprogram import rate_at, signal_at

# Outer controllers.
CTRL_PASSIVE, CTRL_LQR, CTRL_SKYHOOK, CTRL_FORCE_REFERENCE, CTRL_POSITION_PID, CTRL_OPEN_LOOP = (
    range(6)
)
# Controller vector: gain K (4), skyhook c_sky, ideal force clip (0: none), and whether LQR
# and skyhook act on the Kalman estimate (1) or on the true state (0).
CTRL_K0, CTRL_CSKY, CTRL_FORCE_CLIP, CTRL_ESTIMATED = 0, 4, 5, 6
N_CTRL = 7

# Limits vector.
LIM_FORCE, LIM_VOLTAGE, LIM_CURRENT, LIM_TRAVEL = range(4)
N_LIMITS = 4

# Memory between ticks.
MEM_FORCE, MEM_VOLTAGE, MEM_AIRBORNE, MEM_ESTOP, MEM_TRIP, MEM_TRIP_VALUE = range(6)
N_MEM = 6

# What ended a tick.
STATUS_OK, STATUS_DIVERGED, STATUS_TRIPPED = 0, 1, 2
TRIP_NONE, TRIP_FORCE, TRIP_VOLTAGE, TRIP_CURRENT, TRIP_TRAVEL = range(5)
DIVERGE_NONFINITE, DIVERGE_DISPLACEMENT, DIVERGE_VELOCITY, DIVERGE_CURRENT = range(11, 15)

# Bounds past which the model has left the physical rig (its travel is a few centimetres).
DIVERGE_DISPLACEMENT_M = 1.0
DIVERGE_VELOCITY_MPS = 100.0
DIVERGE_CURRENT_A = 1e4

N_COLUMNS = 22


@kernel
def _divergence(x: np.ndarray) -> int:
    """0 while x is finite and inside the model's physical bounds, else a DIVERGE_ code.

    The comparisons are false for NaN, so one test catches non-finite states too.
    """
    if (abs(x[0]) <= DIVERGE_DISPLACEMENT_M and abs(x[2]) <= DIVERGE_DISPLACEMENT_M
            and abs(x[1]) <= DIVERGE_VELOCITY_MPS and abs(x[3]) <= DIVERGE_VELOCITY_MPS
            and abs(x[4]) <= DIVERGE_CURRENT_A):
        return 0
    for q in range(N_STATE):
        if not math.isfinite(x[q]):
            return DIVERGE_NONFINITE
    if abs(x[0]) > DIVERGE_DISPLACEMENT_M or abs(x[2]) > DIVERGE_DISPLACEMENT_M:
        return DIVERGE_DISPLACEMENT
    if abs(x[1]) > DIVERGE_VELOCITY_MPS or abs(x[3]) > DIVERGE_VELOCITY_MPS:
        return DIVERGE_VELOCITY
    return DIVERGE_CURRENT


@kernel
def limit_breach(f_act: float, v_coil: float, i_coil: float, zsusp: float,
                 lim: np.ndarray, mem: np.ndarray) -> int:
    """The first limit breached (TRIP_ code), its value stored in mem; TRIP_NONE if none."""
    if abs(f_act) > lim[LIM_FORCE]:
        mem[MEM_TRIP_VALUE] = f_act
        return TRIP_FORCE
    if abs(v_coil) > lim[LIM_VOLTAGE]:
        mem[MEM_TRIP_VALUE] = v_coil
        return TRIP_VOLTAGE
    if abs(i_coil) > lim[LIM_CURRENT]:
        mem[MEM_TRIP_VALUE] = i_coil
        return TRIP_CURRENT
    if abs(zsusp) > lim[LIM_TRAVEL]:
        mem[MEM_TRIP_VALUE] = zsusp
        return TRIP_TRAVEL
    return TRIP_NONE


@kernel
def outer_control(ctrl_kind: int, ctrl: np.ndarray, s0: float, s1: float, s2: float,
                  s3: float, t: float, ref_kind: int, ref_par: np.ndarray,
                  ref_table: np.ndarray) -> tuple[float, float]:
    """(f_cmd [N], reference) of the outer controller at t for the state s = [zsusp, żs, zt,
    żu] it acts on: LQR −K·s, skyhook −c_sky·żs, a force reference; position PID and open
    loop give f_cmd NaN and their reference (deflection [m] or voltage [V]); passive 0."""
    ref = math.nan
    f_cmd = 0.0
    if ctrl_kind == CTRL_LQR:
        f_cmd = -(ctrl[0] * s0 + ctrl[1] * s1 + ctrl[2] * s2 + ctrl[3] * s3)
    elif ctrl_kind == CTRL_SKYHOOK:
        f_cmd = -ctrl[CTRL_CSKY] * s1
    elif ctrl_kind == CTRL_FORCE_REFERENCE:
        f_cmd = signal_at(ref_kind, ref_par, ref_table, t)[0]
    elif ctrl_kind == CTRL_POSITION_PID or ctrl_kind == CTRL_OPEN_LOOP:  # noqa: SIM109
        f_cmd = math.nan
        ref = signal_at(ref_kind, ref_par, ref_table, t)[0]
    return f_cmd, ref


@kernel
def coil_duty(ctrl_kind: int, off: bool, f_cmd: float, ref: float, f_meas: float,
              zsusp_meas: float, period: float, vsup: float, force_gains: np.ndarray,
              force_pid: np.ndarray, position_gains: np.ndarray,
              position_pid: np.ndarray) -> float:
    """The driver's duty in [−1, 1]: the position PID on the measured deflection, the open-loop
    voltage, or the force PID on the measured force; 0 when off (e-stop, trip) or passive."""
    if off or ctrl_kind == CTRL_PASSIVE:
        demand = 0.0
    elif ctrl_kind == CTRL_POSITION_PID:
        demand = pid_update(ref, zsusp_meas, period, position_gains, position_pid)
    elif ctrl_kind == CTRL_OPEN_LOOP:
        demand = ref
    else:
        demand = pid_update(f_cmd, f_meas, period, force_gains, force_pid)
    duty: float = min(max(demand / vsup, -1.0), 1.0)
    return duty


@kernel
def advance(
    n: int,
    tick0: int,
    period: float,
    substeps: int,
    plant: int,
    mech: np.ndarray,
    lin: np.ndarray,
    coil_on: bool,
    coil: np.ndarray,
    sens: np.ndarray,
    lim: np.ndarray,
    road_kind: int,
    road_par: np.ndarray,
    road_table: np.ndarray,
    ctrl_kind: int,
    ctrl: np.ndarray,
    ref_kind: int,
    ref_par: np.ndarray,
    ref_table: np.ndarray,
    force_gains: np.ndarray,
    force_pid: np.ndarray,
    position_gains: np.ndarray,
    position_pid: np.ndarray,
    filt_coef: np.ndarray,
    filt_state: np.ndarray,
    estimator: np.ndarray,
    x_hat: np.ndarray,
    x: np.ndarray,
    mem: np.ndarray,
    rng: np.ndarray,
    gauss: np.ndarray,
    out: np.ndarray,
) -> tuple[int, int]:
    """Run ticks tick0 … tick0 + n − 1, writing one row each into out[0:n].

    Returns (status, rows written). The run stops early, after writing the row of the
    offending tick, when the state diverges (STATUS_DIVERGED, the code in mem[MEM_TRIP]) or
    a limit trips (STATUS_TRIPPED); a tripped or e-stopped actuator gives zero force/voltage.
    """
    h = period / substeps
    vsup = coil[VSUP]
    # how a change of the held force moves ẋ (B of the plant), for the right-limit derivative
    b1 = lin[1, 4] if plant == PLANT_LINEAR else mech[INV_MS]
    b3 = lin[3, 4] if plant == PLANT_LINEAR else -mech[INV_MU]
    for j in range(n):
        k = tick0 + j
        t = k * period
        zr, vr = signal_at(road_kind, road_par, road_table, t)

        # 1. sensors, with the force and voltage held until t_k (noise drawn in a fixed order)
        old_force = mem[MEM_FORCE]
        old_voltage = mem[MEM_VOLTAGE]
        d = derivatives(state_of(x), vr, old_force, old_voltage, coil_on, plant, mech, lin,
                        coil)
        fa_now = coil[KF] * x[4] if coil_on else old_force
        w0, w1, w2, w3, w4 = normals5(rng, gauss)
        f_raw = measure_force(fa_now, t, w0, sens)
        f_meas = lowpass(f_raw, filt_coef, filt_state)
        zsusp_meas = measure_displacement(x[0], w1, sens)
        zt_meas = measure_displacement(x[2], w2, sens)
        acc_s_meas = measure_acceleration(d[1], w3, sens)
        acc_u_meas = measure_acceleration(d[3], w4, sens)

        # 2. outer controller, on the true state or on the Kalman estimate from the sensors
        if ctrl[CTRL_ESTIMATED] != 0.0:
            if plant == PLANT_LINEAR:
                estimate(estimator, x_hat, f_raw, zsusp_meas, zt_meas, acc_s_meas, acc_u_meas)
            else:
                estimate_nonlinear(estimator, x_hat, f_raw, zsusp_meas, zt_meas, acc_s_meas,
                                   acc_u_meas, period, mech)
            f_cmd, ref = outer_control(ctrl_kind, ctrl, x_hat[0], x_hat[1], x_hat[2],
                                       x_hat[3], t, ref_kind, ref_par, ref_table)
        else:
            f_cmd, ref = outer_control(ctrl_kind, ctrl, x[0], x[1], x[2], x[3], t, ref_kind,
                                       ref_par, ref_table)

        # 3. actuator
        off = mem[MEM_ESTOP] != 0.0 or mem[MEM_TRIP] != 0.0
        force = 0.0
        voltage = 0.0
        # e-stop or trip opens the driver: the coil current is interrupted at once
        coil_live = coil_on and not off
        if coil_on and off:
            x[4] = 0.0
        if coil_on:
            duty = coil_duty(ctrl_kind, off, f_cmd, ref, f_meas, zsusp_meas, period, vsup,
                             force_gains, force_pid, position_gains, position_pid)
            voltage = duty * vsup
            f_act = coil[KF] * x[4]
        else:
            duty = 0.0
            if not off:
                force = f_cmd
                clip = ctrl[CTRL_FORCE_CLIP]
                if clip > 0.0:
                    force = min(max(force, -clip), clip)
            f_act = force

        # 4. limits: the actuator goes to zero from this tick on
        status = STATUS_OK
        if mem[MEM_TRIP] == 0.0:
            breach = limit_breach(f_act, voltage, x[4], x[0], lim, mem)
            if breach != TRIP_NONE:
                mem[MEM_TRIP] = breach
                status = STATUS_TRIPPED
                force = 0.0
                voltage = 0.0
                duty = 0.0
                f_act = 0.0
                x[4] = 0.0
                coil_live = False
        mem[MEM_FORCE] = force
        mem[MEM_VOLTAGE] = voltage

        # 5. the row: state at t_k, accelerations with the force acting from t_k. ẋ is
        # affine in the held force and voltage, so the left limit is moved, not recomputed.
        if coil_live:
            d = (d[0], d[1], d[2], d[3], d[4] + (voltage - old_voltage) * coil[INV_IND])
        elif coil_on:  # the driver is open: no coil current, no force
            d = derivatives(state_of(x), vr, 0.0, 0.0, False, plant, mech, lin, coil)
        else:
            step = force - old_force
            d = (d[0], d[1] + b1 * step, d[2], d[3] + b3 * step, d[4])
        zu = zr - x[2]
        row = out[j]
        row[0] = t
        row[1] = zr
        row[2] = zu - x[0]
        row[3] = zu
        row[4] = x[1]
        row[5] = x[3]
        row[6] = x[0]
        row[7] = x[2]
        row[8] = d[1]
        row[9] = d[3]
        row[10] = f_cmd
        row[11] = f_act
        row[12] = f_meas
        row[13] = voltage
        row[14] = x[4]
        row[15] = duty
        row[16] = ref if ctrl_kind == CTRL_POSITION_PID else math.nan
        row[17] = tire_force(x[2], mech) if plant != PLANT_LINEAR else mech[KT] * x[2]
        row[18] = zsusp_meas
        row[19] = zt_meas
        row[20] = acc_s_meas
        row[21] = acc_u_meas
        if status != STATUS_OK:
            return status, j + 1

        # 6. physics over [t_k, t_k+1)
        for s in range(substeps):
            ts = t + s * h
            if mech[KT] * x[2] <= -mech[STATIC_TIRE]:  # contact lost (or the tire would pull)
                mem[MEM_AIRBORNE] += h
            if s > 0:
                d = derivatives(state_of(x), rate_at(road_kind, road_par, road_table, ts),
                                force, voltage, coil_live, plant, mech, lin, coil)
            rk4_step(x, d, ts, h, road_kind, road_par, road_table, force, voltage, coil_live,
                     plant, mech, lin, coil)
        code = _divergence(x)
        if code != 0:
            mem[MEM_TRIP] = code
            return STATUS_DIVERGED, j + 1
    return STATUS_OK, n
