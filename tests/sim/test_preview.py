"""sim.preview: the road and reference of a test on its tick grid, min/max-decimated."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.iso8608 import Iso8608
from sim.presets import preset
from sim.preview import MAX_POINTS, bucket_ticks, min_max, preview
from sim.scenario import scenario_from_mapping


def test_a_short_bump_is_the_roads_evaluate_on_the_tick_grid() -> None:
    s = scenario_from_mapping({"road": {"kind": "bump", "height_m": 0.03, "start_s": 0.2},
                               "duration_s": 1.5, "control_rate_hz": 1000})
    p = preview(s)
    assert (p.ticks, p.decimated) == (1501, False)
    t = np.arange(1501) / 1000.0
    np.testing.assert_array_equal(p.t_s, t)
    (zr,) = p.series
    assert (zr.name, zr.unit) == ("zr", "m")
    np.testing.assert_array_equal(zr.values, s.road.evaluate(t)[0])
    # hand-derived: the bump's peak h at t0 + L/(2v) = 0.2 + 0.0075 s, between two ticks
    peak = 0.03 * 0.5 * (1 - math.cos(2 * math.pi * 20 * 0.007 / 0.3))
    assert zr.values.max() == pytest.approx(peak)
    assert zr.values[:200].max() == 0.0


def test_min_max_keeps_each_buckets_extremes_in_their_order() -> None:
    values = np.array([3.0, 1.0, 2.0, 5.0, -1.0, 0.0, 7.0])
    first, second = min_max(values, 3)
    # buckets [3, 1, 2] (min 1 at 1, max 3 at 0), [5, -1, 0] (max at 3, min at 4), [7]
    np.testing.assert_array_equal(first, [3.0, 5.0, 7.0])
    np.testing.assert_array_equal(second, [1.0, -1.0, 7.0])


def test_bucket_size() -> None:
    assert bucket_ticks(2000, 2000) == 1
    assert bucket_ticks(2001, 2000) == 3  # ⌈2001/1000⌉
    assert bucket_ticks(600_001, 2000) == 601


def test_a_decimated_preview_holds_every_buckets_min_and_max() -> None:
    s = scenario_from_mapping({"road": {"kind": "chirp", "amplitude_m": 0.004, "f0_hz": 0.5,
                                        "f1_hz": 40.0}, "duration_s": 20.0,
                               "control_rate_hz": 1000})
    p = preview(s, max_points=500)
    b = bucket_ticks(p.ticks, 500)
    assert p.decimated and b == 81 and p.t_s.size == 2 * math.ceil(20001 / 81) <= 500
    full = s.road.evaluate(np.arange(p.ticks) / 1000.0)[0]
    pairs = p.series[0].values.reshape(-1, 2)
    for i, (a, c) in enumerate(pairs):
        bucket = full[i * b:(i + 1) * b]
        assert {a, c} == {bucket.min(), bucket.max()}
        assert (a == bucket.min()) == (np.argmin(bucket) <= np.argmax(bucket))
    times = p.t_s.reshape(-1, 2)
    np.testing.assert_allclose(times[:, 0], np.arange(times.shape[0]) * b / 1000.0)
    assert times[-1, 1] == 20.0  # the last bucket ends on the last tick


def test_a_15_hz_sine_keeps_its_amplitude_at_2000_points() -> None:
    """A 15 Hz sine at 1 kHz over 60 s: 60 001 ticks in 1000 buckets of 61 ticks (four
    periods each). Plain every-30th-tick sampling would alias it; min/max keeps the peaks.
    The tick grid reaches a peak within half a tick, so max ≥ A·cos(π·f/rate); here the grid
    has the phase π/2 itself (t = 0.15 s), so the peak is A to rounding. (Taking every 200th
    tick instead, three whole periods, would draw a flat line.)"""
    a = 0.002
    s = scenario_from_mapping({"road": {"kind": "sine", "amplitude_m": a, "frequency_hz": 15.0},
                               "duration_s": 60.0, "control_rate_hz": 1000})
    p = preview(s)
    assert p.t_s.size <= MAX_POINTS and p.decimated
    zr = p.series[0].values
    full = s.road.evaluate(np.arange(p.ticks) / 1000.0)[0]
    assert zr.max() == full.max() and zr.min() == full.min()
    assert zr.max() >= a * math.cos(math.pi * 15 / 1000)
    assert zr.max() == pytest.approx(a, rel=1e-9) and zr.min() == pytest.approx(-a, rel=1e-9)


def test_a_position_test_previews_its_reference() -> None:
    s = scenario_from_mapping({**preset("position-step"), "duration_s": 1.5})
    p = preview(s)
    assert [(x.name, x.unit) for x in p.series] == [("zr", "m"), ("zsusp_ref", "m")]
    ref = p.series[1].values
    t = p.t_s
    assert not p.decimated
    assert s.controller.reference is not None
    np.testing.assert_array_equal(ref, s.controller.reference.evaluate(t)[0])
    assert (ref[t < 0.5] == 0.0).all()
    np.testing.assert_allclose(ref[t >= 0.51 + 1e-9], 0.01)  # 10 mm after the 10 ms rise
    np.testing.assert_array_equal(p.series[0].values, 0.0)  # the flat road


@pytest.mark.parametrize(("name", "series", "unit"), [
    ("force-sine-0.5hz", "f_ref", "N"), ("open-loop-5hz", "v_ref", "V")])
def test_force_and_open_loop_tests_preview_their_command(name: str, series: str,
                                                         unit: str) -> None:
    p = preview(scenario_from_mapping(preset(name)))
    assert [(x.name, x.unit) for x in p.series][1] == (series, unit)
    peak = 20.0 if unit == "N" else 14.0
    assert float(np.abs(p.series[1].values).max()) == pytest.approx(peak, rel=1e-3)


def test_the_answer_and_its_bounds() -> None:
    p = preview(scenario_from_mapping({"road": {"kind": "iso8608", "road_class": "C",
                                                "speed_mps": 20.0, "seed": 3},
                                       "duration_s": 4.0}))
    m = p.to_mapping()
    assert set(m) == {"rate_hz", "duration_s", "ticks", "decimated", "t_s", "series"}
    assert len(m["t_s"]) == len(m["series"][0]["values"]) <= MAX_POINTS  # type: ignore[index, arg-type]
    with pytest.raises(ValueError, match="max_points"):
        preview(scenario_from_mapping({}), max_points=1)


def test_an_iso8608_road_is_its_sum_of_cosines_at_the_ticks() -> None:
    """Chunked, with each chunk's phases advanced to its first tick: the same values as the
    road's own sum (Iso8608.profile), and within 1e-6 of its RMS of the run's table."""
    s = scenario_from_mapping({"road": {"kind": "iso8608", "road_class": "D",
                                        "speed_mps": 25.0, "seed": 11},
                               "duration_s": 1.9, "control_rate_hz": 1000})
    assert isinstance(s.road, Iso8608)
    p = preview(s)
    assert not p.decimated
    t = np.arange(1901) / 1000.0
    exact = s.road.profile(t)[0]
    zr = p.series[0].values
    np.testing.assert_allclose(zr, exact, rtol=0, atol=1e-12)
    np.testing.assert_allclose(zr, s.road.evaluate(t)[0], rtol=0, atol=1e-6 * float(np.std(zr)))
    assert zr[0] == pytest.approx(0.0, abs=1e-12)  # the road starts at rest
    long = scenario_from_mapping({"road": {"kind": "iso8608", "road_class": "D",
                                           "speed_mps": 25.0, "seed": 11},
                                  "duration_s": 12.0, "control_rate_hz": 1000})
    d = preview(long)
    assert d.decimated and bucket_ticks(d.ticks, MAX_POINTS) == 13  # 924 buckets
    whole = long.road.profile(np.arange(d.ticks) / 1000.0)[0]  # type: ignore[attr-defined]
    assert d.series[0].values.max() == pytest.approx(whole.max(), abs=1e-12)
    assert d.series[0].values.min() == pytest.approx(whole.min(), abs=1e-12)


def test_the_same_signals_are_not_computed_twice() -> None:
    s = scenario_from_mapping({"road": {"kind": "sine", "amplitude_m": 0.001,
                                        "frequency_hz": 2.0}, "duration_s": 0.5})
    renamed = scenario_from_mapping({"name": "other", "road": {"kind": "sine",
                                     "amplitude_m": 0.001, "frequency_hz": 2.0},
                                     "duration_s": 0.5, "plant": "linear"})
    assert preview(renamed) is preview(s)
