"""Station-side calibration of the live vehicle (issue 12): the magnetometer fitted by the station while the
operator turns the vehicle, uploaded as the vehicle's parameters, restorable.

    POST   /api/calibration/mag {"sysid"}                 start (token); 201 with the session's state
    GET    /api/calibration/mag?sysid=                    the state: coverage, points (mG), fit and verdict
    POST   /api/calibration/mag/fit {"sysid"}             fit what is collected now, whatever the coverage (token)
    POST   /api/calibration/mag/upload {"confirm": true}  accept the fit and set its COMPASS_* (token); 201, the sets
    POST   /api/calibration/mag/restore {"confirm": true} set back the values in force at the start (token); 201
    POST   /api/calibration/mag/apply {"apply": true}     the station's estimators use the fit (token); the state
    DELETE /api/calibration/mag?sysid=                    end the session, nothing uploaded (token); 204
    GET    /api/calibration/mag/scene                     what the live 3D scene draws of it (points, bins, fit)

Only a live link has station-side calibrations (409 otherwise). A session needs the vehicle's compass parameters
in force (409 until its parameter list is read: POST /api/params/refresh). Uploading or restoring changes how
the vehicle flies: ``"confirm": true`` is required (428 without). Each set is then confirmed by the vehicle on
its own: follow them in GET /api/params/sets/{id}.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from backend.api import schemas
from backend.api.deps import SourcesDep, TokenDep
from backend.api.problems import PROBLEM_RESPONSES, Problem
from backend.api.schemas import Sysid
from backend.calibration.mag_session import MagSession
from backend.calibration.service import StationCalibrations
from backend.ingest import Sources
from backend.link.commands import CommandInvalid, CommandRefused

router = APIRouter(prefix="/api/calibration", tags=["calibration"], responses=PROBLEM_RESPONSES)
_REFUSALS = {409: {"model": Problem, "description": "no live link, no session, the vehicle's compass parameters "
                                                    "are not known yet, or the fit is not accepted"}}
_UNCONFIRMED = {428: {"model": Problem, "description": "an upload or restore without \"confirm\": true"}}
SysidQuery = Annotated[int | None, Query(ge=1, le=255, description="the vehicle; needed when several are calibrated")]


class Target(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)  # JSON's own types only, as the document says

    sysid: Sysid | None = Field(None, description="target vehicle; needed when several are on the link")


def _confirmed_schema(schema: dict[str, Any]) -> None:
    """The document's schema of a change: ``confirm`` required and true (the handler answers 428 without it)."""
    schema["properties"]["confirm"] = {**schema["properties"]["confirm"], "const": True}
    schema["properties"]["confirm"].pop("default", None)
    schema["required"] = [*schema.get("required", []), "confirm"]


class Confirmed(Target):
    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_confirmed_schema)

    confirm: bool = Field(False, description="the user confirmed changing the vehicle's parameters")


class Apply(Target):
    apply: bool = Field(True, description="false: the station's estimators go back to the field as reported")


def get_calibrations(sources: Sources) -> StationCalibrations:
    """The live link's station-side calibrations; 409 when the source has none."""
    calibrations = sources.calibrations
    if calibrations is None:
        what = "there is no source" if sources.kind is None else f"the source is a {sources.kind}: {sources.target}"
        raise HTTPException(409, f"station-side calibration needs a live link to a vehicle ({what})")
    return calibrations


def _refusing(call: Any, *args: Any) -> Any:
    try:
        return call(*args)
    except CommandRefused as exc:
        raise HTTPException(409, str(exc)) from exc
    except CommandInvalid as exc:
        raise HTTPException(422, str(exc)) from exc


def _state(sysid: int, session: MagSession) -> dict[str, Any]:
    return {"sysid": sysid, **session.snapshot()}


def _sets(records: list) -> dict[str, Any]:
    return {"sets": [r.as_dict() for r in records]}


def _confirmed(body: Confirmed, what: str) -> None:
    if not body.confirm:
        raise HTTPException(428, f"{what} changes the vehicle's compass parameters: send \"confirm\": true")


@router.post("/mag", status_code=201, responses=_REFUSALS)
def start_mag(sources: SourcesDep, _: TokenDep, body: Target | None = None) -> schemas.MagCalibration:
    """Start collecting the vehicle's field (a running session of that vehicle starts again); 201, the state."""
    started = _refusing(get_calibrations(sources).start_mag, body.sysid if body else None)
    return schemas.MagCalibration(**_state(*started))


@router.get("/mag", responses=_REFUSALS)
def mag_state(sources: SourcesDep, sysid: SysidQuery = None) -> schemas.MagCalibration:
    """The session's state: coverage so far, the kept points, the fit and its verdict once fitted."""
    return schemas.MagCalibration(**_state(*_refusing(get_calibrations(sources).mag, sysid)))


@router.post("/mag/fit", responses=_REFUSALS)
def fit_mag(sources: SourcesDep, _: TokenDep, body: Target | None = None) -> schemas.MagCalibration:
    """Fit the samples collected so far, whatever the coverage; the state with the fit's verdict."""
    sysid, session = _refusing(get_calibrations(sources).mag, body.sysid if body else None)
    session.fit_now()
    return schemas.MagCalibration(**_state(sysid, session))


@router.post("/mag/upload", status_code=201, responses={**_REFUSALS, **_UNCONFIRMED})
def upload_mag(sources: SourcesDep, _: TokenDep, body: Confirmed) -> schemas.ParamSets:
    """Accept the fit and set its COMPASS_* on the vehicle; 201, the sets (each confirmed on its own)."""
    _confirmed(body, "uploading the fit")
    return schemas.ParamSets(**_sets(_refusing(get_calibrations(sources).upload_mag, body.sysid)))


@router.post("/mag/restore", status_code=201, responses={**_REFUSALS, **_UNCONFIRMED})
def restore_mag(sources: SourcesDep, _: TokenDep, body: Confirmed) -> schemas.ParamSets:
    """Set back the COMPASS_* values in force when the session started; 201, the sets."""
    _confirmed(body, "restoring the previous calibration")
    return schemas.ParamSets(**_sets(_refusing(get_calibrations(sources).restore_mag, body.sysid)))


@router.post("/mag/apply", responses=_REFUSALS)
def apply_mag(sources: SourcesDep, _: TokenDep, body: Apply) -> schemas.MagCalibration:
    """The station's estimators of the vehicle use the accepted fit on the field it reports (its estimator
    starts again); the vehicle's parameters are not changed. ``"apply": false`` takes it off again."""
    return schemas.MagCalibration(**_state(*_refusing(get_calibrations(sources).apply_mag, body.sysid, body.apply)))


@router.delete("/mag", status_code=204, responses=_REFUSALS)
def cancel_mag(sources: SourcesDep, _: TokenDep, sysid: SysidQuery = None) -> Response:
    """End the session; nothing is uploaded."""
    _refusing(get_calibrations(sources).cancel_mag, sysid)
    return Response(status_code=204)


@router.get("/mag/scene", responses={503: {"model": Problem, "description": "the live 3D scene is not running"}})
def mag_scene(request: Request) -> schemas.CalibrationScene:
    """What the live 3D scene (/viser/) draws of the running magnetometer calibration: the samples in its point
    cloud, the coverage bins filled, whether the fitted ellipsoid is drawn (sysid null: none is drawn)."""
    scene = getattr(request.app.state, "scene", None)
    if scene is None:
        raise HTTPException(503, "the live 3D scene is not running")
    return schemas.CalibrationScene(**scene.calibration.state())
