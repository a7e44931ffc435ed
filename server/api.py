"""The HTTP API (docs/api.md): presets, parameters, runs, CSV, live gains, e-stop, analysis, stats.

Handlers stay thin: validation is sim's (a ParameterError becomes 422 naming the field), a
run's rules are the coordinator's (server.rig, whose refusals server.app maps to 409/503),
the data is server.store's. Every route but /api/health and
/api/estop needs the operator token when one is set (server.auth).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field

from server import analysis
from server.analysispool import AnalysisPool, Job
from server.auth import require_token
from server.jsonbody import CheckedJsonRoute
from server.rig import Rig, get_rig
from server.runstatus import Pace
from server.tracecsv import attachment
from sim.errors import ParameterError
from sim.lqr import LqrWeights

RigDep = Annotated[Rig, Depends(get_rig)]
# CheckedJsonRoute: an out-of-range number or a lone surrogate in a body is a 422 naming it
open_router = APIRouter(prefix="/api", route_class=CheckedJsonRoute)
router = APIRouter(prefix="/api", dependencies=[Depends(require_token)],
                   route_class=CheckedJsonRoute)

MAX_RUN_ID = 2**31 - 1


class RunRequest(BaseModel):
    """POST /api/runs: a scenario (docs/physics.md §15) or a preset name, and the pace."""

    model_config = ConfigDict(extra="forbid")
    scenario: dict[str, Any] | None = Field(
        None, description="a test of the shape of docs/physics.md §15")
    preset: str | None = Field(None, max_length=200, description="a preset name instead")
    pace: Pace | None = Field(None, description="default: realtime")


class PidRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kp: float = Field(ge=0.0, le=1e6)
    ki: float = Field(ge=0.0, le=1e6)
    kd: float = Field(ge=0.0, le=1e6)
    derivative_filter_hz: float | None = Field(None, gt=0.0, le=1e5)


class LqrRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    weights: str | None = None
    q_rattle: float | None = Field(None, ge=0.0, le=1e9)
    q_tire: float | None = Field(None, ge=0.0, le=1e9)
    r_force: float | None = Field(None, gt=0.0, le=1e3)
    K: list[float] | None = Field(None, min_length=4, max_length=4)


class SkyhookRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    c_sky_Nspm: float = Field(ge=0.0, le=1e5)


class GainsRequest(BaseModel):
    """PATCH /api/runs/{id}/gains: exactly one loop's new gains."""

    model_config = ConfigDict(extra="forbid")
    force_pid: PidRequest | None = None
    position_pid: PidRequest | None = None
    lqr: LqrRequest | None = None
    skyhook: SkyhookRequest | None = None


@open_router.get("/health", summary="liveness, version, and what is degraded")
async def health(rig: RigDep) -> dict[str, Any]:
    # async: answered on the event loop; rig.health only reads in-memory state
    from importlib.metadata import version

    return {**rig.health(), "version": version("quartercar")}


@open_router.post("/estop", summary="emergency stop: actuator to zero within one tick")
async def estop(request: Request) -> dict[str, Any]:
    """server.estop.EstopFastPath answers this before routing; this route is its schema
    and the same press for an app built without that middleware."""
    import time

    from server.estop import press

    arrived = time.perf_counter()
    return await press(request.app.state.rig, arrived)


@router.get("/presets", summary="the built-in tests by name (as `quartercar presets`)")
def presets() -> list[dict[str, Any]]:
    from sim.presets import presets as all_presets

    return all_presets()


@router.get("/params", summary="the active rig parameters and limits, with units and sources")
def params(rig: RigDep) -> dict[str, Any]:
    return rig.config.describe()


@router.post("/runs", status_code=201, summary="start a test; 409 while another holds the rig")
def start_run(body: RunRequest, rig: RigDep) -> dict[str, Any]:
    scenario = rig.scenario_of(body.scenario, body.preset)  # validated once, here
    return rig.start_run(scenario, body.pace)


TextQuery = Annotated[str | None, Query(max_length=200)]


@router.get("/runs", summary="runs, newest first: a page of those matching the filters; "
            "X-Total-Count says how many match")
def list_runs(rig: RigDep, response: Response,
              limit: Annotated[int, Query(ge=1, le=1000)] = 200,
              offset: Annotated[int, Query(ge=0, le=MAX_RUN_ID)] = 0,
              name: TextQuery = None, status: TextQuery = None, controller: TextQuery = None,
              since: TextQuery = None, until: TextQuery = None) -> list[dict[str, Any]]:
    """Filters (server.store.Store.list_runs): name a case-insensitive substring, status and
    controller exact, since <= created_at < until; a bad one is a 422 naming it."""
    filters = {"name": name or None, "status": status or None,
               "controller": controller or None, "since": since or None,
               "until": until or None}
    total = rig.store.count_runs(**filters)
    response.headers["X-Total-Count"] = str(total)
    return rig.list_runs(limit=limit, offset=offset, **filters)


def run_or_404(rig: Rig, run_id: int) -> dict[str, Any]:
    """The stored run (its record, as GET /api/runs/{id}), or 404 naming it; every route
    under /api/runs/{run_id} starts with it."""
    if not 1 <= run_id <= MAX_RUN_ID:
        raise HTTPException(404, f"run {run_id} not found")
    run = rig.get_run(run_id)
    if run is None:
        raise HTTPException(404, f"run {run_id} not found")
    return run


@router.get("/runs/{run_id}", summary="one run: scenario, parameters, metrics, events")
def get_run(run_id: int, rig: RigDep) -> dict[str, Any]:
    return run_or_404(rig, run_id)


@router.get("/runs/{run_id}/csv", summary="the trace as CSV, docs/physics.md §17 (also mid-run)",
            response_class=StreamingResponse)
def run_csv(run_id: int, rig: RigDep) -> StreamingResponse:
    run = run_or_404(rig, run_id)
    lines: Iterator[str] = rig.store.iter_csv(run_id)
    disposition = attachment(f"run-{run_id}-{run['name']}.csv")
    return StreamingResponse(lines, media_type="text/csv",
                             headers={"Content-Disposition": disposition})


@router.post("/runs/{run_id}/stop", summary="end the running test; status stopped")
def stop_run(run_id: int, rig: RigDep) -> dict[str, Any]:
    run_or_404(rig, run_id)
    return rig.stop_run(run_id)


@router.patch("/runs/{run_id}/gains",
              summary="live gains, checked by the safety gate, applied from the next tick")
def patch_gains(run_id: int, body: GainsRequest, rig: RigDep) -> dict[str, Any]:
    run_or_404(rig, run_id)
    given = body.model_dump(exclude_none=True)
    if len(given) != 1:
        raise ParameterError("gains", "give exactly one of force_pid, position_pid, lqr, "
                             f"skyhook; got {sorted(given) or 'none'}")
    (loop, gains), = given.items()
    return rig.change_gains(run_id, loop, gains)


@router.get("/stats", summary="loop timing of the current or last run, and stream clients")
def stats(rig: RigDep) -> dict[str, Any]:
    return rig.stats()


def _weights(weights: str | None, q_rattle: float | None, q_tire: float | None,
             r_force: float | None) -> LqrWeights:
    explicit = (q_rattle, q_tire, r_force)
    if all(v is None for v in explicit):
        return LqrWeights.named(weights or "ride-moderate")
    if weights is not None or any(v is None for v in explicit):
        raise ParameterError("weights", "give a weights name or all of q_rattle, q_tire, "
                             "r_force")
    assert q_rattle is not None and q_tire is not None and r_force is not None
    return LqrWeights(q_rattle=q_rattle, q_tire=q_tire, r_force=r_force)


WeightQuery = Annotated[str | None, Query(max_length=100)]
PositiveQuery = Annotated[float | None, Query(ge=0.0, le=1e9)]


async def _analysis(request: Request, job: Job, *args: Any) -> Response:
    """The job's JSON, computed and encoded in the analysis pool (503 when it is full)."""
    pool: AnalysisPool = request.app.state.analysis
    return Response(await pool.run(job, *args), media_type="application/json")


@router.get("/modes", summary="natural frequencies and mode shapes (as `quartercar modes`)",
            response_class=JSONResponse)
async def get_modes(request: Request) -> Response:
    return await _analysis(request, analysis.modes_json, request.app.state.rig.config)


@router.get("/lqr", summary="LQR design (as `quartercar lqr`)", response_class=JSONResponse)
async def get_lqr(request: Request, weights: WeightQuery = None, q_rattle: PositiveQuery = None,
                  q_tire: PositiveQuery = None, r_force: PositiveQuery = None) -> Response:
    return await _analysis(request, analysis.lqr_json, request.app.state.rig.config,
                           _weights(weights, q_rattle, q_tire, r_force))


@router.get("/bode", summary="frequency response, passive and active (as `quartercar bode`)",
            response_class=JSONResponse)
async def get_bode(request: Request, weights: WeightQuery = None,
                   q_rattle: PositiveQuery = None, q_tire: PositiveQuery = None,
                   r_force: PositiveQuery = None,
                   f_min: Annotated[float, Query(gt=0.0, le=1e4)] = 0.1,
                   f_max: Annotated[float, Query(gt=0.0, le=1e4)] = 100.0,
                   points: Annotated[int, Query(ge=2, le=100000)] = 500) -> Response:
    cap = request.app.state.settings.bode_max_points
    if points > cap:
        raise ParameterError("points", f"must be <= {cap} (the server's bode_max_points), "
                             f"got {points}")
    return await _analysis(request, analysis.bode_json, request.app.state.rig.config,
                           _weights(weights, q_rattle, q_tire, r_force), f_min, f_max, points)
