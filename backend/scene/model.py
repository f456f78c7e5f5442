"""What both scenes draw (the live one, :mod:`backend.scene.controller`, and the flight review's,
:mod:`backend.scene.review`): the ground and home, the vehicle model and its onboard ghost, trajectories.

World ENU, z up, metres about our origin (the first GPS fix); see :mod:`backend.scene.frames`.

- :func:`add_ground`: ``/grid``, the ground plane (z = 0, 1 m cells, 10 m sections, unbounded, fading with
  distance from the camera, so it is under the vehicle wherever it flies); ``/home``: a sphere and label at
  the origin.
- :class:`VehicleModel`: a body, a tail and two wings (boxes, drawn in body FRD) under one frame posed by an
  attitude (body FRD -> NED) at a position; the wings (``<name>/wing_left``, ``<name>/wing_right``) hinge
  about the body x axis. :func:`add_vehicle` is our estimate (opaque), :func:`add_ghost` the onboard
  attitude (a transparent copy in the onboard track's colour). Both start hidden.
- :func:`add_track`: one trajectory node - GPS fixes as points, the others as a polyline broken wherever a
  point is not finite - in one colour or one colour per point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from backend.scene.frames import attitude_to_enu

FloatArray = np.ndarray
Rgb = tuple[int, int, int]

GRID_FADE_M = 150.0  # m from the camera where the (infinite) ground grid fades out
WINGSPAN_M = 2.2  # the drawn model's span, wing tip to wing tip
BODY_WIDTH_M = 0.14  # the body's square section

COLORS: dict[str, Rgb] = {"ours": (230, 60, 40), "onboard": (40, 110, 230), "gps": (40, 180, 70)}
BODY_COLOR, WING_COLOR = (90, 90, 100), (230, 140, 40)
GHOST_COLOR, GHOST_OPACITY = COLORS["onboard"], 0.45  # the onboard attitude, in the onboard track's colour
HOME_COLOR = (250, 200, 0)
LINE_THICKNESS_PX = 2.0
GPS_POINT_SIZE_M = 0.15


def add_ground(server: viser.ViserServer) -> tuple[Any, Any]:
    """The z-up world's ground grid and the home marker (module docstring): their handles."""
    scene = server.scene
    scene.set_up_direction("+z")
    grid = scene.add_grid("/grid", plane="xy", cell_size=1.0, section_size=10.0, infinite_grid=True,
                          fade_distance=GRID_FADE_M)
    home = scene.add_icosphere("/home", radius=0.15, color=HOME_COLOR)
    scene.add_label("/home/label", "home", position=(0.0, 0.0, 0.3))
    return grid, home


def wing_quaternion(angle: float) -> FloatArray:
    """Rotation about body x by ``angle`` rad (scalar first)."""
    return np.array([math.cos(angle / 2.0), math.sin(angle / 2.0), 0.0, 0.0])


@dataclass
class VehicleModel:
    """The handles of one drawn vehicle (our estimate or the onboard ghost)."""

    server: viser.ViserServer
    root: viser.FrameHandle
    wing_left: viser.FrameHandle
    wing_right: viser.FrameHandle

    @classmethod
    def add(cls, server: viser.ViserServer, name: str, body_color: Rgb, wing_color: Rgb,
            opacity: float | None) -> VehicleModel:
        """A flapping-wing vehicle in body FRD (m), ``WINGSPAN_M`` across: body along x, tail aft, wings
        hinged at the body sides. Hidden until :meth:`place`."""
        scene = server.scene
        root = scene.add_frame(name, show_axes=False, visible=False)
        width = BODY_WIDTH_M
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
        return cls(server, root, wings[0], wings[1])

    def place(self, q_ned_frd: FloatArray, position_enu: FloatArray, wing_angle: float = 0.0) -> None:
        """Pose the model by attitude ``q_ned_frd`` (body FRD -> NED, scalar first) at ``position_enu`` (m), the
        wings ``wing_angle`` rad up (0: level), and show it; in one scene update."""
        with self.server.atomic():
            self.root.wxyz = attitude_to_enu(q_ned_frd)
            self.root.position = np.asarray(position_enu, dtype=np.float64)
            self.wing_left.wxyz = wing_quaternion(wing_angle)  # left wing (-y) up is -z: +angle
            self.wing_right.wxyz = wing_quaternion(-wing_angle)
            self.root.visible = True

    def hide(self) -> None:
        self.root.visible = False


def add_vehicle(server: viser.ViserServer, name: str = "/vehicle") -> VehicleModel:
    """Our estimate's model (opaque: grey body, orange wings)."""
    return VehicleModel.add(server, name, BODY_COLOR, WING_COLOR, opacity=None)


def add_ghost(server: viser.ViserServer, name: str = "/ghost") -> VehicleModel:
    """The onboard attitude's model: transparent, in the onboard track's colour."""
    return VehicleModel.add(server, name, GHOST_COLOR, GHOST_COLOR, opacity=GHOST_OPACITY)


def add_track(server: viser.ViserServer, name: str, kind: str, points: FloatArray,
              colors: Rgb | np.ndarray, thickness: float = LINE_THICKNESS_PX) -> Any:
    """Draw the trajectory ``points`` (N, 3) ENU m of ``kind`` ("gps": a point cloud; else a polyline of the
    segments between consecutive points that are both finite) as the node ``name`` (replacing one of that
    name) in one colour (an RGB tuple) or one per point (N, 3) uint8 (a segment shades from its first point's to
    its last's). Returns the node's handle."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    per_point = not isinstance(colors, tuple)
    if per_point:
        colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        if colors.shape[0] != points.shape[0]:
            raise ValueError(f"{points.shape[0]} points but {colors.shape[0]} colours")
    finite = np.isfinite(points).all(axis=1)
    if kind == "gps":
        kept = points[finite]
        return server.scene.add_point_cloud(name, kept.astype(np.float32), colors[finite] if per_point else colors,
                                            point_size=GPS_POINT_SIZE_M, precision="float32")
    if points.shape[0] < 2:  # one point (a track just begun): a segment of no length
        a = b = np.arange(points.shape[0])
    else:
        ends = np.flatnonzero(finite[:-1] & finite[1:])
        a, b = ends, ends + 1
    segments = np.stack([points[a], points[b]], axis=1)
    seg_colors = np.stack([colors[a], colors[b]], axis=1) if per_point else colors
    return server.scene.add_line_segments(name, segments.astype(np.float32), seg_colors, thickness=thickness,
                                          thickness_units="screen")


__all__ = ["BODY_COLOR", "COLORS", "GHOST_COLOR", "GHOST_OPACITY", "WINGSPAN_M", "WING_COLOR", "VehicleModel",
           "add_ghost", "add_ground", "add_track", "add_vehicle", "wing_quaternion"]
