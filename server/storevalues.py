"""The values the run store writes and checks (server.store): strict JSON, ISO 8601 times,
the checks of a writer's arguments, a run's controller and gains summary, and the sample
blocks as they are stored (one BLOB of little-endian float64 per chunk, row after row)."""

from __future__ import annotations

import json
import math
import numbers
import sqlite3
from collections.abc import Iterator, Mapping
from datetime import UTC, datetime
from typing import Any, TypeGuard

import numpy as np


def now_iso() -> str:
    """The current time, ISO 8601 UTC to the millisecond: 2024-05-01T12:00:00.123Z."""
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def iso_utc(text: str) -> str:
    """An ISO 8601 date or date-time as the store writes its times (now_iso), for comparing
    with them as text: "2026-12-17" → "2026-12-17T00:00:00.000Z", "2026-12-17T10:00+01:00" →
    "2026-12-17T09:00:00.000Z"; without a zone the time is UTC. ValueError for other text."""
    if not isinstance(text, str):
        raise ValueError(f"expected ISO 8601 text, got {type(text).__name__}")
    parsed = datetime.fromisoformat(text.strip())
    if parsed.tzinfo is None:
        parsed = parsed.replace(tzinfo=UTC)
    utc = parsed.astimezone(UTC)
    return utc.isoformat(timespec="milliseconds").replace("+00:00", "Z")


FORCE_LOOP_CONTROLLERS = ("passive", "lqr", "skyhook", "force_pid")
"""Controllers that demand a force: through a voice coil its force PID acts."""
CONTROLLER_GAINS = {"lqr": ("weights", "q_rattle", "q_tire", "r_force", "K"),
                    "skyhook": ("c_sky_Nspm",), "position_pid": ("gains",)}
"""The keys of a scenario's controller object (docs/physics.md §15) that are its gains."""


def controller_of(scenario: Mapping[str, Any]) -> str:
    """The scenario's controller kind ("" when it names none)."""
    controller = scenario.get("controller")
    kind = controller.get("kind") if isinstance(controller, Mapping) else None
    return kind if isinstance(kind, str) else ""


def gains_of(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """The gains a run starts with, by loop, from its scenario mapping (docs/physics.md §15):

        {"force_pid": {"kp": 0.4, "ki": 40.0, "kd": 0.0, "derivative_filter_hz": 100.0},
         "lqr": {"weights": "ride-moderate"}}

    The force loop when the actuator has one and the controller demands a force; the
    controller's own gains (lqr: its weights, q_* or K; skyhook: c_sky_Nspm; position_pid:
    its PID). Passive, open_loop and force_pid have none of their own. Live changes are the
    run's gain_change events, not this."""
    out: dict[str, Any] = {}
    kind = controller_of(scenario)
    actuator = scenario.get("actuator")
    if (isinstance(actuator, Mapping) and isinstance(actuator.get("force_pid"), Mapping)
            and kind in FORCE_LOOP_CONTROLLERS):
        out["force_pid"] = dict(actuator["force_pid"])
    controller = scenario.get("controller")
    keys = CONTROLLER_GAINS.get(kind, ())
    if isinstance(controller, Mapping):
        own = {key: controller[key] for key in keys if key in controller}
        if kind == "position_pid" and isinstance(own.get("gains"), Mapping):
            own = dict(own["gains"])
        if own:
            out[kind] = own
    return out


def is_integer(value: object) -> TypeGuard[int]:
    """An int or numpy integer, not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)


def is_real(value: object) -> TypeGuard[float]:
    """A real number (int, float or numpy), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def to_json(value: object) -> str:
    """Strict, compact JSON: numpy values as Python ones, non-finite floats as null."""
    return json.dumps(plain(value), allow_nan=False, ensure_ascii=False,
                      separators=(",", ":"))


def plain(value: object) -> object:
    """``value`` with numpy scalars and arrays as Python values, non-finite floats as None."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {key: plain(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [plain(item) for item in value]
    return value


def blocks(db: sqlite3.Connection, run_id: int, first: int, stop: int,
           width: int) -> Iterator[tuple[int, np.ndarray]]:
    """(first_index, rows) of the stored chunks that start in [first, stop), in order."""
    cursor = db.execute(
        "SELECT first_index, n_rows, data FROM samples "
        "WHERE run_id = ? AND first_index >= ? AND first_index < ? ORDER BY first_index",
        (run_id, first, stop),
    )
    for at, n, blob in cursor:
        yield at, np.frombuffer(blob, dtype="<f8").reshape(n, width)
