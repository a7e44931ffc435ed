"""A time signal compiled for the numba kernels: kind code, eight parameters, a 2-D table.

The shapes (sim.road, sim.iso8608) compile to a `SignalProgram`; `signal_at` evaluates it
three times per RK4 substep in O(1) (O(log n) for samples) and without allocating. With
τ = t − t0 and the parameters par[0], par[1], …:

    KIND_ZERO     0
    KIND_BUMP     par = [h, t0, t_end, ω]:  (h/2)·(1 − cos ωτ) on [t0, t_end], else 0
    KIND_SINE     par = [a, t0, ω]:         a·sin ωτ for τ ≥ 0, else 0
    KIND_STEP     par = [h, t0, rise, ω]:   (h/2)·(1 − cos ωτ) on the rise, h after, 0 before
    KIND_CHIRP    par = [a, t0, f0, c]:     a·sin(2π·(f0·τ + c·τ²)) for τ ≥ 0, else 0
    KIND_SAMPLES  table rows (t, value):    linear interpolation, 0 outside the points
    KIND_TABLE    par = [t_first, h], table rows (value, d/dt) at t_first + k·h:
                  cubic Hermite between rows, 0 outside

and each derivative is the exact d/dt of its formula (of the interpolant for the tables).
`rate_at` gives the derivative only (the integrator's stages need no value).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim.jit import kernel

Array = npt.NDArray[np.float64]

# Kind codes of SignalProgram; the kernel branches on them.
KIND_ZERO = 0
KIND_BUMP = 1
KIND_SINE = 2
KIND_STEP = 3
KIND_CHIRP = 4
KIND_SAMPLES = 5  # table rows (t, value), linear interpolation
KIND_TABLE = 6  # table rows (value, d/dt) at t = par[0] + k·par[1], cubic Hermite
N_PAR = 8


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


def program(kind_code: int, *par: float, table: Array | None = None) -> SignalProgram:
    """The program of a kind with its leading parameters (the rest 0) and table."""
    p = np.zeros(N_PAR)
    p[: len(par)] = par
    t = np.zeros((1, 2)) if table is None else np.ascontiguousarray(table, dtype=np.float64)
    return SignalProgram(kind_code, p, t)


ZERO_PROGRAM = program(KIND_ZERO)  # no signal: value 0, derivative 0


@kernel
def signal_at(kind_code: int, par: Array, table: Array, t: float) -> tuple[float, float]:
    """Value and time derivative of a compiled signal at t [s] (module docstring).

    Outside its span a signal is 0 with derivative 0, except a step, which holds its height
    after the rise, and sine and chirp, which have no end. A table is 0 beyond its last point
    (an iso8608 road's reaches past the run's end, sim.iso8608).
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


def cosine_table(omega: Array, amplitude: Array, phase: Array, dt: float,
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


def table_at(table: Array, h: float, t: npt.ArrayLike) -> tuple[Array, Array]:
    """`signal_at` of a KIND_TABLE program starting at t = 0, vectorised in numpy: cubic
    Hermite between the rows (value, d/dt) at t = k·h, 0 outside the table."""
    t = np.asarray(t, dtype=np.float64)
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
