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

The computation (about 30 ms for three gains on the simulator, 50 ms ten periods late,
`python -m timeit`, docs/dashboard.md) runs in the analysis pool (server.analysispool) as
/api/bode does, so the web process's event loop stays free for the e-stop; its JSON is kept
per (run, active gains, delay) in the app (GAIN_LIMITS_CACHE answers), so the page's refresh
after each change costs one computation and a re-read costs none.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from typing import Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool

from server.analysispool import AnalysisPool
from server.api import RigDep, run_or_404
from server.auth import require_token
from server.jsonbody import CheckedJsonRoute
from sim.params import RigConfig
from sim.pid import PidGains

router = APIRouter(prefix="/api", dependencies=[Depends(require_token)],
                   route_class=CheckedJsonRoute)

GAIN_LIMITS_CACHE = 64
"""How many answers the app keeps (least recently used first out)."""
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


def delay_of(rig: Any, run: dict[str, Any], live: bool) -> int:
    """The actuation delay [periods] the gate judges this run's gains with."""
    from sim.gate import MAX_DELAY_TICKS

    delay = int(rig.delay_ticks)
    if live and rig.live is not None:
        delay = max(delay, rig.live.delay_ticks or 0)
    for ev in run.get("events") or []:
        if ev.get("kind") == "link" and isinstance(ev.get("delay_ticks"), int):
            delay = max(delay, ev["delay_ticks"])
    return min(delay, MAX_DELAY_TICKS)


def limits_json(run_id: int, scenario: dict[str, Any], config: RigConfig,
                gains: dict[str, Any], delay_ticks: int) -> bytes:
    """The answer's JSON (docs/api.md): a job of the analysis pool."""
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
async def gain_limits_route(run_id: int, request: Request, rig: RigDep) -> Response:
    run = await run_in_threadpool(run_or_404, rig, run_id)  # the store, off the event loop
    live = rig.live is not None and rig.live.run_id == run_id
    gains = active_gains(run)
    if live:
        gains.update(rig.live_gains)
    delay = delay_of(rig, run, live)
    key = (run_id, repr(sorted(gains.items())), delay)
    cache: OrderedDict[tuple[int, str, int], bytes] | None = getattr(
        request.app.state, "gain_limits_cache", None)
    if cache is None:
        cache = request.app.state.gain_limits_cache = OrderedDict()
    data = cache.get(key)
    if data is None:
        pool: AnalysisPool = request.app.state.analysis
        data = await pool.run(limits_json, run_id, run["scenario"], rig.config, gains, delay)
        cache[key] = data
        while len(cache) > GAIN_LIMITS_CACHE:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return Response(data, media_type="application/json")
