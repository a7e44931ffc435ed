"""Loop processes as the web side holds them: a process and its pipes, a spare kept warm at
SCHED_IDLE, how one ended (server.worker uses these)."""

from __future__ import annotations

import contextlib
import os
import signal
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.context import SpawnProcess

from server.pipes import Inbox


@dataclass(eq=False)
class Spare:
    """A loop process and the web side's ends of its pipes."""

    process: SpawnProcess
    cmd: Connection
    data: Inbox
    replies: Inbox
    ready: bool = False  # its "ready" reply was read
    failed: bool = False  # its reply said it could not start


def set_idle_priority(pid: int | None, on: bool) -> None:
    """SCHED_IDLE (on) or the normal policy (off) for every thread of process `pid`, where
    Linux permits it (an unprivileged process may go back from SCHED_IDLE to SCHED_OTHER at
    nice 0 since Linux 2.6.39); elsewhere nothing."""
    if pid is None or not hasattr(os, "SCHED_IDLE"):
        return
    policy = os.SCHED_IDLE if on else os.SCHED_OTHER
    try:
        threads = [int(tid) for tid in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        threads = [pid]
    for tid in threads:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, policy, os.sched_param(0))


def discard(spare: Spare) -> None:
    """End a spare process and close its pipes. It is killed: it never drove a run, holds
    nothing but its pipes, and may still be warming up at SCHED_IDLE (a polite "quit" could
    wait for CPU time that never comes)."""
    spare.process.kill()
    spare.process.join()
    spare.process.close()
    for conn in (spare.cmd, spare.data.conn, spare.replies.conn):
        conn.close()


def describe_exit(code: int) -> str:
    """A process's exit code as words: "exit code 1", "killed by signal SIGKILL"."""
    if code >= 0:
        return f"exit code {code}"
    try:
        return f"killed by signal {signal.Signals(-code).name}"
    except ValueError:
        return f"killed by signal {-code}"
