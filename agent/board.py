"""The board file of the sysfs agent (`quartercar agent --sysfs BOARD.toml`): which sysfs
files are the MD10C's PWM and DIR pins, the ADC channels and the limit inputs, validated.

Format and wiring: docs/board-agent.md; example: examples/board.toml. Every path is absolute in
the board's namespace (no '..'), prefixed by ``root`` when used (`BoardConfig.resolve`), so
the tests can point a board at a fake tree in a temporary folder. Every error is a
ParameterError naming the TOML key.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sim import validate
from sim.calibration import RIG_CHANNELS
from sim.errors import ParameterError
from sim.params import Sensors
from sim.userinput import read_toml
from wire.qcr2 import ADC_RANGE_V_MAX, CHANNEL_NAME, MAX_CHANNELS

PERIOD_NS_MIN = 50_000
"""20 kHz: the MD10C's highest PWM frequency."""
PERIOD_NS_MAX = 1_000_000
"""1 kHz: a slower PWM would be slower than the 1 kHz control tick."""
POLARITIES = ("normal", "inversed")
"""The values of the PWM ABI's ``polarity`` attribute."""
GPIO_LINE_MAX = 65535
PWM_CHANNEL_MAX = 1023

TOP_KEYS = {"root", "adc_bits", "adc_range_V", "pwm", "direction", "channels", "limits"}
PWM_KEYS = {"chip", "channel", "period_ns", "polarity"}
DIRECTION_KEYS = {"class_dir", "line", "active_high"}
CHANNEL_KEYS = {"raw", "scale", "offset"}
LIMITS_KEYS = {"inputs"}
LIMIT_INPUT_KEYS = {"path", "active_high"}

_SENSORS = Sensors()
"""The server's default [sensors]: the default ADC of a board file."""


@dataclass(frozen=True)
class PwmConfig:
    """[pwm]: the MD10C PWM pin on ``<chip>/pwm<channel>``; period [ns]; polarity or None."""

    chip: str
    channel: int
    period_ns: int = PERIOD_NS_MIN
    polarity: str | None = None

    def __post_init__(self) -> None:
        _path("pwm.chip", self.chip)
        channel = validate.integer("pwm.channel", self.channel, 0, PWM_CHANNEL_MAX)
        period = validate.integer("pwm.period_ns", self.period_ns, PERIOD_NS_MIN, PERIOD_NS_MAX)
        object.__setattr__(self, "channel", channel)  # 0.0 from TOML becomes 0
        object.__setattr__(self, "period_ns", period)
        if self.polarity is not None:
            validate.choice("pwm.polarity", self.polarity, POLARITIES)


@dataclass(frozen=True)
class DirectionConfig:
    """[direction]: the MD10C DIR pin, GPIO ``line`` under ``class_dir``.

    active_high: DIR = 1 for a positive duty (positive coil voltage); False: DIR = 0.
    """

    line: int
    class_dir: str = "/sys/class/gpio"
    active_high: bool = True

    def __post_init__(self) -> None:
        line = validate.integer("direction.line", self.line, 0, GPIO_LINE_MAX)
        object.__setattr__(self, "line", line)
        _path("direction.class_dir", self.class_dir)
        validate.boolean("direction.active_high", self.active_high)


@dataclass(frozen=True)
class ChannelConfig:
    """[channels.<name>]: the IIO ``raw``, ``scale`` [mV/unit] and optional ``offset`` files."""

    name: str
    raw: str
    scale: str
    offset: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or CHANNEL_NAME.fullmatch(self.name) is None:
            raise ParameterError(f"channels.{self.name}", "the name must be 1-32 ASCII "
                                 "letters, digits, '_', '.' or '-'")
        _path(f"channels.{self.name}.raw", self.raw)
        _path(f"channels.{self.name}.scale", self.scale)
        if self.offset is not None:
            _path(f"channels.{self.name}.offset", self.offset)


@dataclass(frozen=True)
class LimitInput:
    """One of [limits] inputs: a GPIO ``value`` file; active (tripped) at 1 if active_high.

    Checked by BoardConfig, whose messages name the input's index.
    """

    path: str
    active_high: bool = True


@dataclass(frozen=True)
class BoardConfig:
    """A validated board file; channels in the file's order (the hello's order)."""

    pwm: PwmConfig
    direction: DirectionConfig
    channels: tuple[ChannelConfig, ...]
    limits: tuple[LimitInput, ...] = ()
    root: str = "/"
    adc_bits: int = int(_SENSORS.adc_bits)
    adc_range_V: float = _SENSORS.adc_range_V

    def __post_init__(self) -> None:
        _path("root", self.root)
        object.__setattr__(self, "adc_bits", validate.integer("adc_bits", self.adc_bits, 1, 32))
        object.__setattr__(self, "adc_range_V", validate.number(
            "adc_range_V", self.adc_range_V, 0.0, ADC_RANGE_V_MAX, lo_open=True))
        names = [c.name for c in self.channels]
        if not 1 <= len(names) <= MAX_CHANNELS:
            raise ParameterError("channels", f"must hold 1 to {MAX_CHANNELS} channels, "
                                 f"got {len(names)}")
        missing = [n for n in RIG_CHANNELS if n not in names]
        if missing:
            raise ParameterError(f"channels.{missing[0]}", "is missing; the channels must "
                                 f"include {', '.join(RIG_CHANNELS)} (more are allowed)")
        if len(set(names)) != len(names):
            raise ParameterError("channels", f"names must be distinct, got {names}")
        for i, limit in enumerate(self.limits):
            _path(f"limits.inputs[{i}].path", limit.path)
            validate.boolean(f"limits.inputs[{i}].active_high", limit.active_high)

    def resolve(self, path: str) -> str:
        """The real file of a board path: ``root`` + ``path``."""
        return os.path.join(self.root, path.lstrip("/"))


def _path(name: str, value: object) -> str:
    """``value`` as an absolute POSIX path without '..' components, else ParameterError."""
    if not isinstance(value, str) or not value.startswith("/") or "\0" in value:
        raise ParameterError(name, f"must be an absolute path such as \"/sys/...\", "
                             f"got {value!r}")
    if ".." in value.split("/"):
        raise ParameterError(name, f"must not contain '..' components, got {value!r}")
    return value


def _table(name: str, value: object, known: set[str]) -> Mapping[str, Any]:
    table = validate.mapping(name, value)
    validate.no_unknown_keys(name, table, known)
    return table


def _required(name: str, table: Mapping[str, Any], key: str) -> Any:
    if key not in table:
        raise ParameterError(validate.join(name, key), "is required")
    return table[key]


def _optional(table: Mapping[str, Any], keys: set[str]) -> dict[str, Any]:
    return {k: table[k] for k in keys if k in table}


def board_from_mapping(data: Mapping[str, Any]) -> BoardConfig:
    """A BoardConfig of a parsed board file; every error a ParameterError naming the key.

    Here the shape (tables, known and required keys); the values are checked by the
    dataclasses, so a BoardConfig built in code gets the same checks.
    """
    top = _table("", data, TOP_KEYS)
    pwm = _table("pwm", _required("", top, "pwm"), PWM_KEYS)
    dirn = _table("direction", _required("", top, "direction"), DIRECTION_KEYS)
    channels = []
    for name, value in validate.mapping("channels", _required("", top, "channels")).items():
        t = _table(f"channels.{name}", value, CHANNEL_KEYS)
        channels.append(ChannelConfig(name, _required(f"channels.{name}", t, "raw"),
                                      _required(f"channels.{name}", t, "scale"),
                                      t.get("offset")))
    limits = _table("limits", top.get("limits", {}), LIMITS_KEYS)
    inputs = limits.get("inputs", [])
    if not isinstance(inputs, list):
        raise ParameterError("limits.inputs", f"must be a list of {{path = \"...\", "
                             f"active_high = true}} tables, got {inputs!r}")
    tables = [_table(f"limits.inputs[{i}]", x, LIMIT_INPUT_KEYS) for i, x in enumerate(inputs)]
    return BoardConfig(
        pwm=PwmConfig(_required("pwm", pwm, "chip"), _required("pwm", pwm, "channel"),
                      **_optional(pwm, {"period_ns", "polarity"})),
        direction=DirectionConfig(_required("direction", dirn, "line"),
                                  **_optional(dirn, {"class_dir", "active_high"})),
        channels=tuple(channels),
        limits=tuple(LimitInput(_required(f"limits.inputs[{i}]", t, "path"),
                                **_optional(t, {"active_high"})) for i, t in enumerate(tables)),
        **_optional(top, {"root", "adc_bits", "adc_range_V"}),
    )


def load_board(path: str | os.PathLike[str]) -> BoardConfig:
    """The validated board file at ``path`` (TOML); errors are ParameterErrors."""
    return board_from_mapping(read_toml(path, "board_file"))
