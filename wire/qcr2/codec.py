"""qcr2's encode and decode: a message to its tagged datagram and back, authenticated.

Sans-I/O like wire.qcs1: no socket, no clock, no file. ``decode`` checks the tag
(hmac.compare_digest) under the key its caller picks for the message; which session is open
and which sequence numbers are new is wire.rigsession's. Nothing but RigProtocolError (and
its subclasses) escapes ``decode``.
"""

from __future__ import annotations

import hmac
import struct

from wire.qcr2.header import (
    CMD_ENABLE,
    CMD_ESTOP,
    CMD_FLAGS,
    CMD_ROAD,
    COMMAND_BODY,
    HEADER,
    HEADER_SIZE,
    HELLO_BODY,
    MAGIC,
    NONCE_SIZE,
    SAMPLE_BODY,
    ST_DRIVER_ENABLED,
    ST_ESTOPPED,
    ST_FLAGS,
    ST_LIMIT_TRIPPED,
    ST_STALE,
    ST_TRUTH,
    ST_WATCHDOG_TRIPPED,
    TAG_SIZE,
    TRUTH_BODY,
    TYPE_COMMAND,
    TYPE_HELLO,
    TYPE_HELLO_REQUEST,
    TYPE_SAMPLE,
    VERSION,
    RigProtocolError,
    UnauthenticatedError,
    UnknownSessionError,
    tag,
)
from wire.qcr2.limits import AGENT_KINDS, DUTY_SCALE, MAX_CHANNELS
from wire.qcr2.messages import Command, Hello, HelloRequest, KeyOf, Message, Sample, Truth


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
