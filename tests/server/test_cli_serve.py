"""`quartercar serve` as a real process on loopback (docs/cli.md §serve): the address line
comes only once the server answers, and a port in use is one line on stderr and exit code 2.
"""

from __future__ import annotations

import queue
import re
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx2 as httpx
import pytest
from live_server import ROOT, child_environment

LINE = re.compile(r"^quartercar: serving the API on http://127\.0\.0\.1:(\d+) \(data in (.+)\)$")
START_BOUND_S = 90.0
"""Only stops a stuck test: the first start of a session may compile the simulator."""


def serve(*argv: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "server.cli", "serve", *argv], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=child_environment(), start_new_session=True)


def stderr_lines(proc: subprocess.Popen[str]) -> queue.Queue[str | None]:
    """The process's stderr line by line, None at its end, read by a thread."""
    lines: queue.Queue[str | None] = queue.Queue()

    def read() -> None:
        assert proc.stderr is not None
        for raw in proc.stderr:
            lines.put(raw.rstrip("\n"))
        lines.put(None)

    threading.Thread(target=read, daemon=True).start()
    return lines


@pytest.fixture
def held_port() -> Iterator[int]:
    """A loopback port another program listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


def test_a_port_in_use_is_one_line_naming_it_and_exit_code_2(held_port: int,
                                                             tmp_path: Path) -> None:
    proc = serve("--port", str(held_port), "--data", str(tmp_path / "data"))
    _, err = proc.communicate(timeout=START_BOUND_S)
    assert proc.returncode == 2
    lines = err.splitlines()
    assert lines == [f"quartercar: error: port: 127.0.0.1:{held_port} is in use by another "
                     "program: choose another --port"]
    assert "serving" not in err


def test_the_address_line_comes_when_the_server_answers(tmp_path: Path) -> None:
    data = tmp_path / "data"
    with serve("--port", "0", "--data", str(data)) as proc:  # 0: the kernel picks a port
        lines = stderr_lines(proc)
        try:
            line = lines.get(timeout=START_BOUND_S)
            assert line is not None, f"serve ended without its line (exit {proc.wait()})"
            match = LINE.match(line)
            assert match is not None, line
            # at once, no retry: the line promises a server that answers
            health = httpx.get(f"http://127.0.0.1:{match.group(1)}/api/health", timeout=10.0)
            assert health.status_code == 200
            assert health.json()["status"] == "ok"
            assert match.group(2) == str(data)
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=30)
        rest = []
        while (item := lines.get(timeout=10)) is not None:
            rest.append(item)
    assert proc.returncode == 0  # Ctrl-C: a clean end
    assert rest == []  # the line once, and no traceback after it
