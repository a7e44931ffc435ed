"""The ISO 8608 random road: a sum of cosines of class A-H, tabulated for the kernel.

    zr(t) = Σ Aᵢ·(cos(2π·nᵢ·V·t + φᵢ) − cos φᵢ),  Aᵢ = √(2·Gd(nᵢ)·Δnᵢ),
    Gd(n) = Gd(n0)·(n/n0)^−2 [m³]   (ISO 8608, class centre Gd(n0), n0 = 0.1 cycles/m)

(docs/physics.md §8). compile() tabulates value and d/dt over the run and a margin; the
kernel interpolates the table (sim.signalprogram, KIND_TABLE).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from sim import validate
from sim.errors import ParameterError
from sim.shape import MAX_SPEED_MPS, MAX_TIME_S, Array, Shape, as_times
from sim.signalprogram import KIND_TABLE, SignalProgram, cosine_table, program, table_at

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
        t = as_times(t)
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
        table = cosine_table(2.0 * math.pi * n * self.speed_mps, amplitude, phase, dt,
                             n_points)
        table[:, 0] -= amplitude @ np.cos(phase)
        table.flags.writeable = False
        return table

    def compile(self) -> SignalProgram:
        return program(KIND_TABLE, 0.0, self.table_step_s, table=self._table.copy())

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        return table_at(self._table, self.table_step_s, t)
