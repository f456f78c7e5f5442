"""The flight library over HTTP: list and search flights, notes and tags, delete, import an upload.

    GET    /api/flights?q=TEXT                  flights newest first (Flight.to_json each); q searches the
                                                vehicle, firmware, file, start date, modes, notes and tags
    GET    /api/flights/{id}                    one flight
    GET    /api/flights/{id}/series?names=roll,onboard_roll&t0=&t1=&width=800
                                                its plot series decimated to min/max per pixel column
    PATCH  /api/flights/{id} {"notes", "tags"}  change its notes and/or tags (token); the flight
    DELETE /api/flights/{id}                    remove it: row, series, and the copy of an imported log (token)
    POST   /api/flights/import?name=F.bin       body: the raw log (application/octet-stream, token): 202 with
                                                its import job, which runs off the request thread
    GET    /api/flights/imports                 the latest import jobs, newest first
    GET    /api/flights/imports/{job}           one job: {"id", "name", "source", "state", "progress" (0..1),
                                                "flight_id", "message", "created", "finished"}

Job states (:mod:`backend.flights.intake`): "queued", "importing", then "added" or "duplicate" (``flight_id``:
the flight, or the one it duplicates), "refused" (``message``: what was wrong with the file) or "failed". An
upload is kept in the station's temporary directory only while it is imported; over
``settings.max_upload_mb`` it is a 413 and not kept. Without a flight library (it could not be opened) every
route answers 503.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from backend.api.deps import SettingsDep, TokenDep
from backend.api.problems import PROBLEM_RESPONSES, Problem
from backend.api.uploads import (
    MAX_NAME,
    UPLOAD_BODY,
    log_suffix,
    plain_log_name,
    receive_upload,
    require_octet_stream,
    suffix_problem,
)
from backend.flights.intake import LibraryIntake
from backend.flights.library import Flight, FlightNotFound
from backend.flights.series import MAX_WIDTH, SeriesCache
from backend.link.scratch import scratch_path

router = APIRouter(responses=PROBLEM_RESPONSES)

NOT_FOUND = {404: {"model": Problem, "description": "no such flight (or import job)"}}
MAX_NOTES = 10_000  # characters
MAX_TAGS, MAX_TAG = 32, 64  # tags per flight, characters per tag


def get_intake(request: Request) -> LibraryIntake:
    """The server's library intake; 503 when the library could not be opened."""
    intake = getattr(request.app.state, "intake", None)
    if intake is None:
        raise HTTPException(503, "the flight library could not be opened (see the server's log); recording goes on")
    return intake


IntakeDep = Annotated[LibraryIntake, Depends(get_intake)]


class FlightChange(BaseModel):
    """Notes (free text) and tags (short labels) of a flight; a field left out is unchanged."""

    model_config = ConfigDict(extra="forbid")
    notes: str | None = Field(None, max_length=MAX_NOTES)
    tags: list[Annotated[str, Field(min_length=1, max_length=MAX_TAG)]] | None = Field(None, max_length=MAX_TAGS)


def _matches(flight: Flight, needle: str) -> bool:
    """Whether ``needle`` (lower case) is in the flight's searchable text."""
    parts = [flight.file.name, flight.original_name, flight.firmware, flight.start_utc, flight.notes,
             " ".join(flight.tags), str(flight.sysid), " ".join(str(m.get("mode", "")) for m in flight.modes or ())]
    return needle in " ".join(str(p) for p in parts if p is not None).lower()


def _flight(intake: LibraryIntake, flight_id: int) -> Flight:
    try:
        return intake.library.get(flight_id)
    except FlightNotFound as exc:
        raise HTTPException(404, str(exc)) from exc


@router.get("/api/flights")
def list_flights(intake: IntakeDep, q: Annotated[str | None, Query(max_length=200)] = None) -> list[dict[str, Any]]:
    """The flights, newest first; ``q``: only those whose vehicle, file, date, modes, notes or tags contain it."""
    flights = sorted(intake.library.list(), key=lambda f: f.id, reverse=True)
    if q:
        flights = [f for f in flights if _matches(f, q.strip().lower())]
    return [f.to_json() for f in flights]


@router.get("/api/flights/imports")
def list_imports(intake: IntakeDep) -> list[dict[str, Any]]:
    """The latest import jobs, newest first."""
    return [job.to_json() for job in intake.jobs()]


@router.get("/api/flights/imports/{job_id}", responses=NOT_FOUND)
def get_import(job_id: int, intake: IntakeDep) -> dict[str, Any]:
    """One import job (module docstring)."""
    job = intake.job(job_id)
    if job is None:
        raise HTTPException(404, f"no import job {job_id} (the latest {intake.keep} are kept)")
    return job.to_json()


@router.post("/api/flights/import", status_code=202, openapi_extra=UPLOAD_BODY,
             responses={413: {"model": Problem, "description": "over settings.max_upload_mb"},
                        415: {"model": Problem, "description": "not a log name, or not application/octet-stream"}})
async def import_flight(request: Request, settings: SettingsDep, intake: IntakeDep, _: TokenDep,
                        name: Annotated[str, Query(min_length=1, max_length=MAX_NAME,
                                                   description="the log's file name, e.g. flight.bin")]
                        ) -> dict[str, Any]:
    """Receive the raw log and queue its import; the job (follow it at ``/api/flights/imports/{id}``)."""
    require_octet_stream(request)
    name = plain_log_name(name)
    if log_suffix(name) is None:
        raise HTTPException(415, suffix_problem(name))
    upload = scratch_path(settings.temp_dir, f"-{name}")  # the name's suffix tells the reader the format
    try:
        await receive_upload(request, upload, settings.max_upload_mb)
    except BaseException:
        upload.unlink(missing_ok=True)
        raise
    return intake.submit(upload, "imported", name=name, remove=True).to_json()


@router.get("/api/flights/{flight_id}/series", responses=NOT_FOUND)
def flight_series(flight_id: int, request: Request, intake: IntakeDep,
                  names: Annotated[str, Query(description="comma-separated series, e.g. roll,onboard_roll")],
                  t0: float | None = None, t1: float | None = None,
                  width: Annotated[int, Query(ge=1, le=MAX_WIDTH)] = 1000) -> dict[str, Any]:
    """Series of a flight over [t0, t1] (s of the log's time) decimated to ``width`` min/max buckets
    (:mod:`backend.flights.series`: names, units, frames); 422 for an unknown name or a bad window."""
    cache: SeriesCache = request.app.state.series_cache
    try:
        series = cache.get(flight_id)
    except FlightNotFound as exc:
        raise HTTPException(404, str(exc)) from exc
    try:
        return series.window([n.strip() for n in names.split(",") if n.strip()], t0, t1, width)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from exc


@router.get("/api/flights/{flight_id}", responses=NOT_FOUND)
def get_flight(flight_id: int, intake: IntakeDep) -> dict[str, Any]:
    """One flight of the library."""
    return _flight(intake, flight_id).to_json()


@router.patch("/api/flights/{flight_id}", responses=NOT_FOUND)
def change_flight(flight_id: int, body: FlightChange, intake: IntakeDep, _: TokenDep) -> dict[str, Any]:
    """Change a flight's notes and/or tags; the flight."""
    _flight(intake, flight_id)
    return intake.library.update(flight_id, notes=body.notes, tags=body.tags).to_json()


@router.delete("/api/flights/{flight_id}", status_code=204, responses=NOT_FOUND)
def delete_flight(flight_id: int, intake: IntakeDep, _: TokenDep) -> Response:
    """Remove a flight: its row, its series and the library's copy of an imported log (a recording stays)."""
    _flight(intake, flight_id)
    intake.library.delete(flight_id)
    return Response(status_code=204)
