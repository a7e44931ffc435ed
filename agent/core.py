"""The rig agent's loop: qcr2 commands in, one sample out per valid command, and its safety.

The server owns the clock (docs/rig-protocol.md): one Command per control tick, answered by
one Sample; a hello request is answered with a Hello offering a session. The agent drives
for one authenticated session only (wire.rigsession.AgentSessions decides what a datagram
is). It sleeps in select() until a datagram or a timer (watchdog, delayed send, injected
stall) is due. A Backend does the I/O; one clock everywhere, time.monotonic_ns() (now_s [s]
for the backend).

Safety (docs/agents.md, docs/safety.md): CMD_ESTOP and a reading's limit_tripped cut the
driver (the limit latches until a command with CMD_ENABLE clear finds it clear); the
watchdog, armed by every command that leaves the driver enabled, cuts it min(watchdog_ms,
max_watchdog_ms) after the last valid command and the answer to the next one carries
ST_WATCHDOG_TRIPPED. Refused datagrams (garbage, unauthenticated, of another session, old)
are counted and ignored: no answer, no watchdog feed, no effect on the backend. The log: one
JSON object per line per state change.
"""

from __future__ import annotations

import errno
import heapq
import json
import select
import signal
import socket
import threading
import time
from dataclasses import asdict, dataclass
from types import FrameType
from typing import IO, Any, Protocol

import numpy as np

from agent.faults import Faults
from sim import validate
from sim.errors import ParameterError
from wire.qcr2 import (
    NONCE_SIZE,
    WATCHDOG_MS_MAX,
    Command,
    Hello,
    RigProtocolError,
    Sample,
    Truth,
)
from wire.realtime import set_realtime_priority
from wire.rigsession import AgentSessions, Offered, Refused

IDLE_POLL_S = 0.05
"""Longest sleep [s] with no timer due: how soon a signal or stop_event is noticed."""
RECV_BYTES = 2048
"""Receive buffer per datagram [bytes]: a command is 52; anything longer is garbage anyway."""
MAX_WATCHDOG_MS = 100
"""The agent's default cap on the watchdog a command may ask for [ms] (--max-watchdog-ms)."""
BATCH = 64
"""Datagrams handled per wake-up before the timers are looked at again."""
LOG_STATES = ("listening", "session", "commanding", "idle", "estop", "limit_trip",
              "watchdog_trip", "stall", "stopped")
"""Every "state" of the JSON log (docs/agents.md describes each one's fields)."""
NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000
_SEQ_MOD = 2**32


@dataclass(frozen=True)
class Reading:
    """What a backend read: counts [ADC codes], one per channel in `channels` order."""

    counts: tuple[int, ...]
    stale: bool = False
    """No fresh conversion since the last reading: the counts repeat old values."""
    limit_tripped: bool = False
    """A hardware or agent-side limit cut the actuator (end stop, driver fault)."""
    truth: Truth | None = None
    """Simulation truth, virtual rig only."""


class Backend(Protocol):
    """The rig's I/O behind the agent: one actuator (duty, enable), optionally a road, ADC
    channels. now_s [s] is the agent's monotonic clock, non-decreasing between calls."""

    kind: str
    """"virtual" or "sysfs" (wire.qcr2.AGENT_KINDS)."""
    channels: tuple[str, ...]
    """Channel names for the hello, e.g. sim.calibration.RIG_CHANNELS."""
    adc_bits: int
    adc_range_V: float

    def actuate(self, now_s: float, duty: float, enabled: bool, road_m: float | None) -> None:
        """From now_s on: drive `duty` in [-1, 1] with the driver enabled, or (enabled False)
        zero duty with the driver disabled. road_m: road setpoint [m] or None (leave it)."""

    def read(self, now_s: float) -> Reading: ...

    def close(self) -> None:
        """Zero duty, driver disabled, release resources."""


@dataclass
class Counters:
    """What the agent saw and did since it started (every log line carries them)."""

    commands: int = 0
    """Valid commands applied."""
    samples: int = 0
    """Samples sent (or queued, with delay_ms)."""
    hellos: int = 0
    garbage: int = 0
    """Datagrams that are not a well-formed qcr2 command or hello request."""
    unauthenticated: int = 0
    """Well-formed datagrams whose tag does not match (another key, altered bytes)."""
    wrong_session: int = 0
    """Commands of a session that is neither open nor offered (a foreign or ended one)."""
    old: int = 0
    """Commands of the open session not newer than its newest one (late, duplicated,
    replayed)."""
    dropped_in: int = 0
    dropped_out: int = 0
    stalled: int = 0
    """Datagrams discarded because they arrived during the stall."""
    send_errors: int = 0


def bind_udp(host: str, port: int) -> socket.socket:
    """A non-blocking UDP socket bound to (host, port); port 0 picks a free one."""
    port = validate.integer("port", port, 0, 65535)
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    except (socket.gaierror, UnicodeError) as exc:
        raise ParameterError("host", f"cannot resolve {host!r}: {exc}") from exc
    sock = socket.socket(family, kind, proto)
    try:
        sock.bind(address)
    except OSError as exc:
        sock.close()
        field = "port" if exc.errno in (errno.EADDRINUSE, errno.EACCES) else "host"
        raise ParameterError(field, f"cannot bind UDP {host}:{port}: {exc.strerror}") from exc
    sock.setblocking(False)
    return sock


def run_agent(backend: Backend, host: str, port: int, *, key: bytes, faults: Faults,
              log: IO[str], stop_event: threading.Event | None = None, realtime: bool = False,
              max_watchdog_ms: int = MAX_WATCHDOG_MS) -> int:
    """Serve qcr2 on UDP (host, port) until SIGTERM, SIGINT or stop_event; 0 when stopped.

    ``key``: the shared rig key (wire.rigkey), 32 bytes. ``max_watchdog_ms``: the longest
    watchdog a command may set, 1-1000 (a command asking for more gets this).

    Takes ownership of ``backend``: it is closed (duty 0, driver disabled) whatever ends the
    loop. Signal handlers are installed only when called from the main thread. A port that
    cannot be bound is a ParameterError of "port" (or "host"). ``realtime``: ask for
    SCHED_FIFO (wire.realtime) where the OS permits it: the agent sleeps between commands,
    and at normal priority a busy machine wakes it late (measured on loopback with the
    server's loop at real-time priority: 13-23 % of ticks without a fresh sample, against
    0.3 % with it); the listening line says whether it got it.
    """
    try:
        max_watchdog_ms = validate.integer("max_watchdog_ms", max_watchdog_ms, 1,
                                           WATCHDOG_MS_MAX)
        sessions = AgentSessions(key)
        sock = bind_udp(host, port)
    except BaseException:
        backend.close()
        raise
    previous: dict[signal.Signals, Any] = {}
    try:
        agent = _Agent(backend, sock, faults, log, sessions, max_watchdog_ms)
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                previous[sig] = signal.signal(sig, agent.on_signal)
        agent.log_listening(host, set_realtime_priority(True) if realtime else False)
        reason = agent.run(stop_event)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        try:
            backend.close()
        finally:
            sock.close()
    agent.log_stopped(reason)
    return 0


def _clock() -> int:
    return time.monotonic_ns()


def _peer_name(peer: Any) -> str:
    host, port = peer[0], peer[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


class _Agent:
    """The state of one agent; run() is its loop (module doc)."""

    def __init__(self, backend: Backend, sock: socket.socket, faults: Faults,
                 log: IO[str], sessions: AgentSessions, max_watchdog_ms: int) -> None:
        self._backend = backend
        self._sock = sock
        self._faults = faults
        self._out = log
        self.counters = Counters()
        rng_in, rng_out = (np.random.default_rng(s)
                           for s in np.random.SeedSequence(faults.seed).spawn(2))
        self._rng_in = rng_in if faults.drop > 0 else None
        self._rng_out = rng_out if faults.drop > 0 else None
        self._delay_ns = round(faults.delay_ms * NS_PER_MS)
        self._queue: list[tuple[int, int, bytes, Any]] = []  # (due, order, datagram, peer)
        self._queued = 0
        self._seq = 0
        self._sessions = sessions
        self._max_watchdog_ms = max_watchdog_ms
        self._peer: Any = None
        self._mode = "listening"
        self._estopped = False
        self._limit_latched = False
        self._driver_enabled = False
        self._trip_to_report = False
        self._deadline: int | None = None
        self._watchdog_ms = 0
        self._last_valid = 0
        self._stall_due: int | None = None
        self._stall_after_ns = (None if faults.stall_after_s is None
                                else round(faults.stall_after_s * NS_PER_S))
        self._stall_ns = 0 if faults.stall_ms is None else round(faults.stall_ms * NS_PER_MS)
        self._stop_reason: str | None = None
        try:  # what the backend declares, checked once: a bad description fails here
            self._hello(0, 0, 1, bytes(NONCE_SIZE))
        except RigProtocolError as exc:
            raise ParameterError(f"{backend.kind}_backend", str(exc)) from exc

    # --- log ----------------------------------------------------------------------------

    def _log(self, state: str, t_ns: int | None = None, **fields: Any) -> None:
        t = (_clock() if t_ns is None else t_ns) / NS_PER_S
        line = {"t": round(t, 6), "state": state, **fields, "counters": asdict(self.counters)}
        self._out.write(json.dumps(line) + "\n")
        self._out.flush()

    def log_listening(self, host: str, realtime: bool) -> None:
        b = self._backend
        self._log("listening", host=host, port=self._sock.getsockname()[1], agent=b.kind,
                  channels=list(b.channels), adc_bits=b.adc_bits, adc_range_V=b.adc_range_V,
                  faults=asdict(self._faults), realtime_priority=realtime,
                  max_watchdog_ms=self._max_watchdog_ms)

    def log_stopped(self, reason: str) -> None:
        self._log("stopped", reason=reason, unsent=len(self._queue),
                  backend_error=self._backend_error())

    def _backend_error(self) -> str | None:
        """A backend's optional ``last_error`` (the sysfs one has it), for the log."""
        error = getattr(self._backend, "last_error", None)
        return error if isinstance(error, str) else None

    def on_signal(self, signum: int, frame: FrameType | None) -> None:
        self._stop_reason = signal.Signals(signum).name

    # --- loop ---------------------------------------------------------------------------

    def run(self, stop_event: threading.Event | None) -> str:
        """Handle datagrams and timers until a stop is asked for; the reason."""
        while True:
            if stop_event is not None and stop_event.is_set():
                self._stop_reason = "stop_event"
            if self._stop_reason is not None:
                return self._stop_reason
            now = _clock()
            if self._stall_due is not None and now >= self._stall_due:
                self._stall(stop_event)
                continue
            self._check_watchdog(now)
            while self._queue and self._queue[0][0] <= now:
                _, _, data, peer = heapq.heappop(self._queue)
                self._sendto(data, peer)
            due = [t for t in (self._deadline, self._stall_due,
                               self._queue[0][0] if self._queue else None) if t is not None]
            timeout = min([IDLE_POLL_S, *((t - now) / NS_PER_S for t in due)])
            readable, _, _ = select.select([self._sock], [], [], max(timeout, 0.0))
            if readable:
                self._receive()

    def _receive(self) -> None:
        for _ in range(BATCH):
            try:
                data, peer = self._sock.recvfrom(RECV_BYTES)
            except OSError:  # BlockingIOError: all read; or an ICMP error reported on it
                return
            self._on_datagram(data, peer, _clock())

    def _on_datagram(self, data: bytes, peer: Any, now: int) -> None:
        self._check_watchdog(now)  # a deadline that passed before this datagram trips first
        if self._rng_in is not None and self._rng_in.random() < self._faults.drop:
            self.counters.dropped_in += 1
            return
        decision = self._sessions.receive(data, now)
        if isinstance(decision, Refused):  # no answer, no watchdog feed, no actuation
            name = decision.reason
            setattr(self.counters, name, getattr(self.counters, name) + 1)
            return
        if isinstance(decision, Offered):  # the session opens with its first command
            self._send(self._hello(self._next_seq(), _clock(), decision.session, decision.nonce),
                       peer)
            return
        self._peer = peer
        if decision.opened is not None:
            self._log("session", t_ns=now, peer=_peer_name(peer),
                      session=f"{decision.opened:016x}", command_seq=decision.command.seq,
                      replaced=None if decision.replaced is None else f"{decision.replaced:016x}")
        self._apply(decision.command, peer, now, new_session=decision.opened is not None)

    def _apply(self, cmd: Command, peer: Any, now: int, *, new_session: bool) -> None:
        """Drive the backend as the command says, read it, answer (module doc, safety)."""
        self.counters.commands += 1
        self._last_valid = now
        if self._stall_after_ns is not None:  # the first valid command schedules the stall
            self._stall_due = now + self._stall_after_ns
            self._stall_after_ns = None
        now_s = now / NS_PER_S
        run = cmd.enable and not cmd.estop and not self._limit_latched
        self._backend.actuate(now_s, cmd.duty if run else 0.0, run, cmd.road_m)
        self._driver_enabled = run
        self._watchdog_ms = min(cmd.watchdog_ms, self._max_watchdog_ms)  # the agent's cap
        self._deadline = now + self._watchdog_ms * NS_PER_MS if run else None
        self._estopped = cmd.estop
        reading = self._backend.read(now_s)
        stamp = _clock()
        tripped_now = reading.limit_tripped and not self._limit_latched
        if tripped_now:
            self._limit_latched = True
            if run:
                self._backend.actuate(now_s, 0.0, False, None)
                self._driver_enabled, self._deadline = False, None
        elif self._limit_latched and not cmd.enable and not reading.limit_tripped:
            self._limit_latched = False  # acknowledged by an enable-clear command, and clear
        mode = ("estop" if cmd.estop else "limit_trip" if self._limit_latched
                else "commanding" if run else "idle")
        changed = mode != self._mode or (mode == "commanding" and new_session)
        self._mode = mode
        if tripped_now:
            self._log("limit_trip", t_ns=now, duty=0, peer=_peer_name(peer),
                      command_seq=cmd.seq, driver_was_enabled=run,
                      backend_error=self._backend_error())
        if changed and not (tripped_now and mode == "limit_trip"):
            self._log(mode, t_ns=now, peer=_peer_name(peer), command_seq=cmd.seq)
        self._send(Sample(
            seq=self._next_seq(), timestamp_ns=stamp, session=cmd.session, command_seq=cmd.seq,
            counts=reading.counts, watchdog_tripped=self._trip_to_report,
            limit_tripped=self._limit_latched or reading.limit_tripped,
            estopped=self._estopped, driver_enabled=self._driver_enabled,
            stale=reading.stale, truth=reading.truth,
        ), peer)
        self._trip_to_report = False

    def _check_watchdog(self, now: int) -> None:
        if self._deadline is None or now < self._deadline:
            return
        self._backend.actuate(now / NS_PER_S, 0.0, False, None)
        self._deadline = None
        self._driver_enabled = False
        self._trip_to_report = True
        self._mode = "watchdog_trip"
        self._log("watchdog_trip", t_ns=now, duty=0,
                  since_ms=round((now - self._last_valid) / NS_PER_MS, 3),
                  watchdog_ms=self._watchdog_ms, peer=_peer_name(self._peer))

    def _stall(self, stop_event: threading.Event | None) -> None:
        """Freeze like a hung board for stall_ms, then discard what arrived meanwhile."""
        self._stall_due = None
        start = _clock()
        self._log("stall", t_ns=start, phase="start", stall_ms=self._stall_ns / NS_PER_MS)
        end = start + self._stall_ns
        while (left := end - _clock()) > 0 and self._stop_reason is None:
            wait_s = min(left / NS_PER_S, IDLE_POLL_S)
            if stop_event is None:
                time.sleep(wait_s)
            elif stop_event.wait(wait_s):
                break
        while True:
            try:
                self._sock.recvfrom(RECV_BYTES)
            except OSError:  # BlockingIOError: nothing more is waiting
                break
            self.counters.stalled += 1
        now = _clock()
        self._log("stall", t_ns=now, phase="end", stalled_ms=round((now - start) / NS_PER_MS, 3))

    # --- send ---------------------------------------------------------------------------

    def _hello(self, seq: int, stamp: int, session: int, nonce: bytes) -> Hello:
        b = self._backend
        return Hello(seq=seq, timestamp_ns=stamp, session=session, nonce=nonce, agent=b.kind,
                     channels=tuple(b.channels), adc_bits=b.adc_bits, adc_range_V=b.adc_range_V)

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq = (seq + 1) % _SEQ_MOD
        return seq

    def _send(self, message: Sample | Hello, peer: Any) -> None:
        """Through the fault injection: maybe dropped, maybe queued for later, else sent."""
        if self._rng_out is not None and self._rng_out.random() < self._faults.drop:
            self.counters.dropped_out += 1
            return
        if isinstance(message, Sample):
            self.counters.samples += 1
        else:
            self.counters.hellos += 1
        data = self._sessions.seal(message)
        if self._delay_ns == 0:
            self._sendto(data, peer)
            return
        heapq.heappush(self._queue, (_clock() + self._delay_ns, self._queued, data, peer))
        self._queued += 1

    def _sendto(self, data: bytes, peer: Any) -> None:
        try:
            self._sock.sendto(data, peer)
        except OSError:  # buffer full, network down: the datagram is lost, as UDP may
            self.counters.send_errors += 1
