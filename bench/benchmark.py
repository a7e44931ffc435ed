"""Benchmarks of the simulator against scipy's solve_ivp, measured in the same run.

    .venv/bin/python bench/benchmark.py            # all three, about three minutes
    .venv/bin/python bench/benchmark.py --quick    # the sweep reference on 100 of the 1000

Prints medians of repeated runs and the ratio to the reference measured here and now (the
machines are shared and noisy: compare ratios, not absolute times):

1. one 10 s nonlinear bump test at 1 kHz control, ours (`Simulator.run`, the whole trace of
   every channel at every tick) against solve_ivp RK45 (rtol 1e-6, atol 1e-9) on the same
   equations with output at the same ticks, split at the bump's edges so that it cannot step
   over the 15 ms bump; both checked against DOP853 (rtol 1e-10) within 0.5 % of peak:
   a. with the ideal LQR (ride-moderate) at 1 kHz: the force is held over each tick, so
      solve_ivp restarts at every tick with the held force (the same test exactly);
   b. passive: no control, solve_ivp integrates each piece in one call;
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
    """The rig equations of docs/physics.md §3 written plainly with math on scalars: the
    reference's right-hand side."""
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


def rig_rhs_forced(road_velocity: Callable[[float], float]
                   ) -> Callable[[float, Any, float], list[float]]:
    """The same right-hand side with an actuator force Fa [N] (docs/physics.md §3, sign of
    eq 3.5)."""
    ms, mu = M.sprung_mass_kg, M.unsprung_mass_kg
    passive = rig_rhs(road_velocity)

    def f(t: float, x: Any, force: float) -> list[float]:
        d = passive(t, x)
        d[1] += force / ms
        d[3] -= force / mu
        return d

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


def solve_held(f: Callable[[float, Any, float], list[float]], t: np.ndarray, K: np.ndarray,
               method: str, rtol: float, atol: float) -> np.ndarray:
    """States at the ticks with the force −K·x(t_k) held over [t_k, t_k+1), tick by tick."""
    x = np.zeros(4)
    rows = np.zeros((len(t), 4))
    period = float(t[1] - t[0])
    for i, ti in enumerate(t):
        rows[i] = x
        force = -float(K @ x)
        sol = solve_ivp(lambda tt, xx, u=force: f(tt, xx, u), (float(ti), float(ti) + period),
                        x, method=method, rtol=rtol, atol=atol)
        x = sol.y[:, -1]
    return rows


def _errors(mine: np.ndarray, ref: np.ndarray, exact: np.ndarray) -> str:
    peak = np.max(np.abs(exact), axis=0)
    ours = np.round(np.max(np.abs(mine - exact), axis=0) / peak * 100, 4).tolist()
    theirs = np.round(np.max(np.abs(ref - exact), axis=0) / peak * 100, 4).tolist()
    return (f"   error vs DOP853 rtol 1e-10, % of peak [zsusp, vs, zt, vu]: ours {ours}, "
            f"RK45 {theirs} (goal <= 0.5)")


def _states(trace_data: np.ndarray) -> np.ndarray:
    return np.column_stack([trace_data[:, COLUMNS.index(c)] for c in ("zsusp", "vs", "zt", "vu")])


def bench_bump(repeats: int) -> None:
    edges = [0.5, 0.515]
    for label, controller in (("a. ideal LQR ride-moderate", {"kind": "lqr",
                                                              "weights": "ride-moderate"}),
                              ("b. passive", {"kind": "passive"})):
        sc = scenario_from_mapping({"name": "bench-bump", "road": BUMP, "duration_s": 10.0,
                                    "control_rate_hz": 1000, "controller": controller})
        t = np.arange(sc.ticks) * sc.period_s
        sim = Simulator(sc)
        mine = _states(sim.run().data)  # also compiles or loads the cached machine code
        ours = median_time(lambda sc=sc: Simulator(sc).run(), repeats)
        if controller["kind"] == "lqr":
            K = sim.gain
            held = rig_rhs_forced(bump_velocity)
            ref = median_time(lambda h=held, t=t, K=K: solve_held(h, t, K, "RK45", 1e-6, 1e-9), 3)
            rk45 = solve_held(held, t, K, "RK45", 1e-6, 1e-9)
            exact = solve_held(held, t, K, "DOP853", 1e-10, 1e-12)
            how = "restarted at every tick with the held force"
        else:
            f = rig_rhs(bump_velocity)
            ref = median_time(lambda f=f, t=t: solve_split(f, t, edges, "RK45", 1e-6, 1e-9), 5)
            rk45, _ = solve_split(f, t, edges, "RK45", 1e-6, 1e-9)
            exact, _ = solve_split(f, t, edges, "DOP853", 1e-10, 1e-12)
            how = "three pieces split at the bump's edges"
        print(f"1{label}: 10 s nonlinear bump test at 1 kHz ({sc.ticks} ticks, "
              f"{sc.substeps} RK4 step(s) per tick)")
        print(f"   ours (Simulator.run, {len(COLUMNS)} channels): {ours * 1e3:9.2f} ms median "
              f"of {repeats} = {ours / sc.ticks * 1e6:.3f} µs per tick, all included")
        print(f"   solve_ivp RK45 rtol 1e-6 ({how}): {ref * 1e3:9.2f} ms")
        print(f"   ratio: {ref / ours:7.1f}x faster (goal >= 30x)")
        print(_errors(mine, rk45, exact))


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
