"""Waiting for a real process in a test: poll a condition, give up after a generous bound.

The bound only stops a test that is stuck (a process that never answers); it is not a
figure of how fast anything is, which the benchmarks in bench/ measure."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_until(condition: Callable[[], bool], what: str, timeout_s: float = 30.0,
               poll_s: float = 0.02) -> None:
    """Return once ``condition()`` is true; AssertionError "`what` within timeout_s" if it
    never becomes true."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() >= deadline:
            raise AssertionError(f"{what}: not within {timeout_s:g} s")
        time.sleep(poll_s)
