"""SceneController: a viser server and a thread that draws the store into it at ``rate_hz``.

What the scene shows (world ENU, z up, metres about our origin; see :mod:`backend.scene.frames`):

- ``/grid``: the ground plane (z = 0, 1 m cells, 10 m sections, unbounded, fading with distance from
  the camera, so it is under the vehicle wherever it flies); ``/home``: a sphere and label at the
  origin (our first GPS fix).
- ``/vehicle``: our estimate - a body, a tail and two wings (boxes, drawn in body FRD) posed by our
  attitude at our position. The wings (``/vehicle/wing_left``, ``/vehicle/wing_right``) beat about the
  body x axis at the estimated wingbeat frequency when the store has one (amplitude
  ``WING_AMPLITUDE_RAD``); without an estimate they stay level (no made-up animation). Hidden until our
  attitude is aligned.
- ``/ghost``: the vehicle's onboard attitude, a transparent copy of the model placed at OUR position so
  the two attitudes overlay (the cross-check at a glance). Hidden until an onboard attitude arrives.
- ``/trajectory/{ours,onboard,gps}/{i}``: our and the onboard positions as polylines, raw GPS fixes as
  points. Points are fetched incrementally with the store's trajectory cursor and drawn in chunks of
  ``CHUNK_POINTS``: full chunks are sent once and frozen; only the open (last) chunk is re-sent as it
  grows, so the whole path is never re-sent. A cleared store (new source) or a new vehicle resets them.
- Camera follow (GUI checkbox "Follow vehicle", on by default): every client's camera looks at the
  vehicle and moves with it. A client seen for the first time is placed ``CAMERA_OFFSET_ENU`` from the
  vehicle; later ticks keep the viewing offset (camera position minus look-at point) the client last
  reported, so a user's orbit or zoom stays. The camera is set absolutely each tick, never moved by a
  delta: a client reports its camera late, and deltas added to a stale position would leave the camera
  further and further behind a moving vehicle.

Threading: viser's API may be called from any thread; this controller's state (cursor, chunks, phase)
is touched only by its own thread, after ``start``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser

from backend.scene.frames import attitude_to_enu, ned_to_enu
from backend.store import TRAJECTORY_KINDS, StateStore

log = logging.getLogger(__name__)

FloatArray = np.ndarray

CHUNK_POINTS = 512  # trajectory points per scene node
FETCH_LIMIT = 10_000  # trajectory rows read from the store per tick
WING_AMPLITUDE_RAD = 0.6  # wing beat half-amplitude about the body x axis
GRID_FADE_M = 150.0  # m from the camera where the (infinite) ground grid fades out
WINGSPAN_M = 2.2  # the drawn model's span, wing tip to wing tip
CAMERA_OFFSET_ENU = np.array([-4.5, -4.5, 3.0])  # m, a new client's camera from the vehicle (7.0 m away)

COLORS: dict[str, tuple[int, int, int]] = {"ours": (230, 60, 40), "onboard": (40, 110, 230), "gps": (40, 180, 70)}
BODY_COLOR, WING_COLOR = (90, 90, 100), (230, 140, 40)
GHOST_COLOR, GHOST_OPACITY = COLORS["onboard"], 0.45  # the onboard attitude, in the onboard track's colour


@dataclass
class _Model:
    """The handles of one drawn vehicle (our estimate or the onboard ghost)."""

    root: viser.FrameHandle
    wing_left: viser.FrameHandle
    wing_right: viser.FrameHandle


@dataclass
class _TrackNodes:
    """One trajectory kind: frozen full-chunk nodes and the open chunk being grown."""

    frozen: list[Any] = field(default_factory=list)
    open_points: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    open_handle: Any = None


def _wing_quaternion(angle: float) -> FloatArray:
    """Rotation about body x by ``angle`` rad (scalar first)."""
    return np.array([math.cos(angle / 2.0), math.sin(angle / 2.0), 0.0, 0.0])


class SceneController:
    """Own viser server on ``host``:``port`` (0: any free port; read ``port``) and a thread drawing the
    store's default vehicle at ``rate_hz``. ``start()`` then ``stop()``; also usable as a context manager."""

    def __init__(self, store: StateStore, host: str = "127.0.0.1", port: int = 0, rate_hz: float = 20.0) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz}")
        self._store = store
        self._period = 1.0 / rate_hz
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        scene = self.server.scene
        scene.set_up_direction("+z")
        self.grid = scene.add_grid("/grid", plane="xy", cell_size=1.0, section_size=10.0, infinite_grid=True,
                                   fade_distance=GRID_FADE_M)
        self.home = scene.add_icosphere("/home", radius=0.15, color=(250, 200, 0))
        scene.add_label("/home/label", "home", position=(0.0, 0.0, 0.3))
        self.vehicle = self._add_model("/vehicle", BODY_COLOR, WING_COLOR, opacity=None)
        self.ghost = self._add_model("/ghost", GHOST_COLOR, GHOST_COLOR, opacity=GHOST_OPACITY)
        self.follow = self.server.gui.add_checkbox("Follow vehicle", initial_value=True)
        self._placed: set[int] = set()  # client ids whose camera has been put behind the vehicle
        self._tracks = {kind: _TrackNodes() for kind in TRAJECTORY_KINDS}
        self._cursor = 0
        self._sysid: int | None = None
        self._phase = 0.0  # rad, wingbeat phase
        self._last_tick: float | None = None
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
    def _add_model(self, name: str, body_color: tuple[int, int, int], wing_color: tuple[int, int, int],
                   opacity: float | None) -> _Model:
        """A flapping-wing vehicle in body FRD (m), ``WINGSPAN_M`` across: body along x, tail aft, wings hinged
        at the body sides."""
        scene = self.server.scene
        root = scene.add_frame(name, show_axes=False, visible=False)
        width = 0.14  # m, the body's square section
        scene.add_box(f"{name}/body", body_color, (1.0, width, width), opacity=opacity)
        scene.add_box(f"{name}/tail", body_color, (0.3, 0.6, 0.03), position=(-0.6, 0.0, 0.0), opacity=opacity)
        wing_length = (WINGSPAN_M - width) / 2.0
        wings = []
        for side, sign in (("left", -1.0), ("right", 1.0)):
            hinge = scene.add_frame(f"{name}/wing_{side}", show_axes=False,
                                    position=(0.12, sign * width / 2.0, -0.05))
            scene.add_box(f"{name}/wing_{side}/panel", wing_color, (0.4, wing_length, 0.02),
                          position=(0.0, sign * wing_length / 2.0, 0.0), opacity=opacity)
            wings.append(hinge)
        return _Model(root, wings[0], wings[1])

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.tick()
            except Exception:  # a drawing error must not kill the scene
                log.exception("scene update failed")
            self._stop.wait(self._period)

    def tick(self, now: float | None = None) -> None:
        """One update: pose the models, grow the trajectories, move the cameras (``now``: wall s)."""
        now = time.monotonic() if now is None else now
        dt = 0.0 if self._last_tick is None else max(0.0, now - self._last_tick)
        self._last_tick = now
        snap = self._store.snapshot()
        if snap is None:
            return
        self._pose(snap, dt)
        self._grow_trajectories()
        if self.follow.value and self.vehicle.root.visible:
            self._follow(np.asarray(self.vehicle.root.position, dtype=np.float64))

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
            self._place(self.vehicle, np.array(ours["q"]), position, angle)
        att = snap["onboard"]["attitude"]
        if att is not None and None not in att["q"]:
            self._place(self.ghost, np.array(att["q"]), position, angle)

    def _place(self, model: _Model, q_ned_frd: FloatArray, position_enu: FloatArray, wing_angle: float) -> None:
        with self.server.atomic():
            model.root.wxyz = attitude_to_enu(q_ned_frd)
            model.root.position = position_enu
            model.wing_left.wxyz = _wing_quaternion(wing_angle)  # left wing (-y) up is -z: +angle
            model.wing_right.wxyz = _wing_quaternion(-wing_angle)
            model.root.visible = True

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
        name = f"/trajectory/{kind}/{index}"
        if kind == "gps":
            return self.server.scene.add_point_cloud(name, points.astype(np.float32), COLORS[kind],
                                                     point_size=0.15, precision="float32")
        if points.shape[0] < 2:
            segments = np.stack([points, points], axis=1)
        else:
            segments = np.stack([points[:-1], points[1:]], axis=1)
        return self.server.scene.add_line_segments(name, segments.astype(np.float32), COLORS[kind],
                                                   thickness=2.0, thickness_units="screen")

    def _follow(self, target: FloatArray) -> None:
        """Every client's camera looks at ``target`` (ENU m) from its viewing offset (module docstring)."""
        clients = self.server.get_clients()
        self._placed &= set(clients)  # forget clients that left
        for client_id, client in clients.items():
            camera = client.camera
            if client_id in self._placed:
                offset = np.asarray(camera.position) - np.asarray(camera.look_at)
            else:
                offset = CAMERA_OFFSET_ENU
            with client.atomic():
                camera.position = target + offset  # viser shifts look_at with the position ...
                camera.look_at = target  # ... so the look-at point is set after it
            self._placed.add(client_id)
