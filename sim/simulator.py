"""The one stepping simulator: offline runs, sweeps and the server's live loop all use it.

Contract (like scipy's ``OdeSolver.step()``):

    sim = Simulator(scenario, rig)
    row = sim.step()          # one control tick: returns its trace row, advances sim.tick
    rows = sim.advance(n)     # n ticks at once (the same compiled code: identical numbers)
    trace = sim.run()         # every remaining tick, as a Trace

Between two calls the caller may change gains (`set_force_pid`, `set_position_pid`,
`set_lqr_gain`, `set_skyhook`) or press `estop()`; each acts from the next tick and returns
that tick's index. After the last tick, a divergence or a limit trip, ``sim.done`` is true
and further calls return no rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim import kernel as k
from sim.errors import DivergenceError, ParameterError
from sim.metrics import TRACE_COLUMNS, Tracking, compute_metrics
from sim.params import RigConfig
from sim.pid import N_PID_STATE, PidGains, change_gains, gains_vector
from sim.plant import N_STATE, PLANT_LINEAR, PLANT_NONLINEAR, coil_vector, mechanics_vector
from sim.road import ZERO_PROGRAM
from sim.scenario import Scenario
from sim.sensors import (
    butterworth_coefficients,
    gauss_table,
    new_rng,
    prime_lowpass,
    sensor_vector,
)

EXTRA_COLUMNS = ("zsusp_meas", "zt_meas", "acc_s_meas", "acc_u_meas")
COLUMNS = (*TRACE_COLUMNS, *EXTRA_COLUMNS)
UNITS = {
    "t": "s", "zr": "m", "zs": "m", "zu": "m", "vs": "m/s", "vu": "m/s", "zsusp": "m",
    "zt": "m", "acc_s": "m/s²", "acc_u": "m/s²", "f_cmd": "N", "f_act": "N", "f_meas": "N",
    "v_coil": "V", "i_coil": "A", "duty": "1", "zsusp_ref": "m", "f_tire": "N",
    "zsusp_meas": "m", "zt_meas": "m", "acc_s_meas": "m/s²", "acc_u_meas": "m/s²",
}
TRIP_NAMES = {
    k.TRIP_FORCE: ("force", "N", "force_limit_N"),
    k.TRIP_VOLTAGE: ("coil voltage", "V", "coil_voltage_limit_V"),
    k.TRIP_CURRENT: ("coil current", "A", "coil_current_limit_A"),
    k.TRIP_TRAVEL: ("suspension travel", "m", "suspension_travel_limit_m"),
}
DIVERGENCE_REASONS = {
    k.DIVERGE_NONFINITE: "the state is no longer finite",
    k.DIVERGE_DISPLACEMENT: f"a deflection exceeds {k.DIVERGE_DISPLACEMENT_M:g} m",
    k.DIVERGE_VELOCITY: f"a velocity exceeds {k.DIVERGE_VELOCITY_MPS:g} m/s",
    k.DIVERGE_CURRENT: f"the coil current exceeds {k.DIVERGE_CURRENT_A:g} A",
}
_GAUSS = gauss_table()


def linear_block(rig: RigConfig) -> np.ndarray:
    """[A | B | L] (4 × 6) of the linear design model, for the compiled linear plant."""
    from sim.linear import design_model

    model = design_model(rig.mechanics)
    block = np.zeros((4, 6))
    block[:, 0:4] = model.A
    block[:, 4] = model.B
    block[:, 5] = model.L
    return block


@dataclass
class Trace:
    """The recorded rows of a run (SPEC 5.1 columns, then EXTRA_COLUMNS) and how it ended."""

    data: np.ndarray
    rate_hz: float
    airborne_s: float
    status: str
    trip: dict[str, Any] | None = None
    events: list[dict[str, Any]] = field(default_factory=list)

    def column(self, name: str) -> np.ndarray:
        return self.data[:, COLUMNS.index(name)]

    def as_mapping(self) -> dict[str, np.ndarray]:
        return {name: self.data[:, i] for i, name in enumerate(COLUMNS)}


class Simulator:
    """A scenario on a rig, advanced tick by tick (module docstring)."""

    def __init__(self, scenario: Scenario, rig: RigConfig | None = None) -> None:
        self.scenario = scenario
        self.rig = rig if rig is not None else RigConfig()
        s = scenario
        self.period = s.period_s
        self.ticks = s.ticks
        self.substeps = s.substeps
        self.tick = 0
        self.status = "running"
        self.events: list[dict[str, Any]] = []
        self._trip: dict[str, Any] | None = None
        self._divergence: DivergenceError | None = None

        self._plant = PLANT_LINEAR if s.plant == "linear" else PLANT_NONLINEAR
        self._mech = mechanics_vector(self.rig.mechanics)
        self._lin = linear_block(self.rig) if s.plant == "linear" else np.zeros((4, 6))
        self._coil_on = s.actuator.coil
        self._coil = coil_vector(self.rig.actuator)
        self._sens = sensor_vector(self.rig.sensors)
        lim = self.rig.limits
        self._lim = np.array([lim.force_limit_N, lim.coil_voltage_limit_V,
                              lim.coil_current_limit_A, lim.suspension_travel_limit_m])
        road = s.road.compile()
        self._road = (road.kind_code, road.par, road.table)
        ctrl = s.controller
        self._ctrl_kind = ctrl.code
        clip = s.actuator.force_limit_N or 0.0
        self._ctrl = ctrl.vector(self.rig.mechanics, clip)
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
        self._x = np.zeros(N_STATE)
        self._mem = np.zeros(k.N_MEM)
        self._rng = new_rng(s.seed)
        self._gauss = _GAUSS

    @property
    def gain(self) -> np.ndarray:
        """The state-feedback gain K the controller applies now (zeros if it has none)."""
        return self._ctrl[0:4].copy()

    # -- stepping -------------------------------------------------------------------------

    @property
    def done(self) -> bool:
        return self.status != "running"

    def step(self) -> np.ndarray:
        """One control tick; its trace row (empty array when the run is over)."""
        rows = self.advance(1)
        return rows[0] if len(rows) else np.empty(0)

    def advance(self, n: int) -> np.ndarray:
        """Up to n ticks (fewer at the end of the run); their rows, shape (m, len(COLUMNS))."""
        n = max(0, min(n, self.ticks - self.tick)) if not self.done else 0
        out = np.empty((n, k.N_COLUMNS))
        return out[: self._advance_into(out)]

    def _advance_into(self, out: np.ndarray) -> int:
        """Run len(out) ticks into the rows of out; the number of rows written."""
        if len(out) == 0:
            return 0
        status, rows = k.advance(
            len(out), self.tick, self.period, self.substeps, self._plant, self._mech,
            self._lin, self._coil_on, self._coil, self._sens, self._lim, *self._road,
            self._ctrl_kind, self._ctrl, *self._ref, self._force_gains, self._force_pid,
            self._position_gains, self._position_pid, self._filt_coef, self._filt_state,
            self._x, self._mem, self._rng, self._gauss, out,
        )
        self.tick += rows
        if status == k.STATUS_TRIPPED:
            self._record_trip(out[rows - 1])
        elif status == k.STATUS_DIVERGED:
            self.status = "diverged"
            code = int(self._mem[k.MEM_TRIP])
            t = (self.tick - 1) * self.period
            self._divergence = DivergenceError(t, self.tick - 1, DIVERGENCE_REASONS[code])
        elif self.tick >= self.ticks:
            self.status = "finished"
        return int(rows)

    def run(self) -> Trace:
        """All remaining ticks, into one preallocated block. Raises DivergenceError if the
        state diverges."""
        out = np.empty((0 if self.done else self.ticks - self.tick, k.N_COLUMNS))
        rows = self._advance_into(out)
        if self._divergence is not None:
            raise self._divergence
        return Trace(data=out[:rows], rate_hz=self.scenario.control_rate_hz,
                     airborne_s=self.airborne_s, status=self.status, trip=self._trip,
                     events=list(self.events))

    @property
    def airborne_s(self) -> float:
        return float(self._mem[k.MEM_AIRBORNE])

    @property
    def trip(self) -> dict[str, Any] | None:
        return self._trip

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

    def set_initial_state(self, x: Any) -> None:
        """Start from x = [zsusp, żs, zt, żu] (deviations from rest) instead of rest."""
        if self.tick != 0:
            raise ParameterError("initial_state", "can only be set before the first tick")
        state = np.asarray(x, dtype=float)
        if state.shape != (4,) or not np.all(np.isfinite(state)):
            raise ParameterError("initial_state", f"must be 4 finite numbers, got {x!r}")
        self._x[0:4] = state

    # -- live changes ---------------------------------------------------------------------

    def estop(self) -> int:
        """Actuator to zero from the next tick on (the run may go on, passively)."""
        self._mem[k.MEM_ESTOP] = 1.0
        self.events.append({"kind": "estop", "index": self.tick, "t": self.tick * self.period})
        return self.tick

    def set_force_pid(self, gains: PidGains) -> int:
        """New force-loop gains, bumpless, from the next tick."""
        if not self._coil_on:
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
            raise ParameterError("lqr.K", f"must be 4 finite gains, got {K!r}")
        self._ctrl[0:4] = gain
        return self._gain_event("lqr", {"K": [float(g) for g in gain]})

    def set_skyhook(self, c_sky_Nspm: float) -> int:
        if self.scenario.controller.kind != "skyhook":
            raise ParameterError("skyhook", "this test has no skyhook controller")
        if not (math.isfinite(c_sky_Nspm) and 0.0 <= c_sky_Nspm <= 1e5):
            raise ParameterError("skyhook.c_sky_Nspm", f"must be >= 0 and <= 100000, got "
                                 f"{c_sky_Nspm!r}")
        self._ctrl[k.CTRL_CSKY] = c_sky_Nspm
        return self._gain_event("skyhook", {"c_sky_Nspm": c_sky_Nspm})

    def _gain_event(self, loop: str, gains: dict[str, Any]) -> int:
        self.events.append({"kind": "gain_change", "index": self.tick,
                            "t": self.tick * self.period, "loop": loop, "gains": gains})
        return self.tick


def tracking_of(scenario: Scenario) -> Tracking | None:
    """Which columns a tracking test compares: position reference, or force demand vs force."""
    ctrl = scenario.controller
    ref = ctrl.reference
    freq = getattr(ref, "frequency_hz", None) if ref is not None and ref.kind == "sine" else None
    if ctrl.kind == "position_pid":
        return Tracking("zsusp_ref", "zsusp", freq)
    if ctrl.kind in ("force_pid", "lqr", "skyhook") and scenario.actuator.coil:
        return Tracking("f_cmd", "f_act", freq if ctrl.kind == "force_pid" else None)
    return None


def metrics_of(trace: Trace, scenario: Scenario, rig: RigConfig) -> dict[str, float]:
    """SPEC 5.2 metrics of a finished trace."""
    return compute_metrics(trace.as_mapping(), rate_hz=trace.rate_hz,
                           static_tire_load_N=rig.mechanics.static_tire_load_N,
                           airborne_s=trace.airborne_s, tracking=tracking_of(scenario))


def simulate(scenario: Scenario, rig: RigConfig | None = None) -> tuple[Trace, dict[str, float]]:
    """Run a scenario to its end; the trace and its metrics."""
    rig = rig if rig is not None else RigConfig()
    trace = Simulator(scenario, rig).run()
    return trace, metrics_of(trace, scenario, rig)
