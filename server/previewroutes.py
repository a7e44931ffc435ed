"""POST /api/preview: a test's road and reference before it runs (docs/api.md §Scenarios).

    {"scenario": {…}} or {"preset": "name"}
    -> {"rate_hz", "duration_s", "ticks", "decimated", "t_s": […],
        "series": [{"name": "zr", "unit": "m", "values": […]}, …]}

The scenario is validated here (in the thread pool: a large samples road takes a while),
as POST /api/runs validates it (the same 422 texts and
``loc``, the server's cap on samples included), then sim.preview evaluates its shapes on the
tick grid and decimates them to at most sim.preview.MAX_POINTS points (min/max per bucket).
That work (an iso8608 road tabulates its sum of cosines over the run) runs in the analysis
pool's worker processes (server.analysispool), never in the web process: a 503 with
Retry-After when every worker is busy and the queue is full, as for the analysis routes.
"""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool

from server.analysispool import AnalysisPool
from server.auth import require_token
from server.jsonbody import CheckedJsonRoute
from server.rig import Rig, get_rig
from sim.preview import preview
from sim.scenario import Scenario

router = APIRouter(prefix="/api", dependencies=[Depends(require_token)],
                   route_class=CheckedJsonRoute)
RigDep = Annotated[Rig, Depends(get_rig)]


class PreviewRequest(BaseModel):
    """POST /api/preview: a scenario (docs/physics.md §15) or a preset name."""

    model_config = ConfigDict(extra="forbid")
    scenario: dict[str, Any] | None = Field(
        None, description="a test of the shape of docs/physics.md §15")
    preset: str | None = Field(None, max_length=200, description="a preset name instead")


def preview_json(scenario: Scenario) -> bytes:
    """The analysis pool's job: the preview document of a validated scenario, as JSON."""
    return json.dumps(preview(scenario).to_mapping()).encode("utf-8")


def validated(rig: Rig, body: PreviewRequest) -> Scenario:
    """The request's test, validated as POST /api/runs does (ParameterError: 422)."""
    scenario = rig.scenario_of(body.scenario, body.preset)
    rig.check_run_size(scenario)
    return scenario


@router.post("/preview", summary="a test's road and reference on its tick grid, decimated, "
             "without running it", response_class=JSONResponse)
async def post_preview(body: PreviewRequest, request: Request, rig: RigDep) -> Response:
    scenario = await run_in_threadpool(validated, rig, body)
    pool: AnalysisPool = request.app.state.analysis
    return Response(await pool.run(preview_json, scenario), media_type="application/json")
