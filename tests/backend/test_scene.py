"""The viser scene: frames, the controller drawing the store, and the /viser/ bridge through the app."""

from __future__ import annotations

import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from backend.link.decode import OnboardAttitude
from backend.scene import SceneController
from backend.scene.controller import CHUNK_POINTS
from backend.scene.frames import attitude_to_enu, ned_to_enu
from backend.store import StateStore
from estimators import quaternion
from estimators.pipeline import VehicleState

SYSID = 3


def state(t: float, q: np.ndarray, pos_ned: np.ndarray, wingbeat_freq: float = float("nan")) -> VehicleState:
    z = np.zeros(3)
    return VehicleState(t=t, aligned=True, q=q, euler=quaternion.to_euler(q), gyro_bias=z, pos_ned=pos_ned,
                        vel_ned=z, accel_bias=z, height_source="gps", origin_lla=np.array([22.5, 114.0, 50.0]),
                        wingbeat_freq=wingbeat_freq)


def yaw_q(deg: float) -> np.ndarray:
    return quaternion.from_euler(np.array([0.0]), np.array([0.0]), np.radians([deg]))[0]


def test_frames_ned_to_enu():
    np.testing.assert_allclose(ned_to_enu(np.array([1.0, 2.0, -3.0])), [2.0, 1.0, 3.0])
    # level, heading east (yaw 90 deg): body forward (FRD x) is ENU +x, body down is ENU -z
    q = attitude_to_enu(yaw_q(90.0))
    np.testing.assert_allclose(quaternion.rotate(q, np.array([1.0, 0.0, 0.0])), [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(quaternion.rotate(q, np.array([0.0, 0.0, 1.0])), [0.0, 0.0, -1.0], atol=1e-12)
    # heading north: forward is ENU +y
    q = attitude_to_enu(yaw_q(0.0))
    np.testing.assert_allclose(quaternion.rotate(q, np.array([1.0, 0.0, 0.0])), [0.0, 1.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError):
        attitude_to_enu(np.array([np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError):
        ned_to_enu(np.zeros(2))


def wait_for(predicate, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def test_controller_poses_vehicle_and_grows_trajectories():
    store = StateStore()
    with SceneController(store, rate_hz=50.0) as scene:
        assert scene.port > 0
        assert scene.grid is not None and scene.home is not None
        assert not scene.vehicle.root.visible  # nothing known yet
        q = yaw_q(90.0)
        store.set_state(SYSID, state(1.0, q, np.array([10.0, 5.0, -2.0]), wingbeat_freq=5.0))
        store.set_onboard_attitude(SYSID, OnboardAttitude(1.0, yaw_q(80.0), "ATTITUDE"))
        assert wait_for(lambda: scene.vehicle.root.visible and scene.ghost.root.visible)
        np.testing.assert_allclose(scene.vehicle.root.position, [5.0, 10.0, 2.0], atol=1e-6)
        np.testing.assert_allclose(scene.vehicle.root.wxyz, attitude_to_enu(q), atol=1e-6)
        np.testing.assert_allclose(scene.ghost.root.wxyz, attitude_to_enu(yaw_q(80.0)), atol=1e-6)
        # the wings beat at the estimated frequency: their angle changes between ticks
        angles = set()
        for _ in range(10):
            angles.add(round(float(scene.vehicle.wing_left.wxyz[1]), 4))
            time.sleep(0.03)
        assert len(angles) > 2
        # trajectories: chunks append, the open chunk is the tail of what the store holds
        n = CHUNK_POINTS + 100
        for i in range(n):
            store.append_trajectory(SYSID, "ours", i * 0.1, np.array([float(i), 0.0, -1.0]))
        for i in range(5):
            store.append_trajectory(SYSID, "gps", i * 0.2, np.array([float(i), 1.0, -1.0]))
        assert wait_for(lambda: scene.trajectory_nodes("ours") == 2 and scene.trajectory_nodes("gps") == 1)
        tail = scene.trajectory_points("ours")
        assert tail.shape == (n - CHUNK_POINTS + 1, 3)  # one point shared with the frozen chunk
        np.testing.assert_allclose(tail[-1], [0.0, n - 1.0, 1.0])
        store.append_trajectory(SYSID, "ours", 99.0, np.array([1000.0, 0.0, 0.0]))
        assert wait_for(lambda: scene.trajectory_points("ours").shape[0] == n - CHUNK_POINTS + 2)
        assert scene.trajectory_nodes("ours") == 2  # grown, not re-sent as a new path
        assert scene.trajectory_nodes("onboard") == 0
        store.clear()  # a new source: the scene forgets the old path
        store.set_state(SYSID, state(0.0, q, np.zeros(3)))
        assert wait_for(lambda: scene.trajectory_nodes("ours") == 0)


def test_bad_rate():
    with pytest.raises(ValueError):
        SceneController(StateStore(), rate_hz=0.0)


@pytest.fixture(scope="module")
def client():
    with TestClient(create_app(Settings())) as c:
        yield c


def test_bridge_serves_viser_page(client):
    r = client.get("/viser/")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert b"<html" in r.content.lower() or b"<!doctype" in r.content.lower()
    r = client.get("/viser", follow_redirects=False)
    assert r.status_code == 307 and r.headers["location"] == "/viser/"
    assert client.get("/viser/no-such-file.js").status_code == 404


def test_bridge_websocket_relays_viser(client):
    import viser
    with client.websocket_connect("/viser/", subprotocols=[f"viser-v{viser.__version__}"]) as ws:
        assert ws.accepted_subprotocol == f"viser-v{viser.__version__}"
        data = ws.receive_bytes()  # viser greets a new client with its scene (msgpack)
        assert len(data) > 0
