"""GET /api/runs/{run_id}/gain-limits (docs/api.md): the stable range of each live gain of a
run, as the safety gate would judge it, for the dashboard's live tuning.

For the run's tunable gains (sim.gainrange.tunable: kp, ki, kd of its force or position PID
loop; c_sky of a skyhook), the interval of each gain over which the closed loop is stable
with the other gains at their active values (sim.gainrange.gain_limits). The active gains are
the gate's: the scenario's, then the run's last gain_change event of each loop, and for the
live run the changes the rig has accepted (Rig.live_gains; a change's event reaches the
store a moment after the PATCH answers). The actuation delay is the one the gate judges a
live change with (server.rig Rig.change_gains): on a network rig at least one period, the
delay the run measured while it is live, or the one its `link` event recorded.

The computation takes about 30 ms for three gains on the simulator and 50 ms ten periods
late (`python -m timeit`, docs/api.md). It runs in the web process's thread pool, one at a
time (a lock), and its JSON is kept per (run, active gains, delay) in the app
(GAIN_LIMITS_CACHE answers): a run's gains change only through a PATCH the gate accepted,
so the page's refresh after each change costs one computation and a re-read none. Not the
analysis pool: its workers run niced, and on the loaded
development machine the first answer from there took 6-30 s, by when the operator has long
typed the next gain.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from typing import Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse, Response

from server.api import RigDep, run_or_404
from server.auth import require_token
from server.jsonbody import CheckedJsonRoute
from sim.params import RigConfig
from sim.pid import PidGains

router = APIRouter(prefix="/api", dependencies=[Depends(require_token)],
                   route_class=CheckedJsonRoute)

GAIN_LIMITS_CACHE = 64
"""How many answers the app keeps (least recently used first out)."""
_SETUP = threading.Lock()  # makes an app's cache and lock once
_KWARG = {"force_pid": "force_pid", "position_pid": "position_pid", "lqr": "lqr_K",
          "skyhook": "skyhook_c_sky_Nspm"}


def active_gains(run: dict[str, Any]) -> dict[str, Any]:
    """The run's gains after its gain_change events, as sim.gate.check_gains' keyword
    arguments (the last event of each loop; a loop without one keeps the scenario's)."""
    out: dict[str, Any] = {}
    for ev in run.get("events") or []:
        if ev.get("kind") != "gain_change" or ev.get("loop") not in _KWARG:
            continue
        gains = ev.get("gains") or {}
        loop = ev["loop"]
        if loop in ("force_pid", "position_pid"):
            out[loop] = PidGains(float(gains["kp"]), float(gains["ki"]), float(gains["kd"]),
                                 float(gains.get("derivative_filter_hz", 100.0)))
        elif loop == "lqr":
            out["lqr_K"] = [float(k) for k in gains["K"]]
        else:
            out["skyhook_c_sky_Nspm"] = float(gains["c_sky_Nspm"])
    return out


def delay_of(rig_ticks: int, measured_ticks: int | None, run: dict[str, Any]) -> int:
    """The actuation delay [periods] the gate judges this run's gains with: the rig's least
    (Rig.delay_ticks: 0 on the simulator, 1 on a network rig), the one the live run measured,
    the one a stored run's `link` event recorded; the largest, at most MAX_DELAY_TICKS."""
    from sim.gate import MAX_DELAY_TICKS

    delay = max(rig_ticks, measured_ticks or 0)
    for ev in run.get("events") or []:
        if ev.get("kind") == "link" and isinstance(ev.get("delay_ticks"), int):
            delay = max(delay, ev["delay_ticks"])
    return min(delay, MAX_DELAY_TICKS)


def limits_json(run_id: int, scenario: dict[str, Any], config: RigConfig,
                gains: dict[str, Any], delay_ticks: int) -> bytes:
    """The answer's JSON (docs/api.md)."""
    from sim.gainrange import BASIS, gain_limits
    from sim.scenario import scenario_from_mapping

    sc = scenario_from_mapping(scenario)
    limits = gain_limits(sc, config, gains, delay_ticks)
    loops = [lim.loop for lim in limits]
    loop = next((name for name in loops if name != "skyhook"), loops[0] if loops else None)
    doc = {
        "run": run_id,
        "loop": loop,
        "gains": {lim.name: {"active": lim.active, "stable_min": lim.stable_min,
                             "stable_max": lim.stable_max, "unit": lim.unit,
                             "active_stable": lim.active_stable, "bound": lim.bound,
                             "loop": lim.loop} for lim in limits},
        "rate_hz": sc.control_rate_hz,
        "delay_ticks": delay_ticks,
        "basis": BASIS,
    }
    return json.dumps(doc, ensure_ascii=False, allow_nan=False,
                      separators=(",", ":")).encode()


@router.get("/runs/{run_id}/gain-limits",
            summary="each live gain's stable range, the others held (the gate's model)",
            response_class=JSONResponse)
def gain_limits_route(run_id: int, request: Request, rig: RigDep) -> Response:
    # sync: FastAPI runs it in its thread pool, off the event loop (the store, the numbers)
    run = run_or_404(rig, run_id)
    live = rig.live is not None and rig.live.run_id == run_id
    gains = active_gains(run)
    if live:
        gains.update(rig.live_gains)
    measured = rig.live.delay_ticks if live and rig.live is not None else None
    delay = delay_of(rig.delay_ticks, measured, run)
    key = (run_id, repr(sorted(gains.items())), delay)
    state = request.app.state
    with _SETUP:
        if not hasattr(state, "gain_limits_cache"):
            state.gain_limits_cache = OrderedDict()
            state.gain_limits_lock = threading.Lock()
    cache: OrderedDict[tuple[int, str, int], bytes] = state.gain_limits_cache
    with state.gain_limits_lock:  # one computation at a time; a second asker finds it kept
        data = cache.get(key)
        if data is None:
            data = limits_json(run_id, run["scenario"], rig.config, gains, delay)
            cache[key] = data
            while len(cache) > GAIN_LIMITS_CACHE:
                cache.popitem(last=False)
        else:
            cache.move_to_end(key)
    return Response(data, media_type="application/json")
