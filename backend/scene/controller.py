"""SceneController: a viser server and a thread that draws the store into it at ``rate_hz``.

What the scene shows (world ENU, z up, metres about our origin; see :mod:`backend.scene.frames`; the
ground, the models and the tracks are drawn by :mod:`backend.scene.model`, shared with the flight review's
scene, :mod:`backend.scene.review`):

- ``/grid``: the ground plane; ``/home``: a sphere and label at the origin (our first GPS fix).
- ``/vehicle``: our estimate - the vehicle model posed by our attitude at our position. The wings
  (``/vehicle/wing_left``, ``/vehicle/wing_right``) beat about the body x axis at the estimated wingbeat
  frequency when the store has one (amplitude ``WING_AMPLITUDE_RAD``); without an estimate they stay level
  (no made-up animation). Hidden until our attitude is aligned.
- ``/ghost``: the vehicle's onboard attitude, a transparent copy of the model placed at OUR position so
  the two attitudes overlay (the cross-check at a glance). Hidden until an onboard attitude arrives.
- ``/trajectory/{ours,onboard,gps}/{i}``: our and the onboard positions as polylines, raw GPS fixes as
  points. Points are fetched incrementally with the store's trajectory cursor and drawn in chunks of
  ``CHUNK_POINTS``: full chunks are sent once and frozen; only the open (last) chunk is re-sent as it
  grows (at most every ``TRACK_PERIOD_S``: the models move at ``rate_hz``), so the whole path is never
  re-sent. A cleared store (new source) or a new vehicle resets them.
- ``/calibration``: while a station-side magnetometer calibration of the scene's vehicle runs, its samples,
  coverage bins and fitted ellipsoid about the vehicle (:mod:`backend.scene.calibration_view`); removed when
  the session ends.
- Camera follow (GUI checkbox "Follow vehicle", on by default): every client's camera looks at the
  vehicle and moves with it, keeping the viewing offset a user chose (:class:`backend.scene.camera.CameraFollow`).

Threading: viser's API may be called from any thread; this controller's state (cursor, chunks, phase)
is touched only by its own thread, after ``start``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser

from backend.calibration.service import CalibrationRefused, StationCalibrations
from backend.scene.calibration_view import CalibrationView
from backend.scene.camera import CameraFollow
from backend.scene.frames import ned_to_enu
from backend.scene.model import COLORS, VehicleModel, add_ghost, add_ground, add_track, add_vehicle
from backend.store import TRAJECTORY_KINDS, StateStore

log = logging.getLogger(__name__)

FloatArray = np.ndarray

CHUNK_POINTS = 512  # trajectory points per scene node
FETCH_LIMIT = 10_000  # trajectory rows read from the store per tick
TRACK_PERIOD_S = 0.25  # s between growths of the trajectories (re-sending an open chunk is most of a tick's cost)
WING_AMPLITUDE_RAD = 0.6  # wing beat half-amplitude about the body x axis


@dataclass
class _TrackNodes:
    """One trajectory kind: frozen full-chunk nodes and the open chunk being grown."""

    frozen: list[Any] = field(default_factory=list)
    open_points: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    open_handle: Any = None


class SceneController:
    """Own viser server on ``host``:``port`` (0: any free port; read ``port``) and a thread drawing the
    store's default vehicle at ``rate_hz``. ``start()`` then ``stop()``; also usable as a context manager.
    ``calibrations``: the live link's station-side calibrations now (None: none), whose magnetometer session of
    the drawn vehicle is drawn (:mod:`backend.scene.calibration_view`)."""

    def __init__(self, store: StateStore, host: str = "127.0.0.1", port: int = 0, rate_hz: float = 20.0,
                 calibrations: Callable[[], StationCalibrations | None] = lambda: None) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz}")
        self._store = store
        self._period = 1.0 / rate_hz
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.grid, self.home = add_ground(self.server)
        self.vehicle: VehicleModel = add_vehicle(self.server)
        self.ghost: VehicleModel = add_ghost(self.server)
        self.follow = self.server.gui.add_checkbox("Follow vehicle", initial_value=True)
        self._cameras = CameraFollow(self.server)
        self._calibrations = calibrations
        self.calibration = CalibrationView(self.server)
        self._tracks = {kind: _TrackNodes() for kind in TRAJECTORY_KINDS}
        self._cursor = 0
        self._sysid: int | None = None
        self._phase = 0.0  # rad, wingbeat phase
        self._last_tick: float | None = None
        self._next_track = -math.inf  # time.monotonic s of the next growth of the trajectories
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="scene", daemon=True)

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        """The port viser actually bound."""
        return self.server.get_port()

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread, then the viser server (idempotent)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        self.server.stop()

    def __enter__(self) -> SceneController:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def trajectory_nodes(self, kind: str) -> int:
        """How many scene nodes draw ``kind`` now (frozen chunks plus the open one)."""
        track = self._tracks[kind]
        return len(track.frozen) + (track.open_handle is not None)

    def trajectory_points(self, kind: str) -> FloatArray:
        """The open chunk of ``kind`` (ENU m), for inspection."""
        return self._tracks[kind].open_points.copy()

    # ------------------------------------------------------------------ drawing
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.tick()
            except Exception:  # a drawing error must not kill the scene
                log.exception("scene update failed")
            self._stop.wait(self._period)

    def tick(self, now: float | None = None) -> None:
        """One update: pose the models, grow the trajectories (every ``TRACK_PERIOD_S``), move the cameras
        (``now``: time.monotonic s)."""
        now = time.monotonic() if now is None else now
        dt = 0.0 if self._last_tick is None else max(0.0, now - self._last_tick)
        self._last_tick = now
        snap = self._store.snapshot()
        if snap is None:
            return
        self._pose(snap, dt)
        self._draw_calibration(snap["sysid"])
        if now >= self._next_track:
            self._next_track = now + TRACK_PERIOD_S
            self._grow_trajectories()
        if self.follow.value and self.vehicle.root.visible:
            self._cameras.follow(np.asarray(self.vehicle.root.position, dtype=np.float64))

    def _pose(self, snap: dict[str, Any], dt: float) -> None:
        ours = snap["ours"]
        freq = None if ours is None else ours["wingbeat_freq"]
        if freq is not None and freq > 0.0:
            self._phase = (self._phase + 2.0 * math.pi * freq * dt) % (2.0 * math.pi)
            angle = WING_AMPLITUDE_RAD * math.sin(self._phase)
        else:
            angle = 0.0
        position = np.zeros(3)
        if ours is not None and ours["aligned"] and ours["q"] is not None and None not in ours["q"]:
            if ours["pos_ned"] is not None and None not in ours["pos_ned"]:
                position = ned_to_enu(np.array(ours["pos_ned"]))
            self.vehicle.place(np.array(ours["q"]), position, angle)
        att = snap["onboard"]["attitude"]
        if att is not None and None not in att["q"]:
            self.ghost.place(np.array(att["q"]), position, angle)

    def _draw_calibration(self, sysid: int) -> None:
        """The magnetometer session of vehicle ``sysid`` about the vehicle, or nothing when none runs."""
        calibrations = self._calibrations()
        snapshot = None
        if calibrations is not None:
            try:
                snapshot = calibrations.session("mag", sysid)[1].snapshot()
            except CalibrationRefused:  # no session of this vehicle
                pass
        self.calibration.update(sysid, snapshot, np.asarray(self.vehicle.root.position, dtype=np.float64))

    def _grow_trajectories(self) -> None:
        traj = self._store.trajectory(self._cursor, FETCH_LIMIT)
        if traj is None:
            return
        if traj["sysid"] != self._sysid or traj["total"] < self._cursor:  # new vehicle or cleared store
            self._reset_trajectories(traj["sysid"])
            traj = self._store.trajectory(0, FETCH_LIMIT)
            if traj is None:
                return
        self._cursor = traj["next_cursor"]
        for kind, pts in traj["points"].items():
            if pts["ned"]:
                self._append(kind, ned_to_enu(np.array(pts["ned"], dtype=np.float64)))

    def _reset_trajectories(self, sysid: int) -> None:
        for track in self._tracks.values():
            for handle in [*track.frozen, track.open_handle]:
                if handle is not None:
                    handle.remove()
        self._tracks = {kind: _TrackNodes() for kind in TRAJECTORY_KINDS}
        self._cursor, self._sysid = 0, sysid

    def _append(self, kind: str, enu: FloatArray) -> None:
        track = self._tracks[kind]
        points = np.concatenate([track.open_points, enu])
        while points.shape[0] > CHUNK_POINTS:  # freeze a full chunk; lines keep one shared point
            track.frozen.append(self._draw(kind, len(track.frozen), points[:CHUNK_POINTS]))
            points = points[CHUNK_POINTS - 1 if kind != "gps" else CHUNK_POINTS:]
        track.open_points = points
        track.open_handle = self._draw(kind, len(track.frozen), points)  # same name: replaces the node

    def _draw(self, kind: str, index: int, points: FloatArray) -> Any:
        return add_track(self.server, f"/trajectory/{kind}/{index}", kind, points, COLORS[kind])
