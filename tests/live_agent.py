"""A real `quartercar agent --virtual` on a free loopback UDP port, for the tests that need
the hardware loop's real processes (tests/server/test_network_rig.py,
tests/test_architecture.py): start, its JSON log lines with their arrival times, SIGKILL,
SIGTERM.

Its rig key is a file in a temporary folder (``key_file``), given with --key; its
XDG_CONFIG_HOME is another temporary folder, so even a forgotten --key never reads or makes
the key in the home folder. Pass ``agent.key_file`` to the server (live_server.Server's
rig_key)."""

from __future__ import annotations

import json
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from live_server import ROOT, child_environment, session_folder

from wire import rigkey
from wire.qcr2 import Command, Hello, Sample
from wire.rigsession import Refused, ServerSession

PREFIX: list[str] = []


def make_key_file(folder: Path | None = None) -> Path:
    """A fresh rig key file (mode 0600) in ``folder``, or in a new folder of the test
    session's temporary folder (live_server.session_folder)."""
    where = Path(tempfile.mkdtemp(dir=session_folder())) if folder is None else folder
    path = where / "rig.key"
    rigkey.create(path)
    return path


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Agent:
    """`python -m server.cli agent --virtual --port P [options]`; `lines` holds
    (arrival time on time.monotonic(), parsed JSON line) in order. ``env``: variables set
    for the process on top of live_server.child_environment()."""

    def __init__(self, *options: str, key_file: Path | None = None,
                 env: Mapping[str, str] | None = None) -> None:
        self.env = {**child_environment(), **(env or {})}
        self.key_file = make_key_file() if key_file is None else key_file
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
             str(self.port), "--key", str(self.key_file), *self.options],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env=self.env)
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


class Client:
    """The server's end of qcr2 on a loopback socket of its own, for tests that play the
    server: a session (wire.rigsession.ServerSession) under ``key``, commands, samples."""

    def __init__(self, port: int, key: bytes) -> None:
        self.agent = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.session = ServerSession(key)
        self.seq = 0
        self.sent_at: dict[int, float] = {}
        self.sent: list[bytes] = []

    def _next_seq(self) -> int:
        self.seq = (self.seq + 1) % 2**32
        return self.seq

    def request(self) -> None:
        """A hello request (the same server nonce every time)."""
        self.send_raw(self.session.request(self._next_seq(), time.monotonic_ns()))

    def command(self, duty: float = 0.0, *, enable: bool = False, estop: bool = False,
                watchdog_ms: int = 50, seq: int | None = None) -> Command:
        assert self.session.id is not None, "no session: hello() first"
        return Command(seq=self._next_seq() if seq is None else seq,
                       timestamp_ns=time.monotonic_ns(), session=self.session.id, duty=duty,
                       enable=enable, estop=estop, watchdog_ms=watchdog_ms)

    def send(self, duty: float = 0.0, **flags: Any) -> Command:
        cmd = self.command(duty, **flags)
        self.send_raw(self.session.seal(cmd))
        self.sent_at[cmd.seq] = time.monotonic()
        return cmd

    def send_raw(self, data: bytes) -> None:
        self.sent.append(data)
        self.sock.sendto(data, self.agent)

    def recv(self, timeout_s: float = 2.0) -> Hello | Sample:
        self.sock.settimeout(timeout_s)
        got = self.session.receive(self.sock.recv(4096))
        assert not isinstance(got, Refused), got
        return got

    def sample(self, timeout_s: float = 2.0) -> Sample:
        message = self.recv(timeout_s)
        assert isinstance(message, Sample), message
        return message

    def collect(self, quiet_s: float = 0.0) -> list[tuple[float, Hello | Sample]]:
        """What has arrived (with arrival times), waiting until nothing came for quiet_s."""
        out: list[tuple[float, Hello | Sample]] = []
        self.sock.settimeout(quiet_s)  # 0: non-blocking
        while True:
            try:
                data = self.sock.recv(4096)
            except (BlockingIOError, TimeoutError):
                return out
            got = self.session.receive(data)
            assert not isinstance(got, Refused), got
            out.append((time.monotonic(), got))

    def hello(self) -> Sample:
        """Open the session: a hello request, its hello (returned in ``last_hello``), then a
        disabled command; that command's sample."""
        if self.session.id is None:
            self.request()
            got = self.recv()
            assert isinstance(got, Hello), got
            self.last_hello = got
        self.send()
        return self.sample()

    def close(self) -> None:
        self.sock.close()
