"""A real `quartercar serve` on a free loopback port, for the tests that need real processes
(tests/server/test_live.py, tests/browser/): start, stop (SIGINT), kill (SIGKILL), restart on
the same port and data folder, HTTP calls and a stream connection."""

from __future__ import annotations

import atexit
import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx2 as httpx
from websockets.sync.client import ClientConnection, connect

ROOT = Path(__file__).resolve().parents[1]
_CONFIG_HOME: list[str] = []


def session_folder() -> Path:
    """A temporary folder for this test session's processes, removed when it ends."""
    if not _CONFIG_HOME:
        _CONFIG_HOME.append(tempfile.mkdtemp(prefix="quartercar-tests-"))
        atexit.register(shutil.rmtree, _CONFIG_HOME[0], ignore_errors=True)
    return Path(_CONFIG_HOME[0])


def child_environment() -> dict[str, str]:
    """os.environ with XDG_CONFIG_HOME in a temporary folder of this test session: a process
    started with it never reads or makes the rig key in the home folder (wire.rigkey)."""
    return {**os.environ, "XDG_CONFIG_HOME": str(session_folder() / "config")}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """`python -m server.cli serve` on a loopback port, with its data folder; restartable on
    the same port and folder."""

    def __init__(self, data: Path, port: int | None = None, token: str | None = None,
                 rig: str | None = None, rig_key: Path | None = None,
                 env: dict[str, str] | None = None, rig_file: Path | None = None) -> None:
        if rig is not None and rig_key is None:
            raise ValueError("a network rig needs rig_key, the agent's key file (tests never "
                             "use the rig key of the home folder)")
        self.data = data
        self.token = token
        self.rig = rig
        self.rig_key = rig_key
        self.rig_file = rig_file  # `serve --rig-file`: the rig's parameters, [link] included
        self.env = env or {}  # QUARTERCAR_… settings for this server
        self.port = port if port is not None else free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen[str] | None = None

    def start(self, timeout_s: float = 180.0) -> None:
        token = ["--token", self.token] if self.token else []
        rig = ["--rig", self.rig, "--rig-key", str(self.rig_key)] if self.rig else []
        rig += ["--rig-file", str(self.rig_file)] if self.rig_file else []
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--port", str(self.port),
             "--data", str(self.data), *token, *rig],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            start_new_session=True, env={**child_environment(), **self.env})
        # the first start may compile the simulator; the bound only stops a stuck start
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                err = self.proc.stderr.read() if self.proc.stderr else ""
                raise AssertionError(f"server exited: {err}")
            try:
                if httpx.get(f"{self.url}/api/health", timeout=0.5).status_code == 200:
                    return
            except httpx.HTTPError:
                time.sleep(0.1)
        self.kill_all()  # neither the web process nor its loop process outlives the test
        raise AssertionError(f"server did not come up in {timeout_s:g} s")

    def stop(self) -> None:
        proc = self.proc
        if proc is None:
            return
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        if proc.stderr:
            proc.stderr.close()
        self.proc = None

    def get(self, path: str, **kw: Any) -> httpx.Response:
        return httpx.get(self.url + path, timeout=10.0, **kw)

    def post(self, path: str, **kw: Any) -> httpx.Response:
        return httpx.post(self.url + path, timeout=10.0, **kw)

    def patch(self, path: str, body: Any) -> httpx.Response:
        return httpx.patch(self.url + path, json=body, timeout=10.0)

    def kill(self) -> None:
        """SIGKILL, as a crash would end the server."""
        if self.proc is not None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=10)

    def kill_all(self) -> None:
        """SIGKILL to the web process and its loop process at once (a power cut)."""
        if self.proc is not None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)

    def stream(self) -> ClientConnection:
        return connect(f"ws://127.0.0.1:{self.port}/api/stream", max_size=2**24)


@contextlib.contextmanager
def serving(data: Path, rig: str | None = None,
            rig_key: Path | None = None) -> Iterator[Server]:
    """A started server on a data folder, stopped on leaving."""
    s = Server(data, rig=rig, rig_key=rig_key)
    s.start()
    try:
        yield s
    finally:
        s.stop()
