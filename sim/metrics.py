"""The metrics of a test (SPEC 5.2), computed from its trace (SPEC 5.1).

The trace is a uniform grid of n samples at ``rate_hz`` (T = 1/rate_hz), so every mean is
the sample mean and every integral a sum times T:

    RMS(x)   = √(Σ x² / n)                     peak(x) = max |x|
    a_w      = Wk-weighted acc_s (sim.weighting, ISO 2631-1 Annex A)
    VDV      = (Σ a_w⁴ · T)^¼  [m/s^1.75]      (ISO 2631-1 6.3.2)
    MTVV     = max over t0 of √( (1/τ)·∫_{t0−τ}^{t0} a_w² dt ),  τ = 1 s, linear
               integration over whole windows of round(rate_hz·τ) samples   (ISO 2631-1 6.3.1)
    crest    = peak |a_w| / RMS(a_w)           (ISO 2631-1 6.2.1)
    f_tire relative to the static tire load (ms + mu)·g        (road holding)

Every value is a finite float; a value that is undefined (a zero RMS under a ratio, a column
holding a non-finite sample, a sine fit with no whole period) leaves its key out.

MTVV is not always ≥ the RMS of the run: when n is not a whole number of windows, the
energy can sit so that no single window averages as high as the whole run does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim import validate
from sim.errors import ParameterError
from sim.weighting import RATE_MAX_HZ, RATE_MIN_HZ, weighted

TRACE_COLUMNS: tuple[str, ...] = (
    "t", "zr", "zs", "zu", "vs", "vu", "zsusp", "zt", "acc_s", "acc_u", "f_cmd", "f_act",
    "f_meas", "v_coil", "i_coil", "duty", "zsusp_ref", "f_tire",
)
"""The trace columns of SPEC 5.1, in order; a trace may add columns after them."""

MTVV_WINDOW_S = 1.0
"""τ of the running RMS behind MTVV (ISO 2631-1 6.3.1 recommends 1 s)."""

_FREQUENCY_MAX_HZ = 1e5
_NEGLIGIBLE = 1e-9
"""A fitted amplitude below this fraction of the signal's largest |value| counts as none."""

_Array = NDArray[np.float64]


@dataclass(frozen=True)
class Tracking:
    """Which trace columns a tracking test compares (position or force control, SPEC 4).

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


def _rms(x: _Array) -> float:
    return math.sqrt(float(np.dot(x, x)) / x.size)


def _peak(x: _Array) -> float:
    return max(float(x.max()), -float(x.min()))


def _put(out: dict[str, float], key: str, value: float) -> None:
    if math.isfinite(value):
        out[key] = float(value)


def _check_grid(t: _Array, rate: float) -> None:
    """The trace must span (n − 1)/rate_hz seconds, to half a sample."""
    n = t.size
    span = float(t[-1] - t[0])
    if abs(span * rate - (n - 1)) <= 0.5:
        return
    implied = f"; trace.t implies {(n - 1) / span:g} Hz" if span > 0 else ""
    raise ParameterError(
        "rate_hz",
        f"must match trace.t ({n} samples over {span:g} s){implied}, got {rate:g}",
    )


def _ride(out: dict[str, float], acc_s: _Array, rate: float) -> None:
    """rms/peak of acc_s and the ISO 2631-1 figures of its Wk-weighted a_w.

    Below weighting.RATE_MIN_HZ the grid cannot carry Wk and those figures are left out.
    """
    _put(out, "rms_acc_s", _rms(acc_s))
    _put(out, "peak_acc_s", _peak(acc_s))
    if rate < RATE_MIN_HZ:
        return
    a_w = weighted(acc_s, rate)
    a2 = a_w * a_w
    n = a2.size
    mean_square = float(a2.sum()) / n
    rms_w = math.sqrt(mean_square)
    _put(out, "rms_acc_s_wk", rms_w)
    _put(out, "vdv_acc_s", (float(np.dot(a2, a2)) / rate) ** 0.25)
    window = max(1, round(rate * MTVV_WINDOW_S))
    if n <= window:
        mtvv = rms_w
    else:
        c = np.empty(n + 1)
        c[0] = 0.0
        np.cumsum(a2, out=c[1:])
        mtvv = math.sqrt(max(0.0, float(np.max(c[window:] - c[:-window]))) / window)
    _put(out, "mtvv_acc_s", mtvv)
    if rms_w > 0.0:
        _put(out, "crest_factor_acc_s", _peak(a_w) / rms_w)


def _sine_fit(
    out: dict[str, float], ref: _Array, resp: _Array, frequency_hz: float, rate: float
) -> None:
    """amplitude_ratio and phase_lag_deg from a·sin(ωt) + b·cos(ωt) + c fitted to each.

    Over the last whole number of periods that fits in the second half of the run. With
    a·sin + b·cos = A·sin(ωt + φ): ratio = A_resp/A_ref, lag = φ_ref − φ_resp in (−180, 180].
    """
    if frequency_hz >= rate / 2.0:
        raise ParameterError(
            "tracking.frequency_hz",
            f"must be > 0 and < rate_hz/2 = {rate / 2.0:g} Hz, got {frequency_hz:g}",
        )
    n = ref.size
    half = n // 2
    periods = math.floor(half * frequency_hz / rate + 1e-9)
    if periods < 1:
        return
    m = min(half, round(periods * rate / frequency_hz))
    r, y = ref[n - m :], resp[n - m :]
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(y))):
        return
    wt = (2.0 * math.pi * frequency_hz / rate) * np.arange(m)
    X = np.column_stack((np.sin(wt), np.cos(wt), np.ones(m)))
    coef, _, rank, _ = np.linalg.lstsq(X, np.column_stack((y, r)), rcond=None)
    if rank < 3:
        return
    amp_y, amp_r = math.hypot(coef[0, 0], coef[1, 0]), math.hypot(coef[0, 1], coef[1, 1])
    if amp_r <= _NEGLIGIBLE * _peak(r):
        return
    _put(out, "amplitude_ratio", amp_y / amp_r)
    if amp_y <= _NEGLIGIBLE * _peak(y):
        return
    lag = math.degrees(math.atan2(coef[1, 1], coef[0, 1]) - math.atan2(coef[1, 0], coef[0, 0]))
    _put(out, "phase_lag_deg", 180.0 - (180.0 - lag) % 360.0)


def _tracking(
    out: dict[str, float], trace: Mapping[str, object], n: int, tracking: Tracking, rate: float
) -> None:
    """tracking_rms_error over the samples where the reference is finite, then the sine fit."""
    ref = _column(trace, tracking.reference, n)
    resp = _column(trace, tracking.response, n)
    finite = np.isfinite(ref)
    if finite.all():
        error = resp - ref
    elif finite.any():
        error = resp[finite] - ref[finite]
    else:
        error = np.empty(0)
    if error.size and np.all(np.isfinite(error)):
        _put(out, "tracking_rms_error", _rms(error))
    if tracking.frequency_hz is not None:
        _sine_fit(out, ref, resp, tracking.frequency_hz, rate)


def compute_metrics(
    trace: Mapping[str, NDArray[np.floating]],
    *,
    rate_hz: float,
    static_tire_load_N: float,
    airborne_s: float,
    tracking: Tracking | None = None,
) -> dict[str, float]:
    """The metrics of SPEC 5.2 from a trace of SPEC 5.1 (SI units) on a grid at ``rate_hz``.

    Keys, in this order (units of their column unless stated):
    rms_acc_s, peak_acc_s, rms_acc_s_wk, vdv_acc_s [m/s^1.75], mtvv_acc_s,
    crest_factor_acc_s [1]; rms_zsusp, peak_zsusp, rms_zt, peak_zt [m];
    rms_f_tire_rel, peak_f_tire_rel [1] (f_tire / ``static_tire_load_N``);
    rms_f_act, peak_f_act [N]; peak_v_coil [V]; peak_i_coil [A];
    airborne_s (passed through) and duration_s = (n − 1)/rate_hz [s], first to last sample;
    with ``tracking``: tracking_rms_error, and with its frequency_hz: amplitude_ratio [1] and
    phase_lag_deg [°] (positive when the response lags).

    ``rate_hz`` in (0, 100000]; the Wk figures (rms_acc_s_wk, vdv_acc_s, mtvv_acc_s,
    crest_factor_acc_s) need at least 50 Hz and are left out below it.
    Only the columns used are required: t, acc_s, zsusp, zt, f_tire, f_act, v_coil, i_coil
    and the tracking columns. A column holding a non-finite sample gives no keys (the
    reference of a tracking test may be NaN where unused: those samples are skipped).
    """
    rate = validate.number("rate_hz", rate_hz, 0.0, RATE_MAX_HZ, lo_open=True)
    load = validate.number("static_tire_load_N", static_tire_load_N, 0.0, lo_open=True)
    airborne = validate.number("airborne_s", airborne_s, 0.0)
    if tracking is not None and not isinstance(tracking, Tracking):
        raise ParameterError("tracking", f"must be a Tracking or None, got {tracking!r}")
    validate.mapping("trace", trace)
    t = _column(trace, "t", None)
    n = t.size
    if n == 0:
        raise ParameterError("trace", "must hold at least one sample")
    if not np.all(np.isfinite(t)):
        raise ParameterError("trace.t", "must hold only finite times in s")
    _check_grid(t, rate)
    names = ("acc_s", "zsusp", "zt", "f_tire", "f_act", "v_coil", "i_coil")
    cols = {name: _column(trace, name, n) for name in names}
    usable = {name: x for name, x in cols.items() if np.all(np.isfinite(x))}

    out: dict[str, float] = {}
    if "acc_s" in usable:
        _ride(out, usable["acc_s"], rate)
    for name in ("zsusp", "zt"):
        if name in usable:
            _put(out, f"rms_{name}", _rms(usable[name]))
            _put(out, f"peak_{name}", _peak(usable[name]))
    if "f_tire" in usable:
        _put(out, "rms_f_tire_rel", _rms(usable["f_tire"]) / load)
        _put(out, "peak_f_tire_rel", _peak(usable["f_tire"]) / load)
    if "f_act" in usable:
        _put(out, "rms_f_act", _rms(usable["f_act"]))
        _put(out, "peak_f_act", _peak(usable["f_act"]))
    for name in ("v_coil", "i_coil"):
        if name in usable:
            _put(out, f"peak_{name}", _peak(usable[name]))
    _put(out, "airborne_s", airborne)
    _put(out, "duration_s", (n - 1) / rate)
    if tracking is not None:
        _tracking(out, trace, n, tracking, rate)
    return out
