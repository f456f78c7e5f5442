"""Station-side calibration of the live vehicle (issue 12): the magnetometer fitted by the station while the
operator turns the vehicle, the accelerometer from still poses, each uploaded as the vehicle's parameters,
restorable, and every calibration kept in the history.

    POST   /api/calibration/mag {"sysid", "operator"}      start (token); 201 with the session's state
    GET    /api/calibration/mag?sysid=                    the state: coverage, points (mG), fit and verdict, and
                                                          the vehicle's own fits (MAG_CAL_REPORT) beside it
    POST   /api/calibration/mag/fit {"sysid"}             fit what is collected now, whatever the coverage (token)
    POST   /api/calibration/mag/upload {"confirm": true}  accept the fit and set its COMPASS_* (token); 201, the sets
    POST   /api/calibration/mag/restore {"confirm": true} set back the values in force at the start (token); 201
    POST   /api/calibration/mag/apply {"apply": true}     the station's estimators use the fit (token); the state
    DELETE /api/calibration/mag?sysid=                    end the session, nothing uploaded (token); 204
    GET    /api/calibration/mag/scene                     what the live 3D scene draws of it (points, bins, fit)
    /api/calibration/accel ...                            the same verbs for the accelerometer (INS_ACC*); its
                                                          start takes "parameters": 6 (default) or 9
    GET    /api/calibration/history?sysid=&sensor=&flight_id=&limit=   the calibrations kept, newest first
                                                          (flight_id: the one whose upload that flight flew with)

Only a live link has station-side calibrations (409 otherwise). A session needs the vehicle's parameters of that
sensor in force (409 until its parameter list is read: POST /api/params/refresh). Uploading or restoring changes
how the vehicle flies: ``"confirm": true`` is required (428 without). Each set is then confirmed by the vehicle
on its own: follow them in GET /api/params/sets/{id}. Who started a calibration is kept as the client's address,
its User-Agent and the optional ``operator`` name of the start (the token's holder cannot be named).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from backend.api import schemas
from backend.api.deps import SourcesDep, TokenDep
from backend.api.flights import IntakeDep
from backend.api.problems import PROBLEM_RESPONSES, Problem
from backend.api.schemas import Sysid
from backend.calibration.service import Requester, Sensor, StationCalibrations
from backend.calibration.session import CalibrationSession
from backend.flights.library import FlightNotFound
from backend.ingest import Sources
from backend.link.commands import CommandInvalid, CommandRefused

router = APIRouter(prefix="/api/calibration", tags=["calibration"], responses=PROBLEM_RESPONSES)
_REFUSALS = {409: {"model": Problem, "description": "no live link, no session, the vehicle's parameters of that "
                                                    "sensor are not known yet, or the fit is not accepted (or "
                                                    "ArduPilot's parameters cannot hold it)"}}
_UNCONFIRMED = {428: {"model": Problem, "description": "an upload or restore without \"confirm\": true"}}
SysidQuery = Annotated[int | None, Query(ge=1, le=255, description="the vehicle; needed when several are calibrated")]
_WHAT = {"mag": "compass", "accel": "accelerometer"}


class Target(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)  # JSON's own types only, as the document says

    sysid: Sysid | None = Field(None, description="target vehicle; needed when several are on the link")


class Start(Target):
    operator: str | None = Field(None, min_length=1, max_length=100,
                                 description="who calibrates (kept in the history with the client's address)")


class AccelStart(Start):
    parameters: Literal[6, 9] = Field(6, description="6: offsets and scales from the six faces (what ArduPilot "
                                      "holds); 9: and cross-axis terms, from nine poses or more")


def _confirmed_schema(schema: dict[str, Any]) -> None:
    """The document's schema of a change: ``confirm`` required and true (the handler answers 428 without it)."""
    schema["properties"]["confirm"] = {**schema["properties"]["confirm"], "const": True}
    schema["properties"]["confirm"].pop("default", None)
    schema["required"] = [*schema.get("required", []), "confirm"]


class Confirmed(Target):
    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_confirmed_schema)

    confirm: bool = Field(False, description="the user confirmed changing the vehicle's parameters")


class Apply(Target):
    apply: bool = Field(True, description="false: the station's estimators go back to what the vehicle reports")


def get_calibrations(sources: Sources) -> StationCalibrations:
    """The live link's station-side calibrations; 409 when the source has none."""
    calibrations = sources.calibrations
    if calibrations is None:
        what = "there is no source" if sources.kind is None else f"the source is a {sources.kind}: {sources.target}"
        raise HTTPException(409, f"station-side calibration needs a live link to a vehicle ({what})")
    return calibrations


def _refusing(call: Any, *args: Any, **kwargs: Any) -> Any:
    try:
        return call(*args, **kwargs)
    except CommandRefused as exc:
        raise HTTPException(409, str(exc)) from exc
    except CommandInvalid as exc:
        raise HTTPException(422, str(exc)) from exc


def _requester(request: Request, body: Start | None) -> Requester:
    return Requester(request.client.host if request.client else None, request.headers.get("user-agent"),
                     body.operator if body else None)


def _sets(records: list) -> schemas.ParamSets:
    return schemas.ParamSets(sets=[r.as_dict() for r in records])


def _confirmed(body: Confirmed, what: str, sensor: Sensor) -> None:
    if not body.confirm:
        raise HTTPException(428, f"{what} changes the vehicle's {_WHAT[sensor]} parameters: send \"confirm\": true")


# ------------------------------------------------------------------ the verbs, for either sensor
def _start(sources: Sources, request: Request, sensor: Sensor, body: Start | None, **kwargs: Any) -> dict[str, Any]:
    started = _refusing(get_calibrations(sources).start, sensor, body.sysid if body else None,
                        _requester(request, body), **kwargs)
    return _state(*started)


def _state(sysid: int, session: CalibrationSession) -> dict[str, Any]:
    return {"sysid": sysid, **session.snapshot()}


def _get(sources: Sources, sensor: Sensor, sysid: int | None) -> dict[str, Any]:
    return _state(*_refusing(get_calibrations(sources).session, sensor, sysid))


def _fit(sources: Sources, sensor: Sensor, body: Target | None) -> dict[str, Any]:
    sysid, session = _refusing(get_calibrations(sources).session, sensor, body.sysid if body else None)
    session.fit_now()
    return _state(sysid, session)


def _upload(sources: Sources, sensor: Sensor, body: Confirmed) -> schemas.ParamSets:
    _confirmed(body, "uploading the fit", sensor)
    return _sets(_refusing(get_calibrations(sources).upload, sensor, body.sysid))


def _restore(sources: Sources, sensor: Sensor, body: Confirmed) -> schemas.ParamSets:
    _confirmed(body, "restoring the previous calibration", sensor)
    return _sets(_refusing(get_calibrations(sources).restore, sensor, body.sysid))


def _apply(sources: Sources, sensor: Sensor, body: Apply) -> dict[str, Any]:
    return _state(*_refusing(get_calibrations(sources).apply, sensor, body.sysid, body.apply))


def _cancel(sources: Sources, sensor: Sensor, sysid: int | None) -> Response:
    _refusing(get_calibrations(sources).cancel, sensor, sysid)
    return Response(status_code=204)


# ------------------------------------------------------------------ magnetometer
@router.post("/mag", status_code=201, responses=_REFUSALS)
def start_mag(sources: SourcesDep, _: TokenDep, request: Request, body: Start | None = None) -> schemas.MagCalibration:
    """Start collecting the vehicle's field (a running session of that vehicle starts again); 201, the state."""
    return schemas.MagCalibration(**_start(sources, request, "mag", body))


@router.get("/mag", responses=_REFUSALS)
def mag_state(sources: SourcesDep, sysid: SysidQuery = None) -> schemas.MagCalibration:
    """The session's state: coverage so far, the kept points, the fit and its verdict once fitted, and the
    vehicle's own fits when it runs its compass calibration meanwhile."""
    return schemas.MagCalibration(**_get(sources, "mag", sysid))


@router.post("/mag/fit", responses=_REFUSALS)
def fit_mag(sources: SourcesDep, _: TokenDep, body: Target | None = None) -> schemas.MagCalibration:
    """Fit the samples collected so far, whatever the coverage; the state with the fit's verdict."""
    return schemas.MagCalibration(**_fit(sources, "mag", body))


@router.post("/mag/upload", status_code=201, responses={**_REFUSALS, **_UNCONFIRMED})
def upload_mag(sources: SourcesDep, _: TokenDep, body: Confirmed) -> schemas.ParamSets:
    """Accept the fit and set its COMPASS_* on the vehicle; 201, the sets (each confirmed on its own)."""
    return _upload(sources, "mag", body)


@router.post("/mag/restore", status_code=201, responses={**_REFUSALS, **_UNCONFIRMED})
def restore_mag(sources: SourcesDep, _: TokenDep, body: Confirmed) -> schemas.ParamSets:
    """Set back the COMPASS_* values in force when the session started; 201, the sets."""
    return _restore(sources, "mag", body)


@router.post("/mag/apply", responses=_REFUSALS)
def apply_mag(sources: SourcesDep, _: TokenDep, body: Apply) -> schemas.MagCalibration:
    """The station's estimators of the vehicle use the accepted fit on the field it reports (its estimator
    starts again); the vehicle's parameters are not changed. ``"apply": false`` takes it off again."""
    return schemas.MagCalibration(**_apply(sources, "mag", body))


@router.delete("/mag", status_code=204, responses=_REFUSALS)
def cancel_mag(sources: SourcesDep, _: TokenDep, sysid: SysidQuery = None) -> Response:
    """End the session; nothing is uploaded."""
    return _cancel(sources, "mag", sysid)


# ------------------------------------------------------------------ accelerometer
@router.post("/accel", status_code=201, responses=_REFUSALS)
def start_accel(sources: SourcesDep, _: TokenDep, request: Request,
                body: AccelStart | None = None) -> schemas.AccelCalibration:
    """Start collecting the vehicle's still poses (a running session of that vehicle starts again); 201, the
    state with the pose asked for first."""
    parameters = body.parameters if body else None
    return schemas.AccelCalibration(**_start(sources, request, "accel", body, parameters=parameters))


@router.get("/accel", responses=_REFUSALS)
def accel_state(sources: SourcesDep, sysid: SysidQuery = None) -> schemas.AccelCalibration:
    """The session's state: the poses held, the faces collected, the pose asked for next, the fit and its
    verdict once fitted."""
    return schemas.AccelCalibration(**_get(sources, "accel", sysid))


@router.post("/accel/fit", responses=_REFUSALS)
def fit_accel(sources: SourcesDep, _: TokenDep, body: Target | None = None) -> schemas.AccelCalibration:
    """Fit the poses held so far, whatever is still asked for; the state with the fit's verdict."""
    return schemas.AccelCalibration(**_fit(sources, "accel", body))


@router.post("/accel/upload", status_code=201, responses={**_REFUSALS, **_UNCONFIRMED})
def upload_accel(sources: SourcesDep, _: TokenDep, body: Confirmed) -> schemas.ParamSets:
    """Accept the fit and set its INS_ACCOFFS_* / INS_ACCSCAL_* on the vehicle; 201, the sets. 409 for a
    9-parameter fit with cross-axis terms (ArduPilot holds none)."""
    return _upload(sources, "accel", body)


@router.post("/accel/restore", status_code=201, responses={**_REFUSALS, **_UNCONFIRMED})
def restore_accel(sources: SourcesDep, _: TokenDep, body: Confirmed) -> schemas.ParamSets:
    """Set back the INS_ACC* values in force when the session started; 201, the sets."""
    return _restore(sources, "accel", body)


@router.post("/accel/apply", responses=_REFUSALS)
def apply_accel(sources: SourcesDep, _: TokenDep, body: Apply) -> schemas.AccelCalibration:
    """The station's estimators of the vehicle use the accepted fit on the specific force it reports (its
    estimator starts again); the vehicle's parameters are not changed. ``"apply": false`` takes it off again."""
    return schemas.AccelCalibration(**_apply(sources, "accel", body))


@router.delete("/accel", status_code=204, responses=_REFUSALS)
def cancel_accel(sources: SourcesDep, _: TokenDep, sysid: SysidQuery = None) -> Response:
    """End the session; nothing is uploaded."""
    return _cancel(sources, "accel", sysid)


# ------------------------------------------------------------------ history
@router.get("/history", responses={404: {"model": Problem, "description": "no such flight"},
                                   503: {"model": Problem, "description": "the flight library could not be opened"}})
def calibration_history(intake: IntakeDep, sysid: SysidQuery = None,
                        sensor: Annotated[Literal["mag", "accel"] | None, Query()] = None,
                        flight_id: Annotated[int | None, Query(ge=1, le=2**63 - 1, description=(
                            "only the calibration whose upload this flight flew with (none: an empty list)"))] = None,
                        limit: Annotated[int, Query(ge=1, le=10_000)] = 1000) -> schemas.CalibrationHistory:
    """The calibrations kept (who, when, fit, verdict, applied, uploaded with each set's outcome, restored),
    newest first."""
    library = intake.library
    if flight_id is None:
        return schemas.CalibrationHistory(calibrations=library.calibrations(sysid, sensor, limit))
    try:
        in_force = library.calibration_in_force(flight_id)
    except FlightNotFound as exc:
        raise HTTPException(404, str(exc)) from exc
    records = [r for r in library.calibrations(sysid, sensor) if r["id"] == in_force]
    return schemas.CalibrationHistory(calibrations=records)


@router.get("/mag/scene", responses={503: {"model": Problem, "description": "the live 3D scene is not running"}})
def mag_scene(request: Request) -> schemas.CalibrationScene:
    """What the live 3D scene (/viser/) draws of the running magnetometer calibration: the samples in its point
    cloud, the coverage bins filled, whether the fitted ellipsoid is drawn (sysid null: none is drawn)."""
    scene = getattr(request.app.state, "scene", None)
    if scene is None:
        raise HTTPException(503, "the live 3D scene is not running")
    return schemas.CalibrationScene(**scene.calibration.state())
