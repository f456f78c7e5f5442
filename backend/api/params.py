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
same parameter is in flight, the vehicle is lost or its complete list has no such name; 422 for a bad name or
value (the API document declares those: its schema of each request).
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, HTTPException, Query
from fastapi import Path as PathParam
from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema
from starlette.convertors import Convertor, register_url_convertor

from backend.api import schemas
from backend.api.deps import SourcesDep, TokenDep
from backend.api.problems import PROBLEM_RESPONSES, Problem
from backend.api.schemas import Sysid
from backend.ingest import Sources
from backend.link.commands import CommandInvalid, CommandRefused, NotOffered
from backend.link.params import NAME_LENGTH, ParamService, ParamSettings

router = APIRouter(prefix="/api/params", tags=["params"], responses=PROBLEM_RESPONSES)
SETS_KEPT = ParamSettings().keep
_REFUSALS = {409: {"model": Problem, "description": "no live link, the vehicle is unknown or lost, or a set of "
                                                    "that parameter is in flight"},
             422: {"model": Problem, "description": "a bad name or value, or a name the vehicle does not have"}}
_UNCONFIRMED = {428: {"model": Problem, "description": "a set without \"confirm\": true"}}


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)  # JSON's own types only, as the document says

    sysid: Sysid | None = Field(
        None, description="target vehicle; needed when several are on the link")


FLOAT32_MAX = float(np.finfo(np.float32).max)
ParamValue = Annotated[float, WithJsonSchema({"type": "number", "minimum": -FLOAT32_MAX, "maximum": FLOAT32_MAX})]
"""A value as the document declares it: one a MAVLink float holds (the service says what is wrong with others)."""
_SPACE = r"\t\n\v\f\r \x1c-\x1f\x85\xa0\u1680\u2000-\u200a\u2028\u2029\u202f\u205f\u3000"  # str.strip's
_ASCII_MARK = r"\x00-\x08\x0e-\x1b\x21-\x7f"  # an ASCII character that is not white space
ROUTES = ("batch", "refresh", "sets")  # /api/params/<these> are routes of their own, not parameters


class _ParamName(Convertor[str]):
    """A path segment that is a parameter's name, not one of ``ROUTES`` (PUT /api/params/batch is a 405, not a
    set of BATCH)."""

    regex = f"(?!(?:{'|'.join(ROUTES)})(?:/|$))[^/]+"

    def convert(self, value: str) -> str:
        return value

    def to_string(self, value: str) -> str:
        return value


register_url_convertor("param_name", _ParamName())
NAME_PATTERN = (rf"^(?!(?:{'|'.join(ROUTES)})$)[{_SPACE}]*"
                rf"(?:[{_ASCII_MARK}]|[{_ASCII_MARK}][\x00-\x7f]{{0,{NAME_LENGTH - 2}}}[{_ASCII_MARK}])[{_SPACE}]*$")
"""A parameter name the service takes: 1 to NAME_LENGTH ASCII characters once stripped of white space (any
case), for the API document."""


def _confirmed_schema(schema: dict[str, Any]) -> None:
    """The document's schema of a set: ``confirm`` required and true (the handler answers 428 without it)."""
    schema["properties"]["confirm"] = {**schema["properties"]["confirm"], "const": True}
    schema["properties"]["confirm"].pop("default", None)
    schema["required"] = [*schema.get("required", []), "confirm"]


class RefreshRequest(_Request):
    """Read a vehicle's whole list again (the body may be left out while one vehicle is on the link)."""


class SetRequest(_Request):
    model_config = ConfigDict(extra="forbid", json_schema_extra=_confirmed_schema)
    value: ParamValue = Field(description="the new value (sent as a MAVLink float)")
    confirm: bool = Field(False, description="the user confirmed the change")


class BatchRequest(_Request):
    model_config = ConfigDict(extra="forbid", json_schema_extra=_confirmed_schema)
    values: Annotated[dict[str, ParamValue], WithJsonSchema({
        "type": "object", "minProperties": 1, "propertyNames": {"pattern": NAME_PATTERN},
        "additionalProperties": {"type": "number", "minimum": -FLOAT32_MAX, "maximum": FLOAT32_MAX}})] = Field(
        min_length=1, description="name -> new value")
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
    """``call(*args)`` with the service's refusals as HTTP problems (422 invalid, 409 not now or not this
    vehicle's)."""
    try:
        return call(*args)
    except (CommandRefused, NotOffered) as exc:
        raise HTTPException(409, str(exc)) from exc
    except CommandInvalid as exc:
        raise HTTPException(422, str(exc)) from exc


@router.get("", response_model=schemas.ParamListing, responses=_REFUSALS)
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


@router.post("/refresh", status_code=202, response_model=schemas.ParamListStatus, responses=_REFUSALS)
def refresh(sources: SourcesDep, _: TokenDep, body: RefreshRequest | None = None) -> dict[str, Any]:
    """Read every parameter again (PARAM_REQUEST_LIST, then the missing indices one by one); 202, the status."""
    return _refusing(get_params(sources).request_list, body.sysid if body else None).as_dict()


@router.put("/{name:param_name}", status_code=201, response_model=schemas.ParamSetRecord,
            responses={**_REFUSALS, **_UNCONFIRMED})
def set_one(sources: SourcesDep, _: TokenDep, body: SetRequest,
            name: Annotated[str, PathParam(min_length=1, max_length=NAME_LENGTH,
                                           json_schema_extra={"pattern": NAME_PATTERN})]) -> dict[str, Any]:
    """Set parameter ``name``; 201 with its record (state "queued"; the answer follows in GET .../sets/{id})."""
    if not body.confirm:
        raise HTTPException(428, f"setting {name} to {body.value:g} needs \"confirm\": true - the vehicle uses the "
                                 "new value at once")
    return _refusing(get_params(sources).submit_set, name, body.value, body.sysid).as_dict()


@router.post("/batch", status_code=201, response_model=list[schemas.ParamSetRecord],
             responses={**_REFUSALS, **_UNCONFIRMED})
def set_batch(sources: SourcesDep, _: TokenDep, body: BatchRequest) -> list[dict[str, Any]]:
    """Set several parameters, each confirmed or reported on its own; 201 with their records (one batch id)."""
    if not body.confirm:
        raise HTTPException(428, f"setting {len(body.values)} parameters needs \"confirm\": true")
    return [r.as_dict() for r in _refusing(get_params(sources).submit_batch, body.values, body.sysid)]


@router.get("/sets", response_model=list[schemas.ParamSetRecord])
def sets(sources: SourcesDep, limit: Annotated[int, Query(ge=1, le=SETS_KEPT)] = SETS_KEPT) -> list[dict[str, Any]]:
    """The latest sets, newest first (empty without a live link)."""
    service = sources.params
    return [] if service is None else [r.as_dict() for r in service.sets(limit)]


@router.get("/sets/{set_id:int}", response_model=schemas.ParamSetRecord,
            responses={404: {"model": Problem, "description": "no such set"}})
def one_set(sources: SourcesDep, set_id: Annotated[int, PathParam(ge=1)]) -> dict[str, Any]:
    """One set's record; 404 when unknown (or forgotten)."""
    record = None if sources.params is None else sources.params.get(set_id)
    if record is None:
        raise HTTPException(404, f"no parameter set {set_id} (only the latest {SETS_KEPT} are kept)")
    return record.as_dict()
