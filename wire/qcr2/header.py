"""qcr2's framing: the 28-byte header, the message types and flags, the tag, the errors.

The rig I/O protocol "qcr2" between the server and a rig agent over UDP, as pure
encode/decode (wire.qcr2 gathers it): no socket, no clock, no file. docs/rig-protocol.md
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
from the shared key and the session's two nonces (wire.rigsession, docs/rig-protocol.md
§Sessions).

Every malformed datagram or unencodable argument raises RigProtocolError (a ValueError) with
a message naming the field and the accepted range; a datagram whose tag does not match raises
its subclass UnauthenticatedError, one of a session the caller does not know
UnknownSessionError. The check_* functions are those field checks, shared by the messages.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import operator
import struct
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

COMMAND_BODY = struct.Struct("<hHf")
"""duty_counts, watchdog_ms, road_m (float32; 0 without CMD_ROAD)."""
FLOAT32 = struct.Struct("<f")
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




def tag(mac_key: bytes, data: bytes) -> bytes:
    """The first TAG_SIZE bytes of HMAC-SHA256(mac_key, data)."""
    return hmac.new(mac_key, data, hashlib.sha256).digest()[:TAG_SIZE]


def seq_newer(a: int, b: int) -> bool:
    """True when sequence number ``a`` is newer than ``b`` (uint32, serial arithmetic).

    ``a`` is newer when (a − b) mod 2^32 lies in 1 .. 2^31 − 1: 0 follows 2^32 − 1. Equal
    numbers, and numbers exactly 2^31 apart (ambiguous, RFC 1982), are not newer.
    """
    x = check_int(a, "a", 0, UINT32_MAX)
    y = check_int(b, "b", 0, UINT32_MAX)
    return 0 < (x - y) % 2**32 < 2**31


def check_int(value: Any, name: str, lo: int, hi: int) -> int:
    if isinstance(value, bool):
        raise RigProtocolError(f"{name} must be an integer, got {value!r}")
    try:
        number = operator.index(value)
    except TypeError:
        raise RigProtocolError(f"{name} must be an integer, got {value!r}") from None
    if not lo <= number <= hi:
        raise RigProtocolError(f"{name} must be >= {lo} and <= {hi}, got {number}")
    return int(number)


def check_float(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RigProtocolError(f"{name} must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise RigProtocolError(f"{name} must be finite, got {number}")
    return number


def check_flag(value: Any, name: str) -> bool:
    if not isinstance(value, bool):
        raise RigProtocolError(f"{name} must be a bool, got {value!r}")
    return value


def check_header(seq: Any, timestamp_ns: Any, session: Any) -> None:
    check_int(seq, "seq", 0, UINT32_MAX)
    check_int(timestamp_ns, "timestamp_ns", 0, UINT64_MAX)
    check_int(session, "session", 1, UINT64_MAX)


def check_nonce(value: Any, name: str) -> None:
    if not isinstance(value, bytes) or len(value) != NONCE_SIZE:
        raise RigProtocolError(f"{name} must be {NONCE_SIZE} bytes, got {value!r}")
