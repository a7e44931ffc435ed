"""Road profiles and reference waveforms: time signals whose amplitude unit is a parameter.

One shape describes a road zr(t) [m] (SPEC 2), a position or force reference [m, N] or a coil
voltage [V] (SPEC 4: waveforms "use the road shapes with the unit in the name"). In a
scenario the amplitude keys carry the unit (``height_m``, ``amplitude_N``, ``values_V``; the
points of a road are ``zr_m``); time and space fields are SI (``start_s``, ``length_m``,
``speed_mps``, ``frequency_hz``). In the dataclasses the amplitude fields are ``height``,
``amplitude`` and ``values``, in the unit named by the shape's ``unit`` field.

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

Two sides, kept apart: the frozen, validated dataclasses (Bump … Samples, built by
``shape_from_mapping``; ``evaluate`` computes value and derivative in numpy, for plots and
tests), and the compiled side: ``Shape.compile()`` gives a ``SignalProgram`` (kind code, eight
parameters, a 2-D table) that the numba kernel ``signal_at`` reads three times per RK4
substep, in O(1) (O(log n) for samples) and without allocating.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from sim import validate
from sim.errors import ParameterError
from sim.jit import kernel

Array = npt.NDArray[np.float64]

ROAD_KINDS = ("bump", "sine", "step", "chirp", "iso8608", "samples")
WAVEFORM_KINDS = ("sine", "step", "bump", "samples")  # for references and voltages

AMPLITUDE_LIMITS = {"m": 1.0, "N": 1e4, "V": 100.0}  # largest |amplitude| per unit
MAX_TIME_S = 1e5
MAX_SPEED_MPS = 100.0
MAX_FREQUENCY_HZ = 500.0
MAX_SAMPLES = 200_000

# Kind codes of SignalProgram; the kernel branches on them.
KIND_ZERO = 0
KIND_BUMP = 1
KIND_SINE = 2
KIND_STEP = 3
KIND_CHIRP = 4
KIND_SAMPLES = 5  # table rows (t, value), linear interpolation
KIND_TABLE = 6  # table rows (value, d/dt) at t = par[0] + k·par[1], cubic Hermite
N_PAR = 8

# ISO 8608 class centres Gd(n0) [m³] (not the factor-4 class limits), n0 = 0.1 cycles/m.
ISO8608_GD_N0_M3 = {c: 16e-6 * 4.0**i for i, c in enumerate("ABCDEFGH")}
ISO8608_N0_CYCLES_PER_M = 0.1
ISO8608_N_MIN_CYCLES_PER_M = 0.011  # default band: ISO 8608's 0.011 to 2.83 cycles/m,
ISO8608_N_MAX_CYCLES_PER_M = 2.83  # raised so that n_max·V reaches the top below
ISO8608_TOP_MIN_HZ = 30.0  # the band must excite wheel hop (14 Hz) well
ISO8608_TOP_MAX_HZ = 500.0
TABLE_STEP_S = 2e-4  # spacing of a compiled iso8608 table, coarsened for long runs
TABLE_MAX_POINTS = 8_000_000  # 128 MB of (value, d/dt)
TABLE_POINTS_PER_PERIOD = 16  # finest allowed spacing, per period of the top frequency
TABLE_MARGIN_S = 1.0  # beyond duration_s: more than one control tick at any rate >= 1 Hz


@dataclass(frozen=True, eq=False)
class SignalProgram:
    """A shape compiled for ``signal_at``: kind code, par (8 floats), table (float64, 2-D).

    The arrays are handed to compiled code as they are; treat them as read-only.
    """

    kind_code: int
    par: Array
    table: Array

    def __post_init__(self) -> None:
        if self.par.shape != (N_PAR,) or self.par.dtype != np.float64:
            raise ValueError(f"SignalProgram.par must be float64 of shape ({N_PAR},)")
        if self.table.ndim != 2 or self.table.dtype != np.float64 or self.table.shape[0] < 1:
            raise ValueError("SignalProgram.table must be a non-empty 2-D float64 array")


def _program(kind_code: int, *par: float, table: Array | None = None) -> SignalProgram:
    p = np.zeros(N_PAR)
    p[: len(par)] = par
    t = np.zeros((1, 2)) if table is None else np.ascontiguousarray(table, dtype=np.float64)
    return SignalProgram(kind_code, p, t)


ZERO_PROGRAM = _program(KIND_ZERO)  # no signal: value 0, derivative 0


@kernel
def signal_at(kind_code: int, par: Array, table: Array, t: float) -> tuple[float, float]:
    """Value and time derivative of a compiled signal at t [s] (formulas: module docstring).

    Outside its span a signal is 0 with derivative 0, except a step, which holds its height
    after the rise, and sine and chirp, which have no end. A compiled iso8608 table is 0
    beyond its last point (duration_s + TABLE_MARGIN_S), so a trace never reads past it.
    """
    if kind_code == KIND_BUMP:
        if t < par[1] or t > par[2]:
            return 0.0, 0.0
        x = par[3] * (t - par[1])
        return 0.5 * par[0] * (1.0 - math.cos(x)), 0.5 * par[0] * par[3] * math.sin(x)
    if kind_code == KIND_SINE:
        if t < par[1]:
            return 0.0, 0.0
        x = par[2] * (t - par[1])
        return par[0] * math.sin(x), par[0] * par[2] * math.cos(x)
    if kind_code == KIND_STEP:
        if t < par[1]:
            return 0.0, 0.0
        if t > par[1] + par[2]:
            return par[0], 0.0
        x = par[3] * (t - par[1])
        return 0.5 * par[0] * (1.0 - math.cos(x)), 0.5 * par[0] * par[3] * math.sin(x)
    if kind_code == KIND_CHIRP:
        if t < par[1]:
            return 0.0, 0.0
        tau = t - par[1]
        phase = 2.0 * math.pi * (par[2] * tau + par[3] * tau * tau)
        rate = 2.0 * math.pi * (par[2] + 2.0 * par[3] * tau)
        return par[0] * math.sin(phase), par[0] * rate * math.cos(phase)
    if kind_code == KIND_SAMPLES:
        last = table.shape[0] - 1
        if t < table[0, 0] or t > table[last, 0]:
            return 0.0, 0.0
        lo = 0
        hi = last
        while hi - lo > 1:  # table[lo, 0] <= t < table[hi, 0], or t at the last point
            mid = (lo + hi) // 2
            if table[mid, 0] <= t:
                lo = mid
            else:
                hi = mid
        slope = (table[lo + 1, 1] - table[lo, 1]) / (table[lo + 1, 0] - table[lo, 0])
        return table[lo, 1] + slope * (t - table[lo, 0]), slope
    if kind_code == KIND_TABLE:
        last = table.shape[0] - 1
        u = (t - par[0]) / par[1]
        if u < 0.0 or u > last:
            return 0.0, 0.0
        k = min(int(u), last - 1)
        return _hermite(table[k, 0], table[k, 1], table[k + 1, 0], table[k + 1, 1],
                        u - k, par[1])
    return 0.0, 0.0


@kernel
def rate_at(kind_code: int, par: Array, table: Array, t: float) -> float:
    """Only the time derivative of `signal_at` (the integrator's stages need no value).

    Same formulas, without the trigonometry of the value: the RK4 stages call it three
    times per physics step.
    """
    rate: float = 0.0
    if kind_code == KIND_BUMP or kind_code == KIND_STEP:  # noqa: SIM109 (compiled code)
        end = par[2] if kind_code == KIND_BUMP else par[1] + par[2]
        if par[1] <= t <= end:
            rate = 0.5 * par[0] * par[3] * math.sin(par[3] * (t - par[1]))
    elif kind_code == KIND_SINE:
        if t >= par[1]:
            rate = par[0] * par[2] * math.cos(par[2] * (t - par[1]))
    elif kind_code != KIND_ZERO:
        rate = signal_at(kind_code, par, table, t)[1]
    return rate


@kernel
def _hermite(p0: float, d0: float, p1: float, d1: float, s: float,
             h: float) -> tuple[float, float]:
    """Cubic Hermite on [0, 1] from end values p and slopes d [per s], step h [s]."""
    s2 = s * s
    s3 = s2 * s
    m0 = d0 * h
    m1 = d1 * h
    value = ((2.0 * s3 - 3.0 * s2 + 1.0) * p0 + (s3 - 2.0 * s2 + s) * m0
             + (3.0 * s2 - 2.0 * s3) * p1 + (s3 - s2) * m1)
    slope = ((6.0 * s2 - 6.0 * s) * p0 + (3.0 * s2 - 4.0 * s + 1.0) * m0
             + (6.0 * s - 6.0 * s2) * p1 + (3.0 * s2 - 2.0 * s) * m1) / h
    return value, slope


def _times(t: npt.ArrayLike) -> Array:
    return np.asarray(t, dtype=np.float64)


def _key(name: str, unit: str) -> str:
    """Scenario key of a dataclass field: amplitude fields take the unit as a suffix."""
    if name in ("height", "amplitude"):
        return f"{name}_{unit}"
    if name == "values":
        return "zr_m" if unit == "m" else f"values_{unit}"
    return name


@dataclass(frozen=True, kw_only=True)
class Shape(abc.ABC):
    """A time signal; ``unit`` ("m", "N" or "V") is the unit of its amplitude fields."""

    kind: ClassVar[str] = ""
    CONTEXT: ClassVar[tuple[str, ...]] = ()  # fields taken from the run, not the mapping

    unit: str = "m"

    def __post_init__(self) -> None:
        validate.choice("unit", self.unit, tuple(AMPLITUDE_LIMITS))
        self._check()

    @abc.abstractmethod
    def _check(self) -> None:
        """Validate and normalise the fields (ParameterError names the scenario key)."""

    @abc.abstractmethod
    def compile(self) -> SignalProgram:
        """The program ``signal_at`` evaluates."""

    @abc.abstractmethod
    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        """Value and d/dt at the times t [s], vectorised; agrees with ``signal_at``."""

    def to_mapping(self) -> dict[str, Any]:
        """The scenario object of this shape; ``shape_from_mapping`` rebuilds it."""
        out: dict[str, Any] = {"kind": self.kind}
        for f in dataclasses.fields(self):
            if f.name == "unit" or f.name in self.CONTEXT:
                continue
            value = getattr(self, f.name)
            out[_key(f.name, self.unit)] = list(value) if isinstance(value, tuple) else value
        return out

    def _number(self, name: str, lo: float, hi: float, *, lo_open: bool = False) -> float:
        x = validate.number(_key(name, self.unit), getattr(self, name), lo, hi, lo_open=lo_open)
        object.__setattr__(self, name, x)
        return x

    def _amplitude(self, name: str) -> float:
        limit = AMPLITUDE_LIMITS[self.unit]
        return self._number(name, -limit, limit)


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
        return _program(KIND_BUMP, self.height, self.start_s, self.end_s, self.omega_rad_s)

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        t = _times(t)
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
        return _program(KIND_SINE, self.amplitude, self.start_s,
                        2.0 * math.pi * self.frequency_hz)

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        t = _times(t)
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
        return _program(KIND_STEP, self.height, self.start_s, self.rise_s,
                        math.pi / self.rise_s)

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        t = _times(t)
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
        return _program(KIND_CHIRP, self.amplitude, self.start_s, self.f0_hz,
                        0.5 * self.sweep_rate_hz_per_s)

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        t = _times(t)
        k = 0.5 * self.sweep_rate_hz_per_s
        on = t >= self.start_s
        tau = t - self.start_s
        phase = 2.0 * math.pi * (self.f0_hz * tau + k * tau * tau)
        rate = 2.0 * math.pi * (self.f0_hz + 2.0 * k * tau)
        return (np.where(on, self.amplitude * np.sin(phase), 0.0),
                np.where(on, self.amplitude * rate * np.cos(phase), 0.0))


@dataclass(frozen=True, kw_only=True)
class Iso8608(Shape):
    """Random road of ISO 8608 class A-H at speed V [m/s], a sum of cosines from the seed.

    zr(t) = Σ Aᵢ·(cos(2π·nᵢ·V·t + φᵢ) − cos φᵢ),  Aᵢ = √(2·Gd(nᵢ)·Δnᵢ),
    Gd(n) = Gd(n0)·(n/n0)^−2 [m³], φᵢ uniform on [0, 2π) from numpy.random.default_rng(seed).
    The band [n_min, n_max] [cycles/m] is cut into ``components`` log-spaced cells, nᵢ the
    geometric centre of cell i and Δnᵢ its width: then Σ Aᵢ²/2 = Gd(n0)·n0²·(1/n_min −
    1/n_max), the exact integral of Gd. The default n_max is max(2.83, 30 Hz/V), so that
    n_max·V ≥ 30 Hz excites wheel hop. The −cos φᵢ term starts the road at 0 (the rig's rest
    state) rather than with a jump of the profile's full RMS at t = 0; it only shifts the mean.

    compile() tabulates value and d/dt once, at ``table_step_s`` over [0, duration_s +
    TABLE_MARGIN_S]; signal_at interpolates the table (cubic Hermite) and is 0 beyond it.
    """

    kind: ClassVar[str] = "iso8608"
    CONTEXT: ClassVar[tuple[str, ...]] = ("duration_s",)

    road_class: str
    speed_mps: float
    seed: int = 0
    n_min_cycles_per_m: float = ISO8608_N_MIN_CYCLES_PER_M
    n_max_cycles_per_m: float | None = None  # None: max(2.83, 30 Hz/V)
    components: int = 1000
    duration_s: float

    def _check(self) -> None:
        if self.unit != "m":
            raise ParameterError("kind", f"iso8608 is a road profile in m, not in {self.unit}")
        validate.choice("road_class", self.road_class, tuple(ISO8608_GD_N0_M3))
        v = self._number("speed_mps", 0.0, MAX_SPEED_MPS, lo_open=True)
        object.__setattr__(self, "seed", validate.integer("seed", self.seed, 0, 2**63 - 1))
        object.__setattr__(self, "components",
                           validate.integer("components", self.components, 16, 5000))
        duration = self._number("duration_s", 0.0, MAX_TIME_S, lo_open=True)
        n_min = self._number("n_min_cycles_per_m", 1e-3, 10.0)
        lo, hi = ISO8608_TOP_MIN_HZ / v, ISO8608_TOP_MAX_HZ / v
        if self.n_max_cycles_per_m is None:
            object.__setattr__(self, "n_max_cycles_per_m", max(ISO8608_N_MAX_CYCLES_PER_M, lo))
        n_max = validate.number("n_max_cycles_per_m", self.n_max_cycles_per_m)
        if not (max(lo, n_min) <= n_max <= hi and n_max > n_min):
            raise ParameterError(
                "n_max_cycles_per_m",
                f"must be > n_min_cycles_per_m ({n_min:g}) and from {lo:g} to {hi:g} "
                f"(n_max·speed_mps from {ISO8608_TOP_MIN_HZ:g} to {ISO8608_TOP_MAX_HZ:g} Hz), "
                f"got {n_max:g}")
        object.__setattr__(self, "n_max_cycles_per_m", n_max)
        finest = self.finest_step_s
        if self.table_step_s > finest:
            longest = finest * (TABLE_MAX_POINTS - 2) - TABLE_MARGIN_S
            raise ParameterError(
                "duration_s", f"must be <= {longest:g} s for this iso8608 road (a table of "
                f"at most {TABLE_MAX_POINTS} points at <= {finest:.3g} s), got {duration:g}")

    @property
    def band_cycles_per_m(self) -> tuple[float, float]:
        """(n_min, n_max) [cycles/m]."""
        n_max = self.n_max_cycles_per_m
        if n_max is None:  # pragma: no cover - set by _check
            raise RuntimeError("n_max_cycles_per_m was not resolved")
        return self.n_min_cycles_per_m, n_max

    @property
    def finest_step_s(self) -> float:
        """Coarsest table spacing allowed: TABLE_POINTS_PER_PERIOD points per top period."""
        return 1.0 / (TABLE_POINTS_PER_PERIOD * self.band_cycles_per_m[1] * self.speed_mps)

    @property
    def table_step_s(self) -> float:
        """Spacing of the compiled table: TABLE_STEP_S or finer for a high band top, coarser
        for a run so long that the table would pass TABLE_MAX_POINTS."""
        span = self.duration_s + TABLE_MARGIN_S
        return max(min(TABLE_STEP_S, self.finest_step_s), span / (TABLE_MAX_POINTS - 2))

    def components_table(self) -> tuple[Array, Array, Array]:
        """nᵢ [cycles/m], amplitudes Aᵢ [m] and phases φᵢ [rad] of the sum of cosines."""
        n_min, n_max = self.band_cycles_per_m
        edges = np.geomspace(n_min, n_max, self.components + 1)
        n = np.sqrt(edges[:-1] * edges[1:])
        gd = ISO8608_GD_N0_M3[self.road_class] * (n / ISO8608_N0_CYCLES_PER_M) ** -2.0
        amplitude = np.sqrt(2.0 * gd * np.diff(edges))
        phase = np.random.default_rng(self.seed).uniform(0.0, 2.0 * math.pi, self.components)
        return n, amplitude, phase

    def profile(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        """zr and żr from the sum of cosines itself (slow; the reference for the table)."""
        t = _times(t)
        n, amplitude, phase = self.components_table()
        omega = 2.0 * math.pi * n * self.speed_mps
        value = np.empty(t.size)
        rate = np.empty(t.size)
        flat = t.ravel()
        chunk = max(1, 2**20 // n.size)
        for i in range(0, flat.size, chunk):
            arg = np.outer(flat[i:i + chunk], omega) + phase
            value[i:i + chunk] = np.cos(arg) @ amplitude - amplitude @ np.cos(phase)
            rate[i:i + chunk] = -(np.sin(arg) @ (amplitude * omega))
        return value.reshape(t.shape), rate.reshape(t.shape)

    @functools.cached_property
    def _table(self) -> Array:
        dt = self.table_step_s
        n_points = math.ceil((self.duration_s + TABLE_MARGIN_S) / dt) + 1
        n, amplitude, phase = self.components_table()
        table = _cosine_table(2.0 * math.pi * n * self.speed_mps, amplitude, phase, dt,
                              n_points)
        table[:, 0] -= amplitude @ np.cos(phase)
        table.flags.writeable = False
        return table

    def compile(self) -> SignalProgram:
        return _program(KIND_TABLE, 0.0, self.table_step_s, table=self._table.copy())

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        t = _times(t)
        table = self._table
        h = self.table_step_s
        last = table.shape[0] - 1
        u = t / h
        inside = (u >= 0.0) & (u <= last)
        k = np.minimum(np.floor(np.where(inside, u, 0.0)), last - 1).astype(np.int64)
        s = u - k
        s2 = s * s
        s3 = s2 * s
        p0, m0 = table[k, 0], table[k, 1] * h
        p1, m1 = table[k + 1, 0], table[k + 1, 1] * h
        value = ((2.0 * s3 - 3.0 * s2 + 1.0) * p0 + (s3 - 2.0 * s2 + s) * m0
                 + (3.0 * s2 - 2.0 * s3) * p1 + (s3 - s2) * m1)
        slope = ((6.0 * s2 - 6.0 * s) * p0 + (3.0 * s2 - 4.0 * s + 1.0) * m0
                 + (6.0 * s - 6.0 * s2) * p1 + (3.0 * s2 - 2.0 * s) * m1) / h
        return np.where(inside, value, 0.0), np.where(inside, slope, 0.0)


def _cosine_table(omega: Array, amplitude: Array, phase: Array, dt: float,
                  n_points: int) -> Array:
    """Rows (Σ Aᵢ·cos(ωᵢ·t + φᵢ), its d/dt) at t = k·dt, k < n_points.

    In blocks of B samples, t = t_b + τ: cos(ωt_b + φ + ωτ) = cos(ωt_b + φ)·cos(ωτ) −
    sin(ωt_b + φ)·sin(ωτ), so a block is a matrix product with a basis [cos ωτ; sin ωτ]
    computed once: O(N·n_points) multiply-adds in BLAS rather than as many cosines.
    """
    block = 256
    tau = dt * np.arange(block)
    basis = np.vstack([np.cos(np.outer(omega, tau)), np.sin(np.outer(omega, tau))])
    n_blocks = -(-n_points // block)
    out = np.empty((n_blocks * block, 2))
    per_chunk = max(1, 2**19 // omega.size)
    for b0 in range(0, n_blocks, per_chunk):
        b1 = min(n_blocks, b0 + per_chunk)
        arg = np.outer(dt * block * np.arange(b0, b1), omega) + phase
        c = amplitude * np.cos(arg)
        s = amplitude * np.sin(arg)
        out[b0 * block:b1 * block, 0] = (np.hstack([c, -s]) @ basis).ravel()
        out[b0 * block:b1 * block, 1] = (np.hstack([-omega * s, -omega * c]) @ basis).ravel()
    return np.ascontiguousarray(out[:n_points])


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
        v = _float_array(_key("values", self.unit), self.values, -limit, limit)
        if v.size != t.size:
            raise ParameterError(_key("values", self.unit),
                                 f"must have as many points as t_s ({t.size}), got {v.size}")
        steps = np.diff(t)
        if not (steps > 0.0).all():
            i = int(np.argmax(steps <= 0.0)) + 1
            raise ParameterError(f"t_s[{i}]", f"must be > t_s[{i - 1}] = {t[i - 1]:g} "
                                 f"(strictly increasing), got {t[i]:g}")
        object.__setattr__(self, "t_s", tuple(t.tolist()))
        object.__setattr__(self, "values", tuple(v.tolist()))

    def compile(self) -> SignalProgram:
        return _program(KIND_SAMPLES, table=np.column_stack([self.t_s, self.values]))

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        t = _times(t)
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
# SPEC 2 defaults of the amplitude fields of a road (unit m); other units have none.
_ROAD_AMPLITUDE_DEFAULTS: dict[str, dict[str, float]] = {"bump": {"height": 0.02}}


def shape_from_mapping(values: Mapping[str, Any], *, field: str, unit: str,
                       duration_s: float, kinds: tuple[str, ...] = ROAD_KINDS) -> Shape:
    """Build a shape from its scenario object, e.g. {"kind": "bump", "height_m": 0.02}.

    ``field`` is the dotted prefix of error messages ("road", "controller.reference"),
    ``unit`` the amplitude unit ("m", "N", "V"), ``duration_s`` the run's length (a chirp
    sweeps over it, an iso8608 table covers it, start_s must lie in it). Left-out fields
    take the defaults of SPEC 2; the amplitude of a non-road waveform is required.
    """
    validate.mapping(field, values)
    validate.choice("unit", unit, tuple(AMPLITUDE_LIMITS))
    duration = validate.number("duration_s", duration_s, 0.0, MAX_TIME_S, lo_open=True)
    kind_field = validate.join(field, "kind")
    if "kind" not in values:
        raise ParameterError(kind_field, f"is required: one of {', '.join(kinds)}")
    cls = _SHAPES[validate.choice(kind_field, values["kind"], kinds)]
    attrs = {_key(f.name, unit): f for f in dataclasses.fields(cls)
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
