"""Log replay: the replayable logs of ``settings.log_dir``, opening one (or an upload) as the source, and
controlling the replay.

    GET   /api/logs                          [{"name", "size" (bytes), "modified" (Unix s)}], newest first
    POST  /api/replay {"name", "speed", "paused"}   replace the source by a replay of a log of log_dir
    POST  /api/replay/upload?name=F.bin      body: the raw file (application/octet-stream); saved, then opened
    GET   /api/replay                        the replay's status
    PATCH /api/replay {"paused", "speed", "t"}      pause / resume, change the speed, seek; the new status

The status (also ``link.replay`` of ``GET /api/links`` and of every WebSocket frame): ``{"name", "state"
("loading" | "playing" | "paused" | "finished" | "failed"), "t", "t_start", "t_end" (s of log time),
"speed" (x log time, null = as fast as possible), "emitted", "total", "callback_errors", "error"}``.
GET and PATCH answer 409 when the source is not a log replay.

A log is read in full (``Sources.open_log``: ``backend.link.logs.read_log`` in a child process under the
settings' limits) before it replaces anything: one that cannot be read - a gzip bomb, a log over the
reader's memory limit included - is a 422 problem with the reader's text, the current source (a live link
too) runs on untouched, and a failed upload is deleted again. Another open, upload, link or disconnect
while a log is read stops that read (its reader process killed): its request is a 409. Then the replay
replaces the source, read: the answer is its status. Log names are plain file names in log_dir with a
replayable extension (``LOG_SUFFIXES``, optionally + ``.gz``): 422 otherwise (415 for an upload), 404 for a
missing file.
Uploads are sent as :mod:`backend.api.uploads` says (application/octet-stream, at most
``settings.max_upload_mb``), streamed to a hidden partial file in log_dir (created when missing; named by
:mod:`backend.link.scratch`, so that a later start removes it if the server dies first) and linked to a
free name when complete (``flight.bin``, else ``flight-1.bin``, ...). Changes need the token
(:mod:`backend.api.auth`).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema

from backend.api import schemas
from backend.api.deps import ReplayDep, SettingsDep, SourcesDep, TokenDep
from backend.api.problems import PROBLEM_RESPONSES, Problem
from backend.api.uploads import (
    LOG_NAME_SCHEMA,
    MAX_NAME,
    UPLOAD_BODY,
    fitting_name,
    log_suffix,
    plain_log_name,
    receive_upload,
    require_octet_stream,
    suffix_problem,
)
from backend.ingest import ReplaySource, Sources, replay_body
from backend.link.log_process import LogReadStopped
from backend.link.logs import LogError
from backend.link.replay import MAX_SPEED, MIN_SPEED, ReplayError, validate_speed
from backend.link.scratch import scratch_path

router = APIRouter(responses=PROBLEM_RESPONSES)


CONFLICT = {409: {"model": Problem, "description": "the source is not a log replay, or it cannot seek yet"}}
REPLACED = {409: {"model": Problem, "description": "another source was chosen while the log was read"}}


def list_logs(log_dir: Path) -> list[dict[str, Any]]:
    """The replayable files of ``log_dir`` (none when it does not exist), newest first."""
    if not log_dir.is_dir():
        return []
    found = []
    for entry in os.scandir(log_dir):
        if not entry.name.startswith(".") and log_suffix(entry.name) is not None and entry.is_file():
            stat = entry.stat()
            found.append({"name": entry.name, "size": stat.st_size, "modified": stat.st_mtime})
    return sorted(found, key=lambda f: (-f["modified"], f["name"]))


def _speed(speed: float | None) -> float:
    """A requested speed: None -> math.inf (as fast as possible); 422 with validate_speed's message."""
    try:
        return math.inf if speed is None else validate_speed(speed)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from exc


async def _open(sources: Sources, path: Path, speed: float, paused: bool) -> dict[str, Any]:
    """Read the log at ``path`` and replace the source by its replay (Sources.open_log); its status. 422 when
    it cannot be read (the source runs on), 409 when another source was chosen meanwhile."""
    try:
        replay: ReplaySource = await run_in_threadpool(sources.open_log, path, speed, paused)
    except LogError as exc:
        raise HTTPException(422, str(exc)) from exc
    except LogReadStopped as exc:
        raise HTTPException(409, str(exc)) from exc
    return replay_body(path, replay.status)


Speed = Annotated[float, WithJsonSchema({"type": "number", "minimum": MIN_SPEED, "maximum": MAX_SPEED})] | None
"""A replay speed as the document declares it (:func:`_speed` checks it, with validate_speed's message)."""


class OpenRequest(BaseModel):
    """A log of the server's log directory to replay."""

    model_config = ConfigDict(extra="forbid", strict=True)  # JSON's own types only, as the document says

    name: str = Field(min_length=1, max_length=MAX_NAME, description="file name in log_dir, as GET /api/logs",
                      json_schema_extra=LOG_NAME_SCHEMA)
    speed: Speed = Field(1.0, description="x log time, 0.1..100; null: as fast as possible")
    paused: bool = Field(False, description="wait at the start of the log")


class ReplayChange(BaseModel):
    """Any of: pause or resume, a new speed, a seek (applied in the order speed, seek, pause/resume)."""

    model_config = ConfigDict(extra="forbid", strict=True)  # JSON's own types only, as the document says

    paused: bool | None = Field(None, description="true: pause; false: resume")
    speed: Speed = Field(None, description="x log time, 0.1..100; null: as fast as possible")
    t: float | None = Field(None, description="seek: s of log time in [t_start, t_end] (409 outside)")


@router.get("/api/logs", response_model=list[schemas.LogFile])
def logs(settings: SettingsDep) -> list[dict[str, Any]]:
    """The replayable logs (.tlog .bin .ulg, and .gz of them) of the server's log directory, newest first:
    name, size (bytes), modified (Unix s)."""
    return list_logs(settings.log_dir)


@router.post("/api/replay", status_code=201, response_model=schemas.ReplayStatus, responses=REPLACED)
async def open_replay(body: OpenRequest, settings: SettingsDep, sources: SourcesDep, _: TokenDep) -> dict[str, Any]:
    """Replace the source by a replay of a log of log_dir; its status (422 when the log cannot be read)."""
    name = plain_log_name(body.name)
    if log_suffix(name) is None:
        raise HTTPException(422, suffix_problem(name))
    path = settings.log_dir / name
    if fitting_name(name, room=0) != name or not path.is_file():  # (a name no file can have is none of them)
        raise HTTPException(404, f"no log {name!r} in the log directory {settings.log_dir} (see GET /api/logs)")
    return await _open(sources, path, _speed(body.speed), body.paused)


@router.post("/api/replay/upload", status_code=201, openapi_extra=UPLOAD_BODY, response_model=schemas.ReplayStatus,
             responses={**REPLACED, 413: {"model": Problem, "description": "over settings.max_upload_mb"},
                        415: {"model": Problem, "description": "not a replayable log name, or not sent as "
                                                               "application/octet-stream"}})
async def upload_replay(request: Request, settings: SettingsDep, sources: SourcesDep, _: TokenDep,
                        name: Annotated[str, Query(min_length=1, max_length=MAX_NAME,
                                                   description="file name to save as, e.g. flight.bin",
                                                   json_schema_extra=LOG_NAME_SCHEMA)]
                        ) -> dict[str, Any]:
    """Save the request body (the raw log file) into log_dir, then open it as ``POST /api/replay`` does;
    ``name`` of the status is the name it was saved as. 415 unless sent as application/octet-stream."""
    require_octet_stream(request)
    name = plain_log_name(name)
    if log_suffix(name) is None:
        raise HTTPException(415, suffix_problem(name))
    log_dir = settings.log_dir
    log_dir.mkdir(parents=True, exist_ok=True)
    part = scratch_path(log_dir, ".part", hidden=True)
    try:
        await receive_upload(request, part, settings.max_upload_mb)
        path = _link_free_name(part, log_dir, fitting_name(name, room=8))
    finally:
        part.unlink(missing_ok=True)
    try:
        return await _open(sources, path, 1.0, False)
    except HTTPException:
        path.unlink(missing_ok=True)  # not a log: not kept
        raise


def _link_free_name(part: Path, log_dir: Path, name: str) -> Path:
    """Hard-link ``part`` as ``name`` in log_dir, or as ``stem-1.ext``, ``stem-2.ext``... when taken (atomic:
    two uploads of one name get two files)."""
    suffix = log_suffix(name) or ""
    stem = name[:len(name) - len(suffix)]
    path, k = log_dir / name, 0
    while True:
        try:
            os.link(part, path)
            return path
        except FileExistsError:
            k += 1
            path = log_dir / f"{stem}-{k}{suffix}"


@router.get("/api/replay", response_model=schemas.ReplayStatus, responses=CONFLICT)
def replay_status(replay: ReplayDep) -> dict[str, Any]:
    """The replay's status (module docstring); 409 when the source is not a log replay."""
    return replay_body(replay.path, replay.status)


@router.patch("/api/replay", response_model=schemas.ReplayStatus, responses=CONFLICT)
def change_replay(_: TokenDep, body: ReplayChange, replay: ReplayDep, sources: SourcesDep) -> dict[str, Any]:
    """Apply any of paused / speed / t (all checked before any is applied); the new status. 422 for a bad
    speed; 409 for a t outside [t_start, t_end] or a seek while the log is loading or failed."""
    speed = _speed(body.speed) if "speed" in body.model_fields_set else None
    status = replay.status
    if body.t is not None:
        if status.state in ("loading", "failed"):
            raise HTTPException(409, f"the replay is {status.state}: it cannot seek")
        if not status.t_start <= body.t <= status.t_end:  # (the replay's state, not the request, is in the way)
            raise HTTPException(409, f"t = {body.t} s is outside the log: [{status.t_start}, {status.t_end}] s")
    if speed is not None:
        replay.set_speed(speed)
    if body.t is not None:
        try:
            replay.seek(body.t)
        except ReplayError as exc:
            raise HTTPException(409, str(exc)) from exc
    if body.paused is True:
        replay.pause()
    elif body.paused is False:
        replay.resume()
    sources.publish_health()
    return replay_body(replay.path, replay.status)
