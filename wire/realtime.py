"""Real-time scheduling for the processes that own time: the loop process and the rig agent."""

from __future__ import annotations

import os

RT_PRIORITY = 10
"""SCHED_FIFO priority (low among real-time tasks: kernel threads go first)."""


def set_realtime_priority(on: bool) -> bool:
    """SCHED_FIFO at RT_PRIORITY (on) or the normal policy (off) for this process, where the
    OS permits it and there are two cores or more; whether it now runs at real-time priority.
    (A spinning real-time task would otherwise leave the web side, and its e-stop route, only
    the kernel's 5 % real-time throttling margin.)"""
    try:
        if on:
            if len(os.sched_getaffinity(0)) < 2:  # never starve the web side of its only core
                return False
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
        else:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):  # not Linux, or not permitted
        return False
    return on
