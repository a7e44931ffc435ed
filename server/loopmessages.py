"""What goes over the pipes between the web process (server.worker) and the loop process
(server.loopprocess): typed commands one way, messages and replies the other.

All are frozen dataclasses and pickle as such (server.pipes frames them). Times are on
``time.perf_counter()``, the host's monotonic clock, the same in every process [s].

Commands (web → loop, the command pipe), polled by the loop between two ticks:
- StartRun(request_id, deadline_s, run_id, scenario, pace, estop_seq): a run of the
  validated scenario; estop_seq is the e-stop counter's value when it was asked.
- SetGains(request_id, deadline_s, run_id, loop, payload): new gains, validated (and an LQR
  K designed) in the web process; run_id None: the run going, whichever it is.
- StopRun(run_id): end the run (None: whichever is going); no reply.
- Quit(): end the loop process (a run going ends "stopped").
A request (StartRun, SetGains) is refused after its deadline_s, so a caller that timed out
knows nothing changed; its answer is a Reply on the reply pipe.

Messages (loop → web, the message pipe), in the order the loop sent them:
- RunStarted: tick 0 is due at t0_s.
- Rows: float64 (n, len(columns)), one frame per frame interval of simulated time and the
  rest at the end; frames are contiguous in index.
- Event: a dict as ``Simulator.events`` gives it, with "kind" and "index" ("gain_change",
  "estop" with the press-to-tick "latency_ms", "trip", "link", "backlog"). An event is sent
  before the Rows that hold its index. The end of a run is RunEnded, not an Event.
- LoopStats: the loop's timing over the run so far, every STATS_INTERVAL_S of wall time and
  once at the end (final=True).
- RunEnded: the run's final status (server.runstatus.RunStatus), its metrics
  (docs/physics.md §14, over every row of the run; None when failed), error text and trip.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np

from server.runstatus import Pace, RunStatus
from sim.pid import PidGains
from sim.scenario import Scenario

# -- commands ---------------------------------------------------------------------------


@dataclass(frozen=True)
class StartRun:
    """Start run `run_id` of `scenario` at `pace`, unless after deadline_s."""

    request_id: int
    deadline_s: float
    run_id: int
    scenario: Scenario
    pace: Pace
    estop_seq: float


GainPayload: TypeAlias = PidGains | tuple[float, ...] | float
"""A PID's gains, an LQR gain row K (N per state unit) or a skyhook c_sky [N·s/m]."""


@dataclass(frozen=True)
class SetGains:
    """New gains of `loop` ("force_pid", "position_pid", "lqr", "skyhook") for run_id."""

    request_id: int
    deadline_s: float
    run_id: int | None
    loop: str
    payload: GainPayload


@dataclass(frozen=True)
class StopRun:
    """End run_id (None: the run going, whichever)."""

    run_id: int | None


@dataclass(frozen=True)
class Quit:
    """End the loop process."""


Command: TypeAlias = StartRun | SetGains | StopRun | Quit
Request: TypeAlias = StartRun | SetGains


@dataclass(frozen=True)
class Reply:
    """The loop's answer to request request_id (0: the process is ready, value its pid).
    status: "ok", "parameter" (value = (field, detail)), "busy", "norun", "expired", "rig",
    "refused" or "error" (value = the text)."""

    request_id: int
    status: str
    value: Any


# -- messages ---------------------------------------------------------------------------


@dataclass(frozen=True)
class RunStarted:
    """A run began; tick 0 is due at t0_s (time.perf_counter()) [s]."""

    run_id: int
    ticks: int
    rate_hz: float
    columns: tuple[str, ...]
    pace: str
    t0_s: float


@dataclass(frozen=True, eq=False)
class Rows:
    """Trace rows first_index … first_index + len(rows) − 1, in RunStarted.columns."""

    run_id: int
    first_index: int
    rows: np.ndarray


@dataclass(frozen=True)
class Event:
    """A run event: {"kind", "index", "t", …} as Simulator.events has it."""

    run_id: int
    event: dict[str, Any]


@dataclass(frozen=True)
class LoopStats:
    """Loop timing over the run so far. rate_hz is the control rate, achieved_hz ticks per
    wall second; lateness [ms] is how far a tick started after its deadline (0 in a fast
    run), an overrun a tick more than one period late. realtime_priority: the run got
    SCHED_FIFO. link: a network run's link figures (NetworkRun.link_summary), else None."""

    run_id: int
    pace: str
    rate_hz: float
    ticks: int
    lateness_p50_ms: float
    lateness_p99_ms: float
    lateness_max_ms: float
    overruns: int
    achieved_hz: float
    realtime_priority: bool
    final: bool
    link: dict[str, Any] | None = None


@dataclass(frozen=True)
class RunEnded:
    """The run is over: FINISHED, STOPPED, ESTOPPED (the e-stop, on either side), TRIPPED
    (a safety limit: trip holds which), FAILED (a diverging state, a failed link, or the
    loop process died: error says which); metrics (docs/physics.md §14), error text, trip."""

    run_id: int
    status: RunStatus
    metrics: dict[str, float] | None
    error: str | None
    trip: dict[str, Any] | None


Message: TypeAlias = RunStarted | Rows | Event | LoopStats | RunEnded
