"""The review page's own routes beside the series: the map's tiles and tracks, the phase-averaged view.

    GET /api/review/map                           {"tiles_url", "attribution"}: settings.map_tiles_url
                                                  (WINGBEAT_MAP_TILES_URL; "" gives null: no tiles)
    GET /api/flights/{id}/track?run=0&points=2000 the ours, onboard and GPS tracks as lat/lon for the 2D map
                                                  (each thinned to at most ``points``), with t for the cursor
    GET /api/flights/{id}/phase?t0=&t1=&bins=36&run=0
                                                  the phase-averaged view over one wingbeat: the fuselage's
                                                  measured heave, our modelled heave and their residual,
                                                  binned by flap phase (backend/flights/phase.py)
    GET /api/flights/{id}/series/names?run=0      the series the run has, and the absent ones with why

Like the series route, these read the run's tables through the server's SeriesCache (404 for no such flight
or run; 503 without a library).
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, HTTPException, Query, Request

from backend.api import schemas
from backend.api.deps import SettingsDep
from backend.api.flights import NOT_FOUND, IntakeDep, check_window
from backend.api.problems import PROBLEM_RESPONSES, Problem
from backend.flights.library import FlightNotFound, RunNotFound
from backend.flights.phase import DEFAULT_BINS, MAX_BINS, phase_view
from backend.flights.series import FlightSeries, SeriesCache
from estimators.geodesy import ned_to_lla

router = APIRouter(responses={**PROBLEM_RESPONSES, 503: {"model": Problem, "description": "the flight library could "
                                                                                 "not be opened"}})

MAX_TRACK_POINTS = 20_000
RunQuery = Annotated[int, Query(ge=0, description="the run (0: the import's analysis)")]


def _series(request: Request, flight_id: int, run: int) -> FlightSeries:
    cache: SeriesCache = request.app.state.series_cache
    try:
        return cache.get(flight_id, run)
    except (FlightNotFound, RunNotFound) as exc:
        raise HTTPException(404, str(exc)) from exc


@router.get("/api/review/map", response_model=schemas.MapConfig)
def map_config(settings: SettingsDep) -> dict[str, Any]:
    """Where the review map's tiles come from."""
    return {"tiles_url": settings.map_tiles_url or None, "attribution": settings.map_tiles_attribution}


def _thinned(t: np.ndarray, north: np.ndarray, east: np.ndarray, down: np.ndarray, origin: np.ndarray,
             points: int) -> dict[str, list[float]]:
    """A track's finite samples, every k-th (at most ``points``, the last kept), as lat / lon."""
    keep = np.flatnonzero(np.isfinite(north) & np.isfinite(east))
    if keep.size > points:
        keep = keep[np.unique(np.r_[np.linspace(0, keep.size - 1, points).astype(np.int64)])]
    if keep.size == 0:
        return {"t": [], "lat": [], "lon": []}
    ned = np.column_stack([north[keep], east[keep], np.nan_to_num(down[keep], nan=0.0)])
    lla = ned_to_lla(ned, origin).reshape(-1, 3)
    return {"t": t[keep].tolist(), "lat": lla[:, 0].tolist(), "lon": lla[:, 1].tolist()}


@router.get("/api/flights/{flight_id:int}/track", response_model=schemas.FlightMapTracks, responses=NOT_FOUND)
def flight_track(flight_id: int, request: Request, intake: IntakeDep, run: RunQuery = 0,
                 points: Annotated[int, Query(ge=2, le=MAX_TRACK_POINTS)] = 2000) -> dict[str, Any]:
    """The ours, onboard and GPS tracks of a run (lat / lon, deg) for the map."""
    series = _series(request, flight_id, run)
    origin = intake.library.get_run(flight_id, run).metrics or {}
    origin_lla = origin.get("origin_lla")
    empty = {"t": [], "lat": [], "lon": []}
    if origin_lla is None:
        return {"flight_id": flight_id, "run": run, "origin_lla": None, "note": "the log has no GPS fix: no track",
                "tracks": {"ours": empty, "onboard": empty, "gps": empty}}
    o = np.asarray(origin_lla, dtype=float)
    cols = series.columns
    tracks = {name: _thinned(series.t, cols[f"{p}pos_n"], cols[f"{p}pos_e"], -cols[f"{p}alt"], o, points)
              for name, p in (("ours", ""), ("onboard", "onboard_"))}
    note = None
    if series.base_of("gps_pos_n") is not None:
        gps_t, gps = series.bases["gps"]
        tracks["gps"] = _thinned(gps_t, gps["gps_pos_n"], gps["gps_pos_e"], -gps["alt_gps"], o, points)
    else:
        tracks["gps"] = empty
        note = f"GPS track: {series.absent.get('gps_pos_n', 'no GPS table')}"
    return {"flight_id": flight_id, "run": run, "origin_lla": [float(v) for v in o], "tracks": tracks, "note": note}


@router.get("/api/flights/{flight_id:int}/phase", response_model=schemas.PhaseView,
            responses={**NOT_FOUND, 409: {"model": Problem, "description": "the window is outside the flight"}})
def flight_phase(flight_id: int, request: Request, _intake: IntakeDep, t0: float | None = None,
                 t1: float | None = None,
                 bins: Annotated[int, Query(ge=2, le=MAX_BINS)] = DEFAULT_BINS, run: RunQuery = 0) -> dict[str, Any]:
    """The phase-averaged view over [t0, t1] (s of the log's time; default the whole flight); 422 for a bad
    window, 409 for one outside the flight (:func:`backend.api.flights.check_window`). An empty view (no
    wingbeat estimate or lock, no height measurement) says why in ``note``."""
    series = _series(request, flight_id, run)
    check_window(series, t0, t1)
    try:
        view = phase_view(series, t0, t1, bins)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from exc
    return {"flight_id": flight_id, "run": run, **view}


@router.get("/api/flights/{flight_id:int}/series/names", response_model=schemas.SeriesCatalog, responses=NOT_FOUND)
def series_names(flight_id: int, request: Request, _intake: IntakeDep, run: RunQuery = 0) -> dict[str, Any]:
    """The series of a run (GET /api/flights/{id}/series names them), and those it lacks with why."""
    series = _series(request, flight_id, run)
    return {"names": list(series.names), "absent": dict(series.absent)}
