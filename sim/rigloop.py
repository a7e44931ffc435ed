"""The control tick on a real (or virtual) rig: the same controllers, fed by measurements.

A rig gives positions, accelerations and force, not velocities or the coil current. Per
control tick k (t_k = k·T) `MeasuredLoop.step_measured(values)` takes the newest calibrated
measurement y = [F, zsusp, zt, z̈s, z̈u] (N, m, m, m/s², m/s²; sim.calibration) or None when
no fresh sample came (the last one is held and the row is marked stale) and:

 1. low-passes the load cell as the simulator does (sim.sensors.lowpass, actuator.filter_hz);
 2. updates the steady-state Kalman filter (sim.estimator) with u = the unfiltered force:
    x̂ = [zsusp, żs, zt, żu], predicting with the nonlinear rig model (with "plant": "linear"
    the linear one); a stale tick only predicts: a held sample is no news. LQR and skyhook
    act on x̂ (a rig has no "true" state);
 3. computes the outer controller and the coil's duty with the very functions of the
    simulated tick (sim.kernel.outer_control, coil_duty): force PID on the measured force,
    position PID on the measured deflection, open-loop voltage;
 4. applies the rig file's limits to the measurements (|F| > force_limit_N, |zsusp| >
    suspension_travel_limit_m, |duty·V_supply| > coil_voltage_limit_V): duty 0 from this tick,
    the run trips. The coil current is not measured, so its limit cannot act here;
 5. writes the row: the columns of docs/physics.md §17 from the measurements (zsusp, zt,
    acc_s, acc_u measured; vs, vu estimated; zr the road commanded to the rig; zu = zr − zt,
    zs = zu − zsusp;
    f_act = the load cell unfiltered, f_meas filtered; v_coil = duty·V_supply; i_coil only as
    the virtual rig's truth, else NaN; f_tire = kt·zt (liftoff-aware)), then the measured
    channels, then RIG_EXTRA_COLUMNS: stale (1 when the tick had no fresh sample) and the
    virtual rig's truth (NaN on hardware).

The duty to send is `duty` and `driver_enabled` after the step; `road_setpoint(k)` is the road
the command of tick k asks for: zr(t_(k+1)), one period ahead, because the sample that answers
this command is the measurement of tick k + 1 (the server owns the clock and the agent
answers each command with one sample; docs/rig-protocol.md).
"""

from __future__ import annotations

import math

import numpy as np

from sim import kernel as k
from sim.calibration import Calibration
from sim.controlloop import ControlLoop
from sim.errors import ParameterError
from sim.estimator import estimate, estimate_nonlinear, predict, predict_nonlinear
from sim.jit import kernel
from sim.params import RigConfig
from sim.plant import KT, STATIC_TIRE, mechanics_vector, tire_force
from sim.scenario import Scenario
from sim.sensors import lowpass
from sim.signalprogram import signal_at
from sim.simulator import COLUMNS, UNITS

RIG_EXTRA_COLUMNS = ("stale", "zsusp_true", "vs_true", "zt_true", "vu_true", "i_coil_true")
RIG_COLUMNS = (*COLUMNS, *RIG_EXTRA_COLUMNS)
RIG_UNITS = {**UNITS, "stale": "1", "zsusp_true": "m", "vs_true": "m/s", "zt_true": "m",
             "vu_true": "m/s", "i_coil_true": "A"}
_STALE = len(COLUMNS)


@kernel
def measured_tick(
    tick: int, period: float, vsup: float, mech: np.ndarray, lim: np.ndarray,
    road_kind: int, road_par: np.ndarray, road_table: np.ndarray,
    ctrl_kind: int, ctrl: np.ndarray, ref_kind: int, ref_par: np.ndarray,
    ref_table: np.ndarray, force_gains: np.ndarray, force_pid: np.ndarray,
    position_gains: np.ndarray, position_pid: np.ndarray, filt_coef: np.ndarray,
    filt_state: np.ndarray, estimator: np.ndarray, x_hat: np.ndarray, mem: np.ndarray,
    y: np.ndarray, fresh: bool, nonlinear: bool, row: np.ndarray,
) -> int:
    """One tick on measurements y (module docstring); STATUS_OK or STATUS_TRIPPED."""
    t = tick * period
    zr = signal_at(road_kind, road_par, road_table, t)[0]
    f_raw, zsusp, zt, acc_s, acc_u = y[0], y[1], y[2], y[3], y[4]
    f_meas = lowpass(f_raw, filt_coef, filt_state)
    if fresh and nonlinear:
        estimate_nonlinear(estimator, x_hat, f_raw, zsusp, zt, acc_s, acc_u, period, mech)
    elif fresh:
        estimate(estimator, x_hat, f_raw, zsusp, zt, acc_s, acc_u)
    elif nonlinear:  # a held sample is no news: predict only
        predict_nonlinear(x_hat, f_raw, period, mech)
    else:
        predict(estimator, x_hat, f_raw)
    f_cmd, ref = k.outer_control(ctrl_kind, ctrl, x_hat[0], x_hat[1], x_hat[2], x_hat[3], t,
                                 ref_kind, ref_par, ref_table)
    off = mem[k.MEM_ESTOP] != 0.0 or mem[k.MEM_TRIP] != 0.0
    duty = k.coil_duty(ctrl_kind, off, f_cmd, ref, f_meas, zsusp, period, vsup, force_gains,
                       force_pid, position_gains, position_pid)
    status = k.STATUS_OK
    if mem[k.MEM_TRIP] == 0.0:
        breach = k.limit_breach(f_raw, duty * vsup, 0.0, zsusp, lim, mem)
        if breach != k.TRIP_NONE:
            mem[k.MEM_TRIP] = breach
            status = k.STATUS_TRIPPED
            duty = 0.0
    if mech[KT] * zt <= -mech[STATIC_TIRE]:
        mem[k.MEM_AIRBORNE] += period
    zu = zr - zt
    row[0] = t
    row[1] = zr
    row[2] = zu - zsusp
    row[3] = zu
    row[4] = x_hat[1]
    row[5] = x_hat[3]
    row[6] = zsusp
    row[7] = zt
    row[8] = acc_s
    row[9] = acc_u
    row[10] = f_cmd
    row[11] = f_raw
    row[12] = f_meas
    row[13] = duty * vsup
    row[14] = math.nan
    row[15] = duty
    row[16] = ref if ctrl_kind == k.CTRL_POSITION_PID else math.nan
    row[17] = tire_force(zt, mech)
    row[18] = zsusp
    row[19] = zt
    row[20] = acc_s
    row[21] = acc_u
    return status


def check_rig_scenario(scenario: Scenario) -> None:
    """ParameterError unless the test can run on a rig: a voice coil (the rig's actuator), and
    LQR or skyhook on the estimated state (a rig measures no velocities)."""
    if not scenario.actuator.coil:
        raise ParameterError("actuator.kind", "a rig drives its voice coil through the driver: "
                             "use voice_coil (ideal is a simulation only)")
    ctrl = scenario.controller
    if ctrl.kind in ("lqr", "skyhook") and ctrl.state == "true":
        raise ParameterError("controller.state", "a rig measures no velocities: use "
                             "\"estimated\" (or leave it out)")


class MeasuredLoop(ControlLoop):
    """A scenario's controllers on a rig's measurements, tick by tick (module docstring)."""

    columns = RIG_COLUMNS

    def __init__(self, scenario: Scenario, rig: RigConfig | None = None) -> None:
        check_rig_scenario(scenario)
        super().__init__(scenario, rig, estimated_by_default=True)
        self.calibration = Calibration.of(self.rig.sensors)
        self._mech = mechanics_vector(self.rig.mechanics)
        self._vsup = self.rig.actuator.supply_voltage_V
        road = scenario.road.compile()
        self._road = (road.kind_code, road.par, road.table)
        self._held = np.zeros(5)
        self._nonlinear = scenario.plant != "linear"  # the filter's prediction model
        self.duty = 0.0
        self.driver_enabled = False
        self.stale_ticks = 0
        self.failure: str | None = None

    def road_setpoint(self, tick: int) -> float:
        """zr [m] that the command of this tick asks the rig for: zr(t_(tick+1))."""
        return float(signal_at(*self._road, (tick + 1) * self.period)[0])

    def hold(self, values: np.ndarray) -> None:
        """Take values as the measurement to hold (the sample that answered the handshake)."""
        self._held[:] = values

    def step_measured(self, values: np.ndarray | None,
                      truth: tuple[float, float, float, float, float] | None = None
                      ) -> np.ndarray:
        """One tick on `values` (calibrated, RIG_CHANNELS order) or, None, the held ones;
        its row of RIG_COLUMNS. Sets `duty` and `driver_enabled` for the command to send."""
        if self.done:
            return np.empty(0)
        stale = values is None
        if not stale:
            self._held[:] = values
        else:
            self.stale_ticks += 1
        row = np.empty(len(RIG_COLUMNS))
        status = measured_tick(
            self.tick, self.period, self._vsup, self._mech, self._lim, *self._road,
            self._ctrl_kind, self._ctrl, *self._ref, self._force_gains, self._force_pid,
            self._position_gains, self._position_pid, self._filt_coef, self._filt_state,
            self._estimator, self._x_hat, self._mem, self._held, not stale, self._nonlinear,
            row)
        row[0] = self.time_of(self.tick)  # k / f, not the kernel's k·T
        row[_STALE] = 1.0 if stale else 0.0
        row[_STALE + 1:] = truth if truth is not None else math.nan
        self.duty = float(row[15])
        self.driver_enabled = not (self._mem[k.MEM_ESTOP] or self._mem[k.MEM_TRIP])
        self.tick += 1
        if status == k.STATUS_TRIPPED:
            self.driver_enabled = False
            self._record_trip(row)
        elif self.tick >= self.ticks:
            self.status = "finished"
        return row

    def fail(self, reason: str, limit: str = "rig_watchdog", **details: float) -> None:
        """End the run as failed (the rig's watchdog, a bad link: `limit` names which), with
        a trip event carrying the reason and any details; duty 0."""
        self.status = "failed"
        self.failure = reason
        self.duty = 0.0
        self.driver_enabled = False
        self.events.append({"kind": "trip", "index": self.tick, "t": self.time_of(self.tick),
                            "limit": limit, "reason": reason, **details})
