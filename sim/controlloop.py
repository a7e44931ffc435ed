"""What a test's controllers need between ticks, shared by the simulator and the rig loop.

`ControlLoop` holds the compiled tick's controller side of a scenario: the outer controller's
vector (LQR K, skyhook c_sky, force clip, estimated or true state), the force and position
PID loops (gains and state), the load cell's low-pass, the Kalman filter and its estimate,
the limits, the memory of e-stop and trips; and the live changes, each acting from the next
tick and returning its index:

    estop()                     actuator to zero from the next tick
    set_force_pid(PidGains)     force loop [V/N, V/(N·s), V·s/N], bumpless
    set_position_pid(PidGains)  position loop [V/m, V/(m·s), V·s/m], bumpless
    set_lqr_gain(K)             K = [k_zsusp, k_vs, k_zt, k_vu]
    set_skyhook(c_sky_Nspm)     [N·s/m]

`sim.simulator.Simulator` adds the physics and its sensors; `sim.rigloop.MeasuredLoop` takes
the measurements of a real (or virtual) rig instead.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from sim import kernel as k
from sim import validate
from sim.errors import ParameterError
from sim.estimator import PACK_COLUMNS, Q_ROAD_DEFAULT_M2_PER_S, design_estimator, pack
from sim.params import RigConfig
from sim.pid import N_PID_STATE, PidGains, change_gains, gains_vector
from sim.scenario import Scenario
from sim.sensors import butterworth_coefficients, prime_lowpass
from sim.signalprogram import ZERO_PROGRAM

TRIP_NAMES = {
    k.TRIP_FORCE: ("force", "N", "force_limit_N"),
    k.TRIP_VOLTAGE: ("coil voltage", "V", "coil_voltage_limit_V"),
    k.TRIP_CURRENT: ("coil current", "A", "coil_current_limit_A"),
    k.TRIP_TRAVEL: ("suspension travel", "m", "suspension_travel_limit_m"),
}


@functools.lru_cache(maxsize=64)
def _packed(rig: RigConfig, period_s: float) -> np.ndarray:
    packed = pack(design_estimator(rig.mechanics, rig.sensors, period_s,
                                   Q_ROAD_DEFAULT_M2_PER_S))
    packed.setflags(write=False)
    return packed


def packed_estimator(rig: RigConfig, period_s: float) -> np.ndarray:
    """The packed Kalman filter (sim.estimator.pack) of this rig at this control period,
    designed once per rig and period (a sweep builds many loops)."""
    return _packed(rig, period_s).copy()


class ControlLoop:
    """The controller side of a scenario on a rig (module docstring)."""

    def __init__(self, scenario: Scenario, rig: RigConfig | None, *,
                 estimated_by_default: bool) -> None:
        self.scenario = scenario
        self.rig = rig if rig is not None else RigConfig()
        s = scenario
        self.period = s.period_s
        self.ticks = s.ticks
        self.tick = 0
        self.status = "running"
        self.events: list[dict[str, Any]] = []
        self._trip: dict[str, Any] | None = None

        lim = self.rig.limits
        self._lim = np.array([lim.force_limit_N, lim.coil_voltage_limit_V,
                              lim.coil_current_limit_A, lim.suspension_travel_limit_m])
        ctrl = s.controller
        self._ctrl_kind = ctrl.code
        clip = s.actuator.force_limit_N or 0.0
        self.estimated = (ctrl.kind in ("lqr", "skyhook")
                          and ctrl.estimated(default=estimated_by_default))
        self._ctrl = ctrl.vector(self.rig.mechanics, clip, self.estimated)
        ref = ctrl.reference.compile() if ctrl.reference is not None else ZERO_PROGRAM
        self._ref = (ref.kind_code, ref.par, ref.table)
        vmax = self.rig.actuator.supply_voltage_V
        self._force_gains = gains_vector(s.actuator.force_pid, self.period, 1.0, vmax)
        self._force_pid = np.zeros(N_PID_STATE)
        position = ctrl.gains if ctrl.gains is not None else PidGains(0.0, 0.0, 0.0)
        # Positive coil voltage pushes the masses apart (lowers zsusp): the sign is −1.
        self._position_gains = gains_vector(position, self.period, -1.0, vmax)
        self._position_pid = np.zeros(N_PID_STATE)
        self._filt_coef = butterworth_coefficients(s.actuator.filter_hz, s.control_rate_hz)
        self._filt_state = np.zeros(2)
        prime_lowpass(self._filt_coef, self._filt_state, 0.0)
        self._estimator = (packed_estimator(self.rig, self.period) if self.estimated
                           else np.zeros((4, PACK_COLUMNS)))
        self._x_hat = np.zeros(4)
        self._mem = np.zeros(k.N_MEM)

    @property
    def gain(self) -> np.ndarray:
        """The state-feedback gain K the controller applies now (zeros if it has none)."""
        return self._ctrl[0:4].copy()

    @property
    def done(self) -> bool:
        return self.status != "running"

    @property
    def estop_pressed(self) -> bool:
        """Whether `estop()` was called: the actuator is at zero from that tick on."""
        return bool(self._mem[k.MEM_ESTOP])

    def time_of(self, tick: int) -> float:
        """t_k = k / f of tick k, in s, as the trace and the events record it: the division,
        not k·T, so that t_k is the float nearest k / f (9 / 1000 → 0.009, where 9·0.001 gives
        0.009000000000000001; docs/physics.md §17). The physics runs on k·T, at most an ulp
        away."""
        return tick / self.scenario.control_rate_hz

    @property
    def airborne_s(self) -> float:
        return float(self._mem[k.MEM_AIRBORNE])

    @property
    def trip(self) -> dict[str, Any] | None:
        return self._trip

    @property
    def estimate(self) -> np.ndarray:
        """The Kalman estimate x̂ = [zsusp, żs, zt, żu] of the last tick (zeros when the
        controller acts on the true state and nothing updates it)."""
        return self._x_hat.copy()

    def _record_trip(self, row: np.ndarray) -> None:
        what, unit, limit_name = TRIP_NAMES[int(self._mem[k.MEM_TRIP])]
        value = float(self._mem[k.MEM_TRIP_VALUE])
        limit = float(getattr(self.rig.limits, limit_name))
        self.status = "tripped"
        self._trip = {
            "index": self.tick - 1, "t": float(row[0]), "limit": limit_name,
            "value": value, "bound": limit,
            "reason": f"{what} {value:.4g} {unit} exceeds the limit ±{limit:g} {unit} "
                      f"(limits.{limit_name})",
        }
        self.events.append({"kind": "trip", **self._trip})

    # -- live changes ---------------------------------------------------------------------

    def estop(self) -> int:
        """Actuator to zero from the next tick on (the run may go on, passively)."""
        self._mem[k.MEM_ESTOP] = 1.0
        self.events.append({"kind": "estop", "index": self.tick, "t": self.time_of(self.tick)})
        return self.tick

    def set_force_pid(self, gains: PidGains) -> int:
        """New force-loop gains, bumpless, from the next tick."""
        if not self.scenario.actuator.coil:
            raise ParameterError("force_pid", "this test has no voice coil: no force loop")
        change_gains(self._force_gains, self._force_pid, gains, self.period)
        return self._gain_event("force_pid", gains.to_mapping())

    def set_position_pid(self, gains: PidGains) -> int:
        """New position-loop gains, bumpless, from the next tick."""
        if self.scenario.controller.kind != "position_pid":
            raise ParameterError("position_pid", "this test has no position loop")
        change_gains(self._position_gains, self._position_pid, gains, self.period)
        return self._gain_event("position_pid", gains.to_mapping())

    def set_lqr_gain(self, K: np.ndarray) -> int:
        """New state-feedback gain K = [k_zsusp, k_vs, k_zt, k_vu] from the next tick."""
        if self.scenario.controller.kind != "lqr":
            raise ParameterError("lqr", "this test has no LQR controller")
        gain = np.asarray(K, dtype=float)
        if gain.shape != (4,) or not np.all(np.isfinite(gain)):
            raise ParameterError("lqr.K", f"must be 4 finite gains, got {validate.shown(K)}")
        self._ctrl[0:4] = gain
        return self._gain_event("lqr", {"K": [float(g) for g in gain]})

    def set_skyhook(self, c_sky_Nspm: float) -> int:
        if self.scenario.controller.kind != "skyhook":
            raise ParameterError("skyhook", "this test has no skyhook controller")
        if not (math.isfinite(c_sky_Nspm) and 0.0 <= c_sky_Nspm <= 1e5):
            raise ParameterError("skyhook.c_sky_Nspm", f"must be >= 0 and <= 100000, got "
                                 f"{validate.shown(c_sky_Nspm)}")
        self._ctrl[k.CTRL_CSKY] = c_sky_Nspm
        return self._gain_event("skyhook", {"c_sky_Nspm": c_sky_Nspm})

    def _gain_event(self, loop: str, gains: dict[str, Any]) -> int:
        self.events.append({"kind": "gain_change", "index": self.tick,
                            "t": self.time_of(self.tick), "loop": loop, "gains": gains})
        return self.tick
