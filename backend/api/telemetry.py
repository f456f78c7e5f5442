"""Telemetry: REST reads of the store and the ``/ws/telemetry`` WebSocket.

The WebSocket pushes one JSON frame per tick of ``settings.ws_rate_hz`` to every client:
``{"type": "telemetry", "seq", "dropped", "time", "link", "vehicle", "commands", "vehicles", "trajectory"}``
where ``link`` is the source's health (``kind`` "link" | "log"; for a log ``link.replay`` is the status of
``GET /api/replay``), ``vehicle`` the snapshot of ``GET /api/state`` of the client's vehicle
(``?sysid=N``; default: the first heard), ``commands`` the newest ``COMMANDS_IN_FRAME`` commands of every
vehicle (as ``GET /api/commands``: the dashboard needs no polling), ``vehicles`` the list of
``GET /api/vehicles`` (for a picker) and ``trajectory`` that vehicle's points since the client's cursor (as
``GET /api/trajectory``; connect with ``?cursor=K`` to resume). One :class:`TelemetryHub` task takes the
snapshot and encodes it once per tick for each vehicle selection that has clients (not per client); each
client task sends the newest frame when its previous send is done, so a slow client skips frames (counted
in ``dropped``) and never slows the others or the ingestion (which runs on the source's thread and only
meets readers at the store's lock).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, WebSocket, WebSocketDisconnect

from backend.api import schemas
from backend.api.deps import SettingsDep, SourcesDep, StoreDep
from backend.api.problems import PROBLEM_RESPONSES
from backend.ingest import Sources
from backend.store import StateStore

COMMANDS_IN_FRAME = 10  # newest commands in each state body


def state_body(store: StateStore, sysid: int | None = None) -> dict[str, Any]:
    """What ``GET /api/state`` answers: server time (Unix s), link health, one vehicle's snapshot, the newest
    commands."""
    return {"time": time.time(), "link": store.link, "vehicle": store.snapshot(sysid),
            "commands": store.commands(COMMANDS_IN_FRAME)}

router = APIRouter(responses=PROBLEM_RESPONSES)

TRAJECTORY_LIMIT = 10_000  # points per trajectory read (REST default and per WebSocket frame)

SysidQuery = Annotated[int | None, Query(ge=0, le=255, description="vehicle system id; default: the first heard")]


class TelemetryHub:
    """Takes one snapshot of the store per tick and selected vehicle (and copies the source's health into
    the store every ``health_interval`` s) and encodes it as JSON once per selection, whatever the number
    of its clients; a client task joins with :meth:`subscribe` and waits for each next frame with
    :meth:`next_after`. A selection is a sysid, or None for the last heard vehicle."""

    def __init__(self, store: StateStore, sources: Sources, rate_hz: float, health_interval: float) -> None:
        self.store = store
        self.sources = sources
        self.period = 1.0 / rate_hz
        self.health_interval = health_interval
        self._selections: dict[int | None, int] = {}  # selection -> clients (only selections with clients)
        self._seq = 0
        self._frames: dict[int | None, str] = {}  # selection -> the tick's JSON object, encoded once
        self._tick = asyncio.Condition()

    @property
    def clients(self) -> int:
        """WebSocket clients connected now."""
        return sum(self._selections.values())

    @contextlib.contextmanager
    def subscribe(self, sysid: int | None) -> Iterator[None]:
        """Count a client of vehicle ``sysid`` (None: the last heard) while inside; frames of that selection
        are encoded from the next tick on."""
        self._selections[sysid] = self._selections.get(sysid, 0) + 1
        try:
            yield
        finally:
            self._selections[sysid] -= 1
            if not self._selections[sysid]:
                del self._selections[sysid]

    async def run(self) -> None:
        """The ticking loop (a lifespan task, cancelled at shutdown)."""
        next_health = 0.0
        loop = asyncio.get_running_loop()
        next_tick = loop.time()
        while True:
            now = loop.time()
            if now >= next_health:
                self.store.set_link(self.sources.health())
                next_health = now + self.health_interval
            vehicles = self.store.vehicles()
            frames = {sysid: json.dumps({**state_body(self.store, sysid), "vehicles": vehicles}, separators=(",", ":"))
                      for sysid in list(self._selections)}
            async with self._tick:
                self._seq += 1
                self._frames = frames
                self._tick.notify_all()
            next_tick = max(next_tick + self.period, loop.time())  # behind: skip ticks, do not burst
            await asyncio.sleep(next_tick - loop.time())

    async def next_after(self, seq: int, sysid: int | None = None) -> tuple[int, str]:
        """The newest frame of selection ``sysid`` (JSON text of an object) with a sequence number above
        ``seq`` (waits for the next tick that has one; call inside :meth:`subscribe` of ``sysid``)."""
        async with self._tick:
            await self._tick.wait_for(lambda: self._seq > seq and sysid in self._frames)
            return self._seq, self._frames[sysid]


def _not_found(what: str) -> HTTPException:
    return HTTPException(404, f"no {what} yet: no vehicle has sent data (or that sysid is unknown)")


@router.get("/api/health", response_model=schemas.Health)
def health(sources: SourcesDep, settings: SettingsDep, store: StoreDep) -> dict[str, Any]:
    """Server status and the source's live health (None without a source)."""
    return {"status": "ok", "time": time.time(), "link": sources.health(), "vehicles": store.sysids(),
            "ws_rate_hz": settings.ws_rate_hz}


@router.get("/api/vehicles", response_model=list[schemas.VehicleSummary])
def vehicles(store: StoreDep) -> list[dict[str, Any]]:
    """Known vehicles: sysid, mav_type, custom_mode, armed, last time (s, vehicle clock)."""
    return store.vehicles()


@router.get("/api/state", response_model=schemas.State)
def state(store: StoreDep, sysid: SysidQuery = None) -> dict[str, Any]:
    """Latest state: ours and onboard side by side, crosscheck_deg, height source, heartbeat, link health."""
    return state_body(store, sysid)


@router.get("/api/history", response_model=schemas.History)
def history(store: StoreDep, settings: SettingsDep,
            seconds: Annotated[float, Query(gt=0.0, description="s of history before the newest row")] = 60.0,
            sysid: SysidQuery = None) -> dict[str, Any]:
    """Decimated history columns (``backend.store.HISTORY_COLUMNS``) over the last ``seconds`` s."""
    out = store.history(min(seconds, settings.history_s), sysid)
    if out is None:
        raise _not_found("history")
    return out


@router.get("/api/trajectory", response_model=schemas.Trajectory)
def trajectory(store: StoreDep, cursor: Annotated[int, Query(ge=0, description="points already received")] = 0,
               limit: Annotated[int, Query(ge=1, le=100_000)] = TRAJECTORY_LIMIT,
               sysid: SysidQuery = None) -> dict[str, Any]:
    """Trajectory points (ours, onboard, gps; NED m about our origin) from ``cursor`` on; pass
    ``next_cursor`` next time."""
    out = store.trajectory(cursor, limit, sysid)
    if out is None:
        raise _not_found("trajectory")
    return out


@router.websocket("/ws/telemetry")
async def telemetry_ws(websocket: WebSocket, cursor: Annotated[int, Query(ge=0)] = 0,
                       sysid: SysidQuery = None) -> None:
    """Frames at ``ws_rate_hz`` of vehicle ``sysid`` (module docstring)."""
    hub: TelemetryHub = websocket.app.state.hub
    store: StateStore = websocket.app.state.store
    await websocket.accept()
    seq = 0
    dropped = 0
    with hub.subscribe(sysid):
        try:
            while True:
                newest, frame = await hub.next_after(seq, sysid)
                if seq:
                    dropped += newest - seq - 1
                seq = newest
                points = store.trajectory(cursor, TRAJECTORY_LIMIT, sysid)
                if points is not None:
                    cursor = points["next_cursor"]
                head = json.dumps({"type": "telemetry", "seq": seq, "dropped": dropped, "trajectory": points},
                                  separators=(",", ":"))
                await websocket.send_text(head[:-1] + "," + frame[1:])  # the shared frame, not re-encoded
        except (WebSocketDisconnect, RuntimeError, ConnectionError):
            pass  # the client went away
