"""The vehicle's parameters: read the list (with its progress), search it, set one or a batch, each confirmed.

    GET  /api/params?sysid=&search=&limit=     {"status": {state, received, total, missing, ...}, "params": [...]}
    POST /api/params/refresh {"sysid"}         read the whole list again (token required); 202 with the status
    PUT  /api/params/{name} {"value", "confirm": true, "sysid"}    set one (token); 201 with its record
    POST /api/params/batch {"values": {name: value}, "confirm": true, "sysid"}  several (token); 201, the records
    GET  /api/params/sets, GET /api/params/sets/{id}

A set's record (``backend.link.params.ParamSetRecord``) is "queued", then "sent", then "confirmed", "rounded"
(the vehicle stored another value: ``stored``), "refused" (it kept its value or said "Param write denied") or
"timed_out". Changing a parameter changes how the vehicle flies: a set needs ``"confirm": true`` (428
otherwise). Only a live link has parameters (409 for a log replay or without a source); 409 while a set of the
same parameter is in flight or the vehicle is lost; 422 for a bad name or value, or a name missing from the
vehicle's complete list.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query
from fastapi import Path as PathParam
from pydantic import BaseModel, ConfigDict, Field

from backend.api.deps import SourcesDep, TokenDep
from backend.api.problems import PROBLEM_RESPONSES, Problem
from backend.ingest import Sources
from backend.link.commands import CommandInvalid, CommandRefused
from backend.link.params import NAME_LENGTH, ParamService, ParamSettings

router = APIRouter(prefix="/api/params", tags=["params"], responses=PROBLEM_RESPONSES)
SETS_KEPT = ParamSettings().keep
_REFUSALS = {409: {"model": Problem, "description": "no live link, the vehicle is unknown or lost, or a set of "
                                                    "that parameter is in flight"},
             422: {"model": Problem, "description": "a bad name or value, or a name the vehicle does not have"}}
_UNCONFIRMED = {428: {"model": Problem, "description": "a set without \"confirm\": true"}}


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")

    sysid: int | None = Field(None, ge=1, le=255, description="target vehicle; needed when several are on the link")


class SetRequest(_Request):
    value: float = Field(description="the new value (sent as a MAVLink float)")
    confirm: bool = Field(False, description="the user confirmed the change")


class BatchRequest(_Request):
    values: dict[str, float] = Field(min_length=1, description="name -> new value")
    confirm: bool = Field(False, description="the user confirmed the changes")


def get_params(sources: Sources) -> ParamService:
    """The live link's parameter service; 409 when the source has none."""
    service = sources.params
    if service is None:
        what = "there is no source" if sources.kind is None else f"the source is a {sources.kind}: {sources.target}"
        raise HTTPException(409, f"parameters need a live link to a vehicle ({what}); connect one with "
                                 "POST /api/links")
    return service


def _refusing(call: Any, *args: Any) -> Any:
    """``call(*args)`` with the service's refusals as HTTP problems (422 invalid, 409 not now)."""
    try:
        return call(*args)
    except CommandInvalid as exc:
        raise HTTPException(422, str(exc)) from exc
    except CommandRefused as exc:
        raise HTTPException(409, str(exc)) from exc


@router.get("", responses=_REFUSALS)
def listing(sources: SourcesDep, sysid: Annotated[int | None, Query(ge=1, le=255)] = None,
            search: Annotated[str, Query(max_length=NAME_LENGTH)] = "",
            limit: Annotated[int, Query(ge=1, le=10000)] = 10000) -> dict[str, Any]:
    """The list's progress (``status``: state idle / requesting / complete / incomplete / failed, received of
    total, missing indices) and the known parameters whose name contains ``search`` (any case), by name:
    ``params`` [{name, value, param_type, type, index}] (at most ``limit``; ``matches`` counts them all)."""
    service = get_params(sources)
    status = _refusing(service.status, sysid)
    found = _refusing(service.params, status.sysid, search)
    return {"status": status.as_dict(), "matches": len(found), "params": [e.as_dict() for e in found[:limit]]}


@router.post("/refresh", status_code=202, responses=_REFUSALS)
def refresh(sources: SourcesDep, _: TokenDep, body: _Request | None = None) -> dict[str, Any]:
    """Read every parameter again (PARAM_REQUEST_LIST, then the missing indices one by one); 202, the status."""
    return _refusing(get_params(sources).request_list, body.sysid if body else None).as_dict()


@router.put("/{name}", status_code=201, responses={**_REFUSALS, **_UNCONFIRMED})
def set_one(sources: SourcesDep, _: TokenDep, body: SetRequest,
            name: Annotated[str, PathParam(min_length=1, max_length=NAME_LENGTH)]) -> dict[str, Any]:
    """Set parameter ``name``; 201 with its record (state "queued"; the answer follows in GET .../sets/{id})."""
    if not body.confirm:
        raise HTTPException(428, f"setting {name} to {body.value:g} needs \"confirm\": true - the vehicle uses the "
                                 "new value at once")
    return _refusing(get_params(sources).submit_set, name, body.value, body.sysid).as_dict()


@router.post("/batch", status_code=201, responses={**_REFUSALS, **_UNCONFIRMED})
def set_batch(sources: SourcesDep, _: TokenDep, body: BatchRequest) -> list[dict[str, Any]]:
    """Set several parameters, each confirmed or reported on its own; 201 with their records (one batch id)."""
    if not body.confirm:
        raise HTTPException(428, f"setting {len(body.values)} parameters needs \"confirm\": true")
    return [r.as_dict() for r in _refusing(get_params(sources).submit_batch, body.values, body.sysid)]


@router.get("/sets")
def sets(sources: SourcesDep, limit: Annotated[int, Query(ge=1, le=SETS_KEPT)] = SETS_KEPT) -> list[dict[str, Any]]:
    """The latest sets, newest first (empty without a live link)."""
    service = sources.params
    return [] if service is None else [r.as_dict() for r in service.sets(limit)]


@router.get("/sets/{set_id}", responses={404: {"model": Problem, "description": "no such set"}})
def one_set(sources: SourcesDep, set_id: Annotated[int, PathParam(ge=1)]) -> dict[str, Any]:
    """One set's record; 404 when unknown (or forgotten)."""
    record = None if sources.params is None else sources.params.get(set_id)
    if record is None:
        raise HTTPException(404, f"no parameter set {set_id} (only the latest {SETS_KEPT} are kept)")
    return record.as_dict()
