"""The rig I/O protocol qcr2: byte layout, tags, round trips, garbage, sequence numbers, the doc.

Expected bytes are built here with struct.pack and hmac from docs/rig-protocol.md's tables,
independently of wire.qcr2's Struct objects. ``python tests/wire/test_qcr2.py``
prints the doc's worked examples (the doc test checks they are there).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import hmac
import math
import re
import struct
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from wire import qcr2 as rp
from wire import rigsession
from wire.qcr2 import (
    Command,
    Hello,
    HelloRequest,
    RigProtocolError,
    Sample,
    Truth,
    UnauthenticatedError,
    UnknownSessionError,
    decode,
    encode,
    seq_newer,
)

DOC = Path(__file__).resolve().parents[2] / "docs" / "rig-protocol.md"
U32 = 2**32 - 1
U64 = 2**64 - 1


# The doc's worked examples: key 00 01 … 1f, server nonce 40 … 4f, agent nonce 60 … 6f.
KEY = bytes(range(32))
SERVER_NONCE = bytes(range(0x40, 0x50))
AGENT_NONCE = bytes(range(0x60, 0x70))
SESSION_KEY = hmac.new(KEY, b"qcr2 session" + SERVER_NONCE + AGENT_NONCE, hashlib.sha256).digest()
REQUEST_KEY = hmac.new(KEY, b"qcr2 hello request", hashlib.sha256).digest()
SESSION = int.from_bytes(hmac.new(SESSION_KEY, b"qcr2 session id", hashlib.sha256).digest()[:8],
                         "little")


def head(kind: int, flags: int, seq: int, stamp: int, session: int = SESSION) -> bytes:
    return (
        b"QCR2"
        + struct.pack("<B", 2)
        + struct.pack("<B", kind)
        + struct.pack("<HIQQ", flags, seq, stamp, session)
    )


def tagged(data: bytes, key: bytes = SESSION_KEY) -> bytes:
    return data + hmac.new(key, data, hashlib.sha256).digest()[:16]


REQUEST = HelloRequest(seq=1, timestamp_ns=999_000_000, nonce=SERVER_NONCE)
COMMAND = Command(seq=42, timestamp_ns=1_000_000_000, session=SESSION, duty=-0.5, enable=True,
                  estop=False, watchdog_ms=50)
SAMPLE = Sample(
    seq=7,
    timestamp_ns=1_000_250_000,
    session=SESSION,
    command_seq=42,
    counts=(1234, -20, 32767),
    driver_enabled=True,
)
SAMPLE_TRUTH = dataclasses.replace(
    SAMPLE, truth=Truth(zsusp=0.001, vs=-0.02, zt=0.0005, vu=0.1, i_coil=1.5)
)
HELLO = Hello(
    seq=0,
    timestamp_ns=5,
    session=SESSION,
    nonce=AGENT_NONCE,
    agent="virtual",
    channels=("f_meas", "zsusp", "acc_s"),
    adc_bits=16,
    adc_range_V=10.0,
)


CALIBRATION_FIELDS = (
    "adc_bits",
    "adc_range_V",
    "load_cell_capacity_N",
    "load_cell_sensitivity_mV_per_V",
    "load_cell_excitation_V",
    "amplifier_gain_resistor_ohm",
    "transducer_range_m",
    "transducer_excitation_V",
    "accelerometer_sensitivity_V_per_m_per_s2",
)
"""The sim.params.Sensors fields the doc names as the calibration of ADC counts."""


# --- byte layout -------------------------------------------------------------------------


def test_header_is_28_bytes_and_the_keys_are_the_documented_hmacs() -> None:
    assert rp.HEADER_SIZE == rp.HEADER.size == len(head(1, 0, 0, 0)) == 28
    assert rp.TAG_SIZE == rp.NONCE_SIZE == 16
    assert rigsession.session_key(KEY, SERVER_NONCE, AGENT_NONCE) == SESSION_KEY
    assert rigsession.request_key(KEY) == REQUEST_KEY
    assert rigsession.session_id(SESSION_KEY) == SESSION != 0


def test_command_has_the_documented_bytes() -> None:
    expected = tagged(head(1, 0b01, 42, 1_000_000_000) + struct.pack("<h", -16384)
                      + struct.pack("<H", 50) + struct.pack("<f", 0.0))
    assert encode(COMMAND, SESSION_KEY) == expected
    assert len(expected) == 52
    full = Command(seq=U32, timestamp_ns=U64, session=U64, duty=1.0, enable=False, estop=True,
                   watchdog_ms=1000)
    assert encode(full, KEY) == tagged(head(1, 0b10, U32, U64, U64)
                                       + struct.pack("<hHf", 32767, 1000, 0.0), KEY)
    road = dataclasses.replace(COMMAND, road_m=0.02)
    assert encode(road, SESSION_KEY) == tagged(head(1, 0b101, 42, 1_000_000_000)
                                               + struct.pack("<hHf", -16384, 50, 0.02))
    assert road.road_m == struct.unpack("<f", struct.pack("<f", 0.02))[0]
    reverse = dataclasses.replace(full, duty=-1.0)
    assert encode(reverse, KEY)[28:30] == struct.pack("<h", -32767)


def test_sample_has_the_documented_bytes() -> None:
    body = struct.pack("<I", 42) + bytes([3, 0, 0, 0]) + struct.pack("<3i", 1234, -20, 32767)
    assert encode(SAMPLE, SESSION_KEY) == tagged(head(2, 0b1000, 7, 1_000_250_000) + body)
    truth = struct.pack("<5d", 0.001, -0.02, 0.0005, 0.1, 1.5)
    assert encode(SAMPLE_TRUTH, SESSION_KEY) == tagged(head(2, 0b10_1000, 7, 1_000_250_000)
                                                       + body + truth)
    every = dataclasses.replace(
        SAMPLE, watchdog_tripped=True, limit_tripped=True, estopped=True, stale=True
    )
    assert encode(every, SESSION_KEY)[6:8] == struct.pack("<H", 0b1_1111)


def test_hello_and_hello_request_have_the_documented_bytes() -> None:
    body = bytes([1, 16, 3, 0]) + struct.pack("<d", 10.0)
    names = b"\x06f_meas" + b"\x05zsusp" + b"\x05acc_s"
    assert encode(HELLO, SESSION_KEY) == tagged(head(3, 0, 0, 5) + body + AGENT_NONCE + names)
    sysfs = dataclasses.replace(HELLO, agent="sysfs")
    assert encode(sysfs, SESSION_KEY)[28] == 2
    request = tagged(head(4, 0, 1, 999_000_000, 0) + SERVER_NONCE, REQUEST_KEY)
    assert encode(REQUEST, REQUEST_KEY) == request and len(request) == 60


def test_duty_rounds_to_the_nearest_count() -> None:
    assert dataclasses.replace(COMMAND, duty=1 / 32767 * 0.49).duty_counts == 0
    assert dataclasses.replace(COMMAND, duty=1 / 32767 * 0.51).duty_counts == 1
    assert dataclasses.replace(COMMAND, duty=-0.25).duty_counts == -8192


COMMAND_ROAD = dataclasses.replace(COMMAND, road_m=0.01)
EXAMPLES: dict[str, tuple[rp.Message, bytes]] = {
    "hello request": (REQUEST, REQUEST_KEY),
    "hello": (HELLO, SESSION_KEY),
    "command": (COMMAND, SESSION_KEY),
    "command with road": (COMMAND_ROAD, SESSION_KEY),
    "sample": (SAMPLE, SESSION_KEY),
    "sample with truth": (SAMPLE_TRUTH, SESSION_KEY),
}


def example_lines(data: bytes) -> str:
    """A datagram as the doc shows it: 16 hex bytes a line."""
    return "\n".join(data[i : i + 16].hex(" ") for i in range(0, len(data), 16))


@pytest.mark.parametrize("name", list(EXAMPLES))
def test_the_worked_examples_of_the_doc_are_real_output(name: str) -> None:
    text = DOC.read_text(encoding="utf-8")
    message, key = EXAMPLES[name]
    assert f"```\n{example_lines(encode(message, key))}\n```" in text
    assert encode(decode(encode(message, key), key), key) == encode(message, key)
    assert f"session id 0x{SESSION:016x}" in text
    assert f"session key {SESSION_KEY.hex()}" in text


def test_doc_names_every_flag_and_the_calibration_fields() -> None:
    text = DOC.read_text(encoding="utf-8")
    for name in (
        "CMD_ENABLE",
        "CMD_ESTOP",
        "CMD_ROAD",
        "ST_WATCHDOG_TRIPPED",
        "ST_LIMIT_TRIPPED",
        "ST_ESTOPPED",
        "ST_DRIVER_ENABLED",
        "ST_STALE",
        "ST_TRUTH",
    ):
        assert f"`{name}`" in text
        value = getattr(rp, name)
        assert f"0x{value:04x}" in text
    for field in CALIBRATION_FIELDS:
        assert f"`{field}`" in text
    assert "simulation truth, never present on hardware" in text


def test_doc_fields_are_real_sensors_fields() -> None:
    from sim.params import Sensors

    names = {f.name for f in dataclasses.fields(Sensors)}
    for field in CALIBRATION_FIELDS:
        assert field in names


# --- round trips -------------------------------------------------------------------------

seqs = st.integers(0, U32)
stamps = st.integers(0, U64)
sessions = st.integers(1, U64)
nonces = st.binary(min_size=16, max_size=16)
finite = st.floats(allow_nan=False, allow_infinity=False)

commands = st.builds(
    Command,
    seq=seqs,
    timestamp_ns=stamps,
    session=sessions,
    duty=st.floats(-1.0, 1.0),
    enable=st.booleans(),
    estop=st.booleans(),
    watchdog_ms=st.integers(1, 1000),
    road_m=st.none() | st.floats(-1.0, 1.0),
)
truths = st.builds(Truth, zsusp=finite, vs=finite, zt=finite, vu=finite, i_coil=finite)
samples = st.builds(
    Sample,
    seq=seqs,
    timestamp_ns=stamps,
    session=sessions,
    command_seq=seqs,
    counts=st.lists(st.integers(-(2**31), 2**31 - 1), min_size=1, max_size=64).map(tuple),
    watchdog_tripped=st.booleans(),
    limit_tripped=st.booleans(),
    estopped=st.booleans(),
    driver_enabled=st.booleans(),
    stale=st.booleans(),
    truth=st.none() | truths,
)
names = st.from_regex(r"[A-Za-z0-9_.\-]{1,32}", fullmatch=True)
hellos = st.builds(
    Hello,
    seq=seqs,
    timestamp_ns=stamps,
    session=sessions,
    nonce=nonces,
    agent=st.sampled_from(["virtual", "sysfs"]),
    channels=st.lists(names, min_size=1, max_size=64, unique=True).map(tuple),
    adc_bits=st.integers(1, 32),
    adc_range_V=st.floats(0.0, 100.0, exclude_min=True),
)


requests = st.builds(HelloRequest, seq=seqs, timestamp_ns=stamps, nonce=nonces)
keys = st.binary(min_size=32, max_size=32)


@given(commands, keys)
def test_command_round_trip(message: Command, key: bytes) -> None:
    data = encode(message, key)
    back = decode(data, key)
    assert isinstance(back, Command)
    assert back.duty_counts == message.duty_counts
    assert abs(back.duty - message.duty) <= 0.5 / 32767 + 1e-12
    assert dataclasses.replace(back, duty=message.duty) == message
    assert encode(back, key) == data


@given(samples, keys)
def test_sample_round_trip(message: Sample, key: bytes) -> None:
    data = encode(message, key)
    assert decode(data, key) == message
    assert decode(bytearray(data), key) == message
    assert decode(memoryview(data), lambda m: key) == message


@given(hellos | requests, keys)
def test_hello_and_request_round_trip(message: Hello | HelloRequest, key: bytes) -> None:
    assert decode(encode(message, key), key) == message


def test_zero_duty_keeps_no_sign() -> None:
    back = decode(encode(dataclasses.replace(COMMAND, duty=-0.0), KEY), KEY)
    assert isinstance(back, Command)
    assert back.duty == 0.0 and encode(back, KEY)[28:30] == b"\x00\x00"


# --- tags --------------------------------------------------------------------------------

ALL = [encode(m, k) for m, k in EXAMPLES.values()]


@given(st.sampled_from(ALL), st.data())
def test_a_flipped_bit_anywhere_is_refused(data: bytes, draw: st.DataObject) -> None:
    """Header, body or tag: the datagram is garbage or unauthenticated, never accepted."""
    bit = draw.draw(st.integers(0, 8 * len(data) - 1))
    flipped = bytearray(data)
    flipped[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(RigProtocolError):
        decode(bytes(flipped), lambda m: REQUEST_KEY if isinstance(m, HelloRequest)
               else SESSION_KEY)


def test_another_key_or_an_unknown_session_is_refused_by_name() -> None:
    data = encode(COMMAND, SESSION_KEY)
    with pytest.raises(UnauthenticatedError, match="the tag does not match"):
        decode(data, bytes(32))
    with pytest.raises(UnauthenticatedError):
        decode(data, SESSION_KEY[:-1] + bytes([SESSION_KEY[-1] ^ 1]))
    with pytest.raises(UnknownSessionError, match=f"session 0x{SESSION:016x} is not open"):
        decode(data, lambda m: None)
    # the same bytes under a qcr1 header are refused before any key is looked at
    with pytest.raises(RigProtocolError, match=r"qcr1, protocol version 1"):
        decode(b"QCR1" + data[4:], SESSION_KEY)


# --- garbage -----------------------------------------------------------------------------


def expect_error(data: bytes) -> None:
    """Garbage raises RigProtocolError only (the tag is checked last, so a well-formed body
    with any tag gets as far as the tag); what does decode has exactly one wire form."""
    with contextlib.suppress(RigProtocolError):
        assert encode(decode(data, KEY), KEY) == data


def untagged(data: bytes) -> bytes:
    """``data`` with the tag it needs under KEY, so the structure alone decides."""
    return tagged(data, KEY)


@given(st.binary(max_size=400))
def test_random_bytes_raise_only_rig_protocol_error(data: bytes) -> None:
    expect_error(data)
    expect_error(b"QCR2\x02" + data)
    for kind in (1, 2, 3, 4):
        expect_error(b"QCR2\x02" + bytes([kind]) + data)
        expect_error(untagged(b"QCR2\x02" + bytes([kind]) + data))


@given(st.sampled_from(ALL), st.data())
def test_truncations_and_longer_datagrams(data: bytes, draw: st.DataObject) -> None:
    cut = draw.draw(st.integers(0, len(data) - 1))
    with pytest.raises(RigProtocolError):
        decode(data[:cut], SESSION_KEY)
    with pytest.raises(RigProtocolError, match="must be"):
        decode(untagged(data[:-16] + b"\x00"), KEY)


T = untagged
N = bytes(range(16))


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"", "too short: 0 bytes"),
        (b"QCR3" + encode(COMMAND, KEY)[4:], "wrong magic"),
        (encode(COMMAND, KEY)[:4] + b"\x03" + encode(COMMAND, KEY)[5:],
         "unsupported protocol version 3"),
        (T(head(9, 0, 0, 0)), "unknown message type 9"),
        (T(head(1, 0b1000, 0, 0) + struct.pack("<hHf", 0, 50, 0)), "unknown flag bits 0x0008"),
        (T(head(1, 0, 0, 0) + struct.pack("<hHf", -32768, 50, 0)), "duty counts must be >= -32767"),
        (T(head(1, 0, 0, 0) + struct.pack("<hHf", 0, 0, 0)),
         "watchdog_ms must be >= 1 and <= 1000"),
        (T(head(1, 0, 0, 0) + struct.pack("<hHf", 0, 1001, 0)), "watchdog_ms"),
        (T(head(1, 0, 0, 0) + struct.pack("<hH", 0, 50)), "a command must be 52 bytes, got 48"),
        (T(head(1, 0, 0, 0) + struct.pack("<hHf", 0, 50, 0.5)),
         "without CMD_ROAD must have road_m"),
        (T(head(1, 0b100, 0, 0) + struct.pack("<hHf", 0, 50, math.nan)), "road_m must be finite"),
        (T(head(1, 0b100, 0, 0) + struct.pack("<hHf", 0, 50, 1.5)), "road_m must be >= -1"),
        (T(head(1, 0, 0, 0, 0) + struct.pack("<hHf", 0, 50, 0)), "session must be >= 1"),
        (T(head(2, 1 << 6, 0, 0) + struct.pack("<IB3xi", 0, 1, 0)), "unknown flag bits 0x0040"),
        (T(head(2, 0, 0, 0) + struct.pack("<IB3x", 0, 0)), "n_channels must be 1 to 64, got 0"),
        (T(head(2, 0, 0, 0) + struct.pack("<IB3x", 0, 65) + bytes(260)), "n_channels"),
        (T(head(2, 0, 0, 0) + struct.pack("<IBBxxi", 0, 1, 1, 0)), "reserved bytes 33-35"),
        (T(head(2, 0, 0, 0) + struct.pack("<IB3x2i", 0, 1, 0, 0)), "a sample of 1 channels must"),
        (T(head(2, 0x20, 0, 0) + struct.pack("<IB3xi", 0, 1, 0)), "with truth must be"),
        (
            T(head(2, 0x20, 0, 0) + struct.pack("<IB3xi5d", 0, 1, 0, 0, math.nan, 0, 0, 0)),
            "truth.vs must be finite",
        ),
        (T(head(3, 1, 0, 0) + struct.pack("<BBBxd", 1, 16, 1, 10.0) + N + b"\x01a"), "a hello has"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 3, 16, 1, 10.0) + N + b"\x01a"), "agent kind"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBBd", 1, 16, 1, 1, 10.0) + N + b"\x01a"), "byte 31"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 1, 0, 1, 10.0) + N + b"\x01a"), "adc_bits"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 1, 33, 1, 10.0) + N + b"\x01a"), "adc_bits"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 1, 16, 1, 0.0) + N + b"\x01a"), "adc_range_V"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 1, 16, 1, math.inf) + N + b"\x01a"), "finite"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 1, 16, 0, 10.0) + N), "channels must be 1 to"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 1, 16, 2, 10.0) + N + b"\x01a"),
         "before channel 1"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 1, 16, 1, 10.0) + N + b"\x05ab"),
         "inside the name"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 1, 16, 1, 10.0) + N + b"\x00"), "channels[0]"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 1, 16, 1, 10.0) + N + b"\x01\xe9"),
         "channels[0]"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 1, 16, 2, 10.0) + N + b"\x01a\x01a"),
         "distinct"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 1, 16, 1, 10.0) + N + b"\x01ab"),
         "a hello of 1"),
        (T(head(3, 0, 0, 0) + struct.pack("<BBBxd", 1, 16, 1, 10.0) + N[:8]), "at least 72 bytes"),
        (T(head(4, 0, 0, 0, 0) + N[:15]), "a hello request must be 60 bytes, got 59"),
        (T(head(4, 1, 0, 0, 0) + N), "a hello request has unknown flag bits 0x0001"),
        (T(head(4, 0, 0, 0, 5) + N), "a hello request's session must be 0, got 5"),
    ],
)
def test_decode_names_what_is_wrong(data: bytes, message: str) -> None:
    with pytest.raises(RigProtocolError, match=re.escape(message)):
        decode(data, KEY)


def test_decode_refuses_what_is_not_bytes() -> None:
    with pytest.raises(RigProtocolError, match="must be bytes, got str"):
        decode("QCR2", KEY)  # type: ignore[arg-type]
    with pytest.raises(RigProtocolError, match="contiguous"):
        decode(memoryview(bytes(80))[::2], KEY)
    assert issubclass(RigProtocolError, ValueError)


# --- building messages refuses what cannot be encoded ------------------------------------


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"seq": -1}, "seq must be >= 0"),
        ({"seq": U32 + 1}, "seq must be >= 0 and <= 4294967295"),
        ({"timestamp_ns": U64 + 1}, "timestamp_ns"),
        ({"seq": 1.0}, "seq must be an integer"),
        ({"seq": True}, "seq must be an integer"),
        ({"duty": 1.0001}, "duty must be >= -1 and <= 1"),
        ({"duty": math.nan}, "duty must be finite"),
        ({"duty": "0.5"}, "duty must be a number"),
        ({"enable": 1}, "enable must be a bool"),
        ({"estop": None}, "estop must be a bool"),
        ({"watchdog_ms": 0}, "watchdog_ms must be >= 1 and <= 1000"),
        ({"road_m": math.inf}, "road_m must be finite"),
        ({"road_m": -1.01}, "road_m must be >= -1 and <= 1"),
        ({"session": 0}, "session must be >= 1"),
        ({"session": U64 + 1}, "session must be >= 1 and <= 18446744073709551615"),
    ],
)
def test_command_refuses(change: dict[str, Any], message: str) -> None:
    with pytest.raises(RigProtocolError, match=message):
        dataclasses.replace(COMMAND, **change)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"counts": [1]}, "counts must be a tuple"),
        ({"counts": ()}, "1 to 64 channels, got 0"),
        ({"counts": (0,) * 65}, "got 65"),
        ({"counts": (2**31,)}, r"counts\[0\] must be >= -2147483648 and <= 2147483647"),
        ({"counts": (1.5,)}, "must be an integer"),
        ({"command_seq": -1}, "command_seq"),
        ({"stale": 0}, "stale must be a bool"),
        ({"truth": (0, 0, 0, 0, 0)}, "truth must be a Truth"),
    ],
)
def test_sample_refuses(change: dict[str, Any], message: str) -> None:
    with pytest.raises(RigProtocolError, match=message):
        dataclasses.replace(SAMPLE, **change)
    with pytest.raises(RigProtocolError, match=r"truth\.i_coil must be finite"):
        Truth(0.0, 0.0, 0.0, 0.0, math.inf)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"agent": "udp"}, "agent must be one of virtual, sysfs"),
        ({"channels": ["a"]}, "channels must be a tuple"),
        ({"channels": ()}, "channels must be 1 to 64"),
        ({"channels": ("a b",)}, r"channels\[0\]"),
        ({"channels": ("x" * 33,)}, r"channels\[0\]"),
        ({"channels": ("a", "a")}, "distinct"),
        ({"adc_bits": 0}, "adc_bits must be >= 1 and <= 32"),
        ({"adc_range_V": -10.0}, "adc_range_V must be > 0 and <= 100"),
        ({"nonce": bytes(15)}, "nonce must be 16 bytes"),
        ({"nonce": "x" * 16}, "nonce must be 16 bytes"),
    ],
)
def test_hello_refuses(change: dict[str, Any], message: str) -> None:
    with pytest.raises(RigProtocolError, match=message):
        dataclasses.replace(HELLO, **change)
    with pytest.raises(RigProtocolError, match="nonce must be 16 bytes"):
        HelloRequest(seq=0, timestamp_ns=0, nonce=bytes(17))


def test_encode_refuses_other_objects() -> None:
    with pytest.raises(RigProtocolError, match="not a qcr2 message: dict"):
        encode({}, KEY)  # type: ignore[arg-type]


# --- sequence numbers --------------------------------------------------------------------


def test_seq_newer_across_the_wrap() -> None:
    assert seq_newer(1, 0)
    assert not seq_newer(0, 1)
    assert not seq_newer(5, 5)
    assert seq_newer(0, U32)
    assert seq_newer(3, U32 - 2)
    assert not seq_newer(U32, 0)
    assert seq_newer(2**31 - 1, 0)
    assert not seq_newer(2**31, 0) and not seq_newer(0, 2**31)  # ambiguous: neither
    with pytest.raises(RigProtocolError, match="a must be >= 0"):
        seq_newer(-1, 0)
    with pytest.raises(RigProtocolError, match="b must be"):
        seq_newer(0, U32 + 1)


@given(seqs, st.integers(1, 2**31 - 1))
def test_seq_newer_is_antisymmetric_within_half_the_space(b: int, step: int) -> None:
    a = (b + step) % 2**32
    assert seq_newer(a, b)
    assert not seq_newer(b, a)


if __name__ == "__main__":  # the worked examples of docs/rig-protocol.md
    print(f"session key {SESSION_KEY.hex()}\nsession id 0x{SESSION:016x}")
    for name, (example, mac_key) in EXAMPLES.items():
        print(f"\n{name}:\n```\n{example_lines(encode(example, mac_key))}\n```")
