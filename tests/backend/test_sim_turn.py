"""The simulated vehicle turning itself through the calibration motions (SimVehicle.turn, /api/sim)."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from backend.api import sim
from backend.config import Settings
from backend.sim import simulate
from backend.sim.vehicle import TURNS, SimVehicle, TurnRefused
from estimators.calibration import sphere_coverage
from tests.backend.test_commands import rig

TOKEN = "turn-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
NOWHERE = "udpout:127.0.0.1:9"  # the vehicle's packets go nowhere: these tests read its state and truth


def _client(vehicle: SimVehicle | None) -> TestClient:
    app = FastAPI()
    app.state.settings, app.state.sim = Settings(token=TOKEN), vehicle
    app.include_router(sim.router)
    return TestClient(app)


def test_turn_route_turns_the_vehicle_through_the_tumble():
    flight = simulate("circuit", seed=1, duration=150.0)
    with SimVehicle(flight, NOWHERE) as vehicle:
        client = _client(vehicle)
        before = client.get("/api/sim").json()
        assert before["activity"] == "script" and before["can_turn"] and before["turning"] is None
        assert before["motions"] == ["mag", "accel"] and not before["armed"] and before["at_rest"]
        assert client.post("/api/sim/turn", json={"motion": "mag"}).status_code == 401  # no token
        assert client.post("/api/sim/turn", json={"motion": "roll"}, headers=AUTH).status_code == 422
        answer = client.post("/api/sim/turn", json={"motion": "mag"}, headers=AUTH)
        assert answer.status_code == 202 and answer.json()["turning"] == "mag", answer.text
        assert client.post("/api/sim/turn", json={"motion": "accel"}, headers=AUTH).status_code == 409
        tumble = sum(segment.duration for segment in TURNS["mag"])
        vehicle.step_until(2.0)
        assert client.get("/api/sim").json()["turning"] == "mag"
        vehicle.step_until(2.0 + tumble + 5.0)
        after = client.get("/api/sim").json()
        truth, log = vehicle.flight.truth, vehicle.flight.sensors
    assert after["turning"] is None and after["activity"] == "turn mag" and after["can_turn"]
    assert [s["label"] for s in after["splices"]] == ["turn mag"] and after["splices"][0]["generation_s"] > 0.0
    start = after["splices"][0]["t"]
    assert 0.0 < start < flight.truth.launch_t  # it turned before the script's launch, which no longer comes
    assert not truth.airspeed.any() and not vehicle.armed  # it never took off
    np.testing.assert_array_equal(truth.q[truth.t < start], flight.truth.q[flight.truth.t < start])
    turning = (truth.t >= start) & (truth.t <= start + tumble)
    assert np.degrees(np.abs(truth.omega[turning]).max()) > 40.0
    field = log.mag[(log.mag_t >= start) & (log.mag_t <= start + tumble)]
    assert sphere_coverage(field - field.mean(axis=0)) > 0.8  # what a compass calibration needs
    np.testing.assert_array_equal(truth.gyro_bias, flight.truth.gyro_bias)  # the same sensors, biases carried on


def test_turn_refused_when_flying_or_armed_and_absent_without_a_simulator():
    flight = simulate("circuit", seed=1, duration=120.0)
    with SimVehicle(flight, NOWHERE) as vehicle:
        vehicle.step_until(30.0)  # the script launched: armed and flying
        client = _client(vehicle)
        state = client.get("/api/sim").json()
        answer = client.post("/api/sim/turn", json={"motion": "accel"}, headers=AUTH)
        with pytest.raises(TurnRefused):
            vehicle.turn("mag")
    assert state["armed"] and state["flying"] and not state["can_turn"]
    assert answer.status_code == 409 and "armed or flying" in answer.json()["detail"]
    assert _client(None).get("/api/sim").status_code == 404
    assert _client(None).post("/api/sim/turn", json={"motion": "mag"}, headers=AUTH).status_code == 404


def test_a_compass_calibration_succeeds_while_the_simulator_turns_itself():
    """The whole flow without hardware: DO_START_MAG_CAL from the station, the vehicle turns itself."""
    with rig(simulate("static", seed=2, duration=200.0), speed=10.0) as r:
        record = r.service.submit_calibration("mag")
        r.wait(record, lambda x: x.state == "in_progress")
        r.vehicle.turn("mag")
        fitted = r.wait(record, lambda x: x.state in ("fitted", "failed", "timed_out"))
        assert fitted.state == "fitted", fitted
        r.service.accept_mag_cal()
        done = r.wait(record)
    assert done.state == "accepted" and done.report["compasses"]["0"]["status"] == "SUCCESS", done
