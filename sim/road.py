"""Road profiles and reference waveforms: time signals whose amplitude unit is a parameter.

One shape describes a road zr(t) [m] (docs/physics.md §8), a position or force reference
[m, N] or a coil voltage [V] (docs/physics.md §15: waveforms use the road shapes, with the
unit in the key names; sim.shape).

With τ = t − t0, t0 = start_s (value; the derivative is the exact d/dt):

    bump     (h/2)·(1 − cos(2π·v·τ/L)) for 0 ≤ τ ≤ L/v, else 0; peak rate π·h·v/L
    sine     a·sin(2π·f·τ) for τ ≥ 0, else 0
    step     (h/2)·(1 − cos(π·τ/rise)) for 0 ≤ τ ≤ rise, h after, 0 before
    chirp    a·sin(2π·(f0·τ + (f1 − f0)·τ²/(2T))) for τ ≥ 0, T = duration_s − t0: the
             frequency f0 + (f1 − f0)·τ/T reaches f1 at the end of the run (and, like a sine,
             goes on past it, so an integrator step a tick beyond the end reads no jump)
    iso8608  Σ Aᵢ·(cos(2π·nᵢ·V·t + φᵢ) − cos φᵢ), Aᵢ = √(2·Gd(nᵢ)·Δnᵢ),
             Gd(n) = Gd(n0)·(n/n0)^−2 (ISO 8608, class centre Gd(n0), n0 = 0.1 cycles/m)
    samples  linear interpolation of (t_s, values), 0 outside [t_s[0], t_s[-1]]

Here: the frozen, validated dataclasses (Bump … Samples, built by ``shape_from_mapping``;
``evaluate`` computes value and derivative in numpy, for plots and tests; the base class and
units in sim.shape, the iso8608 road in sim.iso8608). ``Shape.compile()`` gives the compiled
side, a ``SignalProgram`` that the numba kernel ``signal_at`` reads (sim.signalprogram).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from sim import validate
from sim.errors import ParameterError
from sim.iso8608 import Iso8608
from sim.shape import (
    AMPLITUDE_LIMITS,
    MAX_FREQUENCY_HZ,
    MAX_SAMPLES,
    MAX_SPEED_MPS,
    MAX_TIME_S,
    Array,
    Shape,
    as_times,
    scenario_key,
)
from sim.signalprogram import (
    KIND_BUMP,
    KIND_CHIRP,
    KIND_SAMPLES,
    KIND_SINE,
    KIND_STEP,
    SignalProgram,
    program,
)

ROAD_KINDS = ("bump", "sine", "step", "chirp", "iso8608", "samples")
WAVEFORM_KINDS = ("sine", "step", "bump", "samples")  # for references and voltages


@dataclass(frozen=True, kw_only=True)
class Bump(Shape):
    """Half-cosine bump of height h [unit], length L [m] passed at speed v [m/s] from t0 [s]."""

    kind: ClassVar[str] = "bump"

    height: float
    length_m: float = 0.30
    speed_mps: float = 20.0
    start_s: float = 0.5

    def _check(self) -> None:
        self._amplitude("height")
        self._number("length_m", 0.01, 100.0)
        self._number("speed_mps", 0.0, MAX_SPEED_MPS, lo_open=True)
        self._number("start_s", 0.0, MAX_TIME_S)

    @property
    def end_s(self) -> float:
        """t0 + L/v, when the wheel leaves the bump [s]."""
        return self.start_s + self.length_m / self.speed_mps

    @property
    def omega_rad_s(self) -> float:
        """2π·v/L [rad/s]."""
        return 2.0 * math.pi * self.speed_mps / self.length_m

    def compile(self) -> SignalProgram:
        return program(KIND_BUMP, self.height, self.start_s, self.end_s, self.omega_rad_s)

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        t = as_times(t)
        w = self.omega_rad_s
        inside = (t >= self.start_s) & (t <= self.end_s)
        x = w * (t - self.start_s)
        value = np.where(inside, 0.5 * self.height * (1.0 - np.cos(x)), 0.0)
        return value, np.where(inside, 0.5 * self.height * w * np.sin(x), 0.0)


@dataclass(frozen=True, kw_only=True)
class Sine(Shape):
    """a·sin(2π·f·(t − t0)) from t0 on; amplitude a [unit], frequency f [Hz]."""

    kind: ClassVar[str] = "sine"

    amplitude: float
    frequency_hz: float
    start_s: float = 0.0

    def _check(self) -> None:
        self._amplitude("amplitude")
        self._number("frequency_hz", 0.0, MAX_FREQUENCY_HZ, lo_open=True)
        self._number("start_s", 0.0, MAX_TIME_S)

    def compile(self) -> SignalProgram:
        return program(KIND_SINE, self.amplitude, self.start_s,
                        2.0 * math.pi * self.frequency_hz)

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        t = as_times(t)
        w = 2.0 * math.pi * self.frequency_hz
        on = t >= self.start_s
        x = w * (t - self.start_s)
        return (np.where(on, self.amplitude * np.sin(x), 0.0),
                np.where(on, self.amplitude * w * np.cos(x), 0.0))


@dataclass(frozen=True, kw_only=True)
class Step(Shape):
    """Half-cosine ramp from 0 to h [unit] over rise_s [s] from t0 [s], then h."""

    kind: ClassVar[str] = "step"

    height: float
    start_s: float = 0.0
    rise_s: float = 0.01

    def _check(self) -> None:
        self._amplitude("height")
        self._number("start_s", 0.0, MAX_TIME_S)
        self._number("rise_s", 0.0, 100.0, lo_open=True)

    def compile(self) -> SignalProgram:
        return program(KIND_STEP, self.height, self.start_s, self.rise_s,
                        math.pi / self.rise_s)

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        t = as_times(t)
        c = math.pi / self.rise_s
        ramp = (t >= self.start_s) & (t <= self.start_s + self.rise_s)
        x = c * (t - self.start_s)
        after = t > self.start_s + self.rise_s
        value = np.where(ramp, 0.5 * self.height * (1.0 - np.cos(x)),
                         np.where(after, self.height, 0.0))
        return value, np.where(ramp, 0.5 * self.height * c * np.sin(x), 0.0)


@dataclass(frozen=True, kw_only=True)
class Chirp(Shape):
    """Linear sweep a·sin(φ), f from f0 [Hz] at t0 to f1 [Hz] at the end of the run.

    φ = 2π·(f0·τ + (f1 − f0)·τ²/(2T)), τ = t − t0, T = duration_s − t0.
    """

    kind: ClassVar[str] = "chirp"
    CONTEXT: ClassVar[tuple[str, ...]] = ("duration_s",)

    amplitude: float
    f0_hz: float
    f1_hz: float
    start_s: float = 0.0
    duration_s: float

    def _check(self) -> None:
        self._amplitude("amplitude")
        self._number("f0_hz", 0.0, MAX_FREQUENCY_HZ, lo_open=True)
        self._number("f1_hz", 0.0, MAX_FREQUENCY_HZ, lo_open=True)
        end = self._number("duration_s", 0.0, MAX_TIME_S, lo_open=True)
        if self._number("start_s", 0.0, MAX_TIME_S) >= end:
            raise ParameterError("start_s", f"must be >= 0 and < {end:g} (duration_s) for a "
                                 f"chirp, got {self.start_s:g}")

    @property
    def sweep_rate_hz_per_s(self) -> float:
        """(f1 − f0)/T [Hz/s]."""
        return (self.f1_hz - self.f0_hz) / (self.duration_s - self.start_s)

    def compile(self) -> SignalProgram:
        return program(KIND_CHIRP, self.amplitude, self.start_s, self.f0_hz,
                        0.5 * self.sweep_rate_hz_per_s)

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        t = as_times(t)
        k = 0.5 * self.sweep_rate_hz_per_s
        on = t >= self.start_s
        tau = t - self.start_s
        phase = 2.0 * math.pi * (self.f0_hz * tau + k * tau * tau)
        rate = 2.0 * math.pi * (self.f0_hz + 2.0 * k * tau)
        return (np.where(on, self.amplitude * np.sin(phase), 0.0),
                np.where(on, self.amplitude * rate * np.cos(phase), 0.0))

def _float_array(name: str, value: object, lo: float, hi: float) -> Array:
    """A list of 2 to MAX_SAMPLES finite numbers in [lo, hi], as float64."""
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise ParameterError(name, f"must be a list of numbers, got {value!r:.40}")
    if not 2 <= len(value) <= MAX_SAMPLES:
        raise ParameterError(name, f"must have 2 to {MAX_SAMPLES} points, got {len(value)}")
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raw = np.asarray(value, dtype=object)
    if raw.ndim != 1 or raw.dtype.kind not in "iuf":
        for i, x in enumerate(value):
            validate.number(f"{name}[{i}]", x, lo, hi)
        raise ParameterError(name, "must be a flat list of numbers")
    arr = raw.astype(np.float64)
    bad = ~np.isfinite(arr) | (arr < lo) | (arr > hi)
    if bad.any():
        i = int(np.argmax(bad))
        validate.number(f"{name}[{i}]", float(arr[i]), lo, hi)
    return arr


@dataclass(frozen=True, kw_only=True)
class Samples(Shape):
    """Linear interpolation of points (t_s [s], values [unit]), 0 outside [t_s[0], t_s[-1]].

    The derivative is the slope of the segment [t_k, t_k+1) holding t (the last segment at
    t_s[-1]). Points come with the scenario (uploaded data), never from a file path.
    """

    kind: ClassVar[str] = "samples"

    t_s: tuple[float, ...]
    values: tuple[float, ...]

    def _check(self) -> None:
        t = _float_array("t_s", self.t_s, 0.0, MAX_TIME_S)
        limit = AMPLITUDE_LIMITS[self.unit]
        v = _float_array(scenario_key("values", self.unit), self.values, -limit, limit)
        if v.size != t.size:
            raise ParameterError(scenario_key("values", self.unit),
                                 f"must have as many points as t_s ({t.size}), got {v.size}")
        steps = np.diff(t)
        if not (steps > 0.0).all():
            i = int(np.argmax(steps <= 0.0)) + 1
            raise ParameterError(f"t_s[{i}]", f"must be > t_s[{i - 1}] = {t[i - 1]:g} "
                                 f"(strictly increasing), got {t[i]:g}")
        object.__setattr__(self, "t_s", tuple(t.tolist()))
        object.__setattr__(self, "values", tuple(v.tolist()))

    def compile(self) -> SignalProgram:
        return program(KIND_SAMPLES, table=np.column_stack([self.t_s, self.values]))

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        t = as_times(t)
        ts = np.asarray(self.t_s)
        vs = np.asarray(self.values)
        k = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, ts.size - 2)
        slope = (vs[k + 1] - vs[k]) / (ts[k + 1] - ts[k])
        value = vs[k] + slope * (t - ts[k])
        inside = (t >= ts[0]) & (t <= ts[-1])
        return np.where(inside, value, 0.0), np.where(inside, slope, 0.0)


_SHAPES: dict[str, type[Shape]] = {
    cls.kind: cls for cls in (Bump, Sine, Step, Chirp, Iso8608, Samples)
}
# The defaults (docs/physics.md §8) of the amplitude fields of a road (unit m); other units
# have none.
_ROAD_AMPLITUDE_DEFAULTS: dict[str, dict[str, float]] = {"bump": {"height": 0.02}}


def shape_from_mapping(values: Mapping[str, Any], *, field: str, unit: str,
                       duration_s: float, kinds: tuple[str, ...] = ROAD_KINDS) -> Shape:
    """Build a shape from its scenario object, e.g. {"kind": "bump", "height_m": 0.02}.

    ``field`` is the dotted prefix of error messages ("road", "controller.reference"),
    ``unit`` the amplitude unit ("m", "N", "V"), ``duration_s`` the run's length (a chirp
    sweeps over it, an iso8608 table covers it, start_s must lie in it). Left-out fields
    take the defaults of docs/physics.md §8; the amplitude of a non-road waveform is required.
    """
    validate.mapping(field, values)
    validate.choice("unit", unit, tuple(AMPLITUDE_LIMITS))
    duration = validate.number("duration_s", duration_s, 0.0, MAX_TIME_S, lo_open=True)
    kind_field = validate.join(field, "kind")
    if "kind" not in values:
        raise ParameterError(kind_field, f"is required: one of {', '.join(kinds)}")
    cls = _SHAPES[validate.choice(kind_field, values["kind"], kinds)]
    attrs = {scenario_key(f.name, unit): f for f in dataclasses.fields(cls)
             if f.name != "unit" and f.name not in cls.CONTEXT}
    validate.no_unknown_keys(field, values, set(attrs) | {"kind"})
    kwargs: dict[str, Any] = {}
    if unit == "m":
        kwargs.update(_ROAD_AMPLITUDE_DEFAULTS.get(cls.kind, {}))
    kwargs.update({attrs[key].name: v for key, v in values.items() if key != "kind"})
    for key, f in attrs.items():
        missing = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        if missing and f.name not in kwargs:
            raise ParameterError(validate.join(field, key),
                                 f"is required for a {cls.kind} in {unit}")
    kwargs.update({name: duration for name in cls.CONTEXT})
    try:
        shape = cls(unit=unit, **kwargs)
    except ParameterError as e:
        where = e.field if e.field == "duration_s" else validate.join(field, e.field)
        raise ParameterError(where, e.detail) from None
    start = getattr(shape, "start_s", 0.0)
    if start > duration:
        raise ParameterError(validate.join(field, "start_s"),
                             f"must be >= 0 and <= {duration:g} (duration_s), got {start:g}")
    return shape
