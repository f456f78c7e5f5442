"""The accelerometer 6-position calibration driven by the station: ArduPlane SITL's recorded answers replayed into
the command service (tests/data/arduplane_accelcal_6pos.json, by tests/data/record_arduplane_accelcal.py), and the
whole dialogue against the simulated autopilot over real UDP."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from backend.link.commands import FINAL_STATES, CommandRefused, CommandService, CommandSettings
from backend.link.decode import ACCELCAL_SUCCESS, AccelCalPose, CommandAck, StatusText
from backend.link.spec import mavlink
from backend.sim import simulate
from backend.sim.vehicle import SimVehicle, VehicleSettings
from tests.backend.test_commands import AUTH, TOKEN, FakeLink, free_udp_port, rig
from tests.waiting import wait_until

RECORDED = Path(__file__).parents[1] / "data" / "arduplane_accelcal_6pos.json"
PREFLIGHT, POSE = mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS


def test_the_recorded_arduplane_dialogue_through_the_service():
    """Replay what ArduPlane sent (its ACKs, its pose requests, its texts) and answer as the operator would:
    the record asks for each pose in ArduPilot's words, takes the operator's confirmation, and ends with the
    vehicle's own failure and its reason."""
    events = json.loads(RECORDED.read_text())["events"]
    clock = [0.0]
    link = FakeLink((1, 1))
    service = CommandService(link, CommandSettings(), clock=lambda: clock[0])
    record = service.submit_calibration("accel6")
    assert record.pose == {"asked": None, "name": None, "words": None, "done": []}
    link.tick(0.0)
    assert link.sent[-1][:2] == (PREFLIGHT, (0.0, 0.0, 0.0, 0.0, 1.0))
    with pytest.raises(CommandRefused, match="asks for no accelerometer calibration pose"):
        service.confirm_accel_pose(1)
    for e in events:
        clock[0] = e["t"]
        if e["kind"] == "COMMAND_ACK":
            service.on_ack(CommandAck(e["t"], 1, 1, e["command"], e["result"], 0, 0, 255, 190))
        elif e["kind"] == "STATUSTEXT":
            service.on_status(1, StatusText(e["t"], e["severity"], e["text"]).text)
        elif e["kind"] == "COMMAND_LONG":
            service.on_accel_pose(AccelCalPose(e["t"], 1, int(e["param1"])))
            now = service.get(record.id)
            if now.pose["asked"] is not None:
                assert now.state == "in_progress" and now.text.startswith("place the vehicle")
                with pytest.raises(CommandRefused, match="not 6"):
                    service.confirm_accel_pose(6)
                answered = service.confirm_accel_pose(now.pose["asked"])
                assert answered.state == "sent" and link.sent[-1][:2] == (POSE, (float(now.pose["asked"]),))
    done = service.get(record.id)
    assert done.pose["done"] == [1, 2]  # LEVEL and LEFT were confirmed and acked, as the recording shows
    assert done.state == "failed" and "Calibration FAILED" in done.text, done.text
    first_prompt = next(e["text"] for e in events if e["kind"] == "STATUSTEXT" and e["text"].startswith("Place"))
    assert first_prompt == "Place vehicle level and press any key."


def test_the_dialogue_goes_on_when_its_acks_are_lost():
    """The start's ACK and the answer to LEVEL's are lost (the start is not resent: ArduPilot would begin again):
    the vehicle asking for LEVEL, then for LEFT, shows that it took each - the dialogue goes on, nothing is resent."""
    clock = [0.0]
    link = FakeLink((1, 1))
    service = CommandService(link, CommandSettings(), clock=lambda: clock[0])
    record = service.submit_calibration("accel6")
    link.tick(0.0)
    clock[0] = 1.0
    service.on_accel_pose(AccelCalPose(1.0, 1, 1))  # LEVEL asked, no ACK of the start seen
    asked = service.get(record.id)
    assert asked.state == "in_progress" and asked.pose["asked"] == 1 and asked.pose["done"] == [], asked
    service.confirm_accel_pose(1)
    clock[0] = 2.0
    service.on_accel_pose(AccelCalPose(2.0, 1, 1))  # a repeat of LEVEL while the answer waits: still waiting
    assert service.get(record.id).state == "sent" and service.get(record.id).pose["asked"] == 1
    service.on_accel_pose(AccelCalPose(3.0, 1, 2))  # LEFT asked: LEVEL was taken, its ACK lost
    left = service.get(record.id)
    assert left.state == "in_progress" and left.pose["asked"] == 2 and left.pose["done"] == [1], left
    assert [c for c, _ in (x[:2] for x in link.sent)] == [PREFLIGHT, POSE]  # each sent once
    for position in range(2, 7):  # the rest, each taken as the next is asked; BACK's ACK is lost too
        service.confirm_accel_pose(position)
        clock[0] += 1.0
        service.on_accel_pose(AccelCalPose(clock[0], 1, position + 1 if position < 6 else ACCELCAL_SUCCESS))
    done = service.get(record.id)  # the vehicle fits only with every pose: its success shows it took BACK
    assert done.state == "accepted" and done.pose["done"] == [1, 2, 3, 4, 5, 6], done


def test_the_six_positions_against_the_simulator_over_udp():
    static = simulate("static", seed=4, duration=600.0)
    with rig(static, start_at=5.0, speed=2.0) as r:
        record = r.service.submit_calibration("accel6")
        asked: list[int] = []
        while True:
            assert wait_until(lambda: r.service.get(record.id).state in FINAL_STATES
                              or r.service.get(record.id).pose["asked"] not in (None, *asked[-1:]),
                              timeout=30.0), r.service.get(record.id)
            now = r.service.get(record.id)
            if now.state in FINAL_STATES:
                break
            asked.append(now.pose["asked"])
            assert now.text == f"place the vehicle {now.pose['words']}, then confirm"
            r.service.confirm_accel_pose(now.pose["asked"])
        done = r.service.get(record.id)
    assert asked == [1, 2, 3, 4, 5, 6]
    assert done.state == "accepted" and done.pose["done"] == asked and done.progress == 100.0, done
    assert "saved by the vehicle" in done.text
    saved = r.vehicle.calibrations["accel"]["params"]
    assert all(r.vehicle.params.values[name] == pytest.approx(value, rel=1e-6) for name, value in saved.items())
    assert ACCELCAL_SUCCESS == 16777215


def test_rest_accel_pose_confirmation():
    static = simulate("static", seed=4, duration=600.0)
    port = free_udp_port()
    settings = Settings(link=f"udpin:127.0.0.1:{port}", token=TOKEN, ws_rate_hz=20.0, health_interval_s=0.1)
    with TestClient(create_app(settings)) as c, \
            SimVehicle(static, f"udpout:127.0.0.1:{port}", VehicleSettings(speed=1.0)) as vehicle:
        vehicle.start()
        assert wait_until(lambda: c.get("/api/modes").status_code == 200), c.get("/api/modes").json()
        assert c.post("/api/commands", json={"kind": "calibrate", "sensor": "accel6"}, headers=AUTH).status_code == 428
        created = c.post("/api/commands", json={"kind": "calibrate", "sensor": "accel6", "confirm": True},
                         headers=AUTH)
        assert created.status_code == 201, created.json()
        url = f"/api/commands/{created.json()['id']}"
        poses = []
        while True:
            assert wait_until(lambda: c.get(url).json()["state"] in FINAL_STATES
                              or c.get(url).json()["pose"]["asked"] not in (None, *poses[-1:]), timeout=30.0)
            record = c.get(url).json()
            if record["state"] in FINAL_STATES:
                break
            asked = record["pose"]["asked"]
            wrong = c.post("/api/commands", json={"kind": "accel_pose", "position": asked % 6 + 1}, headers=AUTH)
            assert wrong.status_code == 409 and f"place it {record['pose']['words']}" in wrong.json()["detail"]
            assert c.post("/api/commands", json={"kind": "accel_pose", "position": 7}, headers=AUTH).status_code == 422
            assert c.post("/api/commands", json={"kind": "accel_pose", "position": asked}).status_code == 401
            ok = c.post("/api/commands", json={"kind": "accel_pose", "position": asked}, headers=AUTH)
            assert ok.status_code == 201, ok.json()
            poses.append(asked)
    assert poses == [1, 2, 3, 4, 5, 6] and record["state"] == "accepted", record
