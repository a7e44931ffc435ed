"""A run's metrics accumulated from its rows as they come: against hand results, against the
whole trace under any chunking, with bounded memory, and on the live loops' row layouts."""

from __future__ import annotations

import math
import tracemalloc
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.errors import ParameterError
from sim.metrics import BLOCK_ROWS, TRACE_COLUMNS, TraceAccumulator, Tracking, compute_metrics
from sim.params import RigConfig
from sim.presets import preset
from sim.rigloop import RIG_COLUMNS, MeasuredLoop
from sim.runmetrics import MetricsAccumulator
from sim.scenario import scenario_from_mapping
from sim.simulator import COLUMNS, Simulator, metrics_of

RATE = 1000.0
LOAD = 92.1
RIG = RigConfig()
COL = {name: i for i, name in enumerate(TRACE_COLUMNS)}


def rows_of(n: int, **cols: np.ndarray) -> np.ndarray:
    """n rows of TRACE_COLUMNS at RATE: t, the given columns, zero elsewhere, zsusp_ref NaN."""
    rows = np.zeros((n, len(TRACE_COLUMNS)))
    rows[:, COL["t"]] = np.arange(n) / RATE
    rows[:, COL["zsusp_ref"]] = np.nan
    for name, x in cols.items():
        rows[:, COL[name]] = x
    return rows


def accumulator(tracking: Tracking | None = None, planned: int | None = None
                ) -> TraceAccumulator:
    return TraceAccumulator(TRACE_COLUMNS, rate_hz=RATE, static_tire_load_N=LOAD,
                            tracking=tracking, planned_samples=planned)


def fed(rows: np.ndarray, sizes: list[int], tracking: Tracking | None = None,
        planned: int | None = None) -> dict[str, float]:
    """The metrics of rows fed in chunks of the given sizes (the rest in one chunk)."""
    acc = accumulator(tracking, len(rows) if planned is None else planned)
    start = 0
    for size in sizes:
        acc.add(rows[start : start + size])
        start += size
    acc.add(rows[start:])
    return acc.result(airborne_s=0.0)


def whole(rows: np.ndarray, tracking: Tracking | None = None) -> dict[str, float]:
    trace = {name: rows[:, i] for i, name in enumerate(TRACE_COLUMNS)}
    return compute_metrics(trace, rate_hz=RATE, static_tire_load_N=LOAD, airborne_s=0.0,
                           tracking=tracking)


# ---------------------------------------------------------------- by hand, row by row


def test_one_row_at_a_time_gives_the_hand_values() -> None:
    # zsusp a ±2 mm square wave: RMS 2 mm; f_tire a ±46.05 N one: RMS ratio 0.5; one spike
    # of −9 mm in zt among zeros: RMS 9 mm/√n. f_cmd − f_act = 0.5 N everywhere.
    n = 2500
    square = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    zt = np.zeros(n)
    zt[1234] = -0.009
    rows = rows_of(n, zsusp=0.002 * square, f_tire=46.05 * square, zt=zt,
                   f_cmd=np.full(n, 3.0), f_act=np.full(n, 2.5))
    acc = accumulator(Tracking("f_cmd", "f_act"))
    for row in rows:
        acc.add(row)
    m = acc.result(airborne_s=0.125)
    assert m["rms_zsusp"] == pytest.approx(0.002, rel=1e-14)
    assert m["peak_zsusp"] == 0.002
    assert m["rms_f_tire_rel"] == pytest.approx(0.5, rel=1e-14)
    assert m["rms_zt"] == pytest.approx(0.009 / math.sqrt(n), rel=1e-14)
    assert m["peak_zt"] == 0.009
    assert m["rms_f_act"] == 2.5 and m["peak_f_act"] == 2.5
    assert m["tracking_rms_error"] == 0.5
    assert m["duration_s"] == pytest.approx((n - 1) / RATE, rel=1e-15)
    assert m["airborne_s"] == 0.125


def test_result_leaves_the_state_as_it_was() -> None:
    n = 3 * BLOCK_ROWS + 17
    t = np.arange(n) / RATE
    rows = rows_of(n, acc_s=np.sin(2 * np.pi * 6.3 * t), zsusp=0.01 * np.cos(t))
    acc = accumulator()
    acc.add(rows[:1500])
    early = acc.result(airborne_s=0.0)
    assert early == whole(rows[:1500])
    assert acc.result(airborne_s=0.0) == early  # asked twice: the same
    acc.add(rows[1500:])
    assert acc.samples == n
    assert acc.result(airborne_s=0.0) == whole(rows)


# ---------------------------------------------------------------- any chunking, same bits


def random_trace(seed: int, n: int) -> np.ndarray:
    """Rows with broadband acc_s (uneven in time), sines, noise and a position reference."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    ref = 0.01 * np.sin(2 * np.pi * 2.0 * t)
    return rows_of(
        n, acc_s=rng.standard_normal(n) * rng.uniform(0.0, 1.0, n) ** 3,
        zsusp=ref * 0.8 + 1e-4 * rng.standard_normal(n), zsusp_ref=ref,
        zt=1e-3 * rng.standard_normal(n), f_tire=30.0 * rng.standard_normal(n),
        f_act=rng.standard_normal(n), v_coil=rng.uniform(-12, 12, n), i_coil=rng.normal(0, 2, n))


@settings(max_examples=40)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 5 * BLOCK_ROWS),
       cuts=st.lists(st.integers(0, 700), max_size=25))
def test_any_chunking_gives_the_metrics_of_the_whole_trace(seed: int, n: int,
                                                            cuts: list[int]) -> None:
    # Tolerance: none. The accumulator reduces blocks of BLOCK_ROWS rows at fixed sample
    # positions whatever the chunks, so every sum is taken over the same numbers in the same
    # order (sim.metrics); summation-order rounding cannot differ, and the results are
    # compared bit for bit. Chunks of 0 rows and chunks across block boundaries included.
    rows = random_trace(seed, n)
    tracking = Tracking("zsusp_ref", "zsusp", 2.0)
    reference = whole(rows, tracking)
    assert fed(rows, cuts, tracking) == reference
    if n >= 2 * 1000:  # two whole seconds: the sine fit and MTVV over windows are in it
        assert {"amplitude_ratio", "phase_lag_deg", "mtvv_acc_s"} <= set(reference)


def test_chunked_metrics_match_the_unblocked_formulas() -> None:
    # The blocked sums against one numpy reduction over the whole trace: they may differ
    # only by summation-order rounding, a few ulp of the sum (pairwise vs blockwise).
    n = 20 * BLOCK_ROWS + 333
    rows = random_trace(7, n)
    m = fed(rows, [1, 2, 999, 4096])
    for name in ("zsusp", "zt", "f_act"):
        x = rows[:, COL[name]]
        assert m[f"rms_{name}"] == pytest.approx(math.sqrt(np.mean(x * x)), rel=1e-14)
        assert m[f"peak_{name}"] == np.max(np.abs(x))
    f = rows[:, COL["f_tire"]]
    assert m["rms_f_tire_rel"] == pytest.approx(math.sqrt(np.mean(f * f)) / LOAD, rel=1e-14)


# ---------------------------------------------------------------- the sine fit's window


def sine_rows(n: int, f_hz: float, ratio: float, lag_deg: float) -> np.ndarray:
    wt = 2 * np.pi * f_hz * np.arange(n) / RATE
    return rows_of(n, zsusp_ref=0.01 * np.sin(wt),
                   zsusp=0.01 * ratio * np.sin(wt - math.radians(lag_deg)))


def test_a_run_ending_early_is_fitted_over_the_whole_periods_it_reached() -> None:
    # Planned 6000 samples at 2 Hz: the window is [3000, 6000), 500 samples a period. A run
    # ending at 4700 is fitted over [3000, 4500): the partial period after it, garbage here,
    # is not used.
    rows = sine_rows(4700, 2.0, 0.7, 40.0)
    rows[4500:, COL["zsusp"]] = 3.0
    tracking = Tracking("zsusp_ref", "zsusp", 2.0)
    m = fed(rows, [1000, 2500], tracking, planned=6000)
    assert m["amplitude_ratio"] == pytest.approx(0.7, rel=1e-9)
    assert m["phase_lag_deg"] == pytest.approx(40.0, abs=1e-7)
    # Ending before one whole period of the window: no fit, the other keys are there.
    short = fed(rows[:3499], [], tracking, planned=6000)
    assert not {"amplitude_ratio", "phase_lag_deg"} & set(short)
    assert "tracking_rms_error" in short


def test_a_finished_run_is_fitted_over_the_second_half_as_compute_metrics_does() -> None:
    n = 6000
    rows = sine_rows(n, 2.0, 0.8, 60.0)
    rows[: n // 2, COL["zsusp"]] = 5.0 * np.cos(np.arange(n // 2))  # a wild first half
    tracking = Tracking("zsusp_ref", "zsusp", 2.0)
    m = fed(rows, [2999, 2], tracking, planned=n)
    assert m == whole(rows, tracking)
    assert m["amplitude_ratio"] == pytest.approx(0.8, rel=1e-9)
    assert m["phase_lag_deg"] == pytest.approx(60.0, abs=1e-7)


def test_a_sine_fit_needs_the_planned_length() -> None:
    with pytest.raises(ParameterError, match="planned_samples"):
        accumulator(Tracking("zsusp_ref", "zsusp", 2.0), None)


# ---------------------------------------------------------------- bad rows


def test_rows_of_the_wrong_width_and_missing_columns_are_refused() -> None:
    acc = accumulator()
    with pytest.raises(ParameterError, match=r"rows: must have shape \(n, 18\)"):
        acc.add(np.zeros((3, 17)))
    with pytest.raises(ParameterError, match=r"trace\.i_coil: is missing"):
        TraceAccumulator([c for c in TRACE_COLUMNS if c != "i_coil"], rate_hz=RATE,
                         static_tire_load_N=LOAD)
    with pytest.raises(ParameterError, match=r"trace: must hold at least one sample"):
        acc.result(airborne_s=0.0)


# ---------------------------------------------------------------- memory


def state_size(obj: Any, seen: set[int] | None = None) -> int:
    """Bytes of every array and the length of every container reachable from obj."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if isinstance(obj, dict):
        return len(obj) + sum(state_size(v, seen) for v in obj.values())
    if isinstance(obj, list | tuple | set):
        return len(obj) + sum(state_size(v, seen) for v in obj)
    if hasattr(obj, "__dict__"):
        return state_size(vars(obj), seen)
    return 0


def test_the_accumulators_state_does_not_grow_with_the_run() -> None:
    rows = random_trace(3, 60_000)
    acc = accumulator(Tracking("zsusp_ref", "zsusp", 2.0), planned=len(rows))
    acc.add(rows[:32_000])  # two seconds into the sine fit's window [30 000, 60 000)
    early = state_size(acc)
    acc.add(rows[32_000:])
    assert state_size(acc) == early
    # Here that is the block, the MTVV window of prefix sums and small arrays:
    assert early < 8 * (len(acc.reads) * BLOCK_ROWS + 2 * 1000) + 8192


@pytest.mark.parametrize("kind", ["simulator", "measured"])
def test_stepping_keeps_no_state_per_tick(kind: str) -> None:
    # tracemalloc counts numpy's buffers too: what stays allocated after 20 000 more ticks,
    # against after 1000, must not scale with the ticks (a row kept would be 176 B a tick).
    values = preset("bump-lqr-actuator") | {"duration_s": 30.0}
    sc = scenario_from_mapping(values)
    loop: Simulator | MeasuredLoop = (Simulator(sc, RIG) if kind == "simulator"
                                      else MeasuredLoop(sc, RIG))
    measured = np.zeros(5)

    def tick() -> None:
        if isinstance(loop, MeasuredLoop):
            loop.step_measured(measured)
        else:
            loop.step()

    for _ in range(1000):
        tick()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(20_000):
            tick()
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert grown < 20_000 * 8  # under 8 bytes a tick: nothing kept per tick
    assert len(loop.events) == 0


# ---------------------------------------------------------------- the live loops' rows


@pytest.mark.parametrize("name", ["bump-lqr-actuator", "position-sine-5hz", "force-sine-15hz"])
def test_a_run_fed_tick_by_tick_has_the_metrics_of_its_trace(name: str) -> None:
    sc = scenario_from_mapping(preset(name))
    offline = Simulator(sc, RIG).run()
    live = Simulator(sc, RIG)
    acc = MetricsAccumulator(sc, RIG, live.columns)
    while not live.done:
        acc.add(live.step())
    assert acc.result(airborne_s=live.airborne_s) == metrics_of(offline, sc, RIG)
    assert live.columns == COLUMNS


def test_the_network_rigs_rows_give_the_metrics_they_measure() -> None:
    # RIG_COLUMNS rows: i_coil is not measured on hardware (NaN), so it has no peak.
    values = preset("sine-15hz-lqr-actuator") | {"duration_s": 0.5}
    values["controller"] = values["controller"] | {"state": "estimated"}
    sc = scenario_from_mapping(values)
    loop = MeasuredLoop(sc, RIG)
    acc = MetricsAccumulator(sc, RIG, loop.columns)
    assert loop.columns == RIG_COLUMNS
    rng = np.random.default_rng(5)
    while not loop.done:
        acc.add(loop.step_measured(rng.normal(0.0, [1.0, 1e-3, 1e-4, 0.5, 2.0])))
    m = acc.result(airborne_s=loop.airborne_s)
    assert "peak_i_coil" not in m
    assert {"rms_acc_s_wk", "peak_f_act", "tracking_rms_error"} <= set(m)
    assert m["duration_s"] == pytest.approx(0.5, rel=1e-12)
