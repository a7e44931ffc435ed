"""The words of a run's life, one meaning each: its status and its pace (docs/api.md §Run
statuses, §POST /api/runs). StrEnum members compare equal to their strings, so stored rows,
JSON bodies and stream messages keep the same text."""

from __future__ import annotations

from enum import StrEnum


class RunStatus(StrEnum):
    """Where a run is in its life: two live statuses, then one final status for good."""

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


class Pace(StrEnum):
    """How the loop process spaces a run's ticks: on the wall clock, or as fast as it can."""

    REALTIME = "realtime"
    FAST = "fast"
