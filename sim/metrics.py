"""The metrics of a test (docs/physics.md §14) from its trace (docs/physics.md §17).

The trace is a uniform grid of n samples at ``rate_hz`` (T = 1/rate_hz), so every mean is
the sample mean and every integral a sum times T:

    RMS(x)   = √(Σ x² / n)                     peak(x) = max |x|
    a_w      = Wk-weighted acc_s (sim.weighting, ISO 2631-1 Annex A)
    VDV      = (Σ a_w⁴ · T)^¼  [m/s^1.75]      (ISO 2631-1 6.3.2)
    MTVV     = max over t0 of √( (1/τ)·∫_{t0−τ}^{t0} a_w² dt ),  τ = 1 s, linear
               integration over whole windows of round(rate_hz·τ) samples   (ISO 2631-1 6.3.1)
    crest    = peak |a_w| / RMS(a_w)           (ISO 2631-1 6.2.1)
    f_tire relative to the static tire load (ms + mu)·g        (road holding)
    amplitude ratio and phase lag of a sine tracking test: sim.sinefit

Every value is a finite float; a value that is undefined (a zero RMS under a ratio, a column
holding a non-finite sample, a sine fit with no whole period) leaves its key out.

`TraceAccumulator` computes them without keeping the trace. It takes consecutive rows in any
number at a time, copies them into a block of BLOCK_ROWS rows, and reduces each full block to
state of fixed size: Σx², extremes and finiteness per column, the Wk filter's state (scipy
``sosfilt`` with ``zi``), Σa_w² and Σa_w⁴, the last round(rate_hz·τ) prefix sums of a_w²
for MTVV, the tracking error's Σe², the sine fit's QR factor. Its memory is
O(BLOCK_ROWS + rate_hz·τ) however long the run. The blocks sit at fixed sample positions, so
the arithmetic, and every bit of the result, is the same however the rows were chunked.
`compute_metrics` runs a whole trace through it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from sim import validate
from sim.errors import ParameterError
from sim.sinefit import SineFit
from sim.weighting import RATE_MAX_HZ, RATE_MIN_HZ, wk_filter

TRACE_COLUMNS: tuple[str, ...] = (
    "t", "zr", "zs", "zu", "vs", "vu", "zsusp", "zt", "acc_s", "acc_u", "f_cmd", "f_act",
    "f_meas", "v_coil", "i_coil", "duty", "zsusp_ref", "f_tire",
)
"""The trace columns of docs/physics.md §17, in order; a trace may add columns after them."""

MTVV_WINDOW_S = 1.0
"""τ of the running RMS behind MTVV (ISO 2631-1 6.3.1 recommends 1 s)."""

BLOCK_ROWS = 1024
"""Rows a TraceAccumulator gathers before it reduces them."""

_FREQUENCY_MAX_HZ = 1e5
_MOMENT_COLUMNS = ("acc_s", "zsusp", "zt", "f_tire", "f_act", "v_coil", "i_coil")
"""The columns whose RMS and peak are metrics (acc_s also feeds the Wk figures)."""

_Array = NDArray[np.float64]


@dataclass(frozen=True)
class Tracking:
    """Which trace columns a tracking test compares (position or force control,
    docs/physics.md §10).

    ``reference``: the demanded column, e.g. "zsusp_ref" or "f_cmd"; ``response``: what
    followed it, e.g. "zsusp", "f_meas" or "f_act". ``frequency_hz`` [Hz]: set for a sine
    reference, to get its amplitude ratio and phase lag.
    """

    reference: str
    response: str
    frequency_hz: float | None = None

    def __post_init__(self) -> None:
        for name in ("reference", "response"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value:
                raise ParameterError(
                    f"tracking.{name}",
                    f"must be a trace column name such as zsusp_ref, f_cmd, zsusp, f_meas, "
                    f"got {value!r}",
                )
        if self.frequency_hz is not None:
            f = validate.number(
                "tracking.frequency_hz", self.frequency_hz, 0.0, _FREQUENCY_MAX_HZ, lo_open=True
            )
            object.__setattr__(self, "frequency_hz", f)


def _put(out: dict[str, float], key: str, value: float) -> None:
    if math.isfinite(value):
        out[key] = float(value)


class _Moments:
    """Σx², the count and the extremes of one column, while all its samples are finite."""

    def __init__(self) -> None:
        self.sumsq = 0.0
        self.n = 0
        self.hi = -math.inf
        self.lo = math.inf
        self.finite = True

    def add(self, x: _Array) -> bool:
        """Take the samples x; whether the column is still usable (finite so far)."""
        if self.finite and not np.all(np.isfinite(x)):
            self.finite = False
        if not self.finite:
            return False
        self.sumsq += float(np.dot(x, x))
        self.n += x.size
        self.hi = max(self.hi, float(x.max()))
        self.lo = min(self.lo, float(x.min()))
        return True

    def rms(self) -> float:
        return math.sqrt(self.sumsq / self.n)

    def peak(self) -> float:
        return max(self.hi, -self.lo)


class _Ride:
    """The ISO 2631-1 figures of a_w = Wk(acc_s): Σa_w², Σa_w⁴, peak |a_w| and MTVV.

    MTVV's window sums are differences of the prefix sums c_j = Σ_{i<j} a_w,i², carried from
    block to block in the same order as one np.cumsum over the run; the last `window` of them
    are kept, the window sums ending in the next block need no more.
    """

    def __init__(self, rate: float) -> None:
        self._sos = wk_filter(rate)
        self._zi = np.zeros((self._sos.shape[0], 2))
        self.window = max(1, round(rate * MTVV_WINDOW_S))
        self._tail = np.zeros(1)  # c_0 = 0
        self.n = 0
        self.sum_a2 = 0.0
        self.sum_a4 = 0.0
        self.peak = 0.0
        self.max_window = 0.0

    def add(self, acc: _Array) -> None:
        a_w, self._zi = signal.sosfilt(self._sos, acc, zi=self._zi)
        a2 = a_w * a_w
        self.n += a2.size
        self.sum_a2 += float(a2.sum())
        self.sum_a4 += float(np.dot(a2, a2))
        self.peak = max(self.peak, float(np.max(np.abs(a_w))))
        a2[0] += self._tail[-1]
        c = np.cumsum(a2, out=a2)
        ext = np.concatenate((self._tail, c))
        w = self.window
        if ext.size > w:
            self.max_window = max(self.max_window, float(np.max(ext[w:] - ext[:-w])))
        self._tail = ext[-w:].copy()

    def put(self, out: dict[str, float], rate: float) -> None:
        rms_w = math.sqrt(self.sum_a2 / self.n)
        _put(out, "rms_acc_s_wk", rms_w)
        _put(out, "vdv_acc_s", (self.sum_a4 / rate) ** 0.25)
        w = self.window
        _put(out, "mtvv_acc_s", rms_w if self.n <= w else math.sqrt(self.max_window / w))
        if rms_w > 0.0:
            _put(out, "crest_factor_acc_s", self.peak / rms_w)


class _TrackingError:
    """Σ(response − reference)² over the samples whose reference is finite."""

    def __init__(self) -> None:
        self.sumsq = 0.0
        self.n = 0
        self.finite = True

    def add(self, ref: _Array, resp: _Array) -> None:
        used = np.isfinite(ref)
        error = resp - ref if used.all() else resp[used] - ref[used]
        if not (error.size and self.finite):
            return
        if not np.all(np.isfinite(error)):
            self.finite = False
            return
        self.sumsq += float(np.dot(error, error))
        self.n += error.size


def _check_grid(n: int, first: float, last: float, rate: float) -> None:
    """The trace must span (n − 1)/rate_hz seconds, to half a sample."""
    span = last - first
    if abs(span * rate - (n - 1)) <= 0.5:
        return
    implied = f"; trace.t implies {(n - 1) / span:g} Hz" if span > 0 else ""
    raise ParameterError(
        "rate_hz",
        f"must match trace.t ({n} samples over {span:g} s){implied}, got {rate:g}",
    )


class TraceAccumulator:
    """The metrics of a trace fed as consecutive rows (module docstring).

    ``columns``: the names of a row's columns, in order (the trace layout of the simulator
    or of the network rig; only those the metrics read must be there: t, acc_s, zsusp, zt,
    f_tire, f_act, v_coil, i_coil and the tracking columns). ``rate_hz`` in (0, 100000];
    ``static_tire_load_N`` > 0 (the f_tire ratios' denominator). ``planned_samples``: the
    number of rows the run is to have, which places the sine fit's window (sim.sinefit);
    needed only with ``tracking.frequency_hz``.
    """

    def __init__(self, columns: Sequence[str], *, rate_hz: float, static_tire_load_N: float,
                 tracking: Tracking | None = None, planned_samples: int | None = None) -> None:
        self.rate_hz = validate.number("rate_hz", rate_hz, 0.0, RATE_MAX_HZ, lo_open=True)
        self._load = validate.number("static_tire_load_N", static_tire_load_N, 0.0,
                                     lo_open=True)
        if tracking is not None and not isinstance(tracking, Tracking):
            raise ParameterError("tracking", f"must be a Tracking or None, got {tracking!r}")
        self.columns = tuple(columns)
        wanted = ["t", *_MOMENT_COLUMNS]
        if tracking is not None:
            wanted += [tracking.reference, tracking.response]
        self.reads: tuple[str, ...] = tuple(dict.fromkeys(wanted))
        """The columns read, in the order of the block's rows."""
        for name in self.reads:
            if name not in self.columns:
                known = ", ".join(TRACE_COLUMNS)
                raise ParameterError(f"trace.{name}",
                                     f"is missing; a trace has the columns {known}")
        self._index = np.array([self.columns.index(name) for name in self.reads])
        self._buf = np.empty((len(self.reads), BLOCK_ROWS))
        self._fill = 0
        self._n = 0
        self._t_first = self._t_last = math.nan
        self._t_finite = True
        self._moments = {name: _Moments() for name in _MOMENT_COLUMNS}
        self._ride = _Ride(self.rate_hz) if self.rate_hz >= RATE_MIN_HZ else None
        self._tracking = tracking
        self._error = _TrackingError() if tracking is not None else None
        self._fit: SineFit | None = None
        if tracking is not None and tracking.frequency_hz is not None:
            if planned_samples is None:
                raise ParameterError("planned_samples", "must be given for a sine fit")
            self._fit = SineFit(tracking.frequency_hz, self.rate_hz, planned_samples)

    @property
    def samples(self) -> int:
        """The rows fed so far."""
        return self._n + self._fill

    def add(self, rows: NDArray[np.floating]) -> None:
        """Take the next rows, shape (m, len(columns)); one row may come as 1-D, and the
        empty row of a step() after the end counts as none."""
        a = np.asarray(rows, dtype=np.float64)
        if a.shape == (0,):
            return
        if a.shape == (len(self.columns),):  # one row: the live loop's tick
            self._buf[:, self._fill] = a[self._index]
            self._fill += 1
            if self._fill == BLOCK_ROWS:
                self._reduce(BLOCK_ROWS)
                self._fill = 0
            return
        if a.ndim != 2 or a.shape[1] != len(self.columns):
            raise ParameterError("rows", f"must have shape (n, {len(self.columns)}), got "
                                 f"{a.shape}")
        for i in range(0, a.shape[0], BLOCK_ROWS):
            self._feed(a[i : i + BLOCK_ROWS, self._index].T)

    def result(self, *, airborne_s: float) -> dict[str, float]:
        """The metrics of the rows fed so far; ``airborne_s`` [s] ≥ 0 is passed through.

        Keys, in this order (units of their column unless stated):
        rms_acc_s, peak_acc_s, rms_acc_s_wk, vdv_acc_s [m/s^1.75], mtvv_acc_s,
        crest_factor_acc_s [1]; rms_zsusp, peak_zsusp, rms_zt, peak_zt [m];
        rms_f_tire_rel, peak_f_tire_rel [1] (f_tire / static_tire_load_N);
        rms_f_act, peak_f_act [N]; peak_v_coil [V]; peak_i_coil [A]; airborne_s and
        duration_s = (n − 1)/rate_hz [s]; with tracking: tracking_rms_error, and with its
        frequency_hz: amplitude_ratio [1] and phase_lag_deg [°].

        The state is left as it was: more rows may follow and result() be asked again.
        """
        airborne = validate.number("airborne_s", airborne_s, 0.0)
        state = self
        if self._fill:  # reduce the partial block on a copy
            state = copy.deepcopy(self)
            state._reduce(state._fill)
            state._fill = 0
        return state._metrics(airborne)

    def _feed(self, cols: _Array) -> None:
        """Take consecutive samples of the read columns, shape (len(reads), m)."""
        m, done = cols.shape[1], 0
        while done < m:
            take = min(BLOCK_ROWS - self._fill, m - done)
            self._buf[:, self._fill : self._fill + take] = cols[:, done : done + take]
            self._fill += take
            done += take
            if self._fill == BLOCK_ROWS:
                self._reduce(BLOCK_ROWS)
                self._fill = 0

    def _reduce(self, count: int) -> None:
        """Fold the first `count` rows of the block into the state."""
        block = self._buf[:, :count]
        t = block[0]
        if self._n == 0:
            self._t_first = float(t[0])
        self._t_last = float(t[-1])
        self._t_finite = self._t_finite and bool(np.all(np.isfinite(t)))
        for row, name in enumerate(_MOMENT_COLUMNS, start=1):
            usable = self._moments[name].add(block[row])
            if name == "acc_s" and usable and self._ride is not None:
                self._ride.add(block[row])
        if self._tracking is not None and self._error is not None:
            ref = block[self.reads.index(self._tracking.reference)]
            resp = block[self.reads.index(self._tracking.response)]
            self._error.add(ref, resp)
            if self._fit is not None:
                self._fit.add(self._n, ref, resp)
        self._n += count

    def _metrics(self, airborne: float) -> dict[str, float]:
        n = self._n
        if n == 0:
            raise ParameterError("trace", "must hold at least one sample")
        if not self._t_finite:
            raise ParameterError("trace.t", "must hold only finite times in s")
        _check_grid(n, self._t_first, self._t_last, self.rate_hz)
        out: dict[str, float] = {}
        mo = self._moments
        if mo["acc_s"].finite:
            _put(out, "rms_acc_s", mo["acc_s"].rms())
            _put(out, "peak_acc_s", mo["acc_s"].peak())
            if self._ride is not None:
                self._ride.put(out, self.rate_hz)
        for name in ("zsusp", "zt"):
            if mo[name].finite:
                _put(out, f"rms_{name}", mo[name].rms())
                _put(out, f"peak_{name}", mo[name].peak())
        if mo["f_tire"].finite:
            _put(out, "rms_f_tire_rel", mo["f_tire"].rms() / self._load)
            _put(out, "peak_f_tire_rel", mo["f_tire"].peak() / self._load)
        if mo["f_act"].finite:
            _put(out, "rms_f_act", mo["f_act"].rms())
            _put(out, "peak_f_act", mo["f_act"].peak())
        for name in ("v_coil", "i_coil"):
            if mo[name].finite:
                _put(out, f"peak_{name}", mo[name].peak())
        _put(out, "airborne_s", airborne)
        _put(out, "duration_s", (n - 1) / self.rate_hz)
        if self._error is not None and self._error.finite and self._error.n:
            _put(out, "tracking_rms_error", math.sqrt(self._error.sumsq / self._error.n))
        fit = self._fit.result() if self._fit is not None else None
        if fit is not None:
            _put(out, "amplitude_ratio", fit[0])
            if fit[1] is not None:
                _put(out, "phase_lag_deg", fit[1])
        return out


def _column(trace: Mapping[str, object], name: str, n: int | None) -> _Array:
    """trace[name] as a 1-D float64 array of n samples (any n when None), else raise."""
    field = f"trace.{name}"
    if name not in trace:
        known = ", ".join(TRACE_COLUMNS)
        raise ParameterError(field, f"is missing; a trace has the columns {known}")
    try:
        x = np.asarray(trace[name], dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(field, "must be a series of numbers") from None
    if x.ndim != 1:
        raise ParameterError(field, f"must be a one-dimensional series, got shape {x.shape}")
    if n is not None and x.size != n:
        raise ParameterError(field, f"must have {n} samples like trace.t, got {x.size}")
    return x


def compute_metrics(
    trace: Mapping[str, NDArray[np.floating]],
    *,
    rate_hz: float,
    static_tire_load_N: float,
    airborne_s: float,
    tracking: Tracking | None = None,
) -> dict[str, float]:
    """The metrics of docs/physics.md §14 from a whole trace (SI units) at ``rate_hz``.

    ``trace`` maps column names to series of one length; the keys and their order are those
    of `TraceAccumulator.result`. ``rate_hz`` in (0, 100000]; the Wk figures (rms_acc_s_wk,
    vdv_acc_s, mtvv_acc_s, crest_factor_acc_s) need at least 50 Hz and are left out below
    it. Only the columns used are required: t, acc_s, zsusp, zt, f_tire, f_act, v_coil,
    i_coil and the tracking columns. A column holding a non-finite sample gives no keys (the
    reference of a tracking test may be NaN where unused: those samples are skipped). The
    sine fit's window is placed on this trace's own length.
    """
    validate.mapping("trace", trace)
    t = _column(trace, "t", None)
    n = t.size
    acc = TraceAccumulator(tuple(str(name) for name in trace), rate_hz=rate_hz,
                           static_tire_load_N=static_tire_load_N, tracking=tracking,
                           planned_samples=n)
    cols = [t, *(_column(trace, name, n) for name in acc.reads[1:])]
    for i in range(0, n, BLOCK_ROWS):
        acc._feed(np.stack([c[i : i + BLOCK_ROWS] for c in cols]))
    return acc.result(airborne_s=airborne_s)
