"""The flight library over HTTP: list and search flights, notes and tags, delete, import an upload.

    GET    /api/flights?q=TEXT                  flights newest first (Flight.to_json each); q searches the
                                                vehicle, firmware, file, start date, modes, notes and tags
    GET    /api/flights/{id}                    one flight
    GET    /api/flights/{id}/series?names=roll,onboard_roll&t0=&t1=&width=800&run=0
                                                its plot series decimated to min/max per pixel column (of
                                                run ``run``: 0, the import's analysis, by default)
    PATCH  /api/flights/{id} {"notes", "tags"}  change its notes and/or tags (token); the flight
    DELETE /api/flights/{id}                    remove it: row, series, and the copy of an imported log (token)
    POST   /api/flights/import?name=F.bin       body: the raw log (application/octet-stream, token): 202 with
                                                its import job, which runs off the request thread
    GET    /api/flights/imports                 the latest import jobs, newest first
    GET    /api/flights/imports/{job}           one job: {"id", "name", "source", "state", "progress" (0..1),
                                                "flight_id", "message", "created", "finished", "kind"
                                                ("import" | "run"), "run_id"}

Re-estimation and comparison (runs: :meth:`backend.flights.library.FlightLibrary.add_run`; run 0 is the
import's analysis):

    GET    /api/estimator-settings?flight=ID    the settings form (:mod:`backend.flights.settings_schema`),
                                                with the defaults of that flight's vehicle type if given
    GET    /api/flights/{id}/runs               its runs, run 0 first: {"id", "flight_id", "created",
                                                "settings" (the overrides), "metrics", "seconds", "state",
                                                "message"}
    POST   /api/flights/{id}/runs {"settings": {"attitude": {"kp": 0.5}, "periodic": null}}
                                                re-estimate it (token): 202 with the job (kind "run", followed
                                                at /api/flights/imports/{job}; "done" with ``run_id``); 422
                                                with one {"field", "message"} per bad setting in ``detail``
    GET    /api/flights/{id}/runs/{run}         one run
    DELETE /api/flights/{id}/runs/{run}         remove it, row and series (token); run 0 is a 409
    GET    /api/flights/{id}/compare?runs=0,3,5 the metrics table, one row per run in that order (all runs
                                                by default): :func:`backend.flights.library.comparison_row`

Numbers that are not finite (a metric with nothing to compare) are null in the answers.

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

from backend.api import schemas
from backend.api.deps import SettingsDep, TokenDep
from backend.api.problems import PROBLEM_RESPONSES, FieldsProblem, Problem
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
from backend.flights.intake import LibraryIntake
from backend.flights.library import Flight, FlightNotFound, Run, RunNotFound, comparison_row, finite_json
from backend.flights.series import DERIVED_NAMES, MAX_WIDTH, FlightSeries, SeriesCache
from backend.flights.settings_schema import SettingsError, settings_schema, settings_schema_of
from backend.link.scratch import scratch_path

router = APIRouter(responses={**PROBLEM_RESPONSES, 503: {"model": Problem, "description": "the flight library could "
                                                                                 "not be opened"}})

NOT_FOUND = {404: {"model": Problem, "description": "no such flight (or import job, or run)"}}
MAX_COMPARED = 32  # runs in one comparison
MAX_NOTES = 10_000  # characters
MAX_TAGS, MAX_TAG = 32, 64  # tags per flight, characters per tag
_RUN_ID = r"\s*[+-]?\d+(?:_\d+)*\s*"  # what int() reads
RUN_IDS_PATTERN = rf"^(?:\s*,)*{_RUN_ID}(?:,(?:\s*,)*{_RUN_ID}){{0,{MAX_COMPARED - 1}}}(?:,\s*)*$"
"""1..MAX_COMPARED comma-separated run ids, as the document declares ``runs`` (the handler says what is wrong)."""
STATE_SERIES = (*(f"{prefix}{name}" for prefix in ("", "onboard_") for name in (
    "roll", "pitch", "yaw", "alt", "pos_n", "pos_e", "vel_n", "vel_e", "vel_d")), "attitude_error")
SERIES_NAMES = (*STATE_SERIES, *(name for names in DERIVED_NAMES.values() for name in names))
"""Every series name a flight may have (:mod:`backend.flights.series`; one its run lacks is "absent")."""
_SERIES_NAME = "|".join(sorted(SERIES_NAMES, key=lambda n: (-len(n), n)))
SERIES_NAMES_PATTERN = rf"^\s*(?:{_SERIES_NAME})?\s*(?:,\s*(?:{_SERIES_NAME})?\s*)*$"


def get_intake(request: Request) -> LibraryIntake:
    """The server's library intake; 503 when the library could not be opened."""
    intake = getattr(request.app.state, "intake", None)
    if intake is None:
        raise HTTPException(503, "the flight library could not be opened (see the server's log); recording goes on")
    return intake


IntakeDep = Annotated[LibraryIntake, Depends(get_intake)]


class FlightChange(BaseModel):
    """Notes (free text) and tags (short labels) of a flight; a field left out is unchanged."""

    model_config = ConfigDict(extra="forbid", strict=True)  # JSON's own types only, as the document says
    notes: str | None = Field(None, max_length=MAX_NOTES)
    tags: list[Annotated[str, Field(min_length=1, max_length=MAX_TAG)]] | None = Field(None, max_length=MAX_TAGS)


class RunRequest(BaseModel):
    """A re-estimation: ``settings``, the nested overrides of the vehicle's estimator settings (the form:
    ``GET /api/estimator-settings``); ``{}`` re-runs with the vehicle's own."""

    model_config = ConfigDict(extra="forbid", strict=True)  # JSON's own types only, as the document says
    settings: dict[str, Any] = Field(default_factory=dict)


def _matches(flight: Flight, needle: str) -> bool:
    """Whether ``needle`` (lower case) is in the flight's searchable text."""
    parts = [flight.file.name, flight.original_name, flight.firmware, flight.start_utc, flight.notes,
             " ".join(flight.tags), str(flight.sysid), " ".join(str(m.get("mode", "")) for m in flight.modes or ())]
    return needle in " ".join(str(p) for p in parts if p is not None).lower()


def check_window(series: FlightSeries, t0: float | None, t1: float | None) -> None:
    """409 when a bound left out (the flight's start or end) makes [t0, t1] empty: the other one is past the
    flight's end or before its start (the request is right, the flight is in the way; t1 <= t0 as asked is
    a 422 of the series' own)."""
    start, end = (float(series.t[0]), float(series.t[-1])) if len(series.t) else (0.0, 0.0)
    if (t0 is None or t1 is None) and not (end if t1 is None else t1) > (start if t0 is None else t0):
        raise HTTPException(409, f"the window t0={t0}, t1={t1} lies outside the flight's [{start:g}, {end:g}] s")


def _flight(intake: LibraryIntake, flight_id: int) -> Flight:
    try:
        return intake.library.get(flight_id)
    except FlightNotFound as exc:
        raise HTTPException(404, str(exc)) from exc


@router.get("/api/flights", response_model=list[schemas.Flight])
def list_flights(intake: IntakeDep, q: Annotated[str | None, Query(max_length=200)] = None) -> list[dict[str, Any]]:
    """The flights, newest first; ``q``: only those whose vehicle, file, date, modes, notes or tags contain it."""
    flights = sorted(intake.library.list(), key=lambda f: f.id, reverse=True)
    if q:
        flights = [f for f in flights if _matches(f, q.strip().lower())]
    return [f.to_json() for f in flights]


@router.get("/api/flights/imports", response_model=list[schemas.ImportJob])
def list_imports(intake: IntakeDep) -> list[dict[str, Any]]:
    """The latest import jobs, newest first."""
    return [job.to_json() for job in intake.jobs()]


@router.get("/api/flights/imports/{job_id:int}", response_model=schemas.ImportJob, responses=NOT_FOUND)
def get_import(job_id: int, intake: IntakeDep) -> dict[str, Any]:
    """One import job (module docstring)."""
    job = intake.job(job_id)
    if job is None:
        raise HTTPException(404, f"no import job {job_id} (the latest {intake.keep} are kept)")
    return job.to_json()


@router.post("/api/flights/import", status_code=202, openapi_extra=UPLOAD_BODY, response_model=schemas.ImportJob,
             responses={413: {"model": Problem, "description": "over settings.max_upload_mb"},
                        415: {"model": Problem, "description": "not a log name, or not application/octet-stream"}})
async def import_flight(request: Request, settings: SettingsDep, intake: IntakeDep, _: TokenDep,
                        name: Annotated[str, Query(min_length=1, max_length=MAX_NAME,
                                                   description="the log's file name, e.g. flight.bin",
                                                   json_schema_extra=LOG_NAME_SCHEMA)]
                        ) -> dict[str, Any]:
    """Receive the raw log and queue its import; the job (follow it at ``/api/flights/imports/{id}``)."""
    require_octet_stream(request)
    name = plain_log_name(name)
    if log_suffix(name) is None:
        raise HTTPException(415, suffix_problem(name))
    name = fitting_name(name)  # (a name too long for a file is shortened, its suffix kept)
    upload = scratch_path(settings.temp_dir, f"-{name}")  # the name's suffix tells the reader the format
    try:
        await receive_upload(request, upload, settings.max_upload_mb)
    except BaseException:
        upload.unlink(missing_ok=True)
        raise
    return intake.submit(upload, "imported", name=name, remove=True).to_json()


@router.get("/api/estimator-settings", response_model=schemas.SettingsSchema, responses=NOT_FOUND)
def estimator_settings(request: Request, flight: int | None = None) -> dict[str, Any]:
    """The estimator settings form: each setting's type, default, unit and help, nested groups, the optional
    ones (``null``: off); with ``flight``, the defaults are those of that flight's vehicle type (which needs
    the library: 503 without it)."""
    if flight is None:
        return settings_schema()
    try:
        return settings_schema_of(get_intake(request).library.vehicle_settings(flight))
    except FlightNotFound as exc:
        raise HTTPException(404, str(exc)) from exc


def _run(intake: LibraryIntake, flight_id: int, run_id: int) -> Run:
    try:
        return intake.library.get_run(flight_id, run_id)
    except (FlightNotFound, RunNotFound) as exc:
        raise HTTPException(404, str(exc)) from exc


@router.get("/api/flights/{flight_id:int}/runs", response_model=list[schemas.FlightRun], responses=NOT_FOUND)
def list_runs(flight_id: int, intake: IntakeDep) -> list[dict[str, Any]]:
    """The runs of a flight, run 0 (the import's analysis) first."""
    _flight(intake, flight_id)
    return [finite_json(run.to_json()) for run in intake.library.list_runs(flight_id)]


@router.post("/api/flights/{flight_id:int}/runs", status_code=202, response_model=schemas.ImportJob,
             responses={**NOT_FOUND, 422: {"model": FieldsProblem | Problem,
                                           "description": "bad settings, one per field (or a body that is no "
                                                          "settings object)"}})
def add_run(flight_id: int, body: RunRequest, intake: IntakeDep, _: TokenDep) -> dict[str, Any]:
    """Re-estimate the flight with ``settings`` off the request thread; the job (kind "run")."""
    _flight(intake, flight_id)
    try:
        intake.library.check_overrides(flight_id, body.settings)
    except SettingsError as exc:
        raise HTTPException(422, exc.to_list()) from exc
    return intake.submit_run(flight_id, body.settings).to_json()


@router.get("/api/flights/{flight_id:int}/runs/{run_id:int}", response_model=schemas.FlightRun, responses=NOT_FOUND)
def get_run(flight_id: int, run_id: int, intake: IntakeDep) -> dict[str, Any]:
    """One run of a flight (0: the import's analysis)."""
    return finite_json(_run(intake, flight_id, run_id).to_json())


@router.delete("/api/flights/{flight_id:int}/runs/{run_id:int}", status_code=204,
               responses={**NOT_FOUND, 409: {"model": Problem, "description": "run 0 goes with its flight"}})
def delete_run(flight_id: int, run_id: int, intake: IntakeDep, _: TokenDep) -> Response:
    """Remove a run: its row and its series."""
    _run(intake, flight_id, run_id)
    try:
        intake.library.delete_run(flight_id, run_id)
    except ValueError as exc:
        raise HTTPException(409, str(exc)) from exc
    return Response(status_code=204)


@router.get("/api/flights/{flight_id:int}/compare", response_model=schemas.Comparison, responses=NOT_FOUND)
def compare_runs(flight_id: int, intake: IntakeDep,
                 runs: Annotated[str | None, Query(max_length=400, description="comma-separated run ids, e.g. "
                                                   "0,3,5 (default: every run)",
                                                   json_schema_extra={"pattern": RUN_IDS_PATTERN})] = None
                 ) -> dict[str, Any]:
    """The metrics table of a flight's runs (``comparison_row`` each), in the order asked."""
    _flight(intake, flight_id)
    if runs is None:
        chosen = intake.library.list_runs(flight_id)
    else:
        try:
            ids = [int(part) for part in runs.split(",") if part.strip()]
        except ValueError as exc:
            raise HTTPException(422, f"runs must be comma-separated run ids, got {runs!r}") from exc
        if not 1 <= len(ids) <= MAX_COMPARED:
            raise HTTPException(422, f"compare 1..{MAX_COMPARED} runs, got {len(ids)}")
        chosen = [_run(intake, flight_id, run_id) for run_id in ids]
    return {"flight_id": flight_id, "runs": [finite_json(comparison_row(run)) for run in chosen]}


@router.get("/api/flights/{flight_id:int}/series", response_model=schemas.SeriesWindow,
            responses={**NOT_FOUND, 409: {"model": Problem, "description": "the window is outside the flight"}})
def flight_series(flight_id: int, request: Request, intake: IntakeDep,
                  names: Annotated[str, Query(description="comma-separated series, e.g. roll,onboard_roll",
                                              json_schema_extra={"pattern": SERIES_NAMES_PATTERN})],
                  t0: Annotated[float | None, Query(description="s of the log's time (default its start); below "
                                                                "t1")] = None,
                  t1: Annotated[float | None, Query(description="s of the log's time (default its end)")] = None,
                  width: Annotated[int, Query(ge=1, le=MAX_WIDTH)] = 1000,
                  run: Annotated[int, Query(ge=0, description="the run (0: the import's analysis)")] = 0
                  ) -> dict[str, Any]:
    """Series of a flight's run over [t0, t1] (s of the log's time) decimated to ``width`` min/max buckets
    (:mod:`backend.flights.series`: names, units, frames); 422 for an unknown name or t1 <= t0, 409 when one
    bound left out makes the window empty (the other is past the flight's end or before its start)."""
    cache: SeriesCache = request.app.state.series_cache
    try:
        series = cache.get(flight_id, run)
    except (FlightNotFound, RunNotFound) as exc:
        raise HTTPException(404, str(exc)) from exc
    check_window(series, t0, t1)
    try:
        return series.window([n.strip() for n in names.split(",") if n.strip()], t0, t1, width)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from exc


@router.get("/api/flights/{flight_id:int}", response_model=schemas.Flight, responses=NOT_FOUND)
def get_flight(flight_id: int, intake: IntakeDep) -> dict[str, Any]:
    """One flight of the library."""
    return _flight(intake, flight_id).to_json()


@router.patch("/api/flights/{flight_id:int}", response_model=schemas.Flight, responses=NOT_FOUND)
def change_flight(flight_id: int, body: FlightChange, intake: IntakeDep, _: TokenDep) -> dict[str, Any]:
    """Change a flight's notes and/or tags; the flight."""
    _flight(intake, flight_id)
    return intake.library.update(flight_id, notes=body.notes, tags=body.tags).to_json()


@router.delete("/api/flights/{flight_id:int}", status_code=204, responses=NOT_FOUND)
def delete_flight(flight_id: int, intake: IntakeDep, _: TokenDep) -> Response:
    """Remove a flight: its row, its series and the library's copy of an imported log (a recording stays)."""
    _flight(intake, flight_id)
    intake.library.delete(flight_id)
    return Response(status_code=204)
