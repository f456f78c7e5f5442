"""The simulated vehicle turning itself through the calibration motions (SimVehicle.turn, /api/sim)."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from backend.api import sim
from backend.config import Settings
from backend.link.spec import bound_port, mavlink, open_link
from backend.sim import simulate
from backend.sim.accel_dialogue import POSITIONS as ACCEL_POSITIONS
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


def test_the_accel_turn_follows_the_vehicles_own_six_position_dialogue():
    """While the 6-position calibration runs, "accel" turns the vehicle into each pose it asks (the GCS answers
    once it rests there); its true specific force is then gravity on the asked axis; set down level at the end."""
    gcs = open_link("udpin:127.0.0.1:0", 255, 190)

    def drain() -> list:
        out = []
        while (m := gcs.recv_match(blocking=False)) is not None:
            out.append(m)
        return out

    seen: dict[int, np.ndarray] = {}
    try:
        with SimVehicle(simulate("static", seed=0, duration=150.0), f"udpout:127.0.0.1:{bound_port(gcs)}") as v:
            v.step_until(2.0)
            drain()
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 0, 1, 0, 0)
            v.step_until(2.5)
            v.turn("accel")
            asked, t = None, 2.5
            while "accel" not in v.calibrations:
                assert t < 120.0, f"the dialogue did not end (asked {asked}, answered {sorted(seen)})"
                t += 0.1
                v.step_until(t)
                for m in drain():
                    if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS \
                            and m.param1 <= 6:
                        asked = int(m.param1)
                if (asked is not None and asked not in seen and v.activity == f"turn accel pose {asked}"
                        and v.at_rest and v.sim_time > v.splices[-1].t + 4.5):  # turned (<= 180 deg at 45 deg/s)
                    # and at rest in the asked pose: the operator answers
                    assert v.turning == "accel"  # for as long as the dialogue runs
                    i = int(np.searchsorted(v.flight.truth.t, v.sim_time))
                    seen[asked] = v.flight.truth.specific_force[i]
                    gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS, 0, asked, 0, 0, 0, 0, 0, 0)
            v.step_until(t + 10.0)
            level = v.flight.truth.specific_force[int(np.searchsorted(v.flight.truth.t, v.sim_time))]
    finally:
        gcs.close()
    assert sorted(seen) == [1, 2, 3, 4, 5, 6]
    for position, force in seen.items():
        np.testing.assert_allclose(force, ACCEL_POSITIONS[position][1], atol=0.05)
    np.testing.assert_allclose(level, ACCEL_POSITIONS[1][1], atol=0.05)
