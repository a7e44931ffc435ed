"""The live stream protocol "qcs1" of WebSocket /api/stream, as pure encode/decode
(docs/stream-protocol.md).

Sans-I/O, like the ``websockets`` library's protocol core or Foxglove's ws-protocol: no
socket, no event loop, no web framework. The server, the tests and a Python client all use
it; ``docs/stream-protocol.md`` describes the same bytes for a browser.

Binary frames carry samples, little-endian, a 24-byte header then the values::

    offset  size  type     field
         0     4  ASCII    magic "QCS1"
         4     4  uint32   run id
         8     8  uint64   index of the first sample (tick number, t = index / rate_hz)
        16     4  uint32   n_samples   (1 .. MAX_SAMPLES)
        20     4  uint32   n_channels  (1 .. MAX_CHANNELS)
        24  4·n·c float32  values, channel-major: all of channel 0, then channel 1, …

Text frames are JSON objects with a "type": the server sends the MESSAGE_TYPES built here
(hello, run_started, event, stats, pong, error); a client may send only {"type": "ping"}.

Every malformed input, whichever side it comes from, raises ProtocolError (a ValueError)
with a message naming what is wrong and the accepted range; nothing else escapes.
"""

from __future__ import annotations

import json
import math
import numbers
import operator
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

PROTOCOL = "qcs1"
"""The value of "protocol" in hello and run_started."""
MAGIC = b"QCS1"
"""Bytes 0-3 of every binary frame."""
HEADER = struct.Struct("<4sIQII")
"""magic, run id, first index, n_samples, n_channels (little-endian, no padding)."""
HEADER_SIZE = 24
"""Bytes before the first value; a multiple of 4, so a Float32Array over the values is aligned."""
MAX_CHANNELS = 1024
MAX_SAMPLES = 1_000_000
MAX_CLIENT_MESSAGE_BYTES = 4096
"""The longest text message (UTF-8 bytes) a client may send."""
UINT32_MAX = 2**32 - 1
UINT64_MAX = 2**64 - 1

MESSAGE_TYPES: tuple[str, ...] = ("hello", "run_started", "event", "stats", "pong", "error")
"""Every "type" of a text message the server sends."""
CLIENT_MESSAGE_TYPES: tuple[str, ...] = ("ping",)
"""Every "type" of a text message a client may send."""
EVENT_KINDS: tuple[str, ...] = ("gain_change", "stopped", "estop", "trip", "finished", "failed",
                                 "link")
RUN_STATUSES: tuple[str, ...] = (
    "queued", "running", "finished", "stopped", "estopped", "tripped", "failed", "interrupted",
)  # fmt: skip
"""The run statuses of docs/api.md §Run statuses (the server's RunStatus, in its order)."""
STATS_LOOP_KEYS: tuple[str, ...] = (
    "rate_hz", "ticks", "lateness_p50_ms", "lateness_p99_ms", "lateness_max_ms", "overruns",
)  # fmt: skip
STATS_CLIENT_KEYS: tuple[str, ...] = ("id", "frames_sent", "frames_dropped")

_FLOAT32_LE = np.dtype("<f4")


class ProtocolError(ValueError):
    """A frame or message that breaks qcs1, or an argument that cannot be encoded in it."""


# --- binary frames ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Frame:
    """One decoded binary frame.

    ``values`` has shape (n_channels, n_samples), dtype float32, read-only when decoded from
    ``bytes`` (a view of them, no copy); sample j of channel c has tick index
    ``first_index + j``. NaN means "no value" (e.g. zsusp_ref of a test without reference).
    """

    run_id: int
    first_index: int
    values: np.ndarray

    @property
    def n_channels(self) -> int:
        return int(self.values.shape[0])

    @property
    def n_samples(self) -> int:
        return int(self.values.shape[1])

    @property
    def next_index(self) -> int:
        """The index the next frame starts at if none is lost in between."""
        return self.first_index + self.n_samples

    def rows(self) -> np.ndarray:
        """The values as (n_samples, n_channels), one row per tick (a transposed view)."""
        return self.values.T


def _uint(value: Any, name: str, maximum: int) -> int:
    """``value`` as an int in 0..maximum, or ProtocolError naming ``name``.

    Any integer type (int, numpy integers) is accepted; bool and floats are not.
    """
    if type(value) is not int:  # the common case first: this runs for every frame
        if isinstance(value, bool | np.bool_):
            raise ProtocolError(f"{name} must be an integer, got {value!r}")
        try:
            value = operator.index(value)
        except TypeError:
            raise ProtocolError(f"{name} must be an integer, got {value!r}") from None
    if not 0 <= value <= maximum:
        raise ProtocolError(f"{name} must be >= 0 and <= {maximum}, got {value}")
    return int(value)


def encode_frame(run_id: int, first_index: int, rows: np.ndarray) -> bytes:
    """One binary frame of ``rows`` (n_samples, n_channels), as the simulator produces them.

    rows: a 2-D floating array, one row per tick starting at tick ``first_index``; any float
    dtype (float64 from the simulator, float32, …). Values are cast once to little-endian
    float32 with its semantics: NaN stays NaN, ±inf stays ±inf, a magnitude beyond
    3.4028235e38 becomes ±inf.
    """
    run = _uint(run_id, "run_id", UINT32_MAX)
    first = _uint(first_index, "first_index", UINT64_MAX)
    if not isinstance(rows, np.ndarray):
        raise ProtocolError(f"rows must be a numpy array, got {type(rows).__name__}")
    if rows.ndim != 2:
        raise ProtocolError(f"rows must be 2-D (n_samples, n_channels), got shape {rows.shape}")
    if rows.dtype.kind != "f":
        raise ProtocolError(f"rows must have a floating dtype, got {rows.dtype}")
    n_samples, n_channels = rows.shape
    if not 1 <= n_samples <= MAX_SAMPLES:
        raise ProtocolError(f"rows must have 1 to {MAX_SAMPLES} samples, got {n_samples}")
    if not 1 <= n_channels <= MAX_CHANNELS:
        raise ProtocolError(f"rows must have 1 to {MAX_CHANNELS} channels, got {n_channels}")
    if first + n_samples - 1 > UINT64_MAX:
        raise ProtocolError(
            f"the last sample's index {first} + {n_samples} - 1 must be <= {UINT64_MAX}"
        )
    header = HEADER.pack(MAGIC, run, first, n_samples, n_channels)
    if rows.dtype.itemsize > 4:  # only a wider float can overflow float32: no warning then
        with np.errstate(over="ignore"):
            body = rows.T.astype(_FLOAT32_LE, order="C").tobytes()
    else:
        body = rows.T.astype(_FLOAT32_LE, order="C").tobytes()
    return header + body


def decode_frame(data: bytes | bytearray | memoryview) -> Frame:
    """The Frame in ``data``; ProtocolError for anything that is not exactly one qcs1 frame."""
    if isinstance(data, bytes):
        buffer = data
    elif isinstance(data, bytearray | memoryview):
        try:
            buffer = bytes(memoryview(data).cast("B"))  # a copy: the caller may reuse theirs
        except (TypeError, ValueError) as exc:
            raise ProtocolError(f"a frame must be a contiguous byte buffer: {exc}") from None
    else:
        raise ProtocolError(f"a frame must be bytes, got {type(data).__name__}")
    size = len(buffer)
    if size < HEADER_SIZE:
        raise ProtocolError(
            f"frame too short: {size} bytes, the header alone is {HEADER_SIZE} bytes"
        )
    magic, run_id, first, n_samples, n_channels = HEADER.unpack_from(buffer)
    if magic != MAGIC:
        raise ProtocolError(f"wrong magic: expected {MAGIC!r}, got {magic!r}")
    if not 1 <= n_channels <= MAX_CHANNELS:
        raise ProtocolError(f"n_channels must be 1 to {MAX_CHANNELS}, got {n_channels}")
    if not 1 <= n_samples <= MAX_SAMPLES:
        raise ProtocolError(f"n_samples must be 1 to {MAX_SAMPLES}, got {n_samples}")
    if first + n_samples - 1 > UINT64_MAX:
        raise ProtocolError(
            f"index out of range: first index {first} + {n_samples} samples passes {UINT64_MAX}"
        )
    expected = HEADER_SIZE + 4 * n_channels * n_samples
    if size != expected:
        raise ProtocolError(
            f"frame length {size} bytes does not match its header: {n_channels} channels × "
            f"{n_samples} samples need {expected} bytes"
        )
    values = np.frombuffer(
        buffer, dtype=_FLOAT32_LE, count=n_channels * n_samples, offset=HEADER_SIZE
    ).reshape(n_channels, n_samples)
    return Frame(run_id=int(run_id), first_index=int(first), values=values)


# --- text messages: server to client ---------------------------------------------------------


@dataclass(frozen=True)
class RunInfo:
    """The run a hello or run_started names: its id (as in binary frames), name and status."""

    id: int
    name: str
    status: str

    def __post_init__(self) -> None:
        _uint(self.id, "run.id", UINT32_MAX)
        if not isinstance(self.name, str):
            raise ProtocolError(f"run.name must be a string, got {self.name!r}")
        if self.status not in RUN_STATUSES:
            raise ProtocolError(
                f"run.status must be one of {', '.join(RUN_STATUSES)}, got {self.status!r}"
            )

    def to_json(self) -> dict[str, Any]:
        return {"id": int(self.id), "name": self.name, "status": self.status}


def _json_value(value: object, where: str) -> Any:
    """``value`` as plain JSON data (dict, list, str, int, float, bool, None), copied.

    Refuses what JSON.parse in a browser cannot read back (NaN, ±inf) and what json.dumps
    cannot write (sets, arrays, objects); numpy scalars become Python numbers.
    """
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        number = float(value)
        if not math.isfinite(number):
            raise ProtocolError(f"{where} must be finite (JSON has no NaN or inf), got {number}")
        return number
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise ProtocolError(f"{where} has a key that is not a string: {key!r}")
            out[key] = _json_value(item, f"{where}.{key}")
        return out
    if isinstance(value, list | tuple):
        return [_json_value(item, f"{where}[{i}]") for i, item in enumerate(value)]
    raise ProtocolError(f"{where} is not JSON data: {type(value).__name__}")


def _names(values: Sequence[str], what: str) -> list[str]:
    if isinstance(values, str) or not isinstance(values, Sequence):
        raise ProtocolError(f"{what} must be a sequence of strings, got {values!r}")
    out = list(values)
    if not all(isinstance(v, str) and v for v in out):
        raise ProtocolError(f"{what} must be non-empty strings, got {out!r}")
    return out


def _stream_header(
    kind: str,
    run: RunInfo | None,
    channels: Sequence[str],
    units: Sequence[str],
    rate_hz: float | None,
) -> dict[str, Any]:
    if run is not None and not isinstance(run, RunInfo):
        raise ProtocolError(f"run must be a RunInfo or None, got {run!r}")
    names = _names(channels, "channels")
    unit_names = _names(units, "units")
    if not 1 <= len(names) <= MAX_CHANNELS:
        raise ProtocolError(f"channels must be 1 to {MAX_CHANNELS} names, got {len(names)}")
    if len(set(names)) != len(names):
        raise ProtocolError(f"channels must be distinct, got {names!r}")
    if len(unit_names) != len(names):
        raise ProtocolError(
            f"units must give one unit per channel: {len(names)} channels, {len(unit_names)} units"
        )
    rate: float | None = None
    if rate_hz is not None:
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, numbers.Real):
            raise ProtocolError(f"rate_hz must be a number or None, got {rate_hz!r}")
        rate = float(rate_hz)
        if not (math.isfinite(rate) and rate > 0):
            raise ProtocolError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
    elif run is not None:
        raise ProtocolError("rate_hz must be given when there is a run")
    return {
        "type": kind,
        "protocol": PROTOCOL,
        "run": None if run is None else run.to_json(),
        "channels": names,
        "units": unit_names,
        "rate_hz": rate,
    }


def hello(
    run: RunInfo | None,
    channels: Sequence[str],
    units: Sequence[str],
    rate_hz: float | None,
) -> dict[str, Any]:
    """The first message on every connection: the current (or last) run, or None."""
    return _stream_header("hello", run, channels, units, rate_hz)


def run_started(
    run: RunInfo,
    channels: Sequence[str],
    units: Sequence[str],
    rate_hz: float,
) -> dict[str, Any]:
    """Sent when a run starts; its channels replace those of the previous hello/run_started."""
    if not isinstance(run, RunInfo):
        raise ProtocolError(f"run_started needs a RunInfo, got {run!r}")
    return _stream_header("run_started", run, channels, units, rate_hz)


_EVENT_RESERVED = frozenset({"type", "run", "index", "kind"})


def event(run_id: int, index: int, kind: str, **fields: Any) -> dict[str, Any]:
    """Something that happened to run ``run_id`` at tick ``index``; ``fields`` are its details.

    A simulator event dict ({"kind", "index", "t", …}) passes straight through:
    ``event(run_id, **sim_event)``.
    """
    run = _uint(run_id, "run_id", UINT32_MAX)
    tick = _uint(index, "index", UINT64_MAX)
    if kind not in EVENT_KINDS:
        raise ProtocolError(f"kind must be one of {', '.join(EVENT_KINDS)}, got {kind!r}")
    clash = _EVENT_RESERVED.intersection(fields)
    if clash:
        raise ProtocolError(f"event fields may not be named {', '.join(sorted(clash))}")
    message: dict[str, Any] = {"type": "event", "run": run, "index": tick, "kind": kind}
    message.update(_json_value(fields, "event"))
    return message


def _record(value: object, keys: tuple[str, ...], where: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ProtocolError(f"{where} must be a mapping, got {value!r}")
    missing = [k for k in keys if k not in value]
    if missing:
        raise ProtocolError(f"{where} lacks {', '.join(missing)} (it needs {', '.join(keys)})")
    out: dict[str, Any] = _json_value(value, where)
    return out


def stats(loop: Mapping[str, Any], clients: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The loop's timing and each stream client's frame counts: GET /api/stats plus a type.

    loop needs rate_hz, ticks, lateness_p50_ms, lateness_p99_ms, lateness_max_ms, overruns
    (null, not NaN, for a figure that does not exist yet); each client id, frames_sent,
    frames_dropped. Extra keys pass through.
    """
    if isinstance(clients, str | bytes) or not isinstance(clients, Sequence):
        raise ProtocolError(f"clients must be a sequence of mappings, got {clients!r}")
    return {
        "type": "stats",
        "loop": _record(loop, STATS_LOOP_KEYS, "loop"),
        "clients": [_record(c, STATS_CLIENT_KEYS, f"clients[{i}]") for i, c in enumerate(clients)],
    }


def pong() -> dict[str, Any]:
    """The answer to a client's ping."""
    return {"type": "pong"}


def error(message: str) -> dict[str, Any]:
    """The answer to a client message that broke the protocol: what was wrong with it."""
    if not isinstance(message, str) or not message:
        raise ProtocolError(f"an error message must be a non-empty string, got {message!r}")
    return {"type": "error", "message": message}


def dumps(message: Mapping[str, Any]) -> str:
    """A server message as the text of one WebSocket frame (compact, strict JSON)."""
    try:
        return json.dumps(message, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ProtocolError(f"message is not strict JSON: {exc}") from None


# --- text messages: client to server ---------------------------------------------------------


def _no_constant(name: str) -> None:
    raise ProtocolError(f"client message is not strict JSON: {name} is not allowed")


def parse_client_message(text: str) -> dict[str, Any]:
    """The client's message in ``text``: only {"type": "ping"} is valid; else ProtocolError."""
    if not isinstance(text, str):
        raise ProtocolError(f"a client message must be text, got {type(text).__name__}")
    # A character is at least one UTF-8 byte: the length check comes before any encoding.
    if len(text) > MAX_CLIENT_MESSAGE_BYTES:
        raise ProtocolError(f"client message too long: more than {MAX_CLIENT_MESSAGE_BYTES} bytes")
    try:
        size = len(text.encode("utf-8"))
    except UnicodeEncodeError:
        raise ProtocolError("client message is not valid UTF-8 text") from None
    if size > MAX_CLIENT_MESSAGE_BYTES:
        raise ProtocolError(
            f"client message too long: {size} bytes, at most {MAX_CLIENT_MESSAGE_BYTES}"
        )
    try:
        message = json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise ProtocolError(f"client message is not JSON: {exc}") from None
    except RecursionError:
        raise ProtocolError("client message is not JSON: nested too deeply") from None
    if not isinstance(message, dict):
        raise ProtocolError(f"client message must be a JSON object, got {type(message).__name__}")
    kind = message.get("type")
    if kind not in CLIENT_MESSAGE_TYPES:
        raise ProtocolError(
            f"client message type must be one of {', '.join(CLIENT_MESSAGE_TYPES)}, got {kind!r}"
        )
    if len(message) != 1:
        extra = ", ".join(sorted(k for k in message if k != "type"))
        raise ProtocolError(f"a ping has no fields besides type, got {extra}")
    return {"type": kind}
