"""The server's end of the network rig (server/riglink.py) against a test socket playing the
agent: the session's handshake, newest-sample-wins, garbage, forged, foreign and old samples
counted, channels checked, another key a clear error."""

from __future__ import annotations

import dataclasses
import socket
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from server.riglink import RigLink, RigLinkError, parse_rig_url
from sim.calibration import RIG_CHANNELS, Calibration
from sim.params import RigConfig
from wire import qcr2 as rp
from wire.rigsession import Accepted, AgentSessions, Offered

CAL = Calibration.of(RigConfig().sensors)
REST = (0, 16384, 16384, 0, 0)  # 0 N, mid-travel, mid-travel, 0 m/s², 0 m/s²
KEY = bytes(range(32))


class FakeAgent:
    """The agent's end on a test socket: AgentSessions under KEY, answering in a thread
    (hello requests with a hello of ``channels``, commands with a sample of ``counts``)
    while ``answering``; ``sample`` sends one by hand."""

    def __init__(self, sock: socket.socket, key: bytes = KEY) -> None:
        self.sock = sock
        self.sessions = AgentSessions(key)
        self.channels: tuple[str, ...] = RIG_CHANNELS
        self.bits = 16
        self.counts = REST
        self.seq = 0
        self.peer: tuple[str, int] | None = None
        self.commands: list[rp.Command] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> FakeAgent:
        self._thread = threading.Thread(target=self._answer, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        assert self._thread is not None
        self._thread.join(timeout=5)

    def _answer(self) -> None:
        self.sock.settimeout(0.01)
        while not self._stop.is_set():
            try:
                data, peer = self.sock.recvfrom(4096)
            except TimeoutError:
                continue
            self.handle(data, peer)

    def handle(self, data: bytes, peer: tuple[str, int]) -> None:
        self.peer = peer
        decision = self.sessions.receive(data, time.monotonic_ns())
        if isinstance(decision, Offered):
            self.seq += 1
            self.sock.sendto(self.sessions.seal(rp.Hello(
                seq=self.seq, timestamp_ns=0, session=decision.session, nonce=decision.nonce,
                agent="virtual", channels=self.channels, adc_bits=self.bits,
                adc_range_V=10.0)), peer)
        elif isinstance(decision, Accepted):
            self.commands.append(decision.command)
            self.sample(decision.command.seq, self.counts)

    def sample(self, command_seq: int, counts: tuple[int, ...] = REST,
               seq: int | None = None) -> bytes:
        assert self.peer is not None and self.sessions.open_id is not None
        if seq is None:
            self.seq += 1
            seq = self.seq
        data = self.sessions.seal(rp.Sample(
            seq=seq, timestamp_ns=0, session=self.sessions.open_id, command_seq=command_seq,
            counts=counts, driver_enabled=True))
        self.sock.sendto(data, self.peer)
        return data


@pytest.fixture
def rig_socket() -> Iterator[socket.socket]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(2.0)
        yield s


@pytest.fixture
def link(rig_socket: socket.socket) -> Iterator[RigLink]:
    host, port = rig_socket.getsockname()
    link = RigLink(host, port, CAL, agent_watchdog_ms=50, key=KEY)
    yield link
    link.close()


def received(link: RigLink, timeout_s: float = 1.0) -> object:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = link.receive()
        if got is not None:
            return got
        time.sleep(1e-3)
    return None


def test_parse_rig_url() -> None:
    assert parse_rig_url("udp://127.0.0.1:9100") == ("127.0.0.1", 9100)
    assert parse_rig_url("udp://[::1]:9100") == ("::1", 9100)
    for bad in ("udp://127.0.0.1", "tcp://h:1", "udp://:9100", "udp://h:0", "udp://h:x"):
        with pytest.raises(ValueError, match="udp://"):
            parse_rig_url(bad)


def test_commands_carry_duty_road_and_the_watchdog(link: RigLink,
                                                   rig_socket: socket.socket) -> None:
    with pytest.raises(RigLinkError, match="no session is open"):
        link.send(0.0, False)
    with FakeAgent(rig_socket) as agent:
        link.handshake(1.0)
        link.send(0.25, True, road_m=0.01)
        link.send(-2.0, True, estop=True)  # clipped to -1; an e-stop is never enabled
        deadline = time.monotonic() + 2.0
        while len(agent.commands) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    first, second = agent.commands[-2:]
    assert (first.duty_counts, first.enable, first.watchdog_ms) == (8192, True, 50)
    assert first.road_m == pytest.approx(0.01, rel=1e-7)
    assert (second.seq, second.duty, second.enable, second.estop) == (
        first.seq + 1, -1.0, False, True)
    assert first.session == second.session == link.session.id


def test_handshake_then_the_newest_sample_wins(link: RigLink,
                                               rig_socket: socket.socket) -> None:
    agent = FakeAgent(rig_socket)
    agent.counts = (1234, 16384, 16384, 0, 0)
    with agent:
        first = link.handshake(1.0)
    assert not agent.commands[0].enable  # the handshake's command keeps the driver off
    np.testing.assert_allclose(first.values, [1234 * CAL.scale[0], 0.0, 0.0, 0.0, 0.0],
                               atol=1e-12)
    assert link.counters.answered == 1 and link.counters.hellos >= 1
    # three samples in one tick: only the newest counts; old, forged, foreign, garbage counted
    link.send(0.0, True)
    base = agent.seq
    for seq, force in ((base + 1, 10), (base + 3, 30), (base + 2, 20)):
        agent.sample(1, (force, 16384, 16384, 0, 0), seq=seq)
    assert agent.peer is not None
    rig_socket.sendto(b"QCR2 garbage", agent.peer)
    forged = rp.Sample(seq=base + 9, timestamp_ns=0, session=link.session.id or 1,
                       command_seq=1, counts=REST)
    rig_socket.sendto(rp.encode(forged, bytes(32)), agent.peer)  # another key
    rig_socket.sendto(rp.encode(dataclasses.replace(forged, session=forged.session ^ 1),
                                bytes(32)), agent.peer)  # another session
    before = link.counters.hellos
    time.sleep(0.05)
    got = link.receive()
    assert got is not None and got.sample.seq == base + 3
    assert got.values[0] == pytest.approx(30 * CAL.scale[0])
    c = link.counters
    assert (c.samples_received, c.samples_old, c.garbage, c.unauthenticated,
            c.wrong_session, c.hellos) == (3, 1, 1, 1, 1, before)
    assert link.receive() is None
    assert link.summary(0)["unauthenticated"] == 1


def test_every_timed_answer_is_reported_with_its_command(link: RigLink,
                                                         rig_socket: socket.socket) -> None:
    """Not only the newest sample of a tick: server.linkhealth needs every answer."""
    with FakeAgent(rig_socket) as agent:
        link.handshake(1.0)
    assert link.answers and all(seq in [c.seq for c in agent.commands]
                                for seq, _ in link.answers)
    link.answers.clear()
    first = link.send(0.0, True)
    assert [first, link.send(0.0, True), link.send(0.0, True)] == [first, first + 1, first + 2]
    agent.sample(first)
    agent.sample(first + 2)
    agent.sample(first + 1, seq=agent.seq)  # the same sample number again: old, not timed
    time.sleep(0.05)
    got = link.receive()
    assert got is not None and got.sample.command_seq == first + 2
    assert [seq for seq, _ in link.answers] == [first, first + 2]
    assert all(0.0 <= rtt < 1.0 for _, rtt in link.answers)


def test_channels_in_another_order_are_mapped_by_name(link: RigLink,
                                                      rig_socket: socket.socket) -> None:
    agent = FakeAgent(rig_socket)
    agent.channels = ("acc_u", "zt", "force", "extra", "zsusp", "acc_s")
    agent.counts = (5, 16384, 100, 7, 16384, 3)
    with agent:
        got = link.handshake(1.0)
    np.testing.assert_allclose(got.values, CAL.to_si(np.array([100, 16384, 16384, 3, 5])))


@pytest.mark.parametrize(("change", "message"), [
    ({"channels": ("force", "zsusp", "zt", "acc_s")}, "no channel acc_u"),
    ({"bits": 12}, "12 bits"),
])
def test_a_rig_that_does_not_fit_the_rig_file_is_refused(
        link: RigLink, rig_socket: socket.socket, change: dict[str, object],
        message: str) -> None:
    agent = FakeAgent(rig_socket)
    for name, value in change.items():
        setattr(agent, name, value)
    with agent, pytest.raises(RigLinkError, match=message):
        link.handshake(1.0)


def test_no_answer_is_a_clear_error(link: RigLink) -> None:
    with pytest.raises(RigLinkError, match=r"does not answer \(no hello within 0\.2 s\)"):
        link.handshake(0.2)


def test_an_agent_with_another_key_never_answers(link: RigLink,
                                                 rig_socket: socket.socket) -> None:
    """Its hello requests are unauthenticated there: no hello, no session, a clear error."""
    agent = FakeAgent(rig_socket, key=bytes(32))
    with agent, pytest.raises(RigLinkError, match="with this server's rig key"):
        link.handshake(0.3)
    assert agent.sessions.open_id is None and not agent.commands
