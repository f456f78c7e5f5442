"""The server: REST, problems and the WebSocket over a fake source with known truth, then end to end
over real MAVLink UDP with the simulated vehicle. (The attacks on it: test_web_security.py.)"""

from __future__ import annotations

import math
import socket
import threading
import time
from datetime import UTC, datetime

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from backend.geomag import declination_rad
from backend.ingest import Ingest
from backend.link.decode import Heartbeat, OnboardAttitude, OnboardPosition, StatusText
from backend.store import HISTORY_COLUMNS, StateStore
from estimators import quaternion
from estimators.samples import BaroSample, GpsSample, ImuSample, MagSample

SYSID = 7
ONBOARD_YAW_DEG = 10.0  # the fake vehicle's own attitude is yawed by this against the truth (level, north)
DURATION = 4.0  # s of fake flight
LAT, LON, ALT = 22.5, 114.0, 50.0
DECLINATION = declination_rad(LAT, LON, ALT, datetime.now(UTC))  # rad: the WMM's at the fix, as the server applies
FIELD_NED = np.array([0.2 * math.cos(DECLINATION), 0.2 * math.sin(DECLINATION), 0.4])  # gauss; level, heading north
G = 9.80665
TOKEN = "s3cret-token"  # the servers' API token (changes need it)
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def fake_records() -> list:
    """A level vehicle at rest heading north: IMU 100 Hz, mag 50 Hz, GPS 5 Hz, baro 20 Hz, onboard 25/10 Hz."""
    q_onboard = quaternion.from_euler(np.array([0.0]), np.array([0.0]), np.radians([ONBOARD_YAW_DEG]))[0]
    recs: list = [Heartbeat(0.0, SYSID, 1, 16, 3, 128 | 1, 10, True), StatusText(0.0, 6, "hello")]
    for i in range(int(DURATION * 100)):
        t = i * 0.01
        recs.append(ImuSample(t, np.zeros(3), np.array([0.0, 0.0, -G])))
        if i % 2 == 0:
            recs.append(MagSample(t + 0.001, FIELD_NED.copy()))
        if i % 20 == 0:
            recs.append(GpsSample(t + 0.002, LAT, LON, ALT, np.zeros(3), 1.0, 1.5, 0.1))
        if i % 5 == 0:
            recs.append(BaroSample(t + 0.003, 101325.0 * (1 - 2.25577e-5 * ALT) ** 5.25588))
        if i % 4 == 0:
            recs.append(OnboardAttitude(t + 0.004, q_onboard, "ATTITUDE"))
        if i % 10 == 0:
            recs.append(OnboardPosition(t + 0.005, LAT, LON, ALT, np.zeros(3), "GLOBAL_POSITION_INT"))
    recs.append(ImuSample(DURATION, np.array([np.nan, 0.0, 0.0]), np.array([0.0, 0.0, -G])))  # rejected
    return recs


class FakeSource:
    """Feeds ``fake_records`` from its own thread on start, like a link would."""

    def __init__(self, url: str, on_record) -> None:
        self.url, self.on_record = url, on_record
        self.done = threading.Event()
        self.stopped = False
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        for rec in fake_records():
            self.on_record(rec)
        self.done.set()

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._thread.join(10.0)
        self.stopped = True

    @property
    def health(self) -> dict:
        return {"state": "up" if not self.stopped else "stopped", "url": self.url}


@pytest.fixture(scope="module")
def client():
    settings = Settings(link="udpin:127.0.0.1:0", ws_rate_hz=50.0, health_interval_s=0.05, token=TOKEN)
    with TestClient(create_app(settings, source_factory=FakeSource), headers=AUTH) as c:
        assert c.app.state.sources.source.done.wait(20.0)
        yield c


def test_state_has_ours_and_onboard_side_by_side_with_the_crosscheck(client):
    body = client.get("/api/state").json()
    vehicle = body["vehicle"]
    assert vehicle["sysid"] == SYSID
    ours = vehicle["ours"]
    assert ours["aligned"] and ours["t"] == pytest.approx(DURATION - 0.01)
    np.testing.assert_allclose(ours["euler"], [0.0, 0.0, 0.0], atol=math.radians(1.0))
    assert vehicle["crosscheck_deg"] == pytest.approx(ONBOARD_YAW_DEG, abs=1.0)
    assert vehicle["onboard"]["attitude"]["euler"][2] == pytest.approx(math.radians(ONBOARD_YAW_DEG))
    assert vehicle["height_source"] in ("baro", "gps")
    assert np.abs(ours["pos_ned"]).max() < 2.0  # at rest at the first fix
    assert vehicle["heartbeat"]["armed"] is True and vehicle["heartbeat"]["mav_type"] == 16
    assert vehicle["status"][0]["text"] == "hello"
    assert set(vehicle["innovations"]) == {"gps_n", "gps_e", "gps_vd", "baro"}  # (GPS height: not while baro)
    assert all(0.0 <= r <= 1.0 for r in vehicle["innovations"].values())  # a vehicle at rest: all accepted
    assert vehicle["measured"]["gps_alt"] == pytest.approx(ALT)
    assert vehicle["measured"]["baro_alt"] == pytest.approx(ALT, abs=0.01)
    ingest = client.app.state.sources.health()["ingest"]
    assert ingest["rejected"] == 1 and ingest["errors"] == 0
    assert body["link"]["source"]["state"] == "up" and body["link"]["target"] == "udpin:127.0.0.1:0"


def test_vehicles_and_health(client):
    assert client.get("/api/vehicles").json() == [
        {"sysid": SYSID, "mav_type": 16, "custom_mode": 10, "armed": True, "t": pytest.approx(DURATION - 0.01)}]
    health = client.get("/api/health").json()
    assert health["status"] == "ok" and health["vehicles"] == [SYSID]


def test_history_is_decimated_to_50_hz_and_cut_to_the_span(client):
    body = client.get("/api/history", params={"seconds": 1.0}).json()
    cols = body["columns"]
    assert list(cols) == list(HISTORY_COLUMNS)
    t = np.array(cols["t"])
    np.testing.assert_allclose(np.diff(t), 0.02, atol=1e-9)  # every other 100 Hz IMU sample
    assert t[-1] - t[0] <= 1.0 and len(t) == 51
    assert np.allclose(cols["onboard_yaw"], math.radians(ONBOARD_YAW_DEG))
    assert cols["gps_alt"][-1] == ALT and cols["baro_alt"][-1] == pytest.approx(ALT, abs=0.1)
    full = client.get("/api/history", params={"seconds": 1e6}).json()["columns"]["t"]
    assert len(full) == 150  # aligned after 1 s: 3 s at 50 Hz


def test_trajectory_cursor_returns_only_new_points(client):
    first = client.get("/api/trajectory", params={"cursor": 0}).json()
    points = first["points"]
    assert len(points["gps"]["t"]) == 20  # every fix (the first sets the origin)
    np.testing.assert_allclose(points["gps"]["ned"], 0.0, atol=1e-6)
    assert len(points["ours"]["t"]) == pytest.approx(30, abs=1)  # 10 Hz over the 3 aligned s
    assert len(points["onboard"]["t"]) == 40
    assert first["next_cursor"] == first["total"] == sum(len(p["t"]) for p in points.values())
    again = client.get("/api/trajectory", params={"cursor": first["next_cursor"]}).json()
    assert again["next_cursor"] == first["next_cursor"] and all(not p["t"] for p in again["points"].values())
    part = client.get("/api/trajectory", params={"cursor": 5, "limit": 3}).json()
    assert part["next_cursor"] == 8 and sum(len(p["t"]) for p in part["points"].values()) == 3


@pytest.mark.parametrize("url", ["/api/nothing", "/nothing/at/all"])
def test_unknown_route_is_a_404_problem(client, url):
    r = client.get(url)
    assert r.status_code == 404 and r.headers["content-type"] == "application/problem+json"
    assert r.json() == {"status": 404, "title": "Not Found", "detail": f"no resource at {url}"}


@pytest.mark.parametrize("params", [{"seconds": "abc"}, {"seconds": -1}])
def test_malformed_query_is_a_422_problem(client, params):
    r = client.get("/api/history", params=params)
    assert r.status_code == 422
    body = r.json()
    assert set(body) == {"status", "title", "detail"} and "seconds" in body["detail"]
    assert "Traceback" not in r.text


def test_bad_link_url_is_a_422_problem_and_keeps_the_source(client):
    source = client.app.state.sources.source
    r = client.post("/api/links", json={"url": "udpin:999.1.1.1:14550"})
    assert r.status_code == 422
    assert r.json()["status"] == 422 and "not a valid IPv4 address" in r.json()["detail"]
    assert client.post("/api/links", json={}).status_code == 422
    assert client.app.state.sources.source is source


def test_websocket_frames_reach_two_clients(client):
    frames: dict[int, list] = {0: [], 1: []}
    with client.websocket_connect("/ws/telemetry") as a, client.websocket_connect("/ws/telemetry") as b:
        for _ in range(5):
            frames[0].append(a.receive_json())
            frames[1].append(b.receive_json())
    for got in frames.values():
        assert [f["type"] for f in got] == ["telemetry"] * 5
        assert all(x["seq"] < y["seq"] for x, y in zip(got[:-1], got[1:], strict=True))
        assert got[0]["vehicle"]["crosscheck_deg"] == pytest.approx(ONBOARD_YAW_DEG, abs=1.0)
        assert [v["sysid"] for v in got[0]["vehicles"]] == [SYSID] and got[0]["link"]["kind"] == "link"
        assert got[0]["trajectory"]["next_cursor"] > 0 and not got[-1]["trajectory"]["points"]["gps"]["t"]


def test_delete_then_reconnect_replaces_the_source(client):
    old = client.app.state.sources.source
    assert client.delete("/api/links").json() == {"disconnected": True} and old.stopped
    assert client.get("/api/state").json()["link"] is None
    r = client.post("/api/links", json={"url": "udpin:127.0.0.1:0"})
    assert r.status_code == 201 and r.json()["link"]["kind"] == "link"
    new = client.app.state.sources.source
    assert new is not old and new.done.wait(20.0)
    assert client.get("/api/state").json()["vehicle"]["sysid"] == SYSID


class BrokenStore(StateStore):
    def set_state(self, *args, **kwargs) -> None:
        raise RuntimeError("disk full")


def test_ingest_never_raises_into_the_source_thread():
    ingest = Ingest(BrokenStore(10.0, 50.0))
    ingest.on_record(ImuSample(0.0, np.zeros(3), np.zeros(3)))  # the store raises: counted, not raised
    ingest.on_record(ImuSample(0.0, np.zeros(3), np.array([0.0, 0.0, np.inf])))
    assert ingest.counters["errors"] == 1 and ingest.counters["rejected"] == 1 and ingest.records == 2


# --------------------------------------------------------------------------- end to end over UDP
def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_end_to_end_with_the_simulated_vehicle_over_udp():
    from backend.sim.simulate import simulate
    from backend.sim.vehicle import SimVehicle, VehicleSettings

    flight = simulate("circuit", seed=1, duration=90.0)
    port = free_udp_port()
    settings = Settings(link=f"udpin:127.0.0.1:{port}", ws_rate_hz=25.0, health_interval_s=0.1)
    with TestClient(create_app(settings)) as c, \
            SimVehicle(flight, f"udpout:127.0.0.1:{port}", VehicleSettings(speed=8.0)) as vehicle:
        vehicle.start()
        deadline = time.monotonic() + 15.0
        body = c.get("/api/state").json()
        while time.monotonic() < deadline:
            body = c.get("/api/state").json()
            v = body["vehicle"]
            if (body["link"] and body["link"]["source"]["state"] == "up" and v and v["ours"]
                    and v["ours"]["aligned"] and v["crosscheck_deg"] is not None and v["ours"]["t"] > 12.0):
                break
            time.sleep(0.1)
        v = body["vehicle"]
        assert body["link"]["source"]["state"] == "up", body["link"]
        assert v["sysid"] == 1 and v["heartbeat"]["mav_type"] == 16
        # ours (fresh from alignment, on a possibly busy machine) against the vehicle's own estimate
        # (a lossy link once put ours upside down: test_pipeline's lossy-link test holds that)
        assert v["crosscheck_deg"] is not None and 0.0 <= v["crosscheck_deg"] < 60.0, \
            (v["crosscheck_deg"], body["link"]["source"]["loss_fraction"], v["warnings"])
        t0 = v["ours"]["t"]
        time.sleep(0.5)
        later = c.get("/api/state").json()["vehicle"]["ours"]
        assert later["t"] > t0 and later["q"] != v["ours"]["q"]
        with c.websocket_connect("/ws/telemetry") as a, c.websocket_connect("/ws/telemetry") as b:
            start = time.monotonic()
            got_a = [a.receive_json() for _ in range(25)]
            got_b = [b.receive_json() for _ in range(25)]
            elapsed = time.monotonic() - start
        rate = 24 / (elapsed or 1e-9)
        print(f"ws: 25 frames x 2 clients in {elapsed:.2f} s (~{rate:.0f} frames/s per client)")
        assert got_a[-1]["vehicle"]["ours"]["t"] > got_a[0]["vehicle"]["ours"]["t"]
        assert got_b[-1]["seq"] > got_b[0]["seq"]
        assert sum(len(p["t"]) for p in got_a[0]["trajectory"]["points"].values()) > 0
        assert elapsed > 0.6  # 25 frames at 25 Hz: decimated, not one per sample


def test_replay_of_a_recorded_flight_feeds_the_same_path(shared_data):
    """--log: the replay (fast) drives the same ingest, store and API as a live link."""
    log = shared_data / "logs" / "px4-quad-realflight-cubeorange-hop.ulg"
    settings = Settings(log=log)
    with TestClient(create_app(settings)) as c:
        deadline = time.monotonic() + 15.0
        state = None
        while time.monotonic() < deadline:
            state = c.get("/api/state").json()
            ours = (state.get("vehicle") or {}).get("ours")
            if ours and ours.get("aligned"):
                break
            time.sleep(0.2)
        assert state["link"]["kind"] == "log"
        ours = state["vehicle"]["ours"]
        assert ours["aligned"] and len(ours["q"]) == 4
        assert state["vehicle"]["onboard"]["attitude"] is not None


def test_a_token_is_generated_unless_configured(monkeypatch):
    """Changes need a token even on loopback: each server without WINGBEAT_TOKEN makes its own, unguessable."""
    monkeypatch.delenv("WINGBEAT_TOKEN", raising=False)
    first, second = Settings().token, Settings(host="0.0.0.0").token
    assert first != second and len(first) >= 40 and len(second) >= 40
    monkeypatch.setenv("WINGBEAT_TOKEN", "from-the-environment")
    assert Settings().token == "from-the-environment"
    with pytest.raises(ValueError, match="at least 8 characters"):
        Settings(token="short")


@pytest.mark.parametrize("host, private", [("127.0.0.1", False), ("localhost", False), ("::1", False),
                                           ("0.0.0.0", True), ("192.168.1.10", True), ("::", True)])
def test_viewing_is_open_on_loopback_only_unless_configured(host, private):
    assert Settings(host=host).view_needs_token is private
    assert Settings(host=host, private_view=not private).view_needs_token is not private
