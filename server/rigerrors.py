"""What the rig coordinator (server.rig) refuses, as its own exceptions: nothing in the
coordinator knows HTTP. server.app maps each to its status code, with the exception's text
as the detail (docs/api.md §Errors):

    409  RigBusy, RunNotLive, GateRefused, LoopRefused    the request conflicts with the rig
    503  LoopDown, RigUnreachable, StorageRefused         the rig cannot take it now

A bad value in a request stays sim's ParameterError (422, the field named)."""

from __future__ import annotations


class RigError(RuntimeError):
    """The coordinator refused a request; nothing was changed."""


class RigBusy(RigError):  # noqa: N818 (a state, as the HTTP side reads it)
    """Another run holds the rig, is being started, or the loop said it is busy."""


class RunNotLive(RigError):  # noqa: N818
    """The run named is not the one holding the rig."""

    def __init__(self, run_id: int) -> None:
        super().__init__(f"run {run_id} is not running")
        self.run_id = run_id


class GateRefused(RigError):  # noqa: N818
    """The safety gate (sim.gate) judges these gains unstable with the rig's delay."""


class LoopRefused(RigError):  # noqa: N818
    """The loop refused the request: the network rig's measured link is too slow for the
    test, or the run it names ended meanwhile."""


class LoopDown(RigError):  # noqa: N818
    """The loop process is not running (the supervisor restarts it)."""


class RigUnreachable(RigError):  # noqa: N818
    """The network rig does not answer, or its channels do not fit the rig file."""


class StorageRefused(RigError):  # noqa: N818
    """The store cannot write, so no run starts (docs/safety.md §Storage failure)."""


CONFLICTS: tuple[type[RigError], ...] = (RigBusy, RunNotLive, GateRefused, LoopRefused)
"""The refusals answered 409."""
UNAVAILABLE: tuple[type[RigError], ...] = (LoopDown, RigUnreachable, StorageRefused)
"""The refusals answered 503."""
