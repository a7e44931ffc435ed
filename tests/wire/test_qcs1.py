"""The live stream protocol qcs1 (docs/stream-protocol.md): byte layout, round trips, garbage,
JSON messages.

The expected bytes are built here with struct.pack, independently of wire.qcs1; the
doc is checked against the module (message types, channels, the worked example, and its
JavaScript decoder when node is at hand).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import re
import shutil
import struct
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wire import qcs1 as protocol
from wire.qcs1 import (
    EVENT_KINDS,
    HEADER_SIZE,
    MESSAGE_TYPES,
    ProtocolError,
    RunInfo,
    decode_frame,
    encode_frame,
    event,
    hello,
    parse_client_message,
    pong,
    run_started,
    stats,
)

DOC = Path(__file__).resolve().parents[2] / "docs" / "stream-protocol.md"
U32 = 2**32 - 1
U64 = 2**64 - 1
RUN = RunInfo(id=7, name="bump-lqr-actuator", status="running")
LOOP = {
    "rate_hz": 1000.0, "ticks": 1500, "lateness_p50_ms": 0.02, "lateness_p99_ms": 0.3,
    "lateness_max_ms": 1.2, "overruns": 0,
}  # fmt: skip
CLIENT = {"id": 1, "frames_sent": 75, "frames_dropped": 2}


def packed(run_id: int, first: int, columns: list[list[float]]) -> bytes:
    """A frame written from docs/stream-protocol.md alone: header fields, then each channel's
    samples."""
    n_channels, n_samples = len(columns), len(columns[0])
    values = [v for column in columns for v in column]
    return (
        b"QCS1"
        + struct.pack("<I", run_id)
        + struct.pack("<Q", first)
        + struct.pack("<I", n_samples)
        + struct.pack("<I", n_channels)
        + struct.pack(f"<{len(values)}f", *values)
    )


def header(run_id: int = 1, first: int = 0, n_samples: int = 1, n_channels: int = 1) -> bytes:
    return b"QCS1" + struct.pack("<IQII", run_id, first, n_samples, n_channels)


# --- binary layout -----------------------------------------------------------------------


def test_header_is_24_bytes_so_values_are_4_byte_aligned() -> None:
    assert HEADER_SIZE == 24 == protocol.HEADER.size == len(header())
    assert HEADER_SIZE % 4 == 0


def test_small_frame_has_the_exact_bytes_of_spec_8() -> None:
    rows = np.array([[1.0, -2.5, 0.125], [3.0, 4.0, -0.0]])  # 2 samples × 3 channels
    first = 2**40 + 5
    expected = packed(99, first, [[1.0, 3.0], [-2.5, 4.0], [0.125, -0.0]])
    assert encode_frame(99, first, rows) == expected
    assert len(expected) == 24 + 4 * 6
    assert encode_frame(99, first, rows.astype(np.float32)) == expected


def test_nan_is_encoded_as_a_float32_nan() -> None:
    data = encode_frame(1, 0, np.array([[math.nan]]))
    (value,) = struct.unpack_from("<f", data, HEADER_SIZE)
    assert math.isnan(value)
    assert math.isnan(float(decode_frame(data).values[0, 0]))


def test_out_of_float32_range_becomes_inf_without_a_warning() -> None:
    rows = np.array([[1e39, -1e39, 1e-50, math.inf]])
    frame = decode_frame(encode_frame(1, 0, rows))  # filterwarnings=error: a warning fails
    assert frame.values[:, 0].tolist() == [math.inf, -math.inf, 0.0, math.inf]


def test_any_memory_layout_and_byte_order_encodes_alike() -> None:
    base = np.random.default_rng(3).normal(size=(40, 30))
    reference = encode_frame(5, 9, np.ascontiguousarray(base[::2, 1::3]))
    assert encode_frame(5, 9, base[::2, 1::3]) == reference  # strided view
    assert encode_frame(5, 9, np.asfortranarray(base[::2, 1::3])) == reference
    assert encode_frame(5, 9, base[::2, 1::3].astype(">f8")) == reference  # big-endian


def test_the_worked_example_of_the_doc_is_real_output() -> None:
    rows = np.array([[1.0, -12.5, math.nan], [1.001, 3.25, math.nan]])
    data = encode_frame(7, 1000, rows)
    assert data[:24] == packed(7, 1000, [[0.0]] * 3)[:16] + struct.pack("<II", 2, 3)
    assert data.hex() in DOC.read_text(encoding="utf-8")


# --- round trips -------------------------------------------------------------------------


@st.composite
def frames(draw: st.DrawFn) -> tuple[int, int, np.ndarray]:
    n_samples = draw(st.integers(1, 300))
    n_channels = draw(st.integers(1, 40))
    dtype = draw(st.sampled_from([np.float64, np.float32]))
    rows = draw(
        hnp.arrays(
            dtype,
            (n_samples, n_channels),
            elements=st.floats(width=32) if dtype is np.float32 else st.floats(),
        )
    )
    run_id = draw(st.integers(0, U32))
    first = draw(st.integers(0, U64 - n_samples + 1))
    return run_id, first, rows


@given(frames())
def test_round_trip_keeps_ids_shape_and_float32_values(case: tuple[int, int, np.ndarray]) -> None:
    run_id, first, rows = case
    data = encode_frame(run_id, first, rows)
    assert len(data) == HEADER_SIZE + 4 * rows.size
    frame = decode_frame(data)
    assert (frame.run_id, frame.first_index) == (run_id, first)
    assert (frame.n_samples, frame.n_channels) == rows.shape
    assert frame.next_index == first + rows.shape[0]
    assert frame.values.dtype == np.float32
    with np.errstate(over="ignore"):
        as32 = rows.astype(np.float32)
    # Bytes, not ==: NaN payloads and the sign of zero must survive too.
    assert frame.rows().tobytes() == np.ascontiguousarray(frame.rows()).tobytes()
    assert np.ascontiguousarray(frame.rows()).tobytes() == as32.tobytes()
    np.testing.assert_array_equal(frame.values, as32.T)


def test_limits_are_inclusive() -> None:
    assert decode_frame(encode_frame(U32, U64, np.zeros((1, 1)))).first_index == U64
    assert decode_frame(encode_frame(0, 0, np.zeros((1, 1024)))).n_channels == 1024
    big = decode_frame(encode_frame(0, U64 - 999_999, np.zeros((1_000_000, 1), np.float32)))
    assert big.n_samples == 1_000_000
    numpy_ids = encode_frame(np.uint32(3), np.uint64(U64), np.zeros((1, 1)))  # type: ignore[arg-type]
    assert numpy_ids == encode_frame(3, U64, np.zeros((1, 1)))


def test_decoded_frame_is_frozen_and_read_only() -> None:
    frame = decode_frame(encode_frame(1, 2, np.ones((4, 3))))
    with pytest.raises(dataclasses.FrozenInstanceError):
        frame.run_id = 2  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        frame.values[0, 0] = 5.0
    assert frame.rows().shape == (4, 3)


def test_decode_copies_a_mutable_buffer() -> None:
    data = bytearray(encode_frame(1, 2, np.ones((2, 2))))
    from_bytearray = decode_frame(data)
    from_view = decode_frame(memoryview(data))
    data[HEADER_SIZE : HEADER_SIZE + 4] = struct.pack("<f", 9.0)
    assert from_bytearray.values[0, 0] == 1.0 == from_view.values[0, 0]


# --- encode_frame refuses what it cannot encode ------------------------------------------


@pytest.mark.parametrize(
    ("run_id", "first", "rows", "message"),
    [
        (-1, 0, np.zeros((1, 1)), "run_id must be >= 0 and <= 4294967295"),
        (U32 + 1, 0, np.zeros((1, 1)), "run_id"),
        (1.0, 0, np.zeros((1, 1)), "run_id must be an integer"),
        (True, 0, np.zeros((1, 1)), "run_id must be an integer"),
        ("1", 0, np.zeros((1, 1)), "run_id must be an integer"),
        (1, -1, np.zeros((1, 1)), "first_index must be >= 0"),
        (1, U64 + 1, np.zeros((1, 1)), "first_index"),
        (1, 0.5, np.zeros((1, 1)), "first_index must be an integer"),
        (1, U64, np.zeros((2, 1)), "last sample's index"),
        (1, 0, [[1.0]], "numpy array"),
        (1, 0, np.zeros(3), "2-D"),
        (1, 0, np.zeros((1, 1, 1)), "2-D"),
        (1, 0, np.zeros((1, 1), dtype=np.int64), "floating dtype"),
        (1, 0, np.zeros((1, 1), dtype=complex), "floating dtype"),
        (1, 0, np.zeros((1, 1), dtype=object), "floating dtype"),
        (1, 0, np.zeros((0, 3)), "1 to 1000000 samples, got 0"),
        (1, 0, np.zeros((1_000_001, 1), np.float32), "1 to 1000000 samples"),
        (1, 0, np.zeros((3, 0)), "1 to 1024 channels, got 0"),
        (1, 0, np.zeros((1, 1025)), "1 to 1024 channels, got 1025"),
    ],
)
def test_encode_refuses_bad_input(run_id: Any, first: Any, rows: Any, message: str) -> None:
    with pytest.raises(ProtocolError, match=re.escape(message)):
        encode_frame(run_id, first, rows)


# --- decode_frame refuses everything but one whole frame ---------------------------------


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"", "too short: 0 bytes"),
        (header()[:23], "too short: 23 bytes"),
        (b"QCS2" + header()[4:] + b"\0" * 4, "wrong magic"),
        (b"qcs1" + header()[4:] + b"\0" * 4, "wrong magic"),
        (header(n_channels=0), "n_channels must be 1 to 1024, got 0"),
        (header(n_channels=1025) + b"\0" * 4100, "n_channels must be 1 to 1024, got 1025"),
        (header(n_samples=0), "n_samples must be 1 to 1000000, got 0"),
        (header(n_samples=1_000_001), "n_samples must be 1 to 1000000, got 1000001"),
        (header(n_samples=U32, n_channels=1024), "n_samples"),
        (header(first=U64, n_samples=2) + b"\0" * 8, "index out of range"),
        (header(n_samples=2, n_channels=3), "does not match its header"),
        (header() + b"\0" * 5, "frame length 29 bytes does not match"),
        (header(n_samples=2) + b"\0" * 7, "frame length 31 bytes does not match"),
    ],
)
def test_decode_refuses_bad_frames(data: bytes, message: str) -> None:
    with pytest.raises(ProtocolError, match=re.escape(message)):
        decode_frame(data)


def test_every_truncation_of_a_frame_is_refused() -> None:
    data = encode_frame(3, 17, np.arange(12.0).reshape(4, 3))
    for end in range(len(data)):
        with pytest.raises(ProtocolError):
            decode_frame(data[:end])


@pytest.mark.parametrize("data", ["QCS1", None, 42, [1, 2]])
def test_decode_refuses_what_is_not_bytes(data: Any) -> None:
    with pytest.raises(ProtocolError, match="must be bytes"):
        decode_frame(data)


def _decode_or_protocol_error(data: bytes) -> None:
    try:
        frame = decode_frame(data)
    except ProtocolError:
        return
    assert len(data) == HEADER_SIZE + 4 * frame.n_channels * frame.n_samples


@given(st.binary(max_size=512))
def test_random_bytes_raise_only_protocol_error(data: bytes) -> None:
    _decode_or_protocol_error(data)


@given(st.binary(max_size=512))
def test_random_bytes_after_the_magic_raise_only_protocol_error(data: bytes) -> None:
    _decode_or_protocol_error(b"QCS1" + data)


@given(
    st.integers(0, U32), st.integers(0, U64), st.integers(0, U32), st.integers(0, U32),
    st.binary(max_size=128),
)  # fmt: skip
def test_random_headers_raise_only_protocol_error(
    run_id: int, first: int, n_samples: int, n_channels: int, body: bytes
) -> None:
    _decode_or_protocol_error(header(run_id, first, n_samples, n_channels) + body)


# --- JSON messages: server to client -----------------------------------------------------


def _strict_json(message: dict[str, Any]) -> dict[str, Any]:
    """What a browser's JSON.parse gets: the message must survive strict JSON unchanged."""
    text = protocol.dumps(message)
    assert json.loads(text) == message
    assert message["type"] in MESSAGE_TYPES
    back: dict[str, Any] = json.loads(text)
    return back


def test_hello_and_run_started_carry_run_channels_units_rate() -> None:
    for build, kind in ((hello, "hello"), (run_started, "run_started")):
        message = _strict_json(build(RUN, ("t", "zs"), ["s", "m"], 1000))
        assert message == {
            "type": kind, "protocol": "qcs1",
            "run": {"id": 7, "name": "bump-lqr-actuator", "status": "running"},
            "channels": ["t", "zs"], "units": ["s", "m"], "rate_hz": 1000.0,
        }  # fmt: skip


def test_hello_without_a_run() -> None:
    message = _strict_json(hello(None, ["t"], ["s"], None))
    assert message["run"] is None and message["rate_hz"] is None
    assert list(message) == ["type", "protocol", "run", "channels", "units", "rate_hz"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((RUN, ["t", "zs"], ["s"], 1000.0), "one unit per channel"),
        ((RUN, ["t", "t"], ["s", "s"], 1000.0), "distinct"),
        ((RUN, "tz", ["s", "m"], 1000.0), "sequence of strings"),
        ((RUN, ["t", ""], ["s", "m"], 1000.0), "non-empty strings"),
        ((RUN, ["t", 3], ["s", "m"], 1000.0), "non-empty strings"),
        ((RUN, [], [], 1000.0), "1 to 1024 names"),
        ((RUN, [f"c{i}" for i in range(1025)], ["1"] * 1025, 1000.0), "1 to 1024 names"),
        ((RUN, ["t"], ["s"], None), "rate_hz must be given"),
        ((RUN, ["t"], ["s"], 0.0), "rate_hz must be finite and > 0"),
        ((RUN, ["t"], ["s"], math.nan), "rate_hz must be finite"),
        ((RUN, ["t"], ["s"], math.inf), "rate_hz must be finite"),
        ((RUN, ["t"], ["s"], True), "rate_hz must be a number"),
        ((RUN, ["t"], ["s"], "1000"), "rate_hz must be a number"),
        (({"id": 7}, ["t"], ["s"], 1000.0), "RunInfo"),
    ],
)
def test_hello_refuses_bad_fields(args: tuple[Any, ...], message: str) -> None:
    with pytest.raises(ProtocolError, match=re.escape(message)):
        hello(*args)


def test_run_started_needs_a_run() -> None:
    with pytest.raises(ProtocolError, match="RunInfo"):
        run_started(None, ["t"], ["s"], 1000.0)  # type: ignore[arg-type]


def test_run_info() -> None:
    assert RUN.to_json() == {"id": 7, "name": "bump-lqr-actuator", "status": "running"}
    for status in ("queued", "running", "finished", "stopped", "estopped", "tripped",
                   "failed", "interrupted"):  # fmt: skip
        assert RunInfo(1, "x", status).status == status
    with pytest.raises(ProtocolError, match=re.escape("run.status must be one of")):
        RunInfo(1, "x", "done")
    with pytest.raises(ProtocolError, match=re.escape("run.id must be >= 0")):
        RunInfo(-1, "x", "running")
    with pytest.raises(ProtocolError, match=re.escape("run.id")):
        RunInfo(U32 + 1, "x", "running")
    with pytest.raises(ProtocolError, match=re.escape("run.name must be a string")):
        RunInfo(1, None, "running")  # type: ignore[arg-type]


@pytest.mark.parametrize("kind", EVENT_KINDS)
def test_event_of_every_kind(kind: str) -> None:
    message = _strict_json(event(7, 1500, kind, t=1.5))
    assert message == {"type": "event", "run": 7, "index": 1500, "kind": kind, "t": 1.5}


def test_event_passes_a_simulator_event_through() -> None:
    sim_event: dict[str, Any] = {
        "kind": "gain_change",
        "index": 250,
        "t": np.float64(0.25),
        "loop": "force_pid",
        "gains": {"kp": 0.4, "ki": np.float32(40.0), "kd": 0},
    }
    message = _strict_json(event(np.int64(3), **sim_event))  # type: ignore[arg-type]
    assert message == {
        "type": "event",
        "run": 3,
        "index": 250,
        "kind": "gain_change",
        "t": 0.25,
        "loop": "force_pid",
        "gains": {"kp": 0.4, "ki": 40.0, "kd": 0},
    }
    assert type(message["gains"]["ki"]) is float


@pytest.mark.parametrize(
    ("args", "fields", "message"),
    [
        ((7, 1, "tripped"), {}, "kind must be one of gain_change, stopped"),
        ((7, 1, "run_started"), {}, "kind must be one of"),
        ((7, -1, "estop"), {}, "index must be >= 0"),
        ((U32 + 1, 1, "estop"), {}, "run_id"),
        ((7, 1, "estop"), {"type": "x"}, "may not be named type"),
        ((7, 1, "estop"), {"run": 3}, "may not be named run"),
        ((7, 1, "trip"), {"value": math.nan}, "event.value must be finite"),
        ((7, 1, "trip"), {"gains": {"kp": math.inf}}, "event.gains.kp must be finite"),
        ((7, 1, "trip"), {"when": object()}, "event.when is not JSON data"),
        ((7, 1, "trip"), {"k": {1: 2}}, "not a string"),
        ((7, 1, "trip"), {"k": np.zeros(2)}, "not JSON data"),
    ],
)
def test_event_refuses_bad_fields(
    args: tuple[Any, ...], fields: dict[str, Any], message: str
) -> None:
    with pytest.raises(ProtocolError, match=re.escape(message)):
        event(*args, **fields)


def test_stats_has_the_shape_of_api_stats() -> None:
    loop = {**LOOP, "ticks": np.int64(1500), "lateness_max_ms": None}
    message = _strict_json(stats(loop, [CLIENT, {**CLIENT, "id": 2, "queue": 3}]))
    assert list(message) == ["type", "loop", "clients"]
    assert set(message["loop"]) == set(protocol.STATS_LOOP_KEYS)
    assert message["loop"]["ticks"] == 1500 and message["loop"]["lateness_max_ms"] is None
    assert message["clients"] == [CLIENT, {**CLIENT, "id": 2, "queue": 3}]
    assert _strict_json(stats(LOOP, []))["clients"] == []


@pytest.mark.parametrize(
    ("loop", "clients", "message"),
    [
        ({k: v for k, v in LOOP.items() if k != "overruns"}, [], "loop lacks overruns"),
        ({**LOOP, "lateness_p99_ms": math.nan}, [], "loop.lateness_p99_ms must be finite"),
        (LOOP, [{"id": 1, "frames_sent": 3}], "clients[0] lacks frames_dropped"),
        (LOOP, [CLIENT, 5], "clients[1] must be a mapping"),
        (LOOP, "clients", "sequence of mappings"),
        ([1, 2], [], "loop must be a mapping"),
    ],
)
def test_stats_refuses_bad_fields(loop: Any, clients: Any, message: str) -> None:
    with pytest.raises(ProtocolError, match=re.escape(message)):
        stats(loop, clients)


def test_pong() -> None:
    assert _strict_json(pong()) == {"type": "pong"}


def test_error_says_what_was_wrong() -> None:
    with pytest.raises(ProtocolError) as refused:
        parse_client_message('{"type": "hello"}')
    reason = str(refused.value)
    assert _strict_json(protocol.error(reason)) == {"type": "error", "message": reason}
    for bad in ("", None, 3):
        with pytest.raises(ProtocolError, match="non-empty string"):
            protocol.error(bad)  # type: ignore[arg-type]


def test_builders_copy_their_arguments() -> None:
    gains = {"kp": 1.0}
    message = event(1, 2, "gain_change", gains=gains)
    gains["kp"] = 2.0
    assert message["gains"] == {"kp": 1.0}


def test_dumps_is_compact_strict_json() -> None:
    assert protocol.dumps(pong()) == '{"type":"pong"}'
    assert protocol.dumps(hello(None, ["acc_s"], ["m/s²"], None)).count("m/s²") == 1
    with pytest.raises(ProtocolError, match="strict JSON"):
        protocol.dumps({"type": "stats", "x": math.nan})


def test_message_types_are_the_builders() -> None:
    built = {
        hello(None, ["t"], ["s"], None)["type"], run_started(RUN, ["t"], ["s"], 1.0)["type"],
        event(1, 0, "finished")["type"], stats(LOOP, [])["type"], pong()["type"],
        protocol.error("why")["type"],
    }  # fmt: skip
    assert built == set(MESSAGE_TYPES)
    assert len(MESSAGE_TYPES) == len(set(MESSAGE_TYPES))


# --- JSON messages: client to server -----------------------------------------------------


@pytest.mark.parametrize(
    "text", ['{"type": "ping"}', ' {"type":"ping"}\n', '{"type":"pi\\u006eg"}']
)
def test_ping_is_accepted(text: str) -> None:
    assert parse_client_message(text) == {"type": "ping"}


def test_a_ping_of_exactly_4096_bytes_is_accepted() -> None:
    ping = '{"type":"ping"}'
    assert parse_client_message(ping + " " * (4096 - len(ping))) == {"type": "ping"}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "not JSON"),
        ("{", "not JSON"),
        ("{'type': 'ping'}", "not JSON"),
        ('{"type": "ping"} x', "not JSON"),
        ('{"type": NaN}', "NaN is not allowed"),
        ('{"type": -Infinity}', "-Infinity is not allowed"),
        ("[" * 2000 + "]" * 2000, "nested too deeply"),
        ('["ping"]', "must be a JSON object, got list"),
        ('"ping"', "must be a JSON object, got str"),
        ("null", "must be a JSON object, got NoneType"),
        ("{}", "type must be one of ping, got None"),
        ('{"type": "pong"}', "got 'pong'"),
        ('{"type": "hello"}', "got 'hello'"),
        ('{"type": ["ping"]}', "got ['ping']"),
        ('{"type": "ping", "id": 1}', "no fields besides type, got id"),
        ('{"type":"ping"}' + " " * 4082, "too long"),
        ('{"type":"ping"}' + " " * 100_000, "too long"),
        ('{"type":"ping","x":"' + "é" * 2100 + '"}', "too long: 4222 bytes"),
        ('{"type": "ping\ud800"}', "not valid UTF-8"),
    ],
)
def test_other_client_messages_are_refused(text: str, message: str) -> None:
    with pytest.raises(ProtocolError, match=re.escape(message)):
        parse_client_message(text)


@pytest.mark.parametrize("data", [b'{"type": "ping"}', None, {"type": "ping"}])
def test_client_message_must_be_text(data: Any) -> None:
    with pytest.raises(ProtocolError, match="must be text"):
        parse_client_message(data)


@given(st.text(max_size=300))
def test_random_text_raises_only_protocol_error(text: str) -> None:
    with contextlib.suppress(ProtocolError):
        assert parse_client_message(text) == {"type": "ping"}


@given(
    st.recursive(
        st.none() | st.booleans() | st.floats() | st.text(max_size=8),
        lambda inner: (
            st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
        ),
    )
)
def test_random_json_raises_only_protocol_error(value: Any) -> None:
    text = json.dumps({"type": value} if isinstance(value, str) else value)
    with contextlib.suppress(ProtocolError):
        assert parse_client_message(text) == {"type": "ping"}


# --- the doc tells the same story ---------------------------------------------------------


def test_doc_shows_every_message_type_and_event_kind() -> None:
    doc = DOC.read_text(encoding="utf-8")
    for kind in (*MESSAGE_TYPES, *protocol.CLIENT_MESSAGE_TYPES):
        assert f'"type": "{kind}"' in doc, f"docs/stream-protocol.md lacks a {kind} example"
    for kind in EVENT_KINDS:
        assert f"`{kind}`" in doc, f"docs/stream-protocol.md does not explain event {kind}"
    for number in (HEADER_SIZE, protocol.MAX_CHANNELS, protocol.MAX_CLIENT_MESSAGE_BYTES):
        assert str(number) in doc
    assert "1 000 000" in doc or "1,000,000" in doc or "1000000" in doc


def test_doc_lists_every_channel_with_its_unit_in_order() -> None:
    from sim.simulator import COLUMNS, UNITS

    doc = DOC.read_text(encoding="utf-8")
    rows = re.findall(r"^\| (\d+) \| `(\w+)` \| (\S+) \|", doc, flags=re.MULTILINE)
    assert [(int(i), name, unit) for i, name, unit in rows] == [
        (i, name, UNITS[name]) for i, name in enumerate(COLUMNS)
    ]


def _doc_javascript(doc: str) -> str:
    blocks = re.findall(r"```js\n(.*?)```", doc, flags=re.DOTALL)
    decoder = [b for b in blocks if "function decodeFrame" in b]
    assert len(decoder) == 1, "the doc needs one ```js block defining decodeFrame"
    return str(decoder[0]).replace("export function", "function")


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_doc_javascript_decoder_reads_real_frames(tmp_path: Path) -> None:
    rows = np.array([[1.0, -12.5, math.nan], [1.001, 3.25, 1e39]])
    good = encode_frame(U32, 2**40 + 1000, rows)
    cases = {"good": good.hex(), "short": good[:23].hex(), "magic": ("00" + good.hex()[2:]),
             "length": (good + b"\0").hex()}  # fmt: skip
    script = (
        _doc_javascript(DOC.read_text(encoding="utf-8"))
        + f"""
const cases = {json.dumps(cases)};
const out = {{}};
for (const [name, hex] of Object.entries(cases)) {{
  const bytes = new Uint8Array(hex.match(/../g).map((h) => parseInt(h, 16)));
  try {{
    const f = decodeFrame(bytes.buffer);
    out[name] = {{runId: f.runId, firstIndex: f.firstIndex, nSamples: f.nSamples,
                 nChannels: f.nChannels, channels: f.channels.map((c) => Array.from(c, String))}};
  }} catch (e) {{ out[name] = "error: " + e.message; }}
}}
console.log(JSON.stringify(out));
"""
    )
    path = tmp_path / "decode.js"
    path.write_text(script, encoding="utf-8")
    result = subprocess.run(["node", str(path)], capture_output=True, text=True, timeout=60,
                            check=True)  # fmt: skip
    out = json.loads(result.stdout)
    good_out = out["good"]
    channels = good_out.pop("channels")
    assert good_out == {"runId": U32, "firstIndex": 2**40 + 1000, "nSamples": 2, "nChannels": 3}
    with np.errstate(over="ignore"):
        expected = rows.T.astype(np.float32)
    decoded = np.array([[float(v) for v in c] for c in channels], dtype=np.float32)
    assert decoded.tobytes() == expected.tobytes()
    for name in ("short", "magic", "length"):
        assert out[name].startswith("error: qcs1:"), out[name]
