"""qcr2's four messages as validated values: Command, Sample (with its Truth), Hello,
HelloRequest (docs/rig-protocol.md §Messages). Building one checks every field; RigProtocolError
names the one out of range."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

from wire.qcr2.header import (
    FLOAT32,
    INT32_MAX,
    INT32_MIN,
    UINT32_MAX,
    UINT64_MAX,
    RigProtocolError,
    check_flag,
    check_float,
    check_header,
    check_int,
    check_nonce,
)
from wire.qcr2.limits import (
    ADC_BITS_MAX,
    ADC_BITS_MIN,
    ADC_RANGE_V_MAX,
    AGENT_KINDS,
    CHANNEL_NAME,
    DUTY_SCALE,
    MAX_CHANNELS,
    ROAD_M_MAX,
    WATCHDOG_MS_MAX,
    WATCHDOG_MS_MIN,
)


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
        check_header(self.seq, self.timestamp_ns, self.session)
        duty = check_float(self.duty, "duty")
        if not -1.0 <= duty <= 1.0:
            raise RigProtocolError(f"duty must be >= -1 and <= 1, got {duty}")
        check_flag(self.enable, "enable")
        check_flag(self.estop, "estop")
        check_int(self.watchdog_ms, "watchdog_ms", WATCHDOG_MS_MIN, WATCHDOG_MS_MAX)
        if self.road_m is not None:
            road = check_float(self.road_m, "road_m")
            if not -ROAD_M_MAX <= road <= ROAD_M_MAX:
                raise RigProtocolError(
                    f"road_m must be >= {-ROAD_M_MAX:g} and <= {ROAD_M_MAX:g}, got {road}")
            # what the wire carries, so that decode(encode(c)) == c
            object.__setattr__(self, "road_m", FLOAT32.unpack(FLOAT32.pack(road))[0])

    @property
    def duty_counts(self) -> int:
        """The int16 on the wire: round(duty·32767), in −32767..32767."""
        return round(self.duty * DUTY_SCALE)


@dataclass(frozen=True)
class Truth:
    """Simulation truth of a virtual rig, never present on hardware (SI units, the trace
    names of docs/physics.md §17)."""

    zsusp: float
    vs: float
    zt: float
    vu: float
    i_coil: float

    def __post_init__(self) -> None:
        for f in fields(self):
            check_float(getattr(self, f.name), f"truth.{f.name}")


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
        check_header(self.seq, self.timestamp_ns, self.session)
        check_int(self.command_seq, "command_seq", 0, UINT32_MAX)
        if not isinstance(self.counts, tuple):
            raise RigProtocolError(f"counts must be a tuple of ints, got {self.counts!r}")
        if not 1 <= len(self.counts) <= MAX_CHANNELS:
            raise RigProtocolError(
                f"counts must have 1 to {MAX_CHANNELS} channels, got {len(self.counts)}"
            )
        for i, c in enumerate(self.counts):
            check_int(c, f"counts[{i}]", INT32_MIN, INT32_MAX)
        for name in ("watchdog_tripped", "limit_tripped", "estopped", "driver_enabled", "stale"):
            check_flag(getattr(self, name), name)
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
        check_header(self.seq, self.timestamp_ns, self.session)
        check_nonce(self.nonce, "nonce")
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
        check_int(self.adc_bits, "adc_bits", ADC_BITS_MIN, ADC_BITS_MAX)
        volts = check_float(self.adc_range_V, "adc_range_V")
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
        check_int(self.seq, "seq", 0, UINT32_MAX)
        check_int(self.timestamp_ns, "timestamp_ns", 0, UINT64_MAX)
        check_nonce(self.nonce, "nonce")

    session = 0


Message = Command | Sample | Hello | HelloRequest
KeyOf = Callable[[Message], bytes | None]
"""Picks the mac key of a decoded (not yet authenticated) message; None: its session is not
open here."""
