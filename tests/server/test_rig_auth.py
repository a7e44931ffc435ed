"""The authenticated rig link with real processes on loopback (docs/safety.md, the rig link):
a process without the key sends well-formed full-duty commands to the agent, idle and during
a run, and a recording of a real session is replayed after it and during a new session.

One virtual agent, one `quartercar serve --rig udp://` whose datagrams pass through a small
UDP relay in this process (which records what the server sent), for the whole module. The
coil current is the virtual rig's truth: in the samples the test's own session gets, and in
a run's CSV (`i_coil_true`). Full duty would drive about 3.5 A; a flat road with the passive
controller (duty 0) keeps the true current at 0.
"""

from __future__ import annotations

import contextlib
import secrets
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_agent import Agent, Client
from live_server import Server
from rig_runs import link_event, start, trace, wait_end

from sim.presets import preset
from wire import rigkey
from wire.qcr2 import Command, HelloRequest, Sample, encode

pytestmark = pytest.mark.slow

TOLERANT_LINK = """[link]
server_watchdog_ms = 500
agent_watchdog_ms = 100
max_rtt_ms = 200
window_s = 1
max_loss_fraction = 0.5
"""
"""These tests are of authentication, not of the link's timing: a link quality limit that a
loaded machine's scheduling breaks (a 50 ms median round trip through the test's relay) would
end a run for a reason they do not test (the link limits have their own tests)."""
STILL = {"name": "still", "duration_s": 3.0, "actuator": {"kind": "voice_coil"},
         "road": {"kind": "sine", "amplitude_m": 0.0, "frequency_hz": 1.0}}
"""A flat road, the passive controller: duty 0 all the time, the true coil current 0 A."""
QUIET_A = 0.2
"""Largest |true coil current| [A] allowed where the server commands duty 0 (full duty would
be ~3.5 A; one forged full-duty command applied for one ms already gives more)."""


class Relay:
    """A UDP relay on loopback between the server and the agent: what the server sends goes
    to the agent (and into ``recorded``), what the agent answers goes back to the server."""

    def __init__(self, agent_port: int) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.connect(("127.0.0.1", agent_port))
        self.url = f"udp://127.0.0.1:{self.front.getsockname()[1]}"
        self.recorded: list[bytes] = []
        self._server: Any = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self.front, self.back], [], [], 0.05)
            for sock in readable:
                try:
                    data, peer = sock.recvfrom(4096)
                except OSError:  # an ICMP error of an earlier datagram
                    continue
                if sock is self.front:
                    self._server = peer
                    self.recorded.append(data)
                    self._send(self.back.send, data)
                elif self._server is not None:
                    self._send(lambda d: self.front.sendto(d, self._server), data)

    @staticmethod
    def _send(send: Any, data: bytes) -> None:
        with contextlib.suppress(OSError):  # nobody listening there (yet): lost, as UDP may
            send(data)

    def to_server(self, data: bytes) -> None:
        """Send ``data`` to the server as if the agent had sent it (the server's socket takes
        datagrams from its agent's address only)."""
        assert self._server is not None
        self.front.sendto(data, self._server)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.front.close()
        self.back.close()


@dataclass
class Rig:
    agent: Agent
    relay: Relay
    server: Server


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    agent = Agent()
    agent.start()
    relay = Relay(agent.port)
    folder = tmp_path_factory.mktemp("auth")
    (folder / "rig.toml").write_text(TOLERANT_LINK)
    server = Server(folder / "data", rig=relay.url, rig_key=agent.key_file,
                    rig_file=folder / "rig.toml")
    try:
        server.start()
        yield Rig(agent, relay, server)
    finally:
        server.stop()
        relay.close()
        agent.stop()


# --- helpers -------------------------------------------------------------------------------


def lines(agent: Agent) -> list[dict[str, Any]]:
    """Every log line so far, in order (the queue drained into agent.seen)."""
    while not agent.lines.empty():
        agent.seen.append(agent.lines.get())
    return [line for _, line in agent.seen]


def wait_line(agent: Agent, state: str, after: int, timeout_s: float = 10.0) -> dict[str, Any]:
    """The first line of ``state`` at index >= after."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = [line for line in lines(agent)[after:] if line["state"] == state]
        if found:
            return found[0]
        time.sleep(0.02)
    raise AssertionError(f"no {state!r} line after line {after}: {lines(agent)[after:]}")


def counters_now(agent: Agent, client: Client) -> dict[str, int]:
    """The agent's counters, read from the line its next state change logs: a disabled
    command then an enabled one (duty 0) of the test's own session."""
    mark = len(lines(agent))
    client.send()
    client.send(0.0, enable=True, watchdog_ms=1000)
    counters: dict[str, int] = wait_line(agent, "commanding", mark)["counters"]
    client.send()
    wait_line(agent, "idle", mark)
    client.collect(quiet_s=0.1)
    return counters


def forged(session: int, seq: int) -> bytes:
    """A well-formed command at full duty, enabled, asking for the longest watchdog, tagged
    under a key that is not the rig's."""
    return encode(Command(seq=seq, timestamp_ns=time.monotonic_ns(), session=session, duty=1.0,
                          enable=True, estop=False, watchdog_ms=1000), secrets.token_bytes(32))


def spray(port: int, sessions: list[int], duration_s: float, period_s: float = 0.005) -> int:
    """A process without the key: forged full-duty commands (for each of ``sessions`` in
    turn) and forged hello requests, every period_s for duration_s; how many were sent."""
    sent = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        start = time.monotonic()
        while (now := time.monotonic()) - start < duration_s:
            session = sessions[sent % len(sessions)]
            s.sendto(forged(session, 1_000_000 + sent), ("127.0.0.1", port))
            sent += 1
            if sent % 10 == 0:
                s.sendto(encode(HelloRequest(seq=sent, timestamp_ns=0,
                                             nonce=secrets.token_bytes(16)),
                                secrets.token_bytes(32)), ("127.0.0.1", port))
                sent += 1
            time.sleep(max(0.0, start + sent * period_s - now))
    return sent


def replay(port: int, recording: list[bytes], period_s: float = 0.001) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for data in recording:
            s.sendto(data, ("127.0.0.1", port))
            time.sleep(period_s)










def assert_still(run: dict[str, Any], got: dict[str, np.ndarray]) -> None:
    """The run did what the server commanded: finished, duty 0, coil current ~0, at rest."""
    assert run["status"] == "finished", run
    assert np.all(got["duty"] == 0.0)
    assert np.max(np.abs(got["i_coil_true"])) < QUIET_A, np.max(np.abs(got["i_coil_true"]))
    assert np.max(np.abs(got["zsusp_true"])) < 1e-3  # m: never pushed


# --- a process without the key -------------------------------------------------------------


def test_a_process_without_the_key_cannot_drive_the_idle_agent(rig: Rig) -> None:
    agent = rig.agent
    client = Client(agent.port, rigkey.read(agent.key_file))
    mark = len(lines(agent))
    try:
        # guessed session ids (whichever session may be open, it is not one of these)
        sent = spray(agent.port, [1, 2**63, secrets.randbits(64) | 1], 0.5)
        at_rest = client.hello()  # the test's own session, driver disabled
        assert at_rest.truth is not None and at_rest.truth.i_coil == 0.0
        assert abs(at_rest.truth.zsusp) < 1e-3
        ours = wait_line(agent, "session", mark)
        assert ours["session"] == f"{client.session.id:016x}"
        assert not any(line["state"] in ("session", "commanding")
                       for line in lines(agent)[mark:lines(agent).index(ours)])
        before = counters_now(agent, client)
        # now the foreign process knows the open session's id (it is public): still no drive
        session = client.session.id
        assert session is not None
        received: list[Sample] = []
        sprayed: list[int] = []
        sender = threading.Thread(target=lambda: sprayed.append(
            spray(agent.port, [session], 1.5)))
        sender.start()
        ours_sent = 0
        while sender.is_alive():
            client.send()  # the server's word: driver disabled
            ours_sent += 1
            received += [m for _, m in client.collect(quiet_s=0.01) if isinstance(m, Sample)]
        sender.join()
        received += [m for _, m in client.collect(quiet_s=0.1) if isinstance(m, Sample)]
        after = counters_now(agent, client)
    finally:
        client.close()
    assert len(received) > 10
    assert all(s.truth is not None and s.truth.i_coil == 0.0 for s in received)
    assert all(not s.driver_enabled for s in received)
    assert all(s.truth is not None and abs(s.truth.zsusp) < 1e-3 for s in received)
    # every foreign datagram counted (a kernel buffer overflow may lose some), none applied
    assert before["wrong_session"] + before["unauthenticated"] >= 0.5 * sent
    foreign = (after["unauthenticated"] - before["unauthenticated"]
               + after["wrong_session"] - before["wrong_session"])
    assert foreign >= 0.5 * sprayed[0]
    assert after["unauthenticated"] - before["unauthenticated"] >= 0.4 * sprayed[0]
    # ours only: the loop's, and the disabled and the enabled one of each counters_now
    assert after["commands"] - before["commands"] == ours_sent + 3


def still_run(rig: Rig, during: Callable[[dict[str, Any]], None]
              ) -> tuple[dict[str, Any], dict[str, np.ndarray], list[dict[str, Any]], int]:
    """A STILL run with ``during(its session line)`` called once its session is open: the
    run, its trace, the session line of every attempt, the log index the last one began at.

    On this shared machine the agent or the loop is sometimes descheduled for more than the
    server watchdog's 50 ms: such a run fails with "rig watchdog" and the driver is sent off;
    that is real behaviour of a late rig, not what is tested here, so it is run again (three
    attempts; all three failing fails the test).
    """
    opened: list[dict[str, Any]] = []
    errors = []
    for _ in range(3):
        mark = len(lines(rig.agent))
        run_id = start(rig.server, STILL)
        opened.append(wait_line(rig.agent, "session", mark))
        during(opened[-1])
        run = wait_end(rig.server, run_id)
        if run["status"] == "failed" and "rig watchdog" in str(run["error"]):
            errors.append(run["error"])
            continue
        return run, trace(rig.server, run_id), opened, mark
    raise AssertionError(f"the machine stalled all three runs: {errors}")


def test_a_process_without_the_key_cannot_drive_the_rig_during_a_run(rig: Rig) -> None:
    agent = rig.agent
    sent: list[int] = []
    forged_samples: list[int] = []

    def attack(opened: dict[str, Any]) -> None:
        session = int(opened["session"], 16)
        sent.append(spray(agent.port, [session, session ^ 1], 1.5))
        # and forged samples to the server, from the agent's address: a limit trip, were it
        # believed, would fail the run
        forged_samples.append(0)
        for i in range(100):
            lie = Sample(seq=2**31 + i, timestamp_ns=0,
                         session=session if i % 2 else session ^ 1, command_seq=0,
                         counts=(0,) * 5, limit_tripped=True)
            rig.relay.to_server(encode(lie, secrets.token_bytes(32)))
            rig.relay.to_server(b"QCR2 not a sample")
            forged_samples[-1] += 1
            time.sleep(0.002)

    run, got, opened, mark = still_run(rig, attack)
    assert_still(run, got)
    link = link_event(run)
    assert link["unauthenticated"] >= 0.25 * forged_samples[-1]  # the open session's id
    assert link["wrong_session"] >= 0.25 * forged_samples[-1]  # another one
    assert link["garbage"] >= 0.5 * forged_samples[-1]
    client = Client(agent.port, rigkey.read(agent.key_file))
    try:
        client.hello()
        counters = counters_now(agent, client)
    finally:
        client.close()
    foreign = counters["unauthenticated"] + counters["wrong_session"] - (
        opened[-1]["counters"]["unauthenticated"] + opened[-1]["counters"]["wrong_session"])
    assert foreign >= 0.5 * sent[-1]
    assert [line["state"] for line in lines(agent)[mark:]].count("session") == 2  # run, ours


# --- a replayed recording ----------------------------------------------------------------------


def test_a_replayed_recording_is_refused_after_the_session_and_during_a_new_one(
        rig: Rig) -> None:
    agent, server, relay = rig.agent, rig.server, rig.relay
    bump = preset("bump-lqr-actuator")
    bump["duration_s"] = 1.0
    # a soft force loop: stable far beyond the delay a loaded machine's round trip makes
    bump["actuator"]["force_pid"] = {"kp": 0.1, "ki": 5.0, "kd": 0.0}
    relay.recorded.clear()
    mark = len(lines(agent))
    first = wait_end(server, start(server, bump))
    assert first["status"] == "finished", first
    recording = list(relay.recorded)
    assert np.max(np.abs(trace(server, first["id"])["duty"])) > 0.05  # it drove the coil
    commands = len(recording) - sum(1 for d in recording if d[5] == 4)  # type 4: requests
    assert commands >= 1000
    opened = wait_line(agent, "session", mark)

    # after the session: its own commands are old, its requests get offers, nothing moves
    after_end = len(lines(agent))
    replay(agent.port, recording)
    time.sleep(0.5)
    assert not any(line["state"] in ("session", "commanding")
                   for line in lines(agent)[after_end:])

    # during a new session: the recording is of a session the agent no longer holds; the
    # requests and the first 2.4 s of commands, at the run's own pace
    during = recording[:600]
    run, got, sessions, second_mark = still_run(
        rig, lambda _: replay(agent.port, during, period_s=0.004))
    assert sessions[0]["replaced"] == opened["session"]
    old_after_end = sessions[0]["counters"]["old"] - opened["counters"]["old"]
    assert old_after_end >= 0.5 * commands  # the replay after the session ended
    assert_still(run, got)
    states = [line["state"] for line in lines(agent)[second_mark:]]
    assert states.count("session") == 1  # the replayed requests opened nothing

    client = Client(agent.port, rigkey.read(agent.key_file))
    try:
        client.hello()
        counters = counters_now(agent, client)
    finally:
        client.close()
    replayed = sum(1 for d in during if d[5] == 1)
    assert counters["wrong_session"] - sessions[-1]["counters"]["wrong_session"] >= (
        0.5 * replayed)
    assert counters["unauthenticated"] == sessions[0]["counters"]["unauthenticated"]


def test_the_helpers_never_use_the_home_key(tmp_path: Path) -> None:
    """A network-rig Server without a key file is refused before anything starts."""
    with pytest.raises(ValueError, match="rig_key"):
        Server(tmp_path, rig="udp://127.0.0.1:9")
