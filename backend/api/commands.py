"""Commands to the vehicle: set a flight mode, calibrate a sensor, cancel a compass calibration; read the
commands and their results; the modes a vehicle offers.

    POST /api/commands {"kind": "mode", "mode": "LOITER", "confirm": true}      (token required)
    POST /api/commands {"kind": "calibrate", "sensor": "gyro", "confirm": true}   (gyro, accel, baro, mag)
    POST /api/commands {"kind": "accept_mag_cal"}      (save the compass fit the operator has seen)
    POST /api/commands {"kind": "accel_pose", "position": 2}  (the vehicle is placed as its 6-position
                                                               accelerometer calibration asks: "accel6")
    POST /api/commands {"kind": "cancel_mag_cal"}
    POST /api/commands {"kind": "arm", "arm": true, "confirm": true[, "force": true, "confirm_force": true]}
    GET  /api/commands, GET /api/commands/{id}, GET /api/modes?sysid=

Every POST takes a ``sysid`` (optional while one vehicle is on the link; with several, 409 without it) and
answers 201 with
the command's record (``backend.link.commands.CommandRecord``, state "queued"); its progress and result
follow in the telemetry frames (``commands``) and in ``GET /api/commands/{id}``. Calibrations need
``"confirm": true`` (428 otherwise): the vehicle must be still and disarmed; so do mode changes (the vehicle flies
the new mode at once). Only a live link takes
commands (409 for a log replay or without a source); 409 too while a command of the same MAV_CMD is in
flight on that vehicle, when the vehicle is lost or does not offer that mode; 422 for a request that can
never be right (the API document declares those: its schema of each request). Arming and disarming need
``confirm``; forcing it (param2 21196: arming without the vehicle's pre-arm checks, disarming in flight) needs
a second, explicit ``confirm_force`` as well (428 otherwise).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Path, Query
from pydantic import BaseModel, ConfigDict, Field

from backend.api import schemas
from backend.api.deps import SourcesDep, StoreDep, TokenDep
from backend.api.problems import PROBLEM_RESPONSES, Problem
from backend.api.schemas import Sysid, json_int
from backend.ingest import Sources
from backend.link.commands import (
    CommandInvalid,
    CommandRefused,
    CommandService,
    CommandSettings,
    NotOffered,
    Sensor,
    mode_table_body,
)

router = APIRouter(prefix="/api", responses=PROBLEM_RESPONSES)

COMMANDS_KEPT = CommandSettings().keep  # what GET /api/commands can list
MODE_TEXT = 64  # characters of a mode name
MAX_MODE = 0xFFFFFFFF  # custom_mode is a uint32


def _needs(*confirmations: str, force: bool = False) -> Any:
    """The request's JSON schema with ``confirmations`` required and true, and with ``force`` true only with
    ``confirm_force`` true: what the document declares; the handler answers the others 428 (it says why)."""

    def amend(schema: dict[str, Any]) -> None:
        for name in confirmations:
            schema["properties"][name] = {**schema["properties"][name], "const": True}
            schema.pop("default", None)
            schema["properties"][name].pop("default", None)
        schema["required"] = [*schema.get("required", []), *confirmations]
        if force:
            schema["anyOf"] = [{"properties": {"force": {"const": False}}},
                               {"properties": {"confirm_force": {"const": True}}, "required": ["confirm_force"]}]

    return amend


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)  # JSON's own types only, as the document says

    sysid: Sysid | None = Field(
        None, description="target vehicle; needed when several are on the link")
    confirm: bool = Field(False, description="the user confirmed a dangerous command (calibrations need it)")


class ModeRequest(_Request):
    """Set the flight mode: a name of the vehicle's table (GET /api/modes) or a custom_mode number."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=_needs("confirm"))
    kind: Literal["mode"]
    mode: Annotated[str, Field(min_length=1, max_length=MODE_TEXT)] | json_int(0, MAX_MODE) = \
        Field(description="e.g. \"LOITER\", or 12 (409 when the vehicle does not offer it)")


class CalibrateRequest(_Request):
    """Calibrate a sensor; needs ``confirm``: the vehicle must be still and disarmed."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=_needs("confirm"))
    kind: Literal["calibrate"]
    sensor: Sensor


class CancelMagCalRequest(_Request):
    """Cancel the running compass calibration (or throw its fit away)."""

    kind: Literal["cancel_mag_cal"]


class AcceptMagCalRequest(_Request):
    """Save the compass fit (the calibration's state "fitted": its fitness was shown to the operator)."""

    kind: Literal["accept_mag_cal"]


class AccelPoseRequest(_Request):
    """The vehicle is in the pose its 6-position accelerometer calibration asks for (the record's ``pose``)."""

    kind: Literal["accel_pose"]
    position: json_int(1, 6) = Field(description="1 LEVEL, 2 LEFT, 3 RIGHT, 4 NOSEDOWN, 5 NOSEUP, 6 BACK")


class ArmRequest(_Request):
    """Arm (``arm`` true) or disarm; needs ``confirm``, and ``force`` needs ``confirm_force`` too."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=_needs("confirm", force=True))
    kind: Literal["arm"]
    arm: bool
    force: bool = Field(False, description="skip the vehicle's pre-arm checks (arm) / disarm in flight")
    confirm_force: bool = Field(False, description="the user confirmed forcing, a second time")


AnyRequest = ModeRequest | CalibrateRequest | CancelMagCalRequest | AcceptMagCalRequest | AccelPoseRequest | ArmRequest
CommandRequest = Annotated[AnyRequest, Field(discriminator="kind")]

SENSOR_WORDS: dict[Sensor, str] = {"gyro": "gyroscopes", "accel": "accelerometers", "baro": "barometer",
                                   "accel6": "accelerometers (6 positions)", "mag": "compass"}


def get_commands(sources: Sources) -> CommandService:
    """The live link's command service; 409 when the source takes no commands."""
    service = sources.commands
    if service is None:
        what = "there is no source" if sources.kind is None else f"the source is a {sources.kind}: {sources.target}"
        raise HTTPException(409, f"commands need a live link to a vehicle ({what}); connect one with POST /api/links")
    return service


def _confirmed(body: AnyRequest) -> None:
    if isinstance(body, ModeRequest) and not body.confirm:
        raise HTTPException(428, f"changing the flight mode to {body.mode} needs \"confirm\": true - the vehicle "
                                 "flies it at once")
    if isinstance(body, CalibrateRequest) and not body.confirm:
        raise HTTPException(428, f"calibrating the {SENSOR_WORDS[body.sensor]} needs \"confirm\": true - the vehicle "
                                 "must be still and disarmed (ArduPilot refuses calibration while armed)")
    if isinstance(body, ArmRequest):
        what = "arming" if body.arm else "disarming"
        if not body.confirm:
            raise HTTPException(428, f"{what} needs \"confirm\": true - " + (
                "the motors may start" if body.arm else "a flying vehicle falls"))
        if body.force and not body.confirm_force:
            why = "it skips the vehicle's pre-arm checks" if body.arm else "it disarms even in flight"
            raise HTTPException(428, f"forcing {what} needs \"confirm_force\": true as well - {why}")


@router.post("/commands", status_code=201, response_model=schemas.CommandRecord, responses={
    409: {"model": Problem, "description": "no live link, the vehicle is lost, or a command of that MAV_CMD is "
                                           "in flight"},
    428: {"model": Problem, "description": "a mode change, calibration or arming without \"confirm\": true, "
                                           "a forced one without \"confirm_force\""}})
def submit(body: CommandRequest, sources: SourcesDep, _: TokenDep) -> dict[str, Any]:
    """Send a command to the vehicle; 201 with its record (state "queued"; results follow in the frames)."""
    _confirmed(body)
    service = get_commands(sources)
    try:
        if isinstance(body, ModeRequest):
            record = service.submit_mode(body.mode, body.sysid)
        elif isinstance(body, CalibrateRequest):
            record = service.submit_calibration(body.sensor, body.sysid)
        elif isinstance(body, ArmRequest):
            record = service.submit_arm(body.arm, body.force, body.sysid)
        elif isinstance(body, AccelPoseRequest):
            record = service.confirm_accel_pose(body.position, body.sysid)
        elif isinstance(body, AcceptMagCalRequest):
            record = service.accept_mag_cal(body.sysid)
        else:
            record = service.submit_cancel_mag_cal(body.sysid)
    except (CommandRefused, NotOffered) as exc:
        raise HTTPException(409, str(exc)) from exc
    except CommandInvalid as exc:
        raise HTTPException(422, str(exc)) from exc
    return record.as_dict()


@router.get("/commands", response_model=list[schemas.CommandRecord])
def recent(store: StoreDep, limit: Annotated[int, Query(ge=1, le=COMMANDS_KEPT)] = COMMANDS_KEPT,
           ) -> list[dict[str, Any]]:
    """The latest commands of the current source, newest first (empty for a source without commands)."""
    return store.commands(limit)


@router.get("/commands/{command_id:int}", response_model=schemas.CommandRecord)
def one(store: StoreDep, command_id: Annotated[int, Path(ge=1)]) -> dict[str, Any]:
    """One command's record; 404 when unknown (or forgotten: only the latest are kept)."""
    record = next((r for r in store.commands() if r["id"] == command_id), None)
    if record is None:
        raise HTTPException(404, f"no command {command_id} (only the latest {COMMANDS_KEPT} of this source are kept)")
    return record


@router.get("/modes", response_model=schemas.ModeTable)
def modes(store: StoreDep, sources: SourcesDep,
          sysid: Annotated[int | None, Query(ge=0, le=255)] = None) -> dict[str, Any]:
    """The flight modes the vehicle offers: its own list (AVAILABLE_MODES, ``source`` "vehicle") when it gave
    one, else its firmware's table by its HEARTBEAT's autopilot and type (``source`` "table"); ``family``
    ("ArduPlane", "ArduCopter", or None: set modes by number), ``modes`` [{"number", "name", "selectable",
    "standard_mode"}] (not selectable: shown, not offered), ``current`` custom_mode, ``current_mode`` its
    CURRENT_MODE (custom_mode, intended_custom_mode, standard_mode) when it sends one."""
    snapshot = store.snapshot(sysid)
    if snapshot is None:
        raise HTTPException(404, "no vehicle yet (or that sysid is unknown): its modes are unknown")
    service = sources.commands
    if service is None:
        return mode_table_body(snapshot["sysid"], snapshot["heartbeat"])
    return service.mode_table(snapshot["sysid"], snapshot["heartbeat"])
