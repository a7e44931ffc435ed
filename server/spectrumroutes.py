"""Routes of a recorded run in frequency (docs/api.md §Analysis): its PSD and its measured
road response against the model.

    GET /api/runs/{run_id}/psd?channel=NAME&segment_s=S&detrend=constant|linear
    GET /api/runs/{run_id}/response?response=H_A|H_RS|H_TD&source=true|measured&segment_s=S

The handler checks what it can from the run's record (the channel, the road, the segment's
range) and hands the rest to the analysis pool (server.analysispool): the job
(server.spectrumjobs) reads the samples from the store itself and writes the JSON. A live run
is analysed on the samples stored when the request came.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool

from server import spectrumjobs
from server.analysispool import BUSY_DELAY_S, AnalysisBusy, AnalysisPool, Job
from server.api import run_or_404
from server.auth import require_token
from server.channels import Channels
from server.jsonbody import CheckedJsonRoute
from server.rig import Rig
from server.spectrummodel import road_of
from sim.errors import ParameterError

SegmentQuery = Annotated[float | None, Query(gt=0.0, le=3600.0,
                                             description="Welch segment [s]")]
router = APIRouter(prefix="/api", dependencies=[Depends(require_token)],
                   route_class=CheckedJsonRoute)

__all__ = ["router"]


def _record(run: dict[str, Any]) -> dict[str, Any]:
    """What the job needs of the run's record (the rest stays in the web process)."""
    keys = ("id", "name", "status", "n_samples", "rate_hz", "columns", "scenario",
            "parameters")
    out = {k: run[k] for k in keys}
    out["events"] = [e for e in run["events"] if e.get("kind") == "gain_change"]
    return out


async def _run(request: Request, run_id: int) -> tuple[Rig, dict[str, Any]]:
    """The rig and the run's record (404 if none), read off the event loop; first, while
    the analysis pool is full, its 503 held BUSY_DELAY_S as server.analysispool's
    BusyAtTheDoor holds it for the fixed analysis paths (a client retrying at once then
    costs two requests a second, not thousands, and no store read)."""
    pool: AnalysisPool = request.app.state.analysis
    if pool.full:
        await asyncio.sleep(BUSY_DELAY_S)
        raise AnalysisBusy(pool.busy_text())
    rig: Rig = request.app.state.rig
    return rig, await run_in_threadpool(run_or_404, rig, run_id)


async def _pooled(request: Request, job: Job, *args: Any) -> Response:
    """The job's JSON, from the analysis pool (503 when it is full), as server.api's
    analysis routes answer."""
    pool: AnalysisPool = request.app.state.analysis
    return Response(await pool.run(job, *args), media_type="application/json")


def _unit(run: dict[str, Any], channel: str) -> str:
    columns = [str(c) for c in run["columns"]]
    if channel not in columns or channel == "t":
        shown = ", ".join(c for c in columns if c != "t")
        raise ParameterError("channel", f"must be one of the run's channels ({shown}), got "
                             f"{channel!r}")
    try:
        return Channels.of([channel]).units[0]
    except KeyError:
        return "1"


@router.get("/runs/{run_id}/psd", response_class=JSONResponse,
            summary="power spectral density of one channel of a run (Welch)")
async def run_psd(request: Request, run_id: int,
                  channel: Annotated[str, Query(min_length=1, max_length=100)],
                  segment_s: SegmentQuery = None,
                  detrend: Literal["constant", "linear"] = "constant") -> Response:
    rig, run = await _run(request, run_id)
    unit = _unit(run, channel)
    spectrumjobs.segment_samples(segment_s, int(run["n_samples"]), float(run["rate_hz"]))
    return await _pooled(request, spectrumjobs.psd_json, str(rig.store.path), _record(run),
                           channel, unit, segment_s, detrend)


@router.get("/runs/{run_id}/response", response_class=JSONResponse,
            summary="measured road response of a sine or chirp run, and the model's")
async def run_response(request: Request, run_id: int,
                       response: Literal["H_A", "H_RS", "H_TD"] = "H_A",
                       source: Literal["true", "measured"] = "true",
                       segment_s: SegmentQuery = None) -> Response:
    rig, run = await _run(request, run_id)
    road = road_of(run)
    if road.kind == "chirp" or segment_s is not None:
        spectrumjobs.segment_samples(segment_s, int(run["n_samples"]), float(run["rate_hz"]))
    return await _pooled(request, spectrumjobs.response_json, str(rig.store.path),
                           _record(run), response, source, segment_s)
