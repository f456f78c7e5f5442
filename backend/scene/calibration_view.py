"""A station-side magnetometer calibration drawn in the live scene while it runs (issue 12 section 1):
the collected field as a point cloud, the coverage bins filled so far, and once fitted the fitted ellipsoid.

Everything hangs under ``/calibration``, a frame that sits on the vehicle (the controller moves it there each
tick), so the vehicle model is seen inside the sphere of its own field, as QGroundControl and Mission Planner
draw it. The field is drawn in the vehicle's BODY axes, as if the vehicle were level and facing north (body
FRD taken as NED, then :func:`backend.scene.frames.ned_to_enu`): the samples are raw sensor readings (mG, body),
not directions in the world. Scale: the samples about their mean, divided by their median distance from it
(the field's strength as the sensor sees it), times ``RADIUS_M``.

- ``/calibration/points``: the kept samples (at most ``MAX_POINTS``, evenly thinned); before a fit in one
  colour, after it shaded by each sample's radial residual of the fit (``|M (x - c)| - r``) from
  ``POINT_COLOR`` at 0 to ``OUTLIER_COLOR`` at ``OUTLIER_FITNESS`` fitnesses and beyond (the pulses the
  fit left out stand out).
- ``/calibration/grid``: the borders of the coverage's 80 equal-area bins on the sphere of radius ``RADIUS_M``
  (:func:`estimators.calibration.sphere_bin_edges`: 8 bands of z, 10 sectors of longitude, about the samples'
  mean, as the session counts them).
- ``/calibration/bins``: the bins filled so far (at least ``bin_min_samples`` samples), translucent patches.
- ``/calibration/ellipsoid``: the fit, ``x = c + M^-1 r u`` for unit ``u`` (``r`` the median calibrated
  norm), as latitude and longitude lines; green when accepted, red when refused.
- ``/calibration/label``: coverage, bins filled, the fit's fitness against its limit and the verdict.

Bounded: the cloud holds at most ``MAX_POINTS``; nodes are redrawn only when the session changed (a sample
kept, a fit, a new state), at the scene's rate, never per sample. All nodes are removed when the session
ends. Touched only by the scene thread (:class:`backend.scene.controller.SceneController`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import viser

from backend.scene.frames import ned_to_enu
from estimators.calibration import sphere_bin_edges

FloatArray = np.ndarray
Rgb = tuple[int, int, int]

ROOT = "/calibration"
RADIUS_M = 3.0  # the drawn sphere of the field's strength: around the 2.2 m vehicle model
MAX_POINTS = 3000  # most samples drawn
POINT_SIZE_M = 0.06
POINT_COLOR: Rgb = (130, 60, 200)  # not the onboard ghost's blue
OUTLIER_COLOR: Rgb = (220, 30, 30)
OUTLIER_FITNESS = 3.0  # residual (in fitnesses) drawn fully in OUTLIER_COLOR
BIN_COLOR: Rgb = (20, 180, 190)  # teal: not the GPS track's green nor the ghost's blue
BIN_OPACITY = 0.5
GRID_COLOR: Rgb = (160, 160, 170)
ACCEPTED_COLOR: Rgb = (20, 150, 60)
REFUSED_COLOR: Rgb = (210, 40, 40)
PATCH_STEPS = 4  # each bin patch is PATCH_STEPS x PATCH_STEPS quads (it follows the sphere's curve)
ELLIPSOID_RINGS, ELLIPSOID_MERIDIANS, LINE_STEPS = 9, 12, 48
NOTHING_DRAWN: Mapping[str, Any] = {"sysid": None, "points": 0, "bins_filled": 0, "ellipsoid": False}


def _unit(z: FloatArray, lon: FloatArray) -> FloatArray:
    """Unit vectors (..., 3) of height ``z`` and longitude ``lon`` rad (body axes, z = cos of the polar angle)."""
    rho = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
    return np.stack([rho * np.cos(lon), rho * np.sin(lon), z], axis=-1)


def bin_patches(filled: FloatArray) -> tuple[FloatArray, np.ndarray]:
    """Vertices (V, 3) on the unit sphere (body axes) and triangles (F, 3) covering the bins where ``filled``
    ((8, 10) bool, [band][sector]) is true."""
    z_edges, lon_edges = sphere_bin_edges()
    steps = np.linspace(0.0, 1.0, PATCH_STEPS + 1)
    n = PATCH_STEPS + 1
    quad = np.arange(PATCH_STEPS * n).reshape(PATCH_STEPS, n)[:, :PATCH_STEPS].ravel()  # lower-left corners
    faces_one = np.concatenate([np.stack([quad, quad + 1, quad + n], axis=1),
                                np.stack([quad + 1, quad + n + 1, quad + n], axis=1)])
    vertices, faces = [], []
    for i, (band, sector) in enumerate(np.argwhere(filled)):
        z = z_edges[band] + steps * (z_edges[band + 1] - z_edges[band])
        lon = lon_edges[sector] + steps * (lon_edges[sector + 1] - lon_edges[sector])
        zz, ll = np.meshgrid(z, lon, indexing="ij")
        vertices.append(_unit(zz, ll).reshape(-1, 3))
        faces.append(faces_one + i * n * n)
    if not vertices:
        return np.empty((0, 3)), np.empty((0, 3), dtype=np.int64)
    return np.concatenate(vertices), np.concatenate(faces)


def bin_grid() -> FloatArray:
    """Segments (S, 2, 3) on the unit sphere (body axes): the bins' band circles and sector meridians."""
    z_edges, lon_edges = sphere_bin_edges()
    lon = np.linspace(-np.pi, np.pi, LINE_STEPS + 1)
    z = np.linspace(-1.0, 1.0, LINE_STEPS + 1)
    lines = [_unit(np.full_like(lon, zc), lon) for zc in z_edges[1:-1]]
    lines += [_unit(z, np.full_like(z, lc)) for lc in lon_edges[:-1]]
    return np.concatenate([np.stack([line[:-1], line[1:]], axis=1) for line in lines])


def ellipsoid_lines(offset: FloatArray, matrix: FloatArray, radius: float) -> FloatArray:
    """Segments (S, 2, 3) of the ellipsoid ``{x : |matrix (x - offset)| = radius}`` (the fit's units)."""
    inverse = np.linalg.inv(matrix)
    lon = np.linspace(-np.pi, np.pi, LINE_STEPS + 1)
    z = np.linspace(-1.0, 1.0, LINE_STEPS + 1)
    rings = [_unit(np.full_like(lon, zc), lon) for zc in np.linspace(-1.0, 1.0, ELLIPSOID_RINGS + 2)[1:-1]]
    meridians = [_unit(z, np.full_like(z, lc)) for lc in np.linspace(-np.pi, np.pi, ELLIPSOID_MERIDIANS + 1)[:-1]]
    segments = [np.stack([u[:-1], u[1:]], axis=1) for u in rings + meridians]
    return offset + radius * np.concatenate(segments) @ inverse.T


class CalibrationView:
    """The ``/calibration`` nodes of one viser server (module docstring)."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self._root: Any = None
        self._nodes: dict[str, Any] = {}
        self._key: tuple[Any, ...] | None = None
        self._drawn: dict[str, Any] = dict(NOTHING_DRAWN)  # replaced whole: read by request threads

    def state(self) -> dict[str, Any]:
        """What is drawn now: the vehicle (None: nothing), samples in the cloud, bins filled, the ellipsoid,
        the sphere's radius (m)."""
        return {**self._drawn, "radius_m": RADIUS_M}

    def update(self, sysid: int | None, snapshot: Mapping[str, Any] | None, position_enu: FloatArray) -> None:
        """Draw vehicle ``sysid``'s session ``snapshot`` (:meth:`backend.calibration.mag_session.MagSession.
        snapshot`; None: no session, everything drawn is removed) about ``position_enu`` (m, the vehicle)."""
        if snapshot is None or sysid is None:
            self.clear()
            return
        if self._root is None:
            self._root = self.server.scene.add_frame(ROOT, show_axes=False)
            self._nodes["grid"] = self.server.scene.add_line_segments(
                f"{ROOT}/grid", self._world(bin_grid()), GRID_COLOR, thickness=1.0, thickness_units="screen")
        position = np.asarray(position_enu, dtype=np.float64)
        if not np.array_equal(self._root.position, position):
            self._root.position = position
        fit = snapshot["fit"]
        key = (sysid, snapshot["samples_kept"], snapshot["state"], None if fit is None else fit["fitness_mgauss"])
        if key != self._key:
            self._key = key
            with self.server.atomic():
                self._drawn = {**self._draw(snapshot), "sysid": sysid}

    def clear(self) -> None:
        """Remove every calibration node (the session ended)."""
        for handle in self._nodes.values():
            handle.remove()
        if self._root is not None:
            self._root.remove()
        self._root, self._nodes, self._key = None, {}, None
        self._drawn = dict(NOTHING_DRAWN)

    def _world(self, body_unit: FloatArray) -> FloatArray:
        """Points (..., 3) on the unit sphere (body axes) -> the scene (ENU m about the vehicle), float32."""
        return (RADIUS_M * ned_to_enu(body_unit)).astype(np.float32)

    def _put(self, name: str, handle: Any | None) -> None:
        """Replace node ``name`` by ``handle`` (None: remove it)."""
        old = self._nodes.pop(name, None)
        if handle is None and old is not None:
            old.remove()
        if handle is not None:
            self._nodes[name] = handle  # a node added under the same path replaces the old one

    def _draw(self, snapshot: Mapping[str, Any]) -> dict[str, Any]:
        """(Re)draw the nodes of ``snapshot``; what is drawn (points, bins_filled, ellipsoid)."""
        scene = self.server.scene
        points = np.asarray(snapshot["points_mgauss"], dtype=np.float64).reshape(-1, 3)
        points = points[::max(1, -(-points.shape[0] // MAX_POINTS))]
        fit = snapshot["fit"]
        if points.shape[0] == 0:
            for name in ("points", "bins", "ellipsoid", "label"):
                self._put(name, None)
            return {"points": 0, "bins_filled": 0, "ellipsoid": False}
        mean = points.mean(axis=0)
        scale = float(np.median(np.linalg.norm(points - mean, axis=1))) or 1.0  # mG drawn at RADIUS_M
        colors: Rgb | np.ndarray = POINT_COLOR
        ellipsoid = None
        if fit is not None:
            offset, matrix = np.asarray(fit["offset_mgauss"]), np.asarray(fit["matrix"])
            norms = np.linalg.norm((points - offset) @ matrix.T, axis=1)
            radius = float(np.median(norms))
            if np.isfinite(radius) and radius > 0.0 and np.isfinite(np.linalg.cond(matrix)):
                share = np.clip(np.abs(norms - radius) / (OUTLIER_FITNESS * max(fit["fitness_mgauss"], 1e-6)),
                                0.0, 1.0)[:, None]
                colors = ((1.0 - share) * np.array(POINT_COLOR) + share * np.array(OUTLIER_COLOR)).astype(np.uint8)
                color = ACCEPTED_COLOR if fit["accepted"] else REFUSED_COLOR
                ellipsoid = scene.add_line_segments(
                    f"{ROOT}/ellipsoid", self._world((ellipsoid_lines(offset, matrix, radius) - mean) / scale),
                    color, thickness=2.0, thickness_units="screen")
        self._put("points", scene.add_point_cloud(f"{ROOT}/points", self._world((points - mean) / scale), colors,
                                                  point_size=POINT_SIZE_M, precision="float32"))
        self._put("ellipsoid", ellipsoid)
        filled = np.asarray(snapshot["bins"]) >= snapshot["bin_min_samples"]
        vertices, faces = bin_patches(filled)
        self._put("bins", None if faces.shape[0] == 0 else scene.add_mesh_simple(
            f"{ROOT}/bins", self._world(vertices), faces, color=BIN_COLOR, opacity=BIN_OPACITY, side="double",
            cast_shadow=False, receive_shadow=False))
        self._put("label", scene.add_label(f"{ROOT}/label", self._label(snapshot, int(filled.sum()), filled.size),
                                           position=(0.0, 0.0, RADIUS_M * 1.15), anchor="bottom-center"))
        return {"points": int(points.shape[0]), "bins_filled": int(filled.sum()), "ellipsoid": ellipsoid is not None}

    @staticmethod
    def _label(snapshot: Mapping[str, Any], filled: int, total: int) -> str:
        text = f"compass: {100.0 * snapshot['coverage']:.0f} % covered ({filled}/{total} bins)"
        fit = snapshot["fit"]
        if fit is not None:
            verdict = "accepted" if fit["accepted"] else f"refused: {fit['reason']}"
            text += f"\nfit {fit['fitness_mgauss']:.1f} mG (limit {fit['max_fitness_mgauss']:.0f}): {verdict}"
        return text


__all__ = ["MAX_POINTS", "RADIUS_M", "CalibrationView", "bin_grid", "bin_patches", "ellipsoid_lines"]
