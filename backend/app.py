"""The FastAPI application: ``create_app(settings)`` wires the store, the source, the routers, the
WebSocket hub and the dashboard.

Lifespan: remove the temporary and partial files of stations that ended without doing so
(:func:`backend.link.scratch.remove_stale` in ``settings.temp_dir`` and ``settings.log_dir``); recover the
recordings a crash left open (:func:`backend.flights.recorder.recover_recordings`) and bring every recording
not yet in the flight library into it (:func:`open_intake`, ``/api/flights`` then; without a library those
routes answer 503); start the
forkserver of the log readers (:mod:`backend.link.log_process`, bound to the settings' limits); create the
:class:`~backend.store.StateStore` and :class:`~backend.ingest.Sources` (a live link
gets a :class:`~backend.link.commands.CommandService`, ``/api/commands``); compile the estimators
(:func:`backend.warmup.warm_up`, before any sample arrives); start the source (a live link's session is
recorded, :class:`~backend.flights.recorder.TlogRecorder`, unless ``settings.record`` is off)
(``settings.link`` -> a live link, else ``settings.log`` -> a log replay (none, and an error logged, when it
cannot be read), else none: connect one with
``POST /api/links`` or open a log of ``settings.log_dir`` with ``POST /api/replay``); run the
:class:`~backend.api.telemetry.TelemetryHub` and the :class:`~backend.scene.SceneController` (viser on
127.0.0.1, any free port, bridged at ``/viser/``) and the review's :class:`~backend.scene.review.ReviewScene`
(bridged at ``/viser-review/``); at shutdown stop them all.
``/`` serves ``frontend/dist`` when it is built, else a page saying so (with a link to ``/docs``).
Before any route, :class:`~backend.api.guard.HostOriginGuard` refuses foreign Hosts and cross-origin changes
and WebSockets, then :class:`~backend.api.auth.PrivateViewGate` asks for the token when viewing is private;
changes need the token (:func:`backend.api.auth.require_token`); JSON bodies need a JSON content type
(FastAPI's strict_content_type).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import sqlite3
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import TYPE_CHECKING

from fastapi import FastAPI
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

from backend.api import (
    calibration,
    commands,
    flights,
    links,
    params,
    replay,
    review,
    review_scene,
    sim,
    telemetry,
    viser_bridge,
)
from backend.api.auth import PrivateViewGate
from backend.api.guard import HostOriginGuard
from backend.api.problems import install_problem_handlers
from backend.api.telemetry import TelemetryHub
from backend.config import MIB, Settings
from backend.flights.intake import LibraryIntake
from backend.flights.library import FlightLibrary, log_reader_for
from backend.flights.recorder import RecorderSettings, recover_recordings
from backend.flights.series import SeriesCache
from backend.ingest import (
    LogFactory,
    SourceFactory,
    Sources,
    live_command_factory,
    live_link_factory,
    live_param_factory,
    log_replay_factory,
)
from backend.link.live import LiveLinkSettings
from backend.link.log_process import start_reader_server
from backend.link.logs import LogError
from backend.link.scratch import remove_stale
from backend.link.signing import signing_key
from backend.openapi import install_openapi
from backend.scene import SceneController
from backend.scene.review import ReviewScene
from backend.store import StateStore
from backend.warmup import warm_up
from estimators.pipeline import PipelineSettings

if TYPE_CHECKING:
    from backend.sim.vehicle import SimVehicle

log = logging.getLogger(__name__)

FRONTEND_DIST = Path(__file__).resolve().parent.parent / "frontend" / "dist"

NOT_BUILT_PAGE = """<!doctype html><html><head><meta charset="utf-8"><title>Wingbeat</title></head>
<body><h1>Wingbeat ground station</h1><p>The dashboard is not built (run <code>make run</code>, or
<code>npm run build</code> in <code>frontend/</code>). The API is up: see <a href="/docs">/docs</a>.</p>
</body></html>"""


def link_settings(settings: Settings) -> LiveLinkSettings:
    """The live link's settings from the server's: its allow-list of system ids and its signing key."""
    key = settings.signing_key
    return LiveLinkSettings(allowed_sysids=frozenset(settings.sysids) or None,
                            signing_key=None if key is None else signing_key(key.get_secret_value()))


def link_factory(settings: Settings, on_recorded: Callable[[Path], None] | None = None) -> SourceFactory:
    """The server's live links: its :func:`link_settings`, each session recorded into
    ``settings.recordings_dir`` unless ``settings.record`` is off, each recording handed to ``on_recorded``
    when it closes."""
    recorder = RecorderSettings(min_free_bytes=int(settings.record_min_free_mb * MIB))
    return functools.partial(live_link_factory, settings=link_settings(settings),
                             recordings=settings.recordings_dir if settings.record else None,
                             recorder_settings=recorder, on_recorded=on_recorded)


def open_intake(settings: Settings) -> LibraryIntake | None:
    """The server's flight library and the one intake of uploads and recordings into it, started (the
    recordings a crash left open recovered first); None, with the error logged, when the library cannot be
    opened (the station runs on, recording)."""
    if settings.recordings_dir.is_dir():
        recover_recordings(settings.recordings_dir)
    try:
        library = FlightLibrary(settings.data_dir, reader=log_reader_for(settings),
                                max_bytes=int(settings.max_upload_mb * MIB))
    except (OSError, sqlite3.Error, RuntimeError) as exc:
        log.error("the flight library in %s cannot be opened (%s): recordings are kept but not added to it",
                  settings.data_dir, exc)
        return None
    intake = LibraryIntake(library, settings.recordings_dir)
    intake.start()
    return intake


def create_app(settings: Settings | None = None, source_factory: SourceFactory | None = None,
               log_factory: LogFactory | None = None,
               pipeline_settings: PipelineSettings | None = None,
               frontend_dist: Path = FRONTEND_DIST, sim_vehicle: SimVehicle | None = None) -> FastAPI:
    """The application. ``source_factory(url, on_record)`` makes the source of a link URL (default a
    LiveLink), ``log_factory(path, on_record, on_seek, speed)`` the replay of a log (default ``LogReplay``);
    ``sim_vehicle``: the :class:`~backend.sim.vehicle.SimVehicle` the server hosts (``/api/sim``), if any."""
    settings = settings or Settings()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        for directory in (settings.temp_dir, settings.log_dir):
            remove_stale(directory)
        start_reader_server()
        intake = await run_in_threadpool(open_intake, settings)
        app.state.intake = intake
        app.state.series_cache = None if intake is None else SeriesCache(intake.library)
        store = StateStore(settings.history_s, settings.history_rate_hz)
        sources = Sources(store, pipeline_settings,
                          source_factory or link_factory(settings, None if intake is None else intake.add_recording),
                          log_factory or log_replay_factory, settings.history_rate_hz, settings.trajectory_rate_hz,
                          command_factory=live_command_factory, param_factory=live_param_factory,
                          log_reader=log_reader_for(settings))
        sources.calibration_history = None if intake is None else intake.library  # every calibration kept there
        hub = TelemetryHub(store, sources, settings.ws_rate_hz, settings.health_interval_s)
        app.state.settings, app.state.store, app.state.sources, app.state.hub = settings, store, sources, hub
        await run_in_threadpool(warm_up)  # compile the estimators before a link delivers (backend.warmup)
        if settings.link is not None:
            await run_in_threadpool(sources.connect, settings.link)
        elif settings.log is not None:
            try:
                await run_in_threadpool(sources.open_log, settings.log)
            except LogError as exc:  # the station still starts: a log or a link can be opened from the API
                log.error("the log to replay cannot be read, no source: %s", exc)
        app.state.scene = scene = await run_in_threadpool(SceneController, store,
                                                             calibrations=lambda: sources.calibrations)
        scene.start()
        app.state.review_scene = review_scene = await run_in_threadpool(ReviewScene)
        task = asyncio.create_task(hub.run(), name="telemetry-hub")
        try:
            yield
        finally:
            await run_in_threadpool(scene.stop)
            await run_in_threadpool(review_scene.stop)
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            await run_in_threadpool(sources.disconnect)
            if intake is not None:
                await run_in_threadpool(intake.stop)

    app = FastAPI(title="Wingbeat", summary="Ground station for flapping-wing robots", lifespan=lifespan,
                  strict_content_type=True)  # a text/plain body (a form's, a no-cors fetch's) is not JSON
    app.state.sim = sim_vehicle
    install_problem_handlers(app)
    install_openapi(app)  # errors as problems, the WebSocket frame's schema (backend/openapi.py)
    app.add_middleware(PrivateViewGate, settings=settings)
    app.add_middleware(HostOriginGuard, settings=settings)  # the outermost: added last
    app.include_router(telemetry.router)
    app.include_router(links.router)
    app.include_router(commands.router)
    app.include_router(params.router)
    app.include_router(calibration.router)
    app.include_router(replay.router)
    app.include_router(flights.router)
    app.include_router(review.router)
    app.include_router(review_scene.router)
    app.include_router(viser_bridge.router)
    app.include_router(sim.router)
    if (frontend_dist / "index.html").is_file():
        app.mount("/", StaticFiles(directory=frontend_dist, html=True), name="dashboard")
    else:
        @app.get("/", response_class=HTMLResponse, include_in_schema=False)
        def not_built() -> str:
            return NOT_BUILT_PAGE
    return app
