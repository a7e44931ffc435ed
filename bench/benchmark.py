"""Benchmarks of the simulator against scipy's solve_ivp, measured in the same run.

    .venv/bin/python bench/benchmark.py            # all three, about three minutes
    .venv/bin/python bench/benchmark.py --quick    # the sweep reference on 100 of the 1000

Prints medians of repeated runs and the ratio to the reference measured here and now (the
machines are shared and noisy: compare ratios, not absolute times):

1. one 10 s nonlinear bump test at 1 kHz control (passive), ours (`Simulator.run`, the whole
   trace of every channel at every tick) against solve_ivp RK45 (rtol 1e-6, atol 1e-9) on
   the same equations with output at the same ticks, split at the bump's edges so that it
   cannot step over the 15 ms bump; both checked against DOP853 (rtol 1e-10) within 0.5 % of
   peak;
2. a sweep of 1000 nonlinear sine tests (2 mm, 0.5-30 Hz, 5 s each) through `run_batch` on
   every core, metrics included, against looping solve_ivp over the same tests (with
   --quick, 100 evenly spaced ones, scaled to 1000);
3. `quartercar modes` as a fresh process (Python start-up included).
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from sim.batch import run_batch, sweep_from_mapping
from sim.params import Mechanics
from sim.scenario import scenario_from_mapping
from sim.simulator import COLUMNS, Simulator

M = Mechanics()
BUMP = {"kind": "bump", "height_m": 0.02, "length_m": 0.30, "speed_mps": 20.0, "start_s": 0.5}


def rig_rhs(road_velocity: Callable[[float], float]) -> Callable[[float, Any], list[float]]:
    """SPEC 1.3 written plainly with math on scalars: the reference's right-hand side."""
    ms, mu = M.sprung_mass_kg, M.unsprung_mass_kg
    ks, kt = M.suspension_stiffness_N_per_m, M.tire_stiffness_N_per_m

    def f(t: float, x: Any) -> list[float]:
        zsusp, vs, zt, vu = x
        v = vu - vs
        fd = 10.5 * math.tanh(50.0 * v) + 25.0 * v
        ff2 = 8.0 * math.tanh(5.0 * vs) + 1.25 * vs * abs(vs)
        ff1 = 5.0 * math.tanh(5.0 * vu) + 1.25 * vu * abs(vu)
        return [v, (ks * zsusp + fd - ff2) / ms, road_velocity(t) - vu,
                (-ks * zsusp - fd - ff1 + kt * zt) / mu]

    return f


def bump_velocity(t: float) -> float:
    h, length, v, t0 = 0.02, 0.30, 20.0, 0.5
    if t0 <= t <= t0 + length / v:
        w = 2.0 * math.pi * v / length
        return 0.5 * h * w * math.sin(w * (t - t0))
    return 0.0


def solve_split(f: Callable[[float, Any], list[float]], t: np.ndarray, edges: list[float],
                method: str, rtol: float, atol: float) -> tuple[np.ndarray, int]:
    """States at the ticks t, integrating piece by piece between the road's edges."""
    points = [float(t[0]), *[e for e in edges if t[0] < e < t[-1]], float(t[-1]) + 1e-9]
    x = np.zeros(4)
    rows = np.zeros((len(t), 4))
    nfev = 0
    for a, b in itertools.pairwise(points):
        inside = (t >= a) & (t < b)
        at = np.append(t[inside], b)  # the ticks inside, then the piece's end
        sol = solve_ivp(f, (a, b), x, method=method, rtol=rtol, atol=atol, t_eval=at)
        rows[inside] = sol.y[:, :-1].T
        x = sol.y[:, -1]
        nfev += sol.nfev
    return rows, nfev


def median_time(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def bench_bump(repeats: int) -> None:
    sc = scenario_from_mapping({"name": "bench-bump", "road": BUMP, "duration_s": 10.0,
                                "control_rate_hz": 1000})
    t = np.arange(sc.ticks) * sc.period_s
    Simulator(sc).run()  # compile or load the cached machine code first

    ours = median_time(lambda: Simulator(sc).run(), repeats)
    f = rig_rhs(bump_velocity)
    edges = [0.5, 0.515]
    ref = median_time(lambda: solve_split(f, t, edges, "RK45", 1e-6, 1e-9), max(3, repeats // 4))

    trace = Simulator(sc).run()
    mine = np.column_stack([trace.data[:, COLUMNS.index(c)] for c in ("zsusp", "vs", "zt", "vu")])
    rk45, _ = solve_split(f, t, edges, "RK45", 1e-6, 1e-9)
    exact, _ = solve_split(f, t, edges, "DOP853", 1e-10, 1e-12)
    peak = np.max(np.abs(exact), axis=0)
    err_ours = np.max(np.abs(mine - exact), axis=0) / peak
    err_ref = np.max(np.abs(rk45 - exact), axis=0) / peak
    print("1. 10 s nonlinear bump test, 1 kHz control, passive "
          f"({sc.ticks} ticks, {sc.substeps} RK4 step(s) per tick)")
    print(f"   ours (Simulator.run, {len(COLUMNS)} channels): {ours * 1e3:8.2f} ms median of "
          f"{repeats}  = {ours / (sc.ticks * sc.substeps) * 1e6:.3f} µs per RK4 step, "
          "all else included")
    print(f"   solve_ivp RK45 rtol 1e-6:             {ref * 1e3:8.2f} ms")
    print(f"   ratio: {ref / ours:6.1f}x faster (goal >= 30x)")
    print(f"   error vs DOP853 rtol 1e-10, % of peak [zsusp, vs, zt, vu]: ours "
          f"{np.round(err_ours * 100, 4).tolist()}, RK45 {np.round(err_ref * 100, 4).tolist()}"
          " (goal <= 0.5)")


def sine_velocity(freq: float) -> Callable[[float], float]:
    w = 2.0 * math.pi * freq

    def v(t: float) -> float:
        return 0.002 * w * math.cos(w * t)

    return v


def bench_sweep(quick: bool) -> None:
    sweep = sweep_from_mapping({
        "base": {"name": "bench-sweep", "road": {"kind": "sine", "amplitude_m": 0.002,
                                                 "frequency_hz": 1.0},
                 "duration_s": 5.0, "control_rate_hz": 1000},
        "vary": {"road.frequency_hz": {"from": 0.5, "to": 30.0, "points": 1000}},
    })
    freqs = [c[0] for c in sweep.combinations]
    workers = os.cpu_count() or 1
    run_batch(sweep.scenarios[:2], workers=1)  # compile or load the cached code
    ours = median_time(lambda: run_batch(sweep.scenarios, workers=workers), 3)

    t = np.arange(sweep.scenarios[0].ticks) * sweep.scenarios[0].period_s
    chosen = freqs[::10] if quick else freqs
    start = time.perf_counter()
    for fr in chosen:
        solve_ivp(rig_rhs(sine_velocity(fr)), (0.0, float(t[-1])), np.zeros(4), method="RK45",
                  rtol=1e-6, atol=1e-9, t_eval=t)
    ref = (time.perf_counter() - start) * len(freqs) / len(chosen)
    print(f"2. sweep of {len(freqs)} nonlinear sine tests, 0.5-30 Hz, 5 s each, "
          f"{workers} worker threads, metrics included")
    print(f"   ours (run_batch):        {ours:8.3f} s median of 3 "
          f"({ours / len(freqs) * 1e3:.2f} ms per test)")
    scaled = f" ({len(chosen)} run, scaled to {len(freqs)})" if quick else ""
    print(f"   looping solve_ivp RK45:  {ref:8.3f} s{scaled}")
    print(f"   ratio: {ref / ours:6.1f}x faster (goal >= 100x)")


def bench_modes() -> None:
    cmd = [sys.executable, "-m", "server.cli", "modes"]
    subprocess.run(cmd, check=True, capture_output=True)
    times = []
    for _ in range(5):
        start = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    print(f"3. quartercar modes (fresh process): {statistics.median(times) * 1e3:.0f} ms median "
          "of 5 (goal < 1000 ms)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="time the sweep reference on 100 of the 1000 tests and scale")
    parser.add_argument("--repeats", type=int, default=21)
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}, "
          f"numpy {np.__version__}")
    bench_bump(args.repeats)
    bench_sweep(args.quick)
    bench_modes()


if __name__ == "__main__":
    main()
