"""The rig I/O protocol "qcr2" between the server and a rig agent over UDP, as pure encode/decode.

Sans-I/O like ``server.protocol``: no socket, no clock, no file. ``docs/rig-protocol.md``
describes the same bytes. One datagram carries one message; little-endian, no padding beyond
the reserved bytes shown. Every message starts with a 28-byte header and ends with a 16-byte
tag::

    offset  size  type    field
         0     4  ASCII   magic "QCR2"
         4     1  uint8   protocol version (VERSION)
         5     1  uint8   message type: 1 command, 2 sample, 3 hello, 4 hello request
         6     2  uint16  flags (their meaning depends on the type)
         8     4  uint32  sequence number of the sender, +1 per datagram, wraps (seq_newer)
        12     8  uint64  timestamp [ns] of the sender's monotonic clock
        20     8  uint64  session id (0 in a hello request, never 0 otherwise)
      …  body …
     end−16   16          tag = HMAC-SHA256(mac key, every byte before it), first 16 bytes

The mac key of a hello request is derived from the shared key alone, of every other message
from the shared key and the session's two nonces (server.rigsession, docs/rig-protocol.md
§Sessions). ``decode`` checks the tag (hmac.compare_digest) under the key its caller picks
for the message; which session is open and which sequence numbers are new is
server.rigsession's.

Counts stay counts here: calibration to SI units is the server's rig file (sim.params.Sensors).
Every malformed datagram or unencodable argument raises RigProtocolError (a ValueError) with
a message naming the field and the accepted range; a datagram whose tag does not match raises
its subclass UnauthenticatedError, one of a session the caller does not know
UnknownSessionError; nothing else escapes ``decode``.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import operator
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

MAGIC = b"QCR2"
VERSION = 2
HEADER = struct.Struct("<4sBBHIQQ")
"""magic, version, type, flags, sequence number, timestamp_ns, session id."""
HEADER_SIZE = 28
TAG_SIZE = 16
"""Bytes of HMAC-SHA256 kept as the tag (the first 16 of 32: 128 bits)."""
NONCE_SIZE = 16

TYPE_COMMAND = 1
TYPE_SAMPLE = 2
TYPE_HELLO = 3
TYPE_HELLO_REQUEST = 4

# Command flags (server -> rig).
CMD_ENABLE = 1 << 0
"""Driver enabled: the duty is applied. Clear: duty forced to zero, driver disabled."""
CMD_ESTOP = 1 << 1
"""Emergency stop: duty zero and driver disabled, whatever else the command says."""
CMD_ROAD = 1 << 2
"""The road field is a setpoint for the rig's road actuator (a virtual rig's road); clear: the
field is zero and the road is left alone."""
CMD_FLAGS = CMD_ENABLE | CMD_ESTOP | CMD_ROAD
"""0x0008 (qcr1's CMD_HELLO) is unused: a hello request (type 4) opens a session."""

# Sample flags (rig -> server).
ST_WATCHDOG_TRIPPED = 1 << 0
ST_LIMIT_TRIPPED = 1 << 1
ST_ESTOPPED = 1 << 2
ST_DRIVER_ENABLED = 1 << 3
ST_STALE = 1 << 4
ST_TRUTH = 1 << 5
"""The sample ends with a Truth block (virtual rig only, never on hardware)."""
ST_FLAGS = (
    ST_WATCHDOG_TRIPPED | ST_LIMIT_TRIPPED | ST_ESTOPPED | ST_DRIVER_ENABLED | ST_STALE | ST_TRUTH
)

DUTY_SCALE = 32767
"""duty = duty_counts / DUTY_SCALE; duty_counts in -32767..32767 (-32768 is refused)."""
WATCHDOG_MS_MIN = 1
WATCHDOG_MS_MAX = 1000
"""What a command may ask for; the agent applies at most its own --max-watchdog-ms."""
MAX_CHANNELS = 64
CHANNEL_NAME = re.compile(r"[A-Za-z0-9_.\-]{1,32}")
"""A channel name: 1-32 ASCII letters, digits, '_', '.', '-'."""
ADC_BITS_MIN = 1
ADC_BITS_MAX = 32
ADC_RANGE_V_MAX = 100.0
AGENT_KINDS: tuple[str, ...] = ("virtual", "sysfs")
"""Agent kind codes: 1 + index (virtual = 1, sysfs = 2)."""

COMMAND_BODY = struct.Struct("<hHf")
"""duty_counts, watchdog_ms, road_m (float32; 0 without CMD_ROAD)."""
_FLOAT32 = struct.Struct("<f")
ROAD_M_MAX = 1.0
"""Largest |road setpoint| [m] (sim.road's amplitude limit)."""
SAMPLE_BODY = struct.Struct("<IB3x")
"""command_seq, n_channels, 3 reserved zero bytes; then int32 × n_channels, then Truth."""
TRUTH_BODY = struct.Struct("<5d")
"""zsusp [m], vs [m/s], zt [m], vu [m/s], i_coil [A]."""
HELLO_BODY = struct.Struct("<BBBxd")
"""agent kind, adc_bits, n_channels, 1 reserved zero byte, adc_range_V; then the agent nonce
(NONCE_SIZE bytes), then the names."""

UINT16_MAX = 2**16 - 1
UINT32_MAX = 2**32 - 1
UINT64_MAX = 2**64 - 1
INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1


class RigProtocolError(ValueError):
    """A datagram that breaks qcr2, or an argument that cannot be encoded in it."""


class UnauthenticatedError(RigProtocolError):
    """A well-formed datagram whose tag does not match: another key, or altered bytes."""


class UnknownSessionError(RigProtocolError):
    """A well-formed datagram of a session the receiver has not open (or no longer)."""


# --- keys ------------------------------------------------------------------------------------


def tag(mac_key: bytes, data: bytes) -> bytes:
    """The first TAG_SIZE bytes of HMAC-SHA256(mac_key, data)."""
    return hmac.new(mac_key, data, hashlib.sha256).digest()[:TAG_SIZE]


def seq_newer(a: int, b: int) -> bool:
    """True when sequence number ``a`` is newer than ``b`` (uint32, serial arithmetic).

    ``a`` is newer when (a − b) mod 2^32 lies in 1 .. 2^31 − 1: 0 follows 2^32 − 1. Equal
    numbers, and numbers exactly 2^31 apart (ambiguous, RFC 1982), are not newer.
    """
    x = _int(a, "a", 0, UINT32_MAX)
    y = _int(b, "b", 0, UINT32_MAX)
    return 0 < (x - y) % 2**32 < 2**31


def _int(value: Any, name: str, lo: int, hi: int) -> int:
    if isinstance(value, bool):
        raise RigProtocolError(f"{name} must be an integer, got {value!r}")
    try:
        number = operator.index(value)
    except TypeError:
        raise RigProtocolError(f"{name} must be an integer, got {value!r}") from None
    if not lo <= number <= hi:
        raise RigProtocolError(f"{name} must be >= {lo} and <= {hi}, got {number}")
    return int(number)


def _float(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RigProtocolError(f"{name} must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise RigProtocolError(f"{name} must be finite, got {number}")
    return number


def _flag(value: Any, name: str) -> bool:
    if not isinstance(value, bool):
        raise RigProtocolError(f"{name} must be a bool, got {value!r}")
    return value


def _check_header(seq: Any, timestamp_ns: Any, session: Any) -> None:
    _int(seq, "seq", 0, UINT32_MAX)
    _int(timestamp_ns, "timestamp_ns", 0, UINT64_MAX)
    _int(session, "session", 1, UINT64_MAX)


def _nonce(value: Any, name: str) -> None:
    if not isinstance(value, bytes) or len(value) != NONCE_SIZE:
        raise RigProtocolError(f"{name} must be {NONCE_SIZE} bytes, got {value!r}")


# --- messages --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Command:
    """Server -> rig: what the driver should do now, and how long that holds (watchdog).

    duty in [−1, 1]: its sign is the MD10C's DIR pin, its magnitude the PWM duty
    (sign-magnitude, coil voltage ≈ duty·V_supply); sent as round(duty·32767).
    road_m: the road displacement zr [m] the rig's road actuator should be at now (None: the
    rig has none, or it is left alone); sent as float32. session: the session's id.
    """

    seq: int
    timestamp_ns: int
    session: int
    duty: float
    enable: bool
    estop: bool
    watchdog_ms: int
    road_m: float | None = None

    def __post_init__(self) -> None:
        _check_header(self.seq, self.timestamp_ns, self.session)
        duty = _float(self.duty, "duty")
        if not -1.0 <= duty <= 1.0:
            raise RigProtocolError(f"duty must be >= -1 and <= 1, got {duty}")
        _flag(self.enable, "enable")
        _flag(self.estop, "estop")
        _int(self.watchdog_ms, "watchdog_ms", WATCHDOG_MS_MIN, WATCHDOG_MS_MAX)
        if self.road_m is not None:
            road = _float(self.road_m, "road_m")
            if not -ROAD_M_MAX <= road <= ROAD_M_MAX:
                raise RigProtocolError(
                    f"road_m must be >= {-ROAD_M_MAX:g} and <= {ROAD_M_MAX:g}, got {road}")
            # what the wire carries, so that decode(encode(c)) == c
            object.__setattr__(self, "road_m", _FLOAT32.unpack(_FLOAT32.pack(road))[0])

    @property
    def duty_counts(self) -> int:
        """The int16 on the wire: round(duty·32767), in −32767..32767."""
        return round(self.duty * DUTY_SCALE)


@dataclass(frozen=True)
class Truth:
    """Simulation truth of a virtual rig, never present on hardware (SI, SPEC 5.1 names)."""

    zsusp: float
    vs: float
    zt: float
    vu: float
    i_coil: float

    def __post_init__(self) -> None:
        for f in fields(self):
            _float(getattr(self, f.name), f"truth.{f.name}")


@dataclass(frozen=True)
class Sample:
    """Rig -> server: raw ADC counts of every channel, the rig's state, the command it applied.

    command_seq: the sequence number of the last command the agent applied (0 before any).
    counts: one int32 per channel, in the channel order of the hello.
    """

    seq: int
    timestamp_ns: int
    session: int
    command_seq: int
    counts: tuple[int, ...]
    watchdog_tripped: bool = False
    limit_tripped: bool = False
    estopped: bool = False
    driver_enabled: bool = False
    stale: bool = False
    truth: Truth | None = None

    def __post_init__(self) -> None:
        _check_header(self.seq, self.timestamp_ns, self.session)
        _int(self.command_seq, "command_seq", 0, UINT32_MAX)
        if not isinstance(self.counts, tuple):
            raise RigProtocolError(f"counts must be a tuple of ints, got {self.counts!r}")
        if not 1 <= len(self.counts) <= MAX_CHANNELS:
            raise RigProtocolError(
                f"counts must have 1 to {MAX_CHANNELS} channels, got {len(self.counts)}"
            )
        for i, c in enumerate(self.counts):
            _int(c, f"counts[{i}]", INT32_MIN, INT32_MAX)
        for name in ("watchdog_tripped", "limit_tripped", "estopped", "driver_enabled", "stale"):
            _flag(getattr(self, name), name)
        if self.truth is not None and not isinstance(self.truth, Truth):
            raise RigProtocolError(f"truth must be a Truth or None, got {self.truth!r}")


@dataclass(frozen=True)
class Hello:
    """Rig -> server, the answer to a hello request: what the agent is, its channels, and the
    agent nonce of the session it offers (``session`` is that session's id).

    adc_range_V: the bipolar range ±V of all channels (Sensors.adc_range_V); counts run
    from −2^(adc_bits−1) to 2^(adc_bits−1) − 1.
    """

    seq: int
    timestamp_ns: int
    session: int
    nonce: bytes
    agent: str
    channels: tuple[str, ...]
    adc_bits: int
    adc_range_V: float

    def __post_init__(self) -> None:
        _check_header(self.seq, self.timestamp_ns, self.session)
        _nonce(self.nonce, "nonce")
        if self.agent not in AGENT_KINDS:
            raise RigProtocolError(
                f"agent must be one of {', '.join(AGENT_KINDS)}, got {self.agent!r}"
            )
        if not isinstance(self.channels, tuple):
            raise RigProtocolError(f"channels must be a tuple of names, got {self.channels!r}")
        if not 1 <= len(self.channels) <= MAX_CHANNELS:
            raise RigProtocolError(
                f"channels must be 1 to {MAX_CHANNELS} names, got {len(self.channels)}"
            )
        for i, name in enumerate(self.channels):
            if not isinstance(name, str) or CHANNEL_NAME.fullmatch(name) is None:
                raise RigProtocolError(
                    f"channels[{i}] must be 1-32 ASCII letters, digits, '_', '.' or '-', "
                    f"got {name!r}"
                )
        if len(set(self.channels)) != len(self.channels):
            raise RigProtocolError(f"channels must be distinct, got {self.channels!r}")
        _int(self.adc_bits, "adc_bits", ADC_BITS_MIN, ADC_BITS_MAX)
        volts = _float(self.adc_range_V, "adc_range_V")
        if not 0.0 < volts <= ADC_RANGE_V_MAX:
            raise RigProtocolError(
                f"adc_range_V must be > 0 and <= {ADC_RANGE_V_MAX:g}, got {volts}"
            )


@dataclass(frozen=True)
class HelloRequest:
    """Server -> rig: open a session; ``nonce`` is the server's fresh nonce. Session id 0,
    tagged under the request key. The agent answers with a Hello and drives nothing."""

    seq: int
    timestamp_ns: int
    nonce: bytes

    def __post_init__(self) -> None:
        _int(self.seq, "seq", 0, UINT32_MAX)
        _int(self.timestamp_ns, "timestamp_ns", 0, UINT64_MAX)
        _nonce(self.nonce, "nonce")

    session = 0


Message = Command | Sample | Hello | HelloRequest
KeyOf = Callable[[Message], bytes | None]
"""Picks the mac key of a decoded (not yet authenticated) message; None: its session is not
open here."""


# --- encode ----------------------------------------------------------------------------------


def encode(message: Message, mac_key: bytes) -> bytes:
    """The datagram of ``message`` (already validated when it was built), tagged under
    ``mac_key`` (the request key for a HelloRequest, the session key otherwise)."""
    body = _body(message)
    return body + tag(mac_key, body)


def _body(message: Message) -> bytes:
    if isinstance(message, Command):
        flags = (
            (CMD_ENABLE if message.enable else 0)
            | (CMD_ESTOP if message.estop else 0)
            | (CMD_ROAD if message.road_m is not None else 0)
        )
        road = 0.0 if message.road_m is None else message.road_m
        return (_head(TYPE_COMMAND, flags, message)
                + COMMAND_BODY.pack(message.duty_counts, message.watchdog_ms, road))
    if isinstance(message, Sample):
        flags = (
            (ST_WATCHDOG_TRIPPED if message.watchdog_tripped else 0)
            | (ST_LIMIT_TRIPPED if message.limit_tripped else 0)
            | (ST_ESTOPPED if message.estopped else 0)
            | (ST_DRIVER_ENABLED if message.driver_enabled else 0)
            | (ST_STALE if message.stale else 0)
            | (ST_TRUTH if message.truth is not None else 0)
        )
        n = len(message.counts)
        out = (
            _head(TYPE_SAMPLE, flags, message)
            + SAMPLE_BODY.pack(message.command_seq, n)
            + struct.pack(f"<{n}i", *message.counts)
        )
        if message.truth is not None:
            t = message.truth
            out += TRUTH_BODY.pack(t.zsusp, t.vs, t.zt, t.vu, t.i_coil)
        return out
    if isinstance(message, Hello):
        body = HELLO_BODY.pack(
            AGENT_KINDS.index(message.agent) + 1,
            message.adc_bits,
            len(message.channels),
            message.adc_range_V,
        )
        names = b"".join(bytes([len(n)]) + n.encode("ascii") for n in message.channels)
        return _head(TYPE_HELLO, 0, message) + body + message.nonce + names
    if isinstance(message, HelloRequest):
        return _head(TYPE_HELLO_REQUEST, 0, message) + message.nonce
    raise RigProtocolError(f"not a qcr2 message: {type(message).__name__}")


def _head(kind: int, flags: int, message: Message) -> bytes:
    return HEADER.pack(MAGIC, VERSION, kind, flags, message.seq, message.timestamp_ns,
                       message.session)


# --- decode ----------------------------------------------------------------------------------


def decode(data: bytes | bytearray | memoryview, key_of: bytes | KeyOf) -> Message:
    """The authenticated message in one datagram.

    ``key_of``: the mac key, or a function picking it from the decoded message (its type,
    session id, nonce; it may raise RigProtocolError itself, for a type the caller does not
    take). RigProtocolError for anything that is not exactly one well-formed message;
    UnknownSessionError when key_of gives None; UnauthenticatedError when the tag does not
    match (compared with hmac.compare_digest). Nothing in a datagram is to be believed
    before this returns.
    """
    if isinstance(data, bytearray | memoryview):
        try:
            data = bytes(memoryview(data).cast("B"))
        except (TypeError, ValueError) as exc:
            raise RigProtocolError(f"a datagram must be a contiguous byte buffer: {exc}") from None
    if not isinstance(data, bytes):
        raise RigProtocolError(f"a datagram must be bytes, got {type(data).__name__}")
    if len(data) < HEADER_SIZE + TAG_SIZE:
        raise RigProtocolError(
            f"datagram too short: {len(data)} bytes, the header and tag alone are "
            f"{HEADER_SIZE + TAG_SIZE}"
        )
    magic, version, kind, flags, seq, stamp, session = HEADER.unpack_from(data)
    if magic != MAGIC:
        old = " (qcr1, protocol version 1: update the agent or the server)" * (magic == b"QCR1")
        raise RigProtocolError(f"wrong magic: expected {MAGIC!r}, got {magic!r}{old}")
    if version != VERSION:
        raise RigProtocolError(
            f"unsupported protocol version {version}, this side speaks {VERSION}"
        )
    body = data[:-TAG_SIZE]
    message: Message
    if kind == TYPE_COMMAND:
        message = _decode_command(body, flags, seq, stamp, session)
    elif kind == TYPE_SAMPLE:
        message = _decode_sample(body, flags, seq, stamp, session)
    elif kind == TYPE_HELLO:
        message = _decode_hello(body, flags, seq, stamp, session)
    elif kind == TYPE_HELLO_REQUEST:
        message = _decode_request(body, flags, seq, stamp, session)
    else:
        raise RigProtocolError(
            f"unknown message type {kind}: expected {TYPE_COMMAND} (command), "
            f"{TYPE_SAMPLE} (sample), {TYPE_HELLO} (hello) or {TYPE_HELLO_REQUEST} "
            "(hello request)"
        )
    mac_key = key_of if isinstance(key_of, bytes) else key_of(message)
    if mac_key is None:
        raise UnknownSessionError(f"session 0x{session:016x} is not open here")
    if not hmac.compare_digest(tag(mac_key, body), data[-TAG_SIZE:]):
        raise UnauthenticatedError(
            "the tag does not match: another key, or bytes altered on the way")
    return message


def _length(body: bytes, expected: int, what: str) -> None:
    if len(body) != expected:
        raise RigProtocolError(
            f"{what} must be {expected + TAG_SIZE} bytes, got {len(body) + TAG_SIZE}")


def _no_unknown_flags(flags: int, known: int, what: str) -> None:
    if flags & ~known:
        raise RigProtocolError(
            f"{what} has unknown flag bits 0x{flags & ~known:04x} (known: 0x{known:04x})"
        )


def _decode_command(data: bytes, flags: int, seq: int, stamp: int, session: int) -> Command:
    _length(data, HEADER_SIZE + COMMAND_BODY.size, "a command")
    _no_unknown_flags(flags, CMD_FLAGS, "a command")
    counts, watchdog_ms, road = COMMAND_BODY.unpack_from(data, HEADER_SIZE)
    if counts < -DUTY_SCALE:
        raise RigProtocolError(f"duty counts must be >= {-DUTY_SCALE}, got {counts}")
    if not flags & CMD_ROAD and data[HEADER_SIZE + 4 : HEADER_SIZE + 8] != bytes(4):
        raise RigProtocolError("a command without CMD_ROAD must have road_m zero")
    return Command(
        seq=seq,
        timestamp_ns=stamp,
        session=session,
        duty=counts / DUTY_SCALE,
        enable=bool(flags & CMD_ENABLE),
        estop=bool(flags & CMD_ESTOP),
        watchdog_ms=watchdog_ms,
        road_m=road if flags & CMD_ROAD else None,
    )


def _decode_sample(data: bytes, flags: int, seq: int, stamp: int, session: int) -> Sample:
    _no_unknown_flags(flags, ST_FLAGS, "a sample")
    if len(data) < HEADER_SIZE + SAMPLE_BODY.size:
        raise RigProtocolError(
            f"a sample must be at least {HEADER_SIZE + SAMPLE_BODY.size + TAG_SIZE} bytes, "
            f"got {len(data) + TAG_SIZE}"
        )
    command_seq, n = SAMPLE_BODY.unpack_from(data, HEADER_SIZE)
    if data[HEADER_SIZE + 5 : HEADER_SIZE + 8] != b"\x00\x00\x00":
        raise RigProtocolError("a sample's reserved bytes 33-35 must be zero")
    if not 1 <= n <= MAX_CHANNELS:
        raise RigProtocolError(f"n_channels must be 1 to {MAX_CHANNELS}, got {n}")
    start = HEADER_SIZE + SAMPLE_BODY.size
    has_truth = bool(flags & ST_TRUTH)
    expected = start + 4 * n + (TRUTH_BODY.size if has_truth else 0)
    _length(data, expected, f"a sample of {n} channels{' with truth' if has_truth else ''}")
    counts = struct.unpack_from(f"<{n}i", data, start)
    truth = Truth(*TRUTH_BODY.unpack_from(data, start + 4 * n)) if has_truth else None
    return Sample(
        seq=seq,
        timestamp_ns=stamp,
        session=session,
        command_seq=command_seq,
        counts=counts,
        watchdog_tripped=bool(flags & ST_WATCHDOG_TRIPPED),
        limit_tripped=bool(flags & ST_LIMIT_TRIPPED),
        estopped=bool(flags & ST_ESTOPPED),
        driver_enabled=bool(flags & ST_DRIVER_ENABLED),
        stale=bool(flags & ST_STALE),
        truth=truth,
    )


def _decode_hello(data: bytes, flags: int, seq: int, stamp: int, session: int) -> Hello:
    _no_unknown_flags(flags, 0, "a hello")
    fixed = HEADER_SIZE + HELLO_BODY.size + NONCE_SIZE
    if len(data) < fixed:
        raise RigProtocolError(
            f"a hello must be at least {fixed + TAG_SIZE} bytes, got {len(data) + TAG_SIZE}"
        )
    agent, bits, n, volts = HELLO_BODY.unpack_from(data, HEADER_SIZE)
    if data[HEADER_SIZE + 3] != 0:
        raise RigProtocolError("a hello's reserved byte 31 must be zero")
    if not 1 <= agent <= len(AGENT_KINDS):
        raise RigProtocolError(f"agent kind must be 1 (virtual) or 2 (sysfs), got {agent}")
    pos = fixed
    names: list[str] = []
    for i in range(n):
        if pos >= len(data):
            raise RigProtocolError(f"a hello ends before channel {i} of {n}")
        size = data[pos]
        raw = data[pos + 1 : pos + 1 + size]
        if len(raw) != size:
            raise RigProtocolError(f"a hello ends inside the name of channel {i}")
        names.append(raw.decode("latin-1"))  # any byte decodes; Hello checks it is ASCII
        pos += 1 + size
    _length(data, pos, f"a hello of {n} channels")
    return Hello(
        seq=seq,
        timestamp_ns=stamp,
        session=session,
        nonce=data[fixed - NONCE_SIZE : fixed],
        agent=AGENT_KINDS[agent - 1],
        channels=tuple(names),
        adc_bits=bits,
        adc_range_V=volts,
    )


def _decode_request(data: bytes, flags: int, seq: int, stamp: int,
                    session: int) -> HelloRequest:
    _length(data, HEADER_SIZE + NONCE_SIZE, "a hello request")
    _no_unknown_flags(flags, 0, "a hello request")
    if session != 0:
        raise RigProtocolError(f"a hello request's session must be 0, got {session}")
    return HelloRequest(seq=seq, timestamp_ns=stamp, nonce=data[HEADER_SIZE:])
