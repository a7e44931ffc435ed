"""The words of a run's life, one meaning each: its status and its pace (docs/api.md §Run
statuses, §POST /api/runs). StrEnum members compare equal to their strings, so stored rows,
JSON bodies and stream messages keep the same text."""

from __future__ import annotations

from enum import StrEnum


class RunStatus(StrEnum):
    """Where a run is in its life: two live statuses, then one final status for good.

    `estopped` is a run the e-stop ended, `tripped` one a safety limit ended (with its
    `trip` event); a database written before `tripped` existed keeps its limit trips as
    `estopped` with a `trip` event (docs/api.md §Run statuses).
    """

    QUEUED = "queued"
    RUNNING = "running"
    FINISHED = "finished"
    STOPPED = "stopped"
    ESTOPPED = "estopped"
    TRIPPED = "tripped"
    FAILED = "failed"
    INTERRUPTED = "interrupted"

    @property
    def live(self) -> bool:
        """The run holds the rig (queued or running)."""
        return self in (RunStatus.QUEUED, RunStatus.RUNNING)

    @property
    def final(self) -> bool:
        """The run is over for good; no status follows this one."""
        return not self.live


LIVE_STATUSES: tuple[RunStatus, ...] = tuple(s for s in RunStatus if s.live)
"""queued, running."""
END_STATUSES: tuple[RunStatus, ...] = tuple(s for s in RunStatus if s.final)
"""finished, stopped, estopped, tripped, failed, interrupted."""


INTERRUPTED_ERROR = "the server stopped while the run was going"
"""The error of an interrupted run: cut short by the server stopping, or found live by a
store opened after a crash."""


class Pace(StrEnum):
    """How the loop process spaces a run's ticks: on the wall clock, or as fast as it can."""

    REALTIME = "realtime"
    FAST = "fast"
