"""docs/physics.md §14 metrics from a trace, against values derived by hand."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from sim.errors import ParameterError
from sim.metrics import TRACE_COLUMNS, Tracking, compute_metrics
from sim.weighting import wk_response

RATE = 1000.0
LOAD = 92.1

BASE_KEYS = {
    "rms_acc_s", "peak_acc_s", "rms_acc_s_wk", "vdv_acc_s", "mtvv_acc_s",
    "crest_factor_acc_s", "rms_zsusp", "peak_zsusp", "rms_zt", "peak_zt", "rms_f_tire_rel",
    "peak_f_tire_rel", "rms_f_act", "peak_f_act", "peak_v_coil", "peak_i_coil", "airborne_s",
    "duration_s",
}


Series = NDArray[np.float64]


def make_trace(n: int, rate: float = RATE, **cols: Series) -> dict[str, Series]:
    """All columns of docs/physics.md §17, zero unless given; acc_s a small 6.3 Hz sine so Wk
    is defined."""
    t = np.arange(n) / rate
    trace = {c: np.zeros(n) for c in TRACE_COLUMNS}
    trace["t"] = t
    trace["acc_s"] = 0.1 * np.sin(2 * np.pi * 6.3 * t)
    trace["zsusp_ref"] = np.full(n, np.nan)
    trace.update(cols)
    return trace


def metrics(trace: dict[str, Series], rate: float = RATE,
            tracking: Tracking | None = None, airborne_s: float = 0.0) -> dict[str, float]:
    return compute_metrics(trace, rate_hz=rate, static_tire_load_N=LOAD,
                           airborne_s=airborne_s, tracking=tracking)


def test_trace_columns_are_spec_5_1_in_order() -> None:
    assert TRACE_COLUMNS == (
        "t", "zr", "zs", "zu", "vs", "vu", "zsusp", "zt", "acc_s", "acc_u", "f_cmd", "f_act",
        "f_meas", "v_coil", "i_coil", "duty", "zsusp_ref", "f_tire",
    )


# ---------------------------------------------------------------- RMS and peak


@settings(max_examples=50, deadline=None)
@given(amplitude=st.floats(1e-6, 1e3), periods=st.integers(1, 200))
def test_rms_of_a_sine_is_amplitude_over_root_two(amplitude: float, periods: int) -> None:
    # n samples over exactly `periods` periods: Σ sin² = n/2 exactly (for 2·periods ≠ 0 mod n).
    n = 2000
    t = np.arange(n) / RATE
    x = amplitude * np.sin(2 * np.pi * (periods * RATE / n) * t + 0.3)
    m = metrics(make_trace(n, zsusp=x, f_act=x))
    assert m["rms_zsusp"] == pytest.approx(amplitude / math.sqrt(2), rel=1e-12)
    assert m["rms_f_act"] == pytest.approx(amplitude / math.sqrt(2), rel=1e-12)
    assert m["peak_zsusp"] <= amplitude * (1 + 1e-12)


def test_peak_is_the_largest_magnitude_of_either_sign() -> None:
    n = 1000
    zt = np.zeros(n)
    zt[100], zt[700] = 0.004, -0.009
    v = np.zeros(n)
    v[3] = -14.0
    i = np.zeros(n)
    i[4] = 2.5
    m = metrics(make_trace(n, zt=zt, v_coil=v, i_coil=i))
    assert m["peak_zt"] == 0.009
    assert m["rms_zt"] == pytest.approx(math.sqrt((0.004**2 + 0.009**2) / n), rel=1e-12)
    assert m["peak_v_coil"] == 14.0
    assert m["peak_i_coil"] == 2.5


def test_rms_acc_s_is_unweighted_and_peak_acc_s_its_largest_magnitude() -> None:
    n = 2000
    acc = np.tile([3.0, -3.0, 4.0, -4.0], n // 4)
    m = metrics(make_trace(n, acc_s=acc))
    assert m["rms_acc_s"] == pytest.approx(math.sqrt(12.5), rel=1e-12)
    assert m["peak_acc_s"] == 4.0


def test_relative_tire_load_by_hand() -> None:
    # A ±46.05 N square wave with a single 92.1 N spike: RMS² = (999·46.05² + 92.1²)/1000.
    n = 1000
    f_tire = np.where(np.arange(n) % 2 == 0, 46.05, -46.05)
    f_tire[10] = -92.1
    m = metrics(make_trace(n, f_tire=f_tire))
    expected = math.sqrt((999 * 46.05**2 + 92.1**2) / n) / 92.1
    assert m["rms_f_tire_rel"] == pytest.approx(expected, rel=1e-12)
    assert m["peak_f_tire_rel"] == pytest.approx(1.0, rel=1e-15)


# ---------------------------------------------------------------- ISO 2631-1 figures


def test_weighted_rms_and_vdv_of_a_steady_sine_match_the_closed_form() -> None:
    # acc = A·sin(ωt) → a_w ≈ A·|Wk|·sin(ωt + φ) after a short transient:
    # RMS = A·|Wk|/√2,  VDV = (∫ a_w⁴ dt)^¼ = A·|Wk|·(3·T/8)^¼   (mean of sin⁴ is 3/8).
    n = 60_000
    t = np.arange(n) / RATE
    amplitude = 2.0
    gain = abs(wk_response(np.array([6.3]))[0])
    m = metrics(make_trace(n, acc_s=amplitude * np.sin(2 * np.pi * 6.3 * t)))
    duration = n / RATE
    assert m["rms_acc_s_wk"] == pytest.approx(amplitude * gain / math.sqrt(2), rel=1e-3)
    assert m["vdv_acc_s"] == pytest.approx(amplitude * gain * (3 * duration / 8) ** 0.25,
                                           rel=1e-3)
    assert m["crest_factor_acc_s"] >= math.sqrt(2) * (1 - 1e-3)
    assert m["crest_factor_acc_s"] < 1.5
    assert m["mtvv_acc_s"] == pytest.approx(m["rms_acc_s_wk"], rel=0.02)


def test_vdv_grows_with_the_fourth_root_of_duration_and_rms_does_not() -> None:
    def run(seconds: int) -> dict[str, float]:
        n = int(seconds * RATE)
        t = np.arange(n) / RATE
        return metrics(make_trace(n, acc_s=np.sin(2 * np.pi * 4.0 * t)))

    short, long = run(20), run(80)
    assert long["vdv_acc_s"] / short["vdv_acc_s"] == pytest.approx(4**0.25, rel=2e-3)
    assert long["rms_acc_s_wk"] == pytest.approx(short["rms_acc_s_wk"], rel=2e-3)


def test_mtvv_of_a_short_burst_is_root_ten_times_rms_of_a_ten_second_run() -> None:
    # All weighted energy E inside one 1 s window: MTVV² = E/1 s, RMS² = E/10 s.
    n = 10_000
    t = np.arange(n) / RATE
    burst = np.where((t >= 3.0) & (t < 3.5), np.sin(2 * np.pi * 6.3 * (t - 3.0)), 0.0)
    m = metrics(make_trace(n, acc_s=burst))
    assert m["mtvv_acc_s"] / m["rms_acc_s_wk"] == pytest.approx(math.sqrt(10), rel=1e-3)
    assert m["crest_factor_acc_s"] > 3.0


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), windows=st.integers(1, 4), scale=st.floats(1e-3, 1e3))
def test_mtvv_is_at_least_rms_over_whole_windows(seed: int, windows: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    n = windows * int(RATE)
    acc = scale * rng.standard_normal(n) * rng.uniform(0, 1, n) ** 3  # uneven in time
    m = metrics(make_trace(n, acc_s=acc))
    assert m["mtvv_acc_s"] >= m["rms_acc_s_wk"] * (1 - 1e-12)


def test_mtvv_of_a_run_shorter_than_one_second_is_its_rms() -> None:
    m = metrics(make_trace(700))
    assert m["mtvv_acc_s"] == m["rms_acc_s_wk"]


# ---------------------------------------------------------------- tracking


def sine_pair(n: int, f_hz: float, ratio: float, lag_deg: float, offset: float = 0.0
              ) -> tuple[Series, Series]:
    wt = 2 * np.pi * f_hz * np.arange(n) / RATE
    return 0.01 * np.sin(wt), 0.01 * ratio * np.sin(wt - math.radians(lag_deg)) + offset


def test_amplitude_ratio_and_phase_lag_of_a_delayed_scaled_sine() -> None:
    ref, resp = sine_pair(5000, 1.0, 0.5, 30.0, offset=0.002)
    m = metrics(make_trace(5000, zsusp_ref=ref, zsusp=resp),
                tracking=Tracking("zsusp_ref", "zsusp", 1.0))
    assert m["amplitude_ratio"] == pytest.approx(0.5, rel=1e-9)
    assert m["phase_lag_deg"] == pytest.approx(30.0, abs=1e-7)


@pytest.mark.parametrize(("lag", "expected"), [(-45.0, -45.0), (179.5, 179.5), (-179.5, -179.5),
                                               (200.0, -160.0), (-200.0, 160.0), (359.0, -1.0)])
def test_phase_lag_is_wrapped_into_minus_180_to_180(lag: float, expected: float) -> None:
    ref, resp = sine_pair(4000, 5.0, 2.0, lag)
    m = metrics(make_trace(4000, f_cmd=ref, f_act=resp), tracking=Tracking("f_cmd", "f_act", 5.0))
    assert m["phase_lag_deg"] == pytest.approx(expected, abs=1e-7)


@pytest.mark.parametrize("lag", [180.0, -180.0, 540.0])
def test_phase_lag_of_an_inverted_sine_is_half_a_turn(lag: float) -> None:
    # At the branch cut rounding may land on either side: compare on the circle.
    ref, resp = sine_pair(4000, 5.0, 1.0, lag)
    m = metrics(make_trace(4000, f_cmd=ref, f_act=resp), tracking=Tracking("f_cmd", "f_act", 5.0))
    assert -180.0 < m["phase_lag_deg"] <= 180.0
    assert abs(abs(m["phase_lag_deg"]) - 180.0) < 1e-7


@settings(max_examples=60, deadline=None)
@given(f_hz=st.floats(0.5, 200.0), ratio=st.floats(0.01, 100.0), lag=st.floats(-179.0, 179.0))
def test_sine_fit_recovers_any_ratio_and_lag(f_hz: float, ratio: float, lag: float) -> None:
    ref, resp = sine_pair(5000, f_hz, ratio, lag, offset=0.003)
    m = metrics(make_trace(5000, f_cmd=ref, f_meas=resp),
                tracking=Tracking("f_cmd", "f_meas", f_hz))
    assert m["amplitude_ratio"] == pytest.approx(ratio, rel=1e-7)
    assert m["phase_lag_deg"] == pytest.approx(lag, abs=1e-5)


def test_sine_fit_uses_only_the_steady_second_half() -> None:
    n = 6000
    ref, resp = sine_pair(n, 2.0, 0.8, 60.0)
    resp[: n // 2] = 5.0 * np.cos(np.arange(n // 2))  # a wild transient in the first half
    m = metrics(make_trace(n, zsusp_ref=ref, zsusp=resp),
                tracking=Tracking("zsusp_ref", "zsusp", 2.0))
    assert m["amplitude_ratio"] == pytest.approx(0.8, rel=1e-9)
    assert m["phase_lag_deg"] == pytest.approx(60.0, abs=1e-7)


def test_tracking_error_of_identical_signals_is_zero() -> None:
    ref, _ = sine_pair(3000, 3.0, 1.0, 0.0)
    m = metrics(make_trace(3000, zsusp_ref=ref, zsusp=ref.copy()),
                tracking=Tracking("zsusp_ref", "zsusp", 3.0))
    assert m["tracking_rms_error"] == 0.0
    assert m["amplitude_ratio"] == pytest.approx(1.0, rel=1e-12)
    assert m["phase_lag_deg"] == pytest.approx(0.0, abs=1e-9)


def test_tracking_error_skips_samples_where_the_reference_is_nan() -> None:
    n = 2000
    ref = np.full(n, np.nan)
    ref[500:] = 0.01
    resp = np.full(n, 7.0)  # far off where the reference is unused
    resp[500:] = 0.01 - 0.003
    m = metrics(make_trace(n, zsusp_ref=ref, zsusp=resp), tracking=Tracking("zsusp_ref", "zsusp"))
    assert m["tracking_rms_error"] == pytest.approx(0.003, rel=1e-9)


# ---------------------------------------------------------------- keys present / absent


def test_keys_without_tracking_and_json_safety() -> None:
    m = metrics(make_trace(3001), airborne_s=0.25)
    assert set(m) == BASE_KEYS
    assert all(type(v) is float and math.isfinite(v) for v in m.values())
    json.dumps(m, allow_nan=False)
    assert m["airborne_s"] == 0.25
    assert m["duration_s"] == pytest.approx(3.0, rel=1e-12)  # t = 0 … 3 s at 1 kHz


def test_keys_with_tracking() -> None:
    ref, resp = sine_pair(3000, 2.0, 1.0, 10.0)
    trace = make_trace(3000, f_cmd=ref, f_act=resp)
    plain = metrics(trace, tracking=Tracking("f_cmd", "f_act"))
    assert set(plain) == BASE_KEYS | {"tracking_rms_error"}
    sine = metrics(trace, tracking=Tracking("f_cmd", "f_act", 2.0))
    assert set(sine) == BASE_KEYS | {"tracking_rms_error", "amplitude_ratio", "phase_lag_deg"}


def test_undefined_values_leave_their_key_out() -> None:
    n = 2000
    quiet = metrics(make_trace(n, acc_s=np.zeros(n), v_coil=np.full(n, np.nan)))
    assert "crest_factor_acc_s" not in quiet  # 0/0
    assert "peak_v_coil" not in quiet  # column not measured
    assert quiet["rms_acc_s_wk"] == 0.0
    # A whole period of 0.3 Hz (3.3 s) does not fit in the second half of a 2 s run.
    ref, resp = sine_pair(n, 0.3, 1.0, 0.0)
    short = metrics(make_trace(n, zsusp_ref=ref, zsusp=resp),
                    tracking=Tracking("zsusp_ref", "zsusp", 0.3))
    assert "tracking_rms_error" in short
    assert "amplitude_ratio" not in short and "phase_lag_deg" not in short
    # A constant reference has no amplitude; an unused (all-NaN) reference no error.
    flat = metrics(make_trace(n, f_cmd=np.full(n, 5.0)), tracking=Tracking("f_cmd", "f_act", 2.0))
    assert "amplitude_ratio" not in flat and "phase_lag_deg" not in flat
    unused = metrics(make_trace(n), tracking=Tracking("zsusp_ref", "zsusp", 2.0))
    assert not {"tracking_rms_error", "amplitude_ratio", "phase_lag_deg"} & set(unused)


def test_zero_response_has_a_ratio_but_no_phase() -> None:
    ref, _ = sine_pair(2000, 5.0, 1.0, 0.0)
    m = metrics(make_trace(2000, f_cmd=ref), tracking=Tracking("f_cmd", "f_act", 5.0))
    assert m["amplitude_ratio"] == 0.0
    assert "phase_lag_deg" not in m


def test_weighted_figures_need_a_rate_wk_can_live_at() -> None:
    m = metrics(make_trace(100, rate=20.0), rate=20.0)
    assert set(m) == BASE_KEYS - {"rms_acc_s_wk", "vdv_acc_s", "mtvv_acc_s",
                                  "crest_factor_acc_s"}


# ---------------------------------------------------------------- bad input


def test_missing_column_names_it() -> None:
    trace = make_trace(100)
    del trace["acc_s"]
    with pytest.raises(ParameterError, match=r"trace\.acc_s: is missing"):
        metrics(trace)
    with pytest.raises(ParameterError, match=r"trace\.position_ref: is missing"):
        metrics(make_trace(100), tracking=Tracking("position_ref", "zsusp"))


def test_column_of_wrong_length_or_shape_is_refused() -> None:
    with pytest.raises(ParameterError, match=r"trace\.zt: must have 100 samples"):
        metrics(make_trace(100, zt=np.zeros(99)))
    with pytest.raises(ParameterError, match=r"trace\.zt: must be a one-dimensional"):
        metrics(make_trace(100, zt=np.zeros((100, 2))))
    with pytest.raises(ParameterError, match=r"trace: must hold at least one sample"):
        metrics(make_trace(0))


def test_rate_must_match_the_time_column() -> None:
    with pytest.raises(ParameterError, match=r"rate_hz: must match trace\.t.*implies 500 Hz"):
        metrics(make_trace(1000, rate=500.0), rate=1000.0)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"rate_hz": 0.0}, "rate_hz"),
    ({"rate_hz": math.nan}, "rate_hz"),
    ({"static_tire_load_N": 0.0}, "static_tire_load_N"),
    ({"static_tire_load_N": -92.1}, "static_tire_load_N"),
    ({"airborne_s": -0.1}, "airborne_s"),
])
def test_scalar_arguments_are_validated(kwargs: dict[str, float], field: str) -> None:
    args = {"rate_hz": RATE, "static_tire_load_N": LOAD, "airborne_s": 0.0} | kwargs
    with pytest.raises(ParameterError, match=field):
        compute_metrics(make_trace(100), rate_hz=args["rate_hz"],
                        static_tire_load_N=args["static_tire_load_N"],
                        airborne_s=args["airborne_s"])


def test_tracking_fields_are_validated() -> None:
    with pytest.raises(ParameterError, match=r"tracking\.reference"):
        Tracking("", "zsusp")
    with pytest.raises(ParameterError, match=r"tracking\.frequency_hz: must be > 0"):
        Tracking("zsusp_ref", "zsusp", 0.0)
    with pytest.raises(ParameterError, match=r"tracking\.frequency_hz.*< rate_hz/2 = 500"):
        metrics(make_trace(100), tracking=Tracking("f_cmd", "f_act", 600.0))
