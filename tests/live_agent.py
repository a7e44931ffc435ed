"""A real `quartercar agent --virtual` on a free loopback UDP port, for the tests that need
the hardware loop's real processes (tests/server/test_network_rig.py): start, its JSON log
lines with their arrival times, SIGKILL, SIGTERM."""

from __future__ import annotations

import json
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import Any

from live_server import ROOT

PREFIX: list[str] = []


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Agent:
    """`python -m server.cli agent --virtual --port P [options]`; `lines` holds
    (arrival time on time.monotonic(), parsed JSON line) in order."""

    def __init__(self, *options: str) -> None:
        self.port = free_udp_port()
        self.url = f"udp://127.0.0.1:{self.port}"
        self.options = options
        self.lines: queue.Queue[tuple[float, dict[str, Any]]] = queue.Queue()
        self.seen: list[tuple[float, dict[str, Any]]] = []
        self.proc: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None

    def start(self, timeout_s: float = 120.0) -> None:
        self.proc = subprocess.Popen(
            [*PREFIX, sys.executable, "-m", "server.cli", "agent", "--virtual", "--port",
             str(self.port), *self.options],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.wait_for("listening", timeout_s)

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put((time.monotonic(), json.loads(line)))

    def wait_for(self, state: str, timeout_s: float) -> tuple[float, dict[str, Any]]:
        """The next line with this state (earlier lines are kept in `seen`)."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                at, line = self.lines.get(timeout=left)
            except queue.Empty:
                break
            self.seen.append((at, line))
            if line["state"] == state:
                return at, line
        raise AssertionError(f"no {state!r} line within {timeout_s} s; seen "
                             f"{[line['state'] for _, line in self.seen]}")

    def kill(self) -> float:
        """SIGKILL; the time it was sent (time.monotonic())."""
        assert self.proc is not None
        at = time.monotonic()
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)
        return at

    def stop(self) -> None:
        proc = self.proc
        if proc is None:
            return
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        if self._reader is not None:
            self._reader.join(timeout=5)
        for pipe in (proc.stdout, proc.stderr):
            if pipe:
                pipe.close()
        self.proc = None
