"""The user presets' routes (docs/api.md §Scenarios): list, read (or download), save, delete.

    GET    /api/user-presets              [{name, description, saved_at}], sorted by name
    GET    /api/user-presets/{name}       the document (?download=1: as NAME.json)
    PUT    /api/user-presets/{name}       {"description"?, "scenario"} -> 201 new, 200 replaced
    DELETE /api/user-presets/{name}       204, 404

The scenario is validated as POST /api/runs validates a run's (sim.scenario and the
server's cap on samples; a 422 names the field under ``scenario``); a name equal to a
built-in preset's is 409. The files are server.userpresets' (one per preset in
<data folder>/presets/, written atomically); its refusals become 413 (too large), 507 (the
count bound, a full disk) and 503 (a folder that cannot be written). Every route needs the
operator token when one is set.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from server import userpresets
from server.auth import require_token
from server.jsonbody import CheckedJsonRoute
from server.rig import Rig, get_rig
from server.tracecsv import attachment
from server.userpresets import UserPresets
from sim import validate
from sim.errors import ParameterError
from sim.scenario import scenario_from_mapping

router = APIRouter(prefix="/api", dependencies=[Depends(require_token)],
                   route_class=CheckedJsonRoute)
RigDep = Annotated[Rig, Depends(get_rig)]
STATUS_OF = {userpresets.TooLargeError: 413, userpresets.TooManyError: 507,
             userpresets.NoSpaceError: 507, userpresets.CannotWriteError: 503}


class PresetRequest(BaseModel):
    """PUT /api/user-presets/{name}: the scenario to keep, and a description."""

    model_config = ConfigDict(extra="forbid")
    description: str = Field("", max_length=userpresets.MAX_DESCRIPTION_CHARS,
                             description="one line shown beside the name")
    scenario: dict[str, Any] = Field(description="a test of the shape of docs/physics.md §15")


@functools.lru_cache(maxsize=8)
def _store(folder: Path) -> UserPresets:
    """One UserPresets (and its lock) per presets folder of this process."""
    return UserPresets(folder)


def presets_of(request: Request) -> UserPresets:
    return _store(Path(request.app.state.settings.data) / userpresets.FOLDER)


StoreDep = Annotated[UserPresets, Depends(presets_of)]


def checked_name(name: str) -> str:
    """The path's name, or a 422 naming it (loc ["path", "name"]) with the accepted form."""
    problem = userpresets.name_problem(name)
    if problem is not None:
        raise HTTPException(422, [{"loc": ["path", "name"], "msg": f"name: {problem}",
                                   "type": "value_error"}])
    return name


def builtin_names() -> frozenset[str]:
    from sim.presets import presets

    return frozenset(p["name"] for p in presets())


@router.get("/user-presets", summary="the user presets: name, description, saved_at")
def list_user_presets(store: StoreDep) -> list[dict[str, str]]:
    return [row.to_mapping() for row in store.listing()]


@router.get("/user-presets/{name}", summary="one user preset's document (download=1: a file)")
def get_user_preset(name: str, store: StoreDep,
                    download: Annotated[bool, Query(description="as NAME.json")] = False
                    ) -> Response:
    doc = store.get(checked_name(name))
    if doc is None:
        raise HTTPException(404, f"user preset {name!r} not found")
    headers = {"Content-Disposition": attachment(f"{name}.json")} if download else {}
    return Response(json.dumps(doc, ensure_ascii=False, indent=1) + "\n",
                    media_type="application/json", headers=headers)


@router.put("/user-presets/{name}", summary="save a scenario as a user preset (201 new, 200 "
            "replaced)", status_code=200)
def put_user_preset(name: str, body: PresetRequest, store: StoreDep, rig: RigDep,
                    response: Response) -> dict[str, Any]:
    checked_name(name)
    if name in builtin_names():
        raise HTTPException(409, f"{name!r} is the name of a built-in preset; choose another")
    if body.description:
        validate.text("description", body.description, userpresets.MAX_DESCRIPTION_CHARS)
    try:
        rig.check_run_size(scenario_from_mapping(body.scenario))
    except ParameterError as e:
        raise ParameterError(validate.join("scenario", e.field), e.detail) from None
    try:
        new = store.put(name, body.description, body.scenario)
    except userpresets.PresetError as e:
        raise HTTPException(STATUS_OF.get(type(e), 503), str(e)) from None
    response.status_code = 201 if new else 200
    return {"name": name, "description": body.description, "saved_at": store.saved_at(name),
            "created": new}


@router.delete("/user-presets/{name}", status_code=204, summary="delete a user preset",
               response_class=Response)
def delete_user_preset(name: str, store: StoreDep) -> Response:
    try:
        found = store.delete(checked_name(name))
    except userpresets.PresetError as e:
        raise HTTPException(STATUS_OF.get(type(e), 503), str(e)) from None
    if not found:
        raise HTTPException(404, f"user preset {name!r} not found")
    return Response(status_code=204)
