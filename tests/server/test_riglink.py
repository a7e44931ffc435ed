"""The server's end of the network rig (server/riglink.py) against a test socket playing the
agent: handshake, newest-sample-wins, garbage and old samples counted, channels checked."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import numpy as np
import pytest

from server import rigprotocol as rp
from server.riglink import RigLink, RigLinkError, parse_rig_url
from sim.calibration import RIG_CHANNELS, Calibration
from sim.params import RigConfig

CAL = Calibration.of(RigConfig().sensors)
REST = (0, 16384, 16384, 0, 0)  # 0 N, mid-travel, mid-travel, 0 m/s², 0 m/s²


@pytest.fixture
def rig_socket() -> Iterator[socket.socket]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(2.0)
        yield s


@pytest.fixture
def link(rig_socket: socket.socket) -> Iterator[RigLink]:
    host, port = rig_socket.getsockname()
    link = RigLink(host, port, CAL, agent_watchdog_ms=50)
    yield link
    link.close()


def hello(channels: tuple[str, ...] = RIG_CHANNELS, bits: int = 16) -> bytes:
    return rp.encode(rp.Hello(seq=0, timestamp_ns=0, agent="virtual", channels=channels,
                              adc_bits=bits, adc_range_V=10.0))


def sample(seq: int, command_seq: int, counts: tuple[int, ...] = REST) -> bytes:
    return rp.encode(rp.Sample(seq=seq, timestamp_ns=0, command_seq=command_seq,
                               counts=counts, driver_enabled=True))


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
    link.send(0.25, True, road_m=0.01)
    link.send(-2.0, True, estop=True)  # clipped to -1; an e-stop is never enabled
    first, second = (rp.decode(rig_socket.recvfrom(100)[0]) for _ in range(2))
    assert isinstance(first, rp.Command) and isinstance(second, rp.Command)
    assert (first.seq, first.duty_counts, first.enable, first.watchdog_ms) == (1, 8192, True, 50)
    assert first.road_m == pytest.approx(0.01, rel=1e-7)
    assert (second.seq, second.duty, second.enable, second.estop) == (2, -1.0, False, True)


def test_handshake_then_the_newest_sample_wins(link: RigLink,
                                               rig_socket: socket.socket) -> None:
    # the agent's answer to the hello request: a hello, then a sample
    peer = link.local_address
    rig_socket.sendto(hello(), peer)
    rig_socket.sendto(sample(1, 1, (1234, 16384, 16384, 0, 0)), peer)
    first = link.handshake(1.0)
    request = rp.decode(rig_socket.recvfrom(100)[0])
    assert isinstance(request, rp.Command) and request.hello and not request.enable
    np.testing.assert_allclose(first.values, [1234 * CAL.scale[0], 0.0, 0.0, 0.0, 0.0],
                               atol=1e-12)
    assert first.sample.seq == 1 and link.counters.answered == 1
    # three samples in one tick: only the newest counts; an old one and garbage are counted
    link.send(0.0, True)
    for seq, force in ((2, 10), (4, 30), (3, 20)):
        rig_socket.sendto(sample(seq, 1, (force, 16384, 16384, 0, 0)), peer)
    rig_socket.sendto(b"QCR1 garbage", peer)
    rig_socket.sendto(rp.encode(rp.Command(seq=9, timestamp_ns=0, duty=0.0, enable=False,
                                           estop=False, watchdog_ms=50)), peer)
    time.sleep(0.05)
    got = link.receive()
    assert got is not None and got.sample.seq == 4
    assert got.values[0] == pytest.approx(30 * CAL.scale[0])
    c = link.counters
    assert (c.samples_received, c.samples_old, c.garbage, c.hellos) == (3, 1, 2, 1)
    assert link.receive() is None


def test_every_timed_answer_is_reported_with_its_command(link: RigLink,
                                                         rig_socket: socket.socket) -> None:
    """Not only the newest sample of a tick: server.linkhealth needs every answer."""
    peer = link.local_address
    rig_socket.sendto(hello(), peer)
    rig_socket.sendto(sample(1, 1), peer)
    link.handshake(1.0)
    assert [seq for seq, _ in link.answers] == [1]
    link.answers.clear()
    assert [link.send(0.0, True) for _ in range(3)] == [2, 3, 4]
    rig_socket.sendto(sample(2, 2), peer)
    rig_socket.sendto(sample(3, 4), peer)
    rig_socket.sendto(sample(3, 3), peer)  # the same sample number again: old, not timed
    time.sleep(0.05)
    got = link.receive()
    assert got is not None and got.sample.command_seq == 4
    assert [seq for seq, _ in link.answers] == [2, 4]
    assert all(0.0 <= rtt < 1.0 for _, rtt in link.answers)


def test_channels_in_another_order_are_mapped_by_name(link: RigLink,
                                                      rig_socket: socket.socket) -> None:
    peer = link.local_address
    order = ("acc_u", "zt", "force", "extra", "zsusp", "acc_s")
    rig_socket.sendto(hello(order), peer)
    rig_socket.sendto(sample(1, 1, (5, 16384, 100, 7, 16384, 3)), peer)
    got = link.handshake(1.0)
    np.testing.assert_allclose(got.values, CAL.to_si(np.array([100, 16384, 16384, 3, 5])))


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"channels": ("force", "zsusp", "zt", "acc_s")}, "no channel acc_u"),
    ({"bits": 12}, "12 bits"),
])
def test_a_rig_that_does_not_fit_the_rig_file_is_refused(
        link: RigLink, rig_socket: socket.socket, kwargs: dict[str, object],
        message: str) -> None:
    peer = link.local_address
    rig_socket.sendto(hello(**kwargs), peer)  # type: ignore[arg-type]
    with pytest.raises(RigLinkError, match=message):
        link.handshake(1.0)


def test_no_answer_is_a_clear_error(link: RigLink) -> None:
    started = time.monotonic()
    with pytest.raises(RigLinkError, match=r"does not answer .* within 0\.2 s"):
        link.handshake(0.2)
    assert time.monotonic() - started < 1.0
