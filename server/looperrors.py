"""The errors LoopWorker raises, and a loop's Reply as its value or one of them."""

from __future__ import annotations

from typing import Any

from server.loopmessages import Reply
from sim.errors import ParameterError


class WorkerError(RuntimeError):
    """The loop could not do what was asked."""


class WorkerBusy(WorkerError):  # noqa: N818 (the names the web side uses)
    """Another run holds the rig, or the loop did not answer in time (nothing was changed)."""


class NoRun(WorkerError):  # noqa: N818 (the names the web side uses)
    """No run is going (or not the one named)."""


class RigUnavailable(WorkerError):  # noqa: N818 (the names the web side uses)
    """The network rig does not answer, or its channels do not fit the rig file."""


class RigRefused(WorkerError):  # noqa: N818 (the names the web side uses)
    """The network rig's link is too slow for this test: the gate, with the measured delay,
    or link.max_rtt_ms refused it (server.netrun); nothing was driven."""


class WorkerGone(WorkerError):  # noqa: N818 (the names the web side uses)
    """The loop process is not running."""


# -- the web side ---------------------------------------------------------------------------


def answer(reply: Reply) -> Any:
    """The reply's value if it is "ok"; else raise what its status means: ParameterError
    ("parameter", value = (field, detail)), WorkerBusy ("busy", "expired"), NoRun, RigUnavailable
    ("rig"), RigRefused ("refused"), WorkerError (anything else)."""
    status, value = reply.status, reply.value
    if status == "ok":
        return value
    if status == "parameter":
        raise ParameterError(*value)
    raise {"busy": WorkerBusy, "norun": NoRun, "expired": WorkerBusy,
           "rig": RigUnavailable, "refused": RigRefused}.get(status, WorkerError)(value)
