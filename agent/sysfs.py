"""The Linux board backend of the rig agent: MD10C PWM + DIR and the ADC through sysfs.

`quartercar agent --sysfs BOARD.toml` drives the rig through the kernel's documented sysfs
files only (the board file format and wiring: docs/board-agent.md):

- PWM magnitude, Documentation/ABI/testing/sysfs-class-pwm: ``<chip>/export``,
  ``<chip>/pwmN/{period,polarity,duty_cycle,enable}``; times in ns.
- DIR sign, the legacy GPIO ABI Documentation/ABI/obsolete/sysfs-gpio:
  ``<class_dir>/export``, ``<class_dir>/gpioN/{direction,value}``.
- ADC, Documentation/ABI/testing/sysfs-bus-iio: ``in_voltageY_raw``, ``in_voltage[Y_]scale``
  [mV per raw unit], optional ``in_voltage[Y_]offset``:  u [V] = (raw + offset)·scale/1000.

The agent reports the counts of the board's declared ADC (adc_bits, ±adc_range_V, the same
as the server's rig file [sensors]): counts = ⌊u/LSB + ½⌋ clipped to the code range,
LSB = 2·adc_range_V/2^adc_bits, the rounding of sim.calibration.Calibration.to_counts.

Every board path is absolute in the board's namespace and prefixed by ``root`` (default
"/"; the board file: agent/board.py), so the tests run against a fake tree in a
temporary folder. A write opens the file, writes ASCII decimal plus "\\n" and closes it, as
``echo`` does; a value is written only when it changes (sysfs writes cost time at 1 kHz),
and re-written after any failure.
"""

from __future__ import annotations

import contextlib
import math
import os
import re

from agent.backend import Reading
from agent.board import (
    BoardConfig,
    ChannelConfig,
    DirectionConfig,
    LimitInput,
    PwmConfig,
    board_from_mapping,
    load_board,
)
from sim.errors import ParameterError

__all__ = ["BoardConfig", "ChannelConfig", "DirectionConfig", "LimitInput", "PwmConfig",
           "SysfsBackend", "board_from_mapping", "load_board", "read_attr", "write_attr"]

_INTEGER = re.compile(rb"\s*[+-]?[0-9]+\s*")


# --- file access -------------------------------------------------------------------------------


def write_attr(path: str, value: str) -> None:
    """Write ``value`` + "\\n" to a sysfs attribute: open, one write(2), close (like echo).

    No O_CREAT: a missing attribute is an error, as on sysfs (so the fake tree must hold it).
    """
    data = (value + "\n").encode("ascii")
    fd = os.open(path, os.O_WRONLY | os.O_TRUNC | os.O_CLOEXEC)
    try:
        if os.write(fd, data) != len(data):
            raise OSError(f"short write to {path}")
    finally:
        os.close(fd)


def read_attr(path: str) -> bytes:
    """The content of a sysfs attribute (at most one page, as sysfs serves it)."""
    fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    try:
        return os.read(fd, 4096)
    finally:
        os.close(fd)


def _read_number(name: str, path: str) -> float:
    """A constant IIO attribute (scale, offset) read once at start; errors name the key."""
    try:
        text = read_attr(path).decode("ascii").strip()
        x = float(text)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ParameterError(name, f"cannot read a number from {path}: {exc}") from exc
    if not math.isfinite(x):
        raise ParameterError(name, f"{path} holds {text!r}, not a finite number")
    return x


class SysfsBackend:
    """The agent's Backend (agent.backend) for a Linux board; its writes: docs/board-agent.md.

    Setup (in __init__) reads scale/offset once, exports and configures the PWM and the DIR
    line, leaving duty_cycle 0 and enable 0; a failure raises ParameterError naming the key.

    Faults while running never raise: a raw read that fails gives the last good counts with
    stale=True (counted in ``stale_reads``); an unreadable limit input counts as tripped; a
    failed actuator write (counted in ``write_errors``) aborts that write sequence, tries
    duty_cycle 0 and enable 0, and the next Reading has limit_tripped=True until an
    actuate succeeds. ``last_error`` holds the latest failure's text.
    """

    kind = "sysfs"

    def __init__(self, board: BoardConfig) -> None:
        self.board = board
        self.channels: tuple[str, ...] = tuple(c.name for c in board.channels)
        self.adc_bits: int = board.adc_bits
        self.adc_range_V: float = board.adc_range_V
        self.stale_reads = 0
        self.write_errors = 0
        self.last_error: str | None = None
        self._written: dict[str, str] = {}
        self._fault = False
        top = 2 ** (board.adc_bits - 1)
        self._code_range = (-top, top - 1)
        lsb_V = 2.0 * board.adc_range_V / 2.0**board.adc_bits
        self._raw = tuple(board.resolve(c.raw) for c in board.channels)
        self._gain: list[float] = []  # counts per raw unit: scale [mV] / 1000 / LSB [V]
        self._offset: list[float] = []  # raw units
        for c in board.channels:
            scale = _read_number(f"channels.{c.name}.scale", board.resolve(c.scale))
            if scale <= 0.0:
                raise ParameterError(f"channels.{c.name}.scale",
                                     f"{c.scale} must hold a scale > 0 mV, got {scale:g}")
            self._gain.append(scale / 1000.0 / lsb_V)
            self._offset.append(0.0 if c.offset is None else
                                _read_number(f"channels.{c.name}.offset",
                                             board.resolve(c.offset)))
        self._counts = [0] * len(self.channels)
        self._limits = tuple((board.resolve(x.path), x.active_high) for x in board.limits)
        self._setup_pwm()
        self._setup_direction()

    def _setup_pwm(self) -> None:
        pwm = self.board.pwm
        chip = self.board.resolve(pwm.chip)
        folder = os.path.join(chip, f"pwm{pwm.channel}")
        self._duty = os.path.join(folder, "duty_cycle")
        self._enable = os.path.join(folder, "enable")
        try:
            if not os.path.isdir(folder):
                write_attr(os.path.join(chip, "export"), str(pwm.channel))
            for attr in (self._duty, self._enable):  # a running PWM: stop it before period
                with contextlib.suppress(OSError):  # EINVAL while period is 0 (just exported)
                    write_attr(attr, "0")
            write_attr(os.path.join(folder, "period"), str(pwm.period_ns))
            if pwm.polarity is not None:
                write_attr(os.path.join(folder, "polarity"), pwm.polarity)
            self._set(self._duty, "0")
            self._set(self._enable, "0")
        except OSError as exc:
            raise ParameterError("pwm.chip", f"cannot set up {folder}: {exc}") from exc

    def _setup_direction(self) -> None:
        d = self.board.direction
        gpio = self.board.resolve(d.class_dir)
        folder = os.path.join(gpio, f"gpio{d.line}")
        self._dir = os.path.join(folder, "value")
        try:
            if not os.path.isdir(folder):
                write_attr(os.path.join(gpio, "export"), str(d.line))
            write_attr(os.path.join(folder, "direction"), "out")
            self._set(self._dir, self._level(1.0))
        except OSError as exc:
            raise ParameterError("direction.line", f"cannot set up {folder}: {exc}") from exc

    def _level(self, duty: float) -> str:
        """The DIR value for a duty's sign: "1" for a positive duty when active_high."""
        return "1" if (duty > 0.0) == self.board.direction.active_high else "0"

    def _set(self, path: str, value: str) -> None:
        """Write ``value`` unless it is already there; a failure forgets what the file holds."""
        if self._written.get(path) == value:
            return
        self._written.pop(path, None)
        write_attr(path, value)
        self._written[path] = value

    def actuate(self, now_s: float, duty: float, enabled: bool, road_m: float | None) -> None:
        """Apply duty ∈ [−1, 1] (sign: DIR, |duty|·period: duty_cycle [ns]); road_m ignored.

        Disabled (or a non-finite duty): duty_cycle 0, then enable 0. Enabled: a DIR change
        goes duty_cycle 0, value, new duty_cycle (no reverse pulse), then enable 1.
        """
        del now_s, road_m  # a board has no road actuator
        try:
            if not enabled or not math.isfinite(duty):
                self._set(self._duty, "0")
                self._set(self._enable, "0")
            else:
                d = min(1.0, max(-1.0, duty))
                period = self.board.pwm.period_ns
                ns = min(period, math.floor(abs(d) * period + 0.5))
                if d != 0.0 and self._written.get(self._dir) != self._level(d):
                    self._set(self._duty, "0")
                    self._set(self._dir, self._level(d))
                self._set(self._duty, str(ns))
                self._set(self._enable, "1")
            self._fault = False
        except OSError as exc:
            self.write_errors += 1
            self.last_error = f"actuator write failed: {exc}"
            self._fault = True
            self._stop()

    def _stop(self) -> None:
        """duty_cycle 0 then enable 0, each forced and each tried even if the other fails."""
        for path in (self._duty, self._enable):
            self._written.pop(path, None)
            try:
                self._set(path, "0")
            except OSError as exc:
                self.write_errors += 1
                self.last_error = f"cannot stop the PWM: {exc}"

    def read(self, now_s: float) -> Reading:
        """Counts of every channel from its raw file; limit inputs; see the class docstring."""
        del now_s
        stale = False
        lo, hi = self._code_range
        for i, path in enumerate(self._raw):
            try:
                text = read_attr(path)
                if _INTEGER.fullmatch(text) is None:
                    raise ValueError(f"{path} holds {text[:32]!r}, not an integer")
            except (OSError, ValueError) as exc:
                stale = True
                self.last_error = f"ADC read failed: {exc}"
                continue
            x = (int(text) + self._offset[i]) * self._gain[i]
            self._counts[i] = min(hi, max(lo, math.floor(x + 0.5)))
        if stale:
            self.stale_reads += 1
        return Reading(counts=tuple(self._counts), stale=stale,
                       limit_tripped=self._fault or self._limit_active())

    def _limit_active(self) -> bool:
        """Any limit input not at its inactive level; unreadable or garbled ones count."""
        active = False
        for path, active_high in self._limits:
            try:
                text = read_attr(path).strip()
            except OSError as exc:
                text = f"unreadable, {exc}".encode()
            if text != (b"0" if active_high else b"1"):
                active = True
                if text not in (b"0", b"1"):
                    self.last_error = f"limit input {path}: {text[:60]!r} (counts as tripped)"
        return active

    def close(self) -> None:
        """Leave the driver safe: duty_cycle 0, then enable 0 (PWM and GPIO stay exported)."""
        self._stop()
