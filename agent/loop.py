"""The rig agent's UDP loop: qcr2 commands in, one sample out per valid command.

The server owns the clock (docs/rig-protocol.md): one Command per control tick, answered by
one Sample; a hello request is answered with a Hello offering a session. The agent drives
for one authenticated session only (wire.rigsession.AgentSessions decides what a datagram
is). It sleeps in select() until a datagram or a timer (watchdog, delayed send, injected
stall) is due. One clock everywhere, time.monotonic_ns() (now_s [s] for the backend).

This module only wires: what the actuator must be is agent.safety's (the watchdog, the limit
latch, the e-stop: docs/agents.md §Safety, docs/safety.md), the fault injection's timing
agent.faults', the rig's I/O the Backend's (agent.backend). Refused datagrams (garbage,
unauthenticated, of another session, old) are counted and ignored: no answer, no watchdog
feed, no effect on the backend. The log: one JSON object per line per state change.
"""

from __future__ import annotations

import errno
import json
import select
import signal
import socket
import threading
import time
from dataclasses import asdict, dataclass
from types import FrameType
from typing import IO, Any

from agent.backend import Backend
from agent.faults import Faults
from agent.injection import DelayLine, Injector
from agent.safety import Mode, Safety, Verdict
from sim import validate
from sim.errors import ParameterError
from wire.qcr2 import NONCE_SIZE, WATCHDOG_MS_MAX, Command, Hello, RigProtocolError, Sample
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
    SCHED_FIFO (wire.realtime) where the OS permits it: the agent sleeps between commands
    and a busy machine wakes it late at normal priority (docs/design/agent.md §Real-time
    priority); the listening line says whether it got it.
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
        self._inject = Injector(faults)
        self._queue: DelayLine[tuple[bytes, Any]] = DelayLine(self._inject.delay_ns)
        self._seq = 0
        self._sessions = sessions
        self._safety = Safety(max_watchdog_ms)
        self._peer: Any = None
        self._mode = Mode.LISTENING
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
                  max_watchdog_ms=self._safety.max_watchdog_ms)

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
            if self._inject.stall_due(now):
                self._stall(stop_event)
                continue
            self._check_watchdog(now)
            for data, peer in self._queue.take_due(now):
                self._sendto(data, peer)
            due = [t for t in (self._safety.deadline_ns, self._inject.stall_at,
                               self._queue.next_due) if t is not None]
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
        if self._inject.drop_in():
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
        """Drive the backend as the safety machine says, read it, answer (agent.safety)."""
        self.counters.commands += 1
        self._inject.on_command(now)
        now_s = now / NS_PER_S
        applied = self._safety.on_command(now, duty=cmd.duty, enable=cmd.enable,
                                          estop=cmd.estop, watchdog_ms=cmd.watchdog_ms)
        self._log_watchdog_trip(now, applied)
        self._backend.actuate(now_s, applied.duty, applied.enabled, cmd.road_m)
        reading = self._backend.read(now_s)
        stamp = _clock()
        after = self._safety.on_reading(now, reading.limit_tripped)
        if after.cut:
            self._backend.actuate(now_s, 0.0, False, None)
        changed = after.mode != self._mode or (after.mode is Mode.COMMANDING and new_session)
        self._mode = after.mode
        if after.limit_latched:
            self._log("limit_trip", t_ns=now, duty=0, peer=_peer_name(peer),
                      command_seq=cmd.seq, driver_was_enabled=applied.enabled,
                      backend_error=self._backend_error())
        if changed and not (after.limit_latched and after.mode is Mode.LIMIT_TRIP):
            self._log(after.mode, t_ns=now, peer=_peer_name(peer), command_seq=cmd.seq)
        status = self._safety.take_status()
        self._send(Sample(
            seq=self._next_seq(), timestamp_ns=stamp, session=cmd.session, command_seq=cmd.seq,
            counts=reading.counts, watchdog_tripped=status.watchdog_tripped,
            limit_tripped=status.limit_tripped or reading.limit_tripped,
            estopped=status.estopped, driver_enabled=status.driver_enabled,
            stale=reading.stale, truth=reading.truth,
        ), peer)

    def _check_watchdog(self, now: int) -> None:
        verdict = self._safety.on_tick(now)
        if verdict.cut:
            self._backend.actuate(now / NS_PER_S, 0.0, False, None)
        self._log_watchdog_trip(now, verdict)

    def _log_watchdog_trip(self, now: int, verdict: Verdict) -> None:
        trip = verdict.watchdog_trip
        if trip is None:
            return
        self._mode = Mode.WATCHDOG_TRIP
        self._log("watchdog_trip", t_ns=now, duty=0, since_ms=round(trip.since_ns / NS_PER_MS, 3),
                  watchdog_ms=trip.watchdog_ms, peer=_peer_name(self._peer))

    def _stall(self, stop_event: threading.Event | None) -> None:
        """Freeze like a hung board for stall_ms, then discard what arrived meanwhile."""
        start = _clock()
        stall_ns = self._inject.stall_ns
        self._log("stall", t_ns=start, phase="start", stall_ms=stall_ns / NS_PER_MS)
        end = start + stall_ns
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
        if self._inject.drop_out():
            self.counters.dropped_out += 1
            return
        if isinstance(message, Sample):
            self.counters.samples += 1
        else:
            self.counters.hellos += 1
        data = self._sessions.seal(message)
        if self._queue.delay_ns == 0:
            self._sendto(data, peer)
            return
        self._queue.put(_clock(), (data, peer))

    def _sendto(self, data: bytes, peer: Any) -> None:
        try:
            self._sock.sendto(data, peer)
        except OSError:  # buffer full, network down: the datagram is lost, as UDP may
            self.counters.send_errors += 1
