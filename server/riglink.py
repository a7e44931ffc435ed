"""The server's end of a network rig: one UDP socket to an agent speaking qcr2.

Used by the loop process only (server.loopprocess, through server.netrun), once per run,
so each run is one session:

    link = RigLink(host, port, calibration, agent_watchdog_ms, key)
    values = link.handshake(timeout_s)        # session opened, channels checked, 1st sample
    every tick:  sample = link.receive()      # the newest valid sample since the last tick
                 link.answers                 # (command_seq, round trip) of every one
                 seq = link.send(duty, enable, estop, road_m)
    link.close()

Nothing here blocks: the socket is non-blocking and `receive` drains whatever arrived. Each
datagram goes through the session (wire.rigsession.ServerSession): what does not decode or
is not a sample or hello is garbage; a tag that does not match is unauthenticated; a sample
of another session is wrong_session; one not newer than the newest accepted one (late,
duplicated, replayed) is old: each counted and dropped. The round trip of a tick is the time
from sending a command to the kernel's receive stamp of the sample that names it
(command_seq).
"""

from __future__ import annotations

import contextlib
import socket
import struct
import time
from dataclasses import dataclass, field

import numpy as np

from server.lateness import Lateness
from sim.calibration import RIG_CHANNELS, Calibration
from wire import qcr2 as rp
from wire.rigsession import Refused, ServerSession

SEND_RING = 4096
"""Send times kept for round trips (a sample answering an older command is not timed)."""
HANDSHAKE_RESEND_S = 0.02


_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@qq")
_STAMP_SPACE = socket.CMSG_SPACE(_TIMESPEC.size)


def _arrival_ns(ancillary: list[tuple[int, int, bytes]]) -> int:
    """When the kernel received the datagram (SO_TIMESTAMPNS, CLOCK_REALTIME) [ns]; now
    when it gave no stamp. A round trip timed at the next tick would be a tick too long."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return int(sec) * 1_000_000_000 + int(nsec)
    return time.time_ns()


class RigLinkError(RuntimeError):
    """The rig does not answer, or answers with something this server cannot use."""


@dataclass
class LinkCounters:
    """What went over the link during one run (GET /api/stats "link", the run's link event)."""

    commands_sent: int = 0
    samples_received: int = 0
    samples_old: int = 0
    garbage: int = 0
    unauthenticated: int = 0
    wrong_session: int = 0
    hellos: int = 0
    answered: int = 0
    rtt: Lateness = field(default_factory=lambda: Lateness(1.0))

    def summary(self, stale_ticks: int, in_flight: int = 0) -> dict[str, float | int]:
        """The figures; ``in_flight`` commands are still waiting for their answer (the last
        one, just sent), so they are not counted as lost."""
        ms = 1e3
        return {
            "commands_sent": self.commands_sent, "samples_received": self.samples_received,
            "samples_old": self.samples_old, "garbage": self.garbage,
            "unauthenticated": self.unauthenticated, "wrong_session": self.wrong_session,
            "lost": max(0, self.commands_sent - self.answered - in_flight),
            "stale_ticks": stale_ticks,
            "rtt_p50_ms": self.rtt.quantile_s(0.5) * ms,
            "rtt_p99_ms": self.rtt.quantile_s(0.99) * ms, "rtt_max_ms": self.rtt.max_s * ms,
        }


@dataclass(frozen=True)
class Received:
    """A sample, calibrated: values [N, m, m, m/s², m/s²] in RIG_CHANNELS order."""

    sample: rp.Sample
    values: np.ndarray
    at_s: float


def parse_rig_url(url: str) -> tuple[str, int]:
    """(host, port) of udp://HOST:PORT; ValueError naming the form otherwise."""
    rest = url.removeprefix("udp://")
    host, sep, port = rest.rpartition(":")
    if not url.startswith("udp://") or not sep or not host or not port.isdigit():
        raise ValueError(f"must be 'sim' or udp://HOST:PORT, got {url!r}")
    number = int(port)
    if not 1 <= number <= 65535:
        raise ValueError(f"the port of {url!r} must be 1 to 65535")
    return host.strip("[]"), number


class RigLink:
    """The UDP link to one agent (module docstring)."""

    def __init__(self, host: str, port: int, calibration: Calibration,
                 agent_watchdog_ms: int, key: bytes) -> None:
        self.address = (host, port)
        self.calibration = calibration
        self.agent_watchdog_ms = agent_watchdog_ms
        self.counters = LinkCounters()
        self.session = ServerSession(key)
        self._seq = 0
        self._index: list[int] | None = None  # RIG_CHANNELS' positions in the hello
        self._sent_at = np.full(SEND_RING, np.nan)
        self.hello: rp.Hello | None = None
        self.answers: list[tuple[int, float]] = []
        """(command_seq, round trip [s]) of every timed sample accepted, in order; the
        caller empties it (server.netrun feeds server.linkhealth)."""
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        with contextlib.suppress(AttributeError, OSError):  # not Linux: stamped on reading
            self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        try:
            self._sock.connect(self.address)
            self._sock.setblocking(False)
        except OSError as exc:
            self._sock.close()
            raise RigLinkError(f"cannot reach udp://{host}:{port}: {exc.strerror or exc}"
                               ) from exc

    def close(self) -> None:
        self._sock.close()

    def summary(self, stale_ticks: int) -> dict[str, float | int]:
        """The counters, with the last command (whose answer cannot have come yet) not lost."""
        in_flight = int(self.counters.commands_sent > 0
                        and bool(np.isfinite(self._sent_at[self._seq % SEND_RING])))
        return self.counters.summary(stale_ticks, in_flight)

    @property
    def local_address(self) -> tuple[str, int]:
        """Where the agent's samples must go (the socket's own address)."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    # -- sending --------------------------------------------------------------------------

    def send(self, duty: float, enable: bool, estop: bool = False,
             road_m: float | None = None) -> int:
        """One command (never blocks; a full socket buffer or a refused port drops it); its
        sequence number.
        Only once the session is open (handshake): before, there is nothing to send under."""
        if self.session.id is None:
            raise RigLinkError("no session is open with the rig (handshake first)")
        self._seq = (self._seq + 1) % 2**32
        now = time.time_ns() * 1e-9  # the clock of the kernel's receive stamps
        command = rp.Command(seq=self._seq, timestamp_ns=time.monotonic_ns(),
                             session=self.session.id, duty=min(max(duty, -1.0), 1.0),
                             enable=enable and not estop, estop=estop,
                             watchdog_ms=self.agent_watchdog_ms,
                             road_m=None if road_m is None else min(max(road_m, -1.0), 1.0))
        self._sent_at[self._seq % SEND_RING] = now
        self.counters.commands_sent += 1
        self._transmit(self.session.seal(command))
        return self._seq

    def _transmit(self, data: bytes) -> None:
        with contextlib.suppress(BlockingIOError, ConnectionRefusedError, InterruptedError):
            self._sock.send(data)

    # -- receiving ------------------------------------------------------------------------

    def receive(self) -> Received | None:
        """The newest valid sample that arrived since the last call, or None."""
        newest: Received | None = None
        while True:
            try:
                data, ancillary, _, _ = self._sock.recvmsg(65536, _STAMP_SPACE)
            except (BlockingIOError, InterruptedError):
                return newest
            except ConnectionRefusedError:  # ICMP port unreachable: nobody listens there
                continue
            got = self._accept(data, _arrival_ns(ancillary))
            if got is not None:
                newest = got

    def _accept(self, data: bytes, arrived_ns: int) -> Received | None:
        c = self.counters
        message = self.session.receive(data)
        if isinstance(message, Refused):
            name = "samples_old" if message.reason == "old" else message.reason
            setattr(c, name, getattr(c, name) + 1)
            return None
        if isinstance(message, rp.Hello):
            c.hellos += 1
            if self.hello is None:  # the session's first; a resent one says the same
                self._take_hello(message)
            return None
        if self._index is None or self.hello is None or len(message.counts) != len(
                self.hello.channels):
            c.garbage += 1
            return None
        now = time.perf_counter()
        c.samples_received += 1
        sent = self._sent_at[message.command_seq % SEND_RING]
        if np.isfinite(sent):
            c.answered += 1
            rtt = max(0.0, arrived_ns * 1e-9 - float(sent))
            c.rtt.add(rtt)
            self.answers.append((message.command_seq, rtt))
            self._sent_at[message.command_seq % SEND_RING] = np.nan
        counts = np.array([message.counts[i] for i in self._index], dtype=float)
        return Received(message, self.calibration.to_si(counts), now)

    def _take_hello(self, hello: rp.Hello) -> None:
        self.hello = hello
        missing = [name for name in RIG_CHANNELS if name not in hello.channels]
        if missing:
            self._index = None
            raise RigLinkError(f"the rig reports no channel {', '.join(missing)} (it has "
                               f"{', '.join(hello.channels)}; needed: {', '.join(RIG_CHANNELS)})")
        cal = self.calibration
        if (hello.adc_bits, hello.adc_range_V) != (cal.adc_bits, cal.adc_range_V):
            self._index = None
            raise RigLinkError(
                f"the rig's ADC is {hello.adc_bits} bits ±{hello.adc_range_V:g} V but the rig "
                f"file says {cal.adc_bits} bits ±{cal.adc_range_V:g} V (sensors.adc_bits, "
                "sensors.adc_range_V)")
        self._index = [hello.channels.index(name) for name in RIG_CHANNELS]

    def handshake(self, timeout_s: float) -> Received:
        """Open the session and get its first sample: hello requests until a hello opened
        it, then commands with the driver disabled until a sample came, each resent every
        HANDSHAKE_RESEND_S; the sample."""
        deadline = time.perf_counter() + timeout_s
        next_send = 0.0
        while (now := time.perf_counter()) < deadline:
            if now >= next_send:
                if self.hello is None:
                    self._seq = (self._seq + 1) % 2**32
                    self._transmit(self.session.request(self._seq, time.monotonic_ns()))
                else:
                    self.send(0.0, False)
                next_send = now + HANDSHAKE_RESEND_S
            got = self.receive()
            if got is not None:
                return got
            time.sleep(1e-3)
        host, port = self.address
        what = "no hello" if self.hello is None else "a hello but no sample"
        refused = self.counters.unauthenticated + self.counters.wrong_session
        hint = (f"; {refused} datagrams came with another key or session: does the agent "
                "have this server's rig key?" if refused else ": is its agent running, with "
                "this server's rig key?")
        raise RigLinkError(f"the rig at udp://{host}:{port} does not answer ({what} within "
                           f"{timeout_s:g} s){hint}")
