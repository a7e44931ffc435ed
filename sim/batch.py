"""Many tests at once: a sweep over scenario fields, run on every core.

A sweep is a base scenario and the values to vary, by dotted path into the scenario:

    {"base": {...scenario...},
     "vary": {"road.frequency_hz": {"from": 0.5, "to": 30, "points": 1000, "scale": "linear"},
              "controller.weights": {"values": ["ride-heavy", "road-holding"]}}}

Several keys give every combination. Each test runs through the same `Simulator` as a single
run; the compiled tick releases the GIL, so worker threads use all cores without copying
anything between processes.
"""

from __future__ import annotations

import copy
import itertools
import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import validate
from sim.errors import DivergenceError, ParameterError
from sim.params import RigConfig
from sim.scenario import Scenario, scenario_from_mapping
from sim.simulator import simulate

MAX_TESTS = 100_000


@dataclass(frozen=True)
class Sweep:
    """The varied paths, one tuple of values per test, and the scenario of each test."""

    paths: tuple[str, ...]
    combinations: tuple[tuple[Any, ...], ...]
    scenarios: tuple[Scenario, ...]


def _values(path: str, spec: object) -> list[Any]:
    field = f"vary.{path}"
    if isinstance(spec, list):
        if not 1 <= len(spec) <= MAX_TESTS:
            raise ParameterError(field, f"must list 1 to {MAX_TESTS} values, got {len(spec)}")
        return list(spec)
    spec = validate.mapping(field, spec)
    if "values" in spec:
        validate.no_unknown_keys(field, spec, {"values"})
        return _values(path, spec["values"])
    validate.no_unknown_keys(field, spec, {"from", "to", "points", "scale"})
    lo = validate.number(f"{field}.from", spec.get("from"))
    hi = validate.number(f"{field}.to", spec.get("to"))
    points = validate.integer(f"{field}.points", spec.get("points", 10), 1, MAX_TESTS)
    scale = validate.choice(f"{field}.scale", spec.get("scale", "linear"), ("linear", "log"))
    if scale == "log":
        if lo <= 0 or hi <= 0:
            raise ParameterError(f"{field}.from", "must be > 0 (with to > 0) for a log scale")
        return [float(v) for v in np.geomspace(lo, hi, points)]
    return [float(v) for v in np.linspace(lo, hi, points)]


def _set_path(target: dict[str, Any], path: str, value: Any) -> None:
    keys = path.split(".")
    node = target
    for key in keys[:-1]:
        child = node.get(key)
        if not isinstance(child, dict):
            raise ParameterError(f"vary.{path}", "the base scenario has no object at "
                                 f"{validate.shown(key)}")
        node = child
    node[keys[-1]] = value


def sweep_from_mapping(values: Mapping[str, Any]) -> Sweep:
    """Expand a sweep object into validated scenarios (errors name vary.<path> or the field)."""
    validate.mapping("sweep", values)
    validate.no_unknown_keys("", values, {"base", "vary"})
    base = validate.mapping("base", values.get("base"))
    vary = validate.mapping("vary", values.get("vary"))
    if not vary:
        raise ParameterError("vary", "must name at least one field to vary")
    paths = tuple(vary)
    axes = [_values(p, vary[p]) for p in paths]
    total = int(np.prod([len(a) for a in axes]))
    if total > MAX_TESTS:
        raise ParameterError("vary", f"must give at most {MAX_TESTS} tests, got {total}")
    combos = tuple(itertools.product(*axes))
    scenarios = []
    for combo in combos:
        m = copy.deepcopy(dict(base))
        for path, value in zip(paths, combo, strict=True):
            _set_path(m, path, value)
        scenarios.append(scenario_from_mapping(m))
    return Sweep(paths, combos, tuple(scenarios))


def run_batch(scenarios: Sequence[Scenario], rig: RigConfig | None = None,
              workers: int | None = None) -> list[dict[str, Any]]:
    """Run every scenario; per test the metrics plus "status" (finished, tripped, diverged)."""
    rig = rig if rig is not None else RigConfig()
    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    n_workers = validate.integer("workers", n_workers, 1, 256)

    def one(scenario: Scenario) -> dict[str, Any]:
        try:
            trace, metrics = simulate(scenario, rig)
        except DivergenceError as exc:
            return {"status": "diverged", "error": str(exc)}
        out: dict[str, Any] = {"status": trace.status}
        out.update(metrics)
        if trace.trip is not None:
            out["error"] = trace.trip["reason"]
        return out

    if n_workers == 1 or len(scenarios) <= 1:
        return [one(s) for s in scenarios]
    with ThreadPoolExecutor(max_workers=n_workers) as pool:
        return list(pool.map(one, scenarios, chunksize=1))


