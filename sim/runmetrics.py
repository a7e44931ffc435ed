"""A run's metrics, accumulated while it runs: what the loop process and `metrics_of` use.

    acc = MetricsAccumulator(scenario, rig, sim.columns)
    acc.add(rows)                                   # consecutive rows, any number at a time
    metrics = acc.result(airborne_s=sim.airborne_s)

The rows are those the simulator (sim.simulator.COLUMNS) or the rig loop
(sim.rigloop.RIG_COLUMNS) writes; the metrics are those of docs/physics.md §14, computed by
sim.metrics.TraceAccumulator in memory that does not grow with the run, and bit for bit the
same whatever the chunking.
"""

from __future__ import annotations

from collections.abc import Sequence

from sim.metrics import TraceAccumulator, Tracking
from sim.params import RigConfig
from sim.scenario import Scenario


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


class MetricsAccumulator(TraceAccumulator):
    """The metrics of a run of ``scenario`` on ``rig``, fed its rows as they come.

    ``columns``: the rows' column names (``sim.columns`` of the Simulator or MeasuredLoop);
    ``rate_hz``: the rows' rate, by default the scenario's control rate. The static tire load
    comes from the rig, the tracking columns from the controller (`tracking_of`), and the
    sine fit's window from the planned length, ``scenario.ticks`` rows: a run that ends
    early is fitted over the whole periods of that window it reached (sim.sinefit).
    """

    def __init__(self, scenario: Scenario, rig: RigConfig, columns: Sequence[str],
                 rate_hz: float | None = None) -> None:
        super().__init__(
            columns,
            rate_hz=scenario.control_rate_hz if rate_hz is None else rate_hz,
            static_tire_load_N=rig.mechanics.static_tire_load_N,
            tracking=tracking_of(scenario),
            planned_samples=scenario.ticks,
        )
