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

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim import kernel as k
from sim import validate
from sim.controlloop import ControlLoop
from sim.errors import DivergenceError, ParameterError
from sim.metrics import TRACE_COLUMNS
from sim.params import RigConfig
from sim.plant import N_STATE, PLANT_LINEAR, PLANT_NONLINEAR, coil_vector, mechanics_vector
from sim.runmetrics import MetricsAccumulator
from sim.scenario import Scenario
from sim.sensors import (
    gauss_table,
    new_rng,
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
    """The recorded rows of a run (the columns of docs/physics.md §17, then EXTRA_COLUMNS) and
    how it ended."""

    data: np.ndarray
    rate_hz: float
    airborne_s: float
    status: str
    trip: dict[str, Any] | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    columns: tuple[str, ...] = COLUMNS

    def column(self, name: str) -> np.ndarray:
        return self.data[:, self.columns.index(name)]

    def as_mapping(self) -> dict[str, np.ndarray]:
        return {name: self.data[:, i] for i, name in enumerate(self.columns)}


class Simulator(ControlLoop):
    """A scenario on a rig, advanced tick by tick (module docstring)."""

    columns = COLUMNS

    def __init__(self, scenario: Scenario, rig: RigConfig | None = None) -> None:
        super().__init__(scenario, rig, estimated_by_default=False)
        s = scenario
        self.substeps = s.substeps
        self._divergence: DivergenceError | None = None
        self._plant = PLANT_LINEAR if s.plant == "linear" else PLANT_NONLINEAR
        self._mech = mechanics_vector(self.rig.mechanics)
        self._lin = linear_block(self.rig) if s.plant == "linear" else np.zeros((4, 6))
        self._coil_on = s.actuator.coil
        self._coil = coil_vector(self.rig.actuator)
        self._sens = sensor_vector(self.rig.sensors)
        road = s.road.compile()
        self._road = (road.kind_code, road.par, road.table)
        self._x = np.zeros(N_STATE)
        self._rng = new_rng(s.seed)
        self._gauss = _GAUSS

    # -- stepping -------------------------------------------------------------------------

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
            self._estimator, self._x_hat, self._x, self._mem, self._rng, self._gauss, out,
        )
        out[:rows, 0] = np.arange(self.tick, self.tick + rows) / self.scenario.control_rate_hz
        self.tick += rows  # t as time_of gives it, not the kernel's k·T
        if status == k.STATUS_TRIPPED:
            self._record_trip(out[rows - 1])
        elif status == k.STATUS_DIVERGED:
            self.status = "diverged"
            code = int(self._mem[k.MEM_TRIP])
            t = self.time_of(self.tick - 1)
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

    def set_initial_state(self, x: Any) -> None:
        """Start from x = [zsusp, żs, zt, żu] (deviations from rest) instead of rest."""
        if self.tick != 0:
            raise ParameterError("initial_state", "can only be set before the first tick")
        state = np.asarray(x, dtype=float)
        if state.shape != (4,) or not np.all(np.isfinite(state)):
            raise ParameterError("initial_state",
                                 f"must be 4 finite numbers, got {validate.shown(x)}")
        self._x[0:4] = state


def metrics_of(trace: Trace, scenario: Scenario, rig: RigConfig) -> dict[str, float]:
    """The metrics (docs/physics.md §14) of a trace of ``scenario`` on ``rig``: its rows
    through the MetricsAccumulator that a live run feeds tick by tick."""
    acc = MetricsAccumulator(scenario, rig, trace.columns, trace.rate_hz)
    acc.add(trace.data)
    return acc.result(airborne_s=trace.airborne_s)


def simulate(scenario: Scenario, rig: RigConfig | None = None) -> tuple[Trace, dict[str, float]]:
    """Run a scenario to its end; the trace and its metrics."""
    rig = rig if rig is not None else RigConfig()
    trace = Simulator(scenario, rig).run()
    return trace, metrics_of(trace, scenario, rig)
