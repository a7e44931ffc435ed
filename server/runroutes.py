"""The routes that manage stored runs (docs/api.md §Runs): rename and annotate, delete, and
the run's metadata, the JSON sidecar of its CSV.

    PATCH  /api/runs/{run_id}            {"name"?: 1..200 chars, "notes"?: ≤ 10000 chars}
    DELETE /api/runs/{run_id}            204; 409 while the run is queued or running
    GET    /api/runs/{run_id}/metadata   run-ID-NAME.json: the run, its scenario, parameters,
                                         events, and every CSV column's unit and meaning

The token and origin rules are those of every /api route (server.auth through the router's
dependency, server.origin's guard in front of the app). The edits are the store's
(server.storeedits) on its one write connection; while the storage is failing (the
recorder's latch, docs/safety.md §Storage failure), or when the write itself fails, the
answer is 503 with the reason: nothing is changed then.
"""

from __future__ import annotations

import json
import sqlite3
from typing import Any

from fastapi import APIRouter, Depends, HTTPException
from fastapi.responses import Response
from pydantic import BaseModel, ConfigDict, Field

from server.api import RigDep, run_or_404
from server.auth import require_token
from server.jsonbody import CheckedJsonRoute
from server.rig import Rig
from server.storeedits import MAX_NAME_CHARS, MAX_NOTES_CHARS, RunIsLiveError, UnknownRunError
from server.tracecsv import attachment
from sim.columns import describe
from sim.errors import ParameterError

router = APIRouter(prefix="/api", dependencies=[Depends(require_token)],
                   route_class=CheckedJsonRoute)

METADATA_FORMAT = "quartercar-run-metadata"
METADATA_VERSION = 1
"""The sidecar's format name and version (docs/api.md §GET /api/runs/{run_id}/metadata)."""
RUN_FIELDS = ("id", "name", "notes", "status", "error", "created_at", "started_at",
              "ended_at", "n_samples", "duration_s", "rate_hz", "pace", "controller", "gains",
              "metrics")
"""The fields of the stored run that head the sidecar, in this order."""


class RunEdit(BaseModel):
    """PATCH /api/runs/{run_id}: a new name, new notes, or both."""

    model_config = ConfigDict(extra="forbid")
    name: str | None = Field(None, min_length=1, max_length=MAX_NAME_CHARS,
                             description="1 to 200 characters, no control characters")
    notes: str | None = Field(None, max_length=MAX_NOTES_CHARS,
                              description="up to 10000 characters; line breaks allowed")


def csv_filename(run_id: int, name: str) -> str:
    """The CSV download's name, as GET /api/runs/{run_id}/csv gives it."""
    return f"run-{run_id}-{name}.csv"


def _writable(rig: Rig) -> None:
    """503 while the storage is failing: an edit waits until the store writes again."""
    failure = rig.recorder.failure
    if failure is not None:
        raise HTTPException(503, f"{failure.reason}; runs cannot be edited until the store "
                                 "can write again")


def _storage_failed(exc: Exception) -> HTTPException:
    return HTTPException(503, f"storage: {exc} ({type(exc).__name__}); nothing was changed")


@router.patch("/runs/{run_id}", summary="rename a run or set its notes (any run, a live one "
              "too)")
def edit_run(run_id: int, body: RunEdit, rig: RigDep) -> dict[str, Any]:
    run_or_404(rig, run_id)
    if body.name is None and body.notes is None:
        raise ParameterError("name", "give name, notes or both")
    _writable(rig)
    try:
        rig.store.annotate(run_id, name=body.name, notes=body.notes)
    except UnknownRunError:
        raise HTTPException(404, f"run {run_id} not found") from None
    except (sqlite3.Error, OSError) as exc:
        raise _storage_failed(exc) from None
    return run_or_404(rig, run_id)


@router.delete("/runs/{run_id}", status_code=204,
               summary="delete an ended run with its events and samples", response_class=Response)
def delete_run(run_id: int, rig: RigDep) -> Response:
    run_or_404(rig, run_id)
    _writable(rig)
    try:
        rig.store.delete_run(run_id)
    except UnknownRunError:
        raise HTTPException(404, f"run {run_id} not found") from None
    except RunIsLiveError as exc:
        raise HTTPException(409, str(exc)) from None
    except (sqlite3.Error, OSError) as exc:
        raise _storage_failed(exc) from None
    return Response(status_code=204)


def metadata(run: dict[str, Any]) -> dict[str, Any]:
    """The sidecar of a stored run (GET /api/runs/{id} as `run`)."""
    return {
        "format": METADATA_FORMAT,
        "format_version": METADATA_VERSION,
        **{field: run.get(field) for field in RUN_FIELDS},
        "csv": {"file": csv_filename(run["id"], run["name"]), "rows": run["n_samples"],
                "header": "the first line: the column names below, comma-separated",
                "values": "the shortest text that reads back as the same float64; nan, inf, "
                          "-inf for non-finite values",
                "t": "t_k = k / rate_hz for the row of tick k, from 0"},
        "columns": describe(run["columns"]),
        "scenario": run["scenario"],
        "parameters": run["parameters"],
        "events": run["events"],
    }


@router.get("/runs/{run_id}/metadata", summary="the JSON sidecar of the run's CSV: scenario, "
            "parameters, events, each column's unit and meaning", response_class=Response)
def run_metadata(run_id: int, rig: RigDep) -> Response:
    run = run_or_404(rig, run_id)
    text = json.dumps(metadata(run), indent=2, ensure_ascii=False, allow_nan=False)
    return Response(text + "\n", media_type="application/json", headers={
        "Content-Disposition": attachment(f"run-{run_id}-{run['name']}.json")})
