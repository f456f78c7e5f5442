"""Issue 3: several vehicles on one live link are kept apart by system id and the dashboard picks one.

End to end over real UDP on 127.0.0.1: two simulated vehicles (sysids 1 and 2, different flights at
different places) and a third, GCS-like system all send to the server's one udpin port."""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from backend.ingest import Source
from backend.link.decode import Record
from backend.link.live import LiveLink, LiveLinkSettings
from backend.link.spec import mavlink, open_link
from backend.sim import ORIGIN_LLA, simulate
from backend.sim.vehicle import MODE_NUMBERS, SimVehicle, VehicleSettings
from tests.waiting import wait_until

SPEED = 2.0
RATES = {"HIGHRES_IMU": 50.0, "SCALED_PRESSURE": 10.0, "GPS_RAW_INT": 5.0, "ATTITUDE": 10.0,
         "GLOBAL_POSITION_INT": 5.0, "SIMSTATE": 5.0}  # asked of each vehicle: light on a shared machine
ORIGIN_2 = (ORIGIN_LLA[0] + 0.05, ORIGIN_LLA[1] - 0.05, 40.0)  # vehicle 2 flies ~7 km away from vehicle 1
GCS_SYSID = 250

def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def light_link(url: str, on_record: Callable[[Record], None]) -> Source:
    """The server's source: a LiveLink like the default one for vehicles 1 and 2 (each sends from its own
    address: both must be allowed), asking for lower rates."""
    return LiveLink(url, on_record, LiveLinkSettings(rates=RATES, allowed_sysids=frozenset({1, 2})))


@contextmanager
def gcs_heartbeats(port: int) -> Iterator[None]:
    """A GCS-like third system: HEARTBEATs with MAV_AUTOPILOT_INVALID (and a text) every 0.1 s."""
    conn = open_link(f"udpout:127.0.0.1:{port}", GCS_SYSID, 190)
    stop = threading.Event()

    def run() -> None:
        while not stop.wait(0.1):
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
            conn.mav.statustext_send(mavlink.MAV_SEVERITY_INFO, b"another ground station")

    thread = threading.Thread(target=run, name="gcs-heartbeats", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(5.0)
        conn.close()


@pytest.fixture(scope="module")
def flights():
    return {1: simulate("circuit", seed=1, duration=90.0),
            2: simulate("static", seed=2, duration=90.0, origin=ORIGIN_2)}


def interval_requests(vehicle: SimVehicle) -> list:
    return [r for r in vehicle.executed if r.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]


def by_sysid(client: TestClient) -> dict[int, dict]:
    return {v["sysid"]: v for v in client.get("/api/vehicles").json()}


def onboard_position(client: TestClient, sysid: int) -> dict | None:
    return client.get("/api/state", params={"sysid": sysid}).json()["vehicle"]["onboard"]["position"]


def test_two_vehicles_and_a_gcs_on_one_port(flights):
    port = free_udp_port()
    settings = Settings(link=f"udpin:127.0.0.1:{port}", ws_rate_hz=25.0, health_interval_s=0.1)
    with TestClient(create_app(settings, source_factory=light_link)) as c, gcs_heartbeats(port), \
            SimVehicle(flights[1], f"udpout:127.0.0.1:{port}", VehicleSettings(speed=SPEED, system_id=1)) as one, \
            SimVehicle(flights[2], f"udpout:127.0.0.1:{port}", VehicleSettings(speed=SPEED, system_id=2)) as two:
        one.start()
        two.start()
        assert wait_until(lambda: all(v.get("t") is not None for v in by_sysid(c).values())
                          and set(by_sysid(c)) == {1, 2}), c.get("/api/vehicles").json()
        first = by_sysid(c)
        assert {s: (v["mav_type"], v["custom_mode"]) for s, v in first.items()} == {
            1: (16, MODE_NUMBERS["AUTO"]), 2: (16, MODE_NUMBERS["MANUAL"])}  # each its own heartbeat
        assert wait_until(lambda: all(by_sysid(c)[s]["t"] > first[s]["t"] for s in (1, 2)))  # both states advance

        # the stream requests reached each vehicle, which answered them
        for vehicle in (one, two):
            assert wait_until(lambda v=vehicle: len(interval_requests(v)) == len(RATES)), vehicle.executed
            assert all(r.result == mavlink.MAV_RESULT_ACCEPTED for r in interval_requests(vehicle))
        link = c.get("/api/health").json()["link"]["source"]
        assert sorted(link["vehicles"]) == [1, 2] and link["state"] == "up"

        # a command to vehicle 2 changes vehicle 2 only
        c.app.state.sources.source.send_command_long(mavlink.MAV_CMD_DO_SET_MODE,
                                                     mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                     MODE_NUMBERS["LOITER"], target=(2, 1))
        assert wait_until(lambda: by_sysid(c)[2]["custom_mode"] == MODE_NUMBERS["LOITER"]), by_sysid(c)
        assert one.mode == "AUTO" and by_sysid(c)[1]["custom_mode"] == MODE_NUMBERS["AUTO"]

        # the dashboard's pick: frames of vehicle 2 carry vehicle 2, where it is, and its own trajectory
        assert wait_until(lambda: all(onboard_position(c, s) is not None for s in (1, 2)))
        frames, gps = [], []
        with c.websocket_connect("/ws/telemetry?sysid=2") as ws:
            while len(frames) < 10 or not gps:
                frames.append(frame := ws.receive_json())
                gps += frame["trajectory"]["points"]["gps"]["ned"] if frame["trajectory"] else []
                assert len(frames) < 500, frames[-1]
        for frame in frames:
            v = frame["vehicle"]
            assert v["sysid"] == 2 and v["heartbeat"]["custom_mode"] == MODE_NUMBERS["LOITER"]
            assert frame["trajectory"] is None or frame["trajectory"]["sysid"] == 2
            assert sorted(x["sysid"] for x in frame["vehicles"]) == [1, 2]
        assert frames[-1]["vehicle"]["ours"]["t"] > frames[0]["vehicle"]["ours"]["t"]
        position = frames[-1]["vehicle"]["onboard"]["position"]
        assert position["lat"] == pytest.approx(ORIGIN_2[0], abs=1e-3)
        assert position["lon"] == pytest.approx(ORIGIN_2[1], abs=1e-3)
        assert all(abs(x) < 15.0 for point in gps for x in point)  # on its table, about its first fix
        assert onboard_position(c, 1)["lat"] == pytest.approx(ORIGIN_LLA[0], abs=1e-2)  # vehicle 1: elsewhere

        # the GCS-like system never became a vehicle
        assert set(by_sysid(c)) == {1, 2} and sorted(c.get("/api/health").json()["vehicles"]) == [1, 2]
        source = c.app.state.sources.source
        assert GCS_SYSID not in source.router.vehicles and GCS_SYSID not in source.router.decoders
        health = source.health  # not allowed before the vehicles locked their addresses, ignored after
        assert health.not_allowed > 0 or any(f.claimed_sysid == GCS_SYSID for f in health.foreign), health
