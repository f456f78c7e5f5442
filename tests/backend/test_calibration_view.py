"""The magnetometer calibration in the live scene (backend/scene/calibration_view.py): a session's samples drawn as
a bounded point cloud about the vehicle, the filled coverage bins, the fitted ellipsoid through the samples, all
removed when the session ends; through the controller, the session of the drawn vehicle is found and dropped."""

from __future__ import annotations

import numpy as np
import pytest
import viser

from backend.calibration.mag_session import MagSession, MagSessionSettings
from backend.calibration.service import CalibrationRefused
from backend.scene import SceneController
from backend.scene.calibration_view import (
    MAX_POINTS,
    RADIUS_M,
    ROOT,
    CalibrationView,
    bin_grid,
    bin_patches,
    ellipsoid_lines,
)
from backend.store import StateStore
from estimators.calibration import sphere_bins
from tests.backend.test_scene import SYSID, state, yaw_q

OFFSET_MGAUSS = np.array([120.0, -60.0, 40.0])
SOFT = np.array([[1.1, 0.05, 0.0], [0.05, 0.9, 0.02], [0.0, 0.02, 1.0]])  # raw = SOFT^-1 (strength u) + offset
STRENGTH_MGAUSS = 500.0


def raw_field(n: int, seed: int = 0, upper_only: bool = False) -> np.ndarray:
    """``n`` raw fields (mG) of an iron-distorted sensor turned through random directions (z >= 0 only:
    half the sphere)."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if upper_only:
        u[:, 2] = np.abs(u[:, 2])
    return OFFSET_MGAUSS + STRENGTH_MGAUSS * u @ np.linalg.inv(SOFT).T + rng.normal(0.0, 1.0, (n, 3))


def session_with(fields: np.ndarray, **settings) -> MagSession:
    session = MagSession(settings=MagSessionSettings(**settings))
    for i, f in enumerate(fields):
        session.add(0.01 * i, f / 1000.0)
    return session


def nodes(server: viser.ViserServer) -> set[str]:
    return {name for name in server.scene._handle_from_node_name if name.startswith(ROOT)}


@pytest.fixture
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def test_geometry():
    filled = np.zeros((8, 10), dtype=bool)
    filled[0, 0] = filled[7, 9] = True
    vertices, faces = bin_patches(filled)
    np.testing.assert_allclose(np.linalg.norm(vertices, axis=1), 1.0)  # on the unit sphere
    assert faces.max() == vertices.shape[0] - 1 and faces.shape[0] == 2 * 2 * 4 * 4
    np.testing.assert_array_equal(sphere_bins(vertices[faces].mean(axis=1)) > 0, filled)  # inside their bins
    np.testing.assert_allclose(np.linalg.norm(bin_grid(), axis=2), 1.0)
    lines = ellipsoid_lines(OFFSET_MGAUSS, SOFT, STRENGTH_MGAUSS).reshape(-1, 3)
    np.testing.assert_allclose(np.linalg.norm((lines - OFFSET_MGAUSS) @ SOFT.T, axis=1), STRENGTH_MGAUSS)


def test_the_cloud_is_bounded_the_bins_follow_and_everything_goes_with_the_session(server):
    view = CalibrationView(server)
    # half the sphere turned: coverage under the target, no fit; more samples kept than the cloud draws
    half = session_with(raw_field(12_000, upper_only=True), separation_mgauss=0.0, max_samples=8000,
                        point_cloud=10_000, target_coverage=0.9)
    snap = half.snapshot()
    assert snap["state"] == "collecting" and len(snap["points_mgauss"]) > MAX_POINTS
    view.update(SYSID, snap, np.array([1.0, 2.0, 0.5]))
    drawn = view.state()
    assert drawn["sysid"] == SYSID and drawn["points"] <= MAX_POINTS and not drawn["ellipsoid"]
    filled = np.asarray(snap["bins"]) >= snap["bin_min_samples"]
    assert 0 < drawn["bins_filled"] == filled.sum() < 80 * 0.9  # the hemisphere about its mean: not all
    cloud = server.scene._handle_from_node_name[f"{ROOT}/points"]
    assert cloud.points.shape == (drawn["points"], 3)
    np.testing.assert_allclose(server.scene._handle_from_node_name[ROOT].position, [1.0, 2.0, 0.5])
    radii = np.linalg.norm(cloud.points, axis=1)
    assert np.median(radii) == pytest.approx(RADIUS_M, rel=0.01)  # the field's strength drawn at RADIUS_M
    assert nodes(server) >= {ROOT, f"{ROOT}/points", f"{ROOT}/bins", f"{ROOT}/grid", f"{ROOT}/label"}
    before = cloud
    view.update(SYSID, snap, np.array([1.0, 2.0, 0.5]))  # nothing changed: nothing redrawn
    assert server.scene._handle_from_node_name[f"{ROOT}/points"] is before

    whole = session_with(raw_field(3000, seed=1), separation_mgauss=0.0, target_coverage=0.7)
    snap = whole.snapshot()
    assert snap["state"] == "fitted", snap["fit"]
    view.update(SYSID, snap, np.zeros(3))
    assert view.state()["ellipsoid"] and view.state()["bins_filled"] == 80 * snap["coverage"]
    ellipsoid = server.scene._handle_from_node_name[f"{ROOT}/ellipsoid"].points.reshape(-1, 3)
    assert np.median(np.linalg.norm(ellipsoid, axis=1)) == pytest.approx(RADIUS_M, rel=0.05)  # through the cloud
    colors = server.scene._handle_from_node_name[f"{ROOT}/points"].colors
    assert colors.shape == (view.state()["points"], 3)  # shaded by residual after the fit

    view.update(SYSID, None, np.zeros(3))  # the session ended
    assert nodes(server) == set() and view.state()["sysid"] is None and view.state()["points"] == 0


class Calibrations:
    """The one method of StationCalibrations the controller calls, with a session to hand."""

    def __init__(self) -> None:
        self.sessions: dict[int, MagSession] = {}

    def session(self, sensor: str, sysid: int | None = None) -> tuple[int, MagSession]:
        if sensor != "mag" or sysid not in self.sessions:
            raise CalibrationRefused(f"no magnetometer calibration of vehicle {sysid}")
        return sysid, self.sessions[sysid]


def test_the_controller_draws_the_session_of_its_vehicle_until_it_ends():
    store = StateStore()
    calibrations = Calibrations()
    scene = SceneController(store, calibrations=lambda: calibrations)  # not started: ticked here
    try:
        store.set_state(SYSID, state(1.0, yaw_q(0.0), np.array([4.0, 3.0, -1.0])))
        calibrations.sessions[SYSID + 1] = session_with(raw_field(500), separation_mgauss=0.0)  # another vehicle's
        scene.tick()
        assert scene.vehicle.root.visible
        assert scene.calibration.state()["sysid"] is None and not nodes(scene.server)
        session = calibrations.sessions[SYSID] = MagSession(settings=MagSessionSettings(separation_mgauss=0.0))
        fields = raw_field(2000, seed=2)
        for i, f in enumerate(fields[:50]):
            session.add(0.01 * i, f / 1000.0)
        scene.tick()
        assert scene.calibration.state()["points"] == 50 and scene.calibration.state()["sysid"] == SYSID
        grown = scene.calibration.state()["bins_filled"]
        for i, f in enumerate(fields[50:], 50):
            session.add(0.01 * i, f / 1000.0)
        scene.tick()
        assert scene.calibration.state()["ellipsoid"] and scene.calibration.state()["bins_filled"] > grown
        np.testing.assert_allclose(scene.server.scene._handle_from_node_name[ROOT].position, [3.0, 4.0, 1.0])
        del calibrations.sessions[SYSID]
        scene.tick()
        assert not nodes(scene.server) and scene.calibration.state()["sysid"] is None
    finally:
        scene.stop()
