"""Road profiles and reference waveforms (docs/physics.md §8, §15): formulas, compiled kernel,
checks."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from sim.errors import ParameterError
from sim.iso8608 import ISO8608_GD_N0_M3, TABLE_MARGIN_S
from sim.road import (
    ROAD_KINDS,
    WAVEFORM_KINDS,
    Bump,
    Chirp,
    Iso8608,
    Samples,
    Sine,
    Step,
    shape_from_mapping,
)
from sim.shape import Shape
from sim.signalprogram import KIND_ZERO, ZERO_PROGRAM, signal_at


def road(values: dict[str, Any], duration_s: float = 3.0) -> Shape:
    return shape_from_mapping(values, field="road", unit="m", duration_s=duration_s)


def compiled(shape: Shape, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = shape.compile()
    out = np.array([signal_at(p.kind_code, p.par, p.table, float(x)) for x in t])
    return out[:, 0], out[:, 1]


THESIS_BUMP = {"kind": "bump", "height_m": 0.02, "length_m": 0.30, "speed_mps": 20.0,
               "start_s": 0.5}
# One shape per kind and unit, with the span of times worth looking at.
EXAMPLES: list[tuple[Shape, float, float]] = [
    (road(THESIS_BUMP), 0.45, 0.53),
    (road({"kind": "sine", "amplitude_m": 0.002, "frequency_hz": 15.0, "start_s": 0.1}),
     0.0, 1.0),
    (road({"kind": "step", "height_m": 0.01, "start_s": 0.2, "rise_s": 0.05}), 0.1, 0.4),
    (road({"kind": "chirp", "amplitude_m": 0.005, "f0_hz": 0.5, "f1_hz": 20.0,
           "start_s": 0.25}), 0.0, 3.1),
    (road({"kind": "iso8608", "road_class": "D", "speed_mps": 15.0, "seed": 7}), 0.0, 4.0),
    (road({"kind": "samples", "t_s": [0.1, 0.3, 0.4, 1.0], "zr_m": [0.0, 0.01, -0.005, 0.0]}),
     0.0, 1.2),
    (shape_from_mapping({"kind": "sine", "amplitude_N": 20.0, "frequency_hz": 0.5},
                        field="controller.reference", unit="N", duration_s=10.0), 0.0, 10.0),
    (shape_from_mapping({"kind": "step", "height_V": -7.0, "start_s": 1.0},
                        field="controller.voltage", unit="V", duration_s=3.0), 0.9, 1.1),
]
IDS = [f"{s.kind}-{s.unit}" for s, _, _ in EXAMPLES]


# --- formulas against hand values ------------------------------------------------------------

def test_bump_peak_middle_zero_outside_and_peak_velocity() -> None:
    bump = road(THESIS_BUMP)
    assert isinstance(bump, Bump)
    t_mid = 0.5 + 0.30 / 20.0 / 2
    value, rate = bump.evaluate(np.array([0.4999, 0.5, t_mid, 0.5 + 0.015, 0.5151, 2.0]))
    np.testing.assert_allclose(value, [0.0, 0.0, 0.02, 0.0, 0.0, 0.0], atol=1e-15)
    assert rate[0] == rate[-1] == 0.0
    peak = math.pi * 0.02 * 20.0 / 0.30  # π·h·v/L ≈ 4.19 m/s
    _, rate_quarter = bump.evaluate(np.array([0.5 + 0.015 / 4]))
    assert rate_quarter[0] == pytest.approx(peak, rel=1e-12)
    _, fine = bump.evaluate(np.linspace(0.49, 0.52, 30001))
    assert fine.max() == pytest.approx(peak, rel=1e-6)
    assert fine.min() == pytest.approx(-peak, rel=1e-6)


def test_sine_rms_over_whole_periods_and_start() -> None:
    a, f, t0 = 0.002, 15.0, 0.1
    sine = road({"kind": "sine", "amplitude_m": a, "frequency_hz": f, "start_s": t0})
    t = t0 + np.arange(3000) * (4.0 / f / 3000)  # four whole periods, end point excluded
    value, _ = sine.evaluate(t)
    assert math.sqrt(np.mean(value**2)) == pytest.approx(a / math.sqrt(2.0), rel=1e-12)
    before, _ = sine.evaluate(np.array([0.0, 0.0999]))
    assert (before == 0.0).all()
    crest, _ = sine.evaluate(np.array([t0 + 1.0 / (4 * f)]))
    assert crest[0] == pytest.approx(a, rel=1e-12)


def test_step_ramps_to_height_and_holds() -> None:
    h, t0, rise = 0.01, 0.2, 0.05
    step = road({"kind": "step", "height_m": h, "start_s": t0, "rise_s": rise})
    value, rate = step.evaluate(np.array([0.0, t0, t0 + rise / 2, t0 + rise, 0.3, 100.0]))
    np.testing.assert_allclose(value, [0.0, 0.0, h / 2, h, h, h], rtol=1e-12, atol=1e-17)
    assert rate[2] == pytest.approx(h * math.pi / (2 * rise), rel=1e-12)  # steepest at mid-rise
    assert rate[0] == rate[4] == rate[5] == 0.0
    # the documented default (docs/physics.md §8)
    assert road({"kind": "step", "height_m": h}).to_mapping()["rise_s"] == 0.01


def test_chirp_instantaneous_frequency_from_zero_crossings() -> None:
    f0, f1, t0, duration = 1.0, 21.0, 0.5, 10.5
    chirp = road({"kind": "chirp", "amplitude_m": 0.003, "f0_hz": f0, "f1_hz": f1,
                  "start_s": t0}, duration_s=duration)
    assert isinstance(chirp, Chirp)
    t = np.linspace(t0 + 1e-9, duration, 2_000_001)
    value, _ = chirp.evaluate(t)
    i = np.nonzero(np.signbit(value[:-1]) != np.signbit(value[1:]))[0]
    # Linear interpolation of each crossing, then half a period between neighbours.
    crossings = t[i] - value[i] * (t[i + 1] - t[i]) / (value[i + 1] - value[i])
    measured = 0.5 / np.diff(crossings)
    expected = f0 + (f1 - f0) * ((crossings[:-1] + crossings[1:]) / 2 - t0) / (duration - t0)
    np.testing.assert_allclose(measured, expected, rtol=2e-4)
    assert measured[-1] == pytest.approx(f1, rel=2e-3)
    # Like a sine it has no end: a tick past duration_s reads the continued sweep, no jump.
    end, _ = compiled(chirp, np.array([duration, duration + 1e-9]))
    assert abs(end[1] - end[0]) < 1e-9 * 2 * math.pi * f1 * 0.003 * 2


def test_samples_interpolation_slope_and_outside() -> None:
    s = road({"kind": "samples", "t_s": [0.1, 0.3, 0.4, 1.0], "zr_m": [0.0, 0.01, -0.005, 0.0]})
    assert isinstance(s, Samples)
    value, rate = s.evaluate(np.array([0.05, 0.1, 0.2, 0.3, 0.35, 0.7, 1.0, 1.01]))
    np.testing.assert_allclose(value, [0.0, 0.0, 0.005, 0.01, 0.0025, -0.0025, 0.0, 0.0],
                               atol=1e-15)
    # Slopes of [0.1, 0.3), [0.3, 0.4), [0.4, 1.0]; at a knot, the segment to its right.
    np.testing.assert_allclose(rate, [0.0, 0.05, 0.05, -0.15, -0.15, 0.005 / 0.6,
                                      0.005 / 0.6, 0.0], rtol=1e-12)


def test_zero_program() -> None:
    assert ZERO_PROGRAM.kind_code == KIND_ZERO
    for t in (0.0, 1.0, 1e4):
        assert signal_at(ZERO_PROGRAM.kind_code, ZERO_PROGRAM.par, ZERO_PROGRAM.table, t) == (
            0.0, 0.0)


# --- derivative and compiled evaluation, every kind -----------------------------------------

@pytest.mark.parametrize(("shape", "lo", "hi"), EXAMPLES, ids=IDS)
def test_derivative_is_the_central_difference_of_the_value(
    shape: Shape, lo: float, hi: float
) -> None:
    t = np.random.default_rng(0).uniform(lo, hi, 400)
    h = 1e-6
    if isinstance(shape, Samples):  # keep clear of the slope changes at the knots
        t = t[np.min(np.abs(t[:, None] - np.asarray(shape.t_s)), axis=1) > 10 * h]
    if isinstance(shape, Sine | Chirp | Step):
        t = t[np.abs(t - shape.start_s) > 10 * h]
    _, rate = shape.evaluate(t)
    up, _ = shape.evaluate(t + h)
    down, _ = shape.evaluate(t - h)
    scale = np.abs(rate).max()
    assert scale > 0.0
    np.testing.assert_allclose((up - down) / (2 * h), rate, rtol=0, atol=2e-6 * scale)


@pytest.mark.parametrize(("shape", "lo", "hi"), EXAMPLES, ids=IDS)
def test_evaluate_agrees_with_signal_at(shape: Shape, lo: float, hi: float) -> None:
    program = shape.compile()
    t = np.concatenate([np.linspace(lo - 1.0, hi + 1.0, 1001), [lo, hi, 0.0]])
    if isinstance(shape, Bump):
        t = np.concatenate([t, [shape.start_s, shape.end_s]])
    if isinstance(shape, Samples):
        t = np.concatenate([t, shape.t_s])
    value, rate = shape.evaluate(t)
    k_value, k_rate = compiled(shape, t)
    assert program.par.shape == (8,)
    assert np.abs(value).max() > 0.0
    np.testing.assert_allclose(k_value, value, rtol=1e-12, atol=1e-12 * np.abs(value).max())
    np.testing.assert_allclose(k_rate, rate, rtol=1e-12, atol=1e-12 * np.abs(rate).max())


# --- ISO 8608 --------------------------------------------------------------------------------

@pytest.mark.parametrize(("road_class", "speed_mps"), [("C", 20.0), ("E", 8.0)])
def test_iso8608_psd_matches_gd_over_the_central_decade(road_class: str,
                                                        speed_mps: float) -> None:
    r = road({"kind": "iso8608", "road_class": road_class, "speed_mps": speed_mps, "seed": 1},
             duration_s=120.0)
    fs = 200.0
    z, _ = r.evaluate(np.arange(0.0, 120.0, 1.0 / fs))
    # One-sided PSD [m²/Hz] at a resolution of 0.025 cycles/m (0.5 Hz at 20 m/s).
    f, psd_t = signal.welch(z, fs=fs, nperseg=round(fs * 40.0 / speed_mps))
    n = f / speed_mps  # temporal to spatial: n = f/V, Gd(n) = V·G(f)
    gd = psd_t * speed_mps
    band = (n >= 0.1) & (n <= 1.0)
    assert band.sum() >= 30
    ratio = gd[band] / (ISO8608_GD_N0_M3[road_class] * (n[band] / 0.1) ** -2.0)
    assert ratio.min() > 0.8 and ratio.max() < 1.25  # a factor 2 anywhere fails
    assert abs(math.exp(np.mean(np.log(ratio))) - 1.0) < 0.06


def test_iso8608_class_centres_not_limits() -> None:
    centres = [16, 64, 256, 1024, 4096, 16384, 65536, 262144]
    assert [ISO8608_GD_N0_M3[c] for c in "ABCDEFGH"] == pytest.approx(
        [x * 1e-6 for x in centres], rel=1e-15)


def test_iso8608_variance_is_the_integral_of_gd_and_starts_at_zero() -> None:
    r = road({"kind": "iso8608", "road_class": "C", "speed_mps": 20.0})
    assert isinstance(r, Iso8608)
    n, amplitude, _ = r.components_table()
    n_min, n_max = r.band_cycles_per_m
    assert (n_min, n_max) == (0.011, 2.83)
    # ∫ Gd(n0)·(n/n0)^−2 dn over the band = Gd(n0)·n0²·(1/n_min − 1/n_max)
    integral = 256e-6 * 0.1**2 * (1.0 / n_min - 1.0 / n_max)
    assert float(np.sum(amplitude**2) / 2) == pytest.approx(integral, rel=1e-12)
    assert n.min() > n_min and n.max() < n_max
    value, _ = r.evaluate(np.array([0.0]))
    assert abs(value[0]) < 1e-15


def test_iso8608_reproducible_from_seed() -> None:
    def make(seed: int) -> Shape:
        return road({"kind": "iso8608", "road_class": "B", "speed_mps": 25.0, "seed": seed})

    a, b, c = make(3).compile(), make(3).compile(), make(4).compile()
    np.testing.assert_array_equal(a.table, b.table)
    assert np.abs(a.table[:, 0] - c.table[:, 0]).max() > 1e-3


def test_iso8608_table_matches_the_sum_of_cosines_and_covers_the_run() -> None:
    duration = 2.0
    r = road({"kind": "iso8608", "road_class": "D", "speed_mps": 30.0, "seed": 2},
             duration_s=duration)
    assert isinstance(r, Iso8608)
    program = r.compile()
    dt = program.par[1]
    last = (program.table.shape[0] - 1) * dt
    assert last >= duration + TABLE_MARGIN_S
    t = np.random.default_rng(1).uniform(0.0, last, 3000)
    value, rate = r.evaluate(t)
    exact_value, exact_rate = r.profile(t)
    np.testing.assert_allclose(value, exact_value, atol=1e-7 * float(np.std(exact_value)))
    np.testing.assert_allclose(rate, exact_rate, atol=1e-4 * float(np.std(exact_rate)))
    # A trace longer than the table reads 0 there, never out of bounds.
    assert signal_at(program.kind_code, program.par, program.table, last + 1e-3) == (0.0, 0.0)
    assert signal_at(program.kind_code, program.par, program.table, 1e4) == (0.0, 0.0)
    assert signal_at(program.kind_code, program.par, program.table, -1e-3) == (0.0, 0.0)


def test_iso8608_band_reaches_30_hz_at_low_speed() -> None:
    r = road({"kind": "iso8608", "road_class": "A", "speed_mps": 5.0})
    assert isinstance(r, Iso8608)
    assert r.band_cycles_per_m[1] * 5.0 == pytest.approx(30.0)
    with pytest.raises(ParameterError, match=r"road\.n_max_cycles_per_m: must be .* from 6 to"):
        road({"kind": "iso8608", "road_class": "A", "speed_mps": 5.0, "n_max_cycles_per_m": 3})


def test_iso8608_long_run_coarsens_or_refuses_the_table() -> None:
    long = road({"kind": "iso8608", "road_class": "C", "speed_mps": 20.0}, duration_s=3600.0)
    assert isinstance(long, Iso8608)
    assert 2e-4 < long.table_step_s <= long.finest_step_s
    with pytest.raises(ParameterError, match=r"^duration_s: must be <= \d+"):
        road({"kind": "iso8608", "road_class": "C", "speed_mps": 100.0,
              "n_max_cycles_per_m": 5.0}, duration_s=3600.0)


# --- validation ------------------------------------------------------------------------------

@pytest.mark.parametrize(("values", "unit", "match"), [
    ({"kind": "bump", "speed_mps": 0}, "m", r"^road\.speed_mps: must be > 0 and <= 100, got 0$"),
    ({"kind": "ramp"}, "m", r"^road\.kind: must be one of bump, sine, step, chirp, iso8608, "
                            r"samples, got 'ramp'$"),
    ({"height_m": 0.01}, "m", r"^road\.kind: is required"),
    ({"kind": "bump", "height_m": "0.02"}, "m", r"^road\.height_m: must be a number"),
    ({"kind": "bump", "height_m": 2.0}, "m", r"^road\.height_m: must be >= -1 and <= 1, got 2$"),
    ({"kind": "bump", "height_m": True}, "m", r"^road\.height_m: must be a number"),
    ({"kind": "bump", "heigth_m": 0.01}, "m", r"^road\.heigth_m: is not a known field"),
    ({"kind": "bump", "height_N": 5.0}, "m", r"^road\.height_N: is not a known field"),
    ({"kind": "step", "height_m": 0.01, "rise_s": -0.1}, "m",
     r"^road\.rise_s: must be > 0 and <= 100, got -0\.1$"),
    ({"kind": "step", "height_m": 0.01, "rise_s": 0}, "m", r"^road\.rise_s: must be > 0"),
    ({"kind": "step"}, "m", r"^road\.height_m: is required"),
    ({"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 600}, "m",
     r"^road\.frequency_hz: must be > 0 and <= 500, got 600$"),
    ({"kind": "sine", "amplitude_m": 0.01, "frequency_hz": float("nan")}, "m",
     r"^road\.frequency_hz: must be finite"),
    ({"kind": "bump", "start_s": 5.0}, "m", r"^road\.start_s: must be >= 0 and <= 3 "),
    ({"kind": "chirp", "amplitude_m": 0.01, "f0_hz": 1, "f1_hz": 2, "start_s": 3.0}, "m",
     r"^road\.start_s: must be >= 0 and < 3 \(duration_s\)"),
    ({"kind": "samples", "t_s": [0.0, 0.2, 0.2], "zr_m": [0, 1e-3, 0]}, "m",
     r"^road\.t_s\[2\]: must be > t_s\[1\] = 0\.2 \(strictly increasing\), got 0\.2$"),
    ({"kind": "samples", "t_s": [0.0, 0.3, 0.2], "zr_m": [0, 1e-3, 0]}, "m",
     r"^road\.t_s\[2\]: must be > t_s\[1\]"),
    ({"kind": "samples", "t_s": [0.0, float("inf")], "zr_m": [0, 0]}, "m",
     r"^road\.t_s\[1\]: must be finite"),
    ({"kind": "samples", "t_s": [0.0, 1.0], "zr_m": [0, "x"]}, "m",
     r"^road\.zr_m\[1\]: must be a number"),
    ({"kind": "samples", "t_s": [0.0, 1.0], "zr_m": [0.0]}, "m",
     r"^road\.zr_m: must have 2 to 200000 points, got 1$"),
    ({"kind": "samples", "t_s": [0.0, 1.0, 2.0], "zr_m": [0.0, 0.1]}, "m",
     r"^road\.zr_m: must have as many points as t_s \(3\), got 2$"),
    ({"kind": "samples", "t_s": "data.csv", "zr_m": [0.0, 0.1]}, "m",
     r"^road\.t_s: must be a list of numbers"),
    ({"kind": "samples", "t_s": list(range(200_001)), "zr_m": [0.0] * 200_001}, "m",
     r"^road\.t_s: must have 2 to 200000 points, got 200001$"),
    ({"kind": "iso8608", "road_class": "J", "speed_mps": 10}, "m",
     r"^road\.road_class: must be one of A, B, C, D, E, F, G, H, got 'J'$"),
    ({"kind": "iso8608", "road_class": "C", "speed_mps": 10, "seed": -1}, "m",
     r"^road\.seed: must be an integer from 0 to"),
    ({"kind": "iso8608", "road_class": "C"}, "m", r"^road\.speed_mps: is required"),
    ({"kind": "bump"}, "N", r"^road\.height_N: is required for a bump in N$"),
    ({"kind": "sine", "amplitude_N": 2e4, "frequency_hz": 1}, "N",
     r"^road\.amplitude_N: must be >= -10000 and <= 10000, got 20000$"),
    ({"kind": "sine", "amplitude_V": 200, "frequency_hz": 1}, "V",
     r"^road\.amplitude_V: must be >= -100 and <= 100, got 200$"),
])
def test_bad_input_names_the_field_and_the_range(values: dict[str, Any], unit: str,
                                                 match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        shape_from_mapping(values, field="road", unit=unit, duration_s=3.0)


def test_waveform_kinds_refuse_road_only_kinds() -> None:
    with pytest.raises(ParameterError,
                       match=r"^controller\.reference\.kind: must be one of sine, step, bump, "
                             r"samples, got 'chirp'$"):
        shape_from_mapping({"kind": "chirp", "amplitude_N": 1.0, "f0_hz": 1.0, "f1_hz": 2.0},
                           field="controller.reference", unit="N", duration_s=3.0,
                           kinds=WAVEFORM_KINDS)


def test_direct_construction_is_validated_too() -> None:
    with pytest.raises(ParameterError, match=r"^speed_mps: must be > 0 and <= 100, got -1$"):
        Bump(height=0.02, speed_mps=-1.0)
    with pytest.raises(ParameterError, match=r"^unit: must be one of m, N, V, got 'mm'$"):
        Sine(unit="mm", amplitude=1.0, frequency_hz=1.0)


def test_units_in_the_keys_and_spec_defaults() -> None:
    bump = road({"kind": "bump"})
    assert bump.to_mapping() == THESIS_BUMP  # the defaults of docs/physics.md §8: the thesis's bump
    force = shape_from_mapping({"kind": "samples", "t_s": [0, 1], "values_N": [0, 20]},
                               field="controller.reference", unit="N", duration_s=1.0)
    assert force.to_mapping() == {"kind": "samples", "t_s": [0.0, 1.0], "values_N": [0.0, 20.0]}
    assert Step(unit="V", height=14.0).to_mapping()["height_V"] == 14.0
    assert road({"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 0.5}) == Sine(
        amplitude=0.01, frequency_hz=0.5)


# --- properties ------------------------------------------------------------------------------

def _amp(unit: str) -> st.SearchStrategy[float]:
    limit = {"m": 1.0, "N": 1e4, "V": 100.0}[unit]
    return st.floats(-limit, limit, allow_subnormal=False)


times = st.floats(0.0, 3.0)
speeds = st.floats(0.01, 100.0)
freqs = st.floats(0.01, 500.0)


@st.composite
def mappings(draw: st.DrawFn) -> tuple[dict[str, Any], str]:
    kind = draw(st.sampled_from(ROAD_KINDS))
    unit = "m" if kind == "iso8608" else draw(st.sampled_from(("m", "N", "V")))
    amp = _amp(unit)
    values: dict[str, Any]
    if kind == "bump":
        values = {"height": draw(amp), "length_m": draw(st.floats(0.01, 100.0)),
                  "speed_mps": draw(speeds), "start_s": draw(times)}
    elif kind == "sine":
        values = {"amplitude": draw(amp), "frequency_hz": draw(freqs), "start_s": draw(times)}
    elif kind == "step":
        values = {"height": draw(amp), "start_s": draw(times),
                  "rise_s": draw(st.floats(1e-4, 100.0))}
    elif kind == "chirp":
        values = {"amplitude": draw(amp), "f0_hz": draw(freqs), "f1_hz": draw(freqs),
                  "start_s": draw(st.floats(0.0, 2.9))}
    elif kind == "iso8608":
        values = {"road_class": draw(st.sampled_from("ABCDEFGH")),
                  "speed_mps": draw(st.floats(1.0, 100.0)),
                  "seed": draw(st.integers(0, 2**63 - 1)),
                  "components": draw(st.integers(16, 5000))}
    else:
        t = draw(st.lists(st.floats(0.0, 1e5), min_size=2, max_size=50, unique=True))
        values = {"t_s": sorted(t), "values": draw(st.lists(amp, min_size=len(t),
                                                             max_size=len(t)))}
    key = {"height": f"height_{unit}", "amplitude": f"amplitude_{unit}",
           "values": "zr_m" if unit == "m" else f"values_{unit}"}
    return {"kind": kind, **{key.get(k, k): v for k, v in values.items()}}, unit


@settings(max_examples=200, deadline=None)
@given(mappings())
def test_to_mapping_round_trips(case: tuple[dict[str, Any], str]) -> None:
    values, unit = case
    shape = shape_from_mapping(values, field="road", unit=unit, duration_s=3.0)
    again = json.loads(json.dumps(shape.to_mapping()))  # scenarios travel as JSON
    rebuilt = shape_from_mapping(again, field="road", unit=unit, duration_s=3.0)
    assert rebuilt == shape
    assert rebuilt.to_mapping() == shape.to_mapping()
    for key, value in values.items():  # what was given comes back unchanged
        assert shape.to_mapping()[key] == value


@settings(max_examples=200, deadline=None)
@given(h=_amp("m"), length=st.floats(0.01, 100.0), speed=speeds, t0=times,
       t=st.floats(-10.0, 1e4))
def test_bump_stays_between_zero_and_height(h: float, length: float, speed: float,
                                            t0: float, t: float) -> None:
    bump = Bump(height=h, length_m=length, speed_mps=speed, start_s=t0)
    value, _ = bump.evaluate(np.array([t]))
    k_value, _ = compiled(bump, np.array([t]))
    for v in (float(value[0]), float(k_value[0])):
        assert min(0.0, h) <= v <= max(0.0, h)
