"""Station-side calibrations against the simulated autopilot over real UDP on 127.0.0.1, with the calibration
history in a real flight library: the accelerometer's still poses collected through the vehicle's stale INS_ACC*,
the fit applied, uploaded and read back, the simulator's force then of norm g, the old values restored; a
magnetometer upload with 30 % of the packets dropped both ways; the REST routes of the accelerometer and of the
history."""

from __future__ import annotations

import numpy as np
import pytest

from backend.calibration.ardupilot_params import accel_corrected, accel_names, accel_parameters, compass_names
from backend.calibration.service import Requester, StationCalibrations
from backend.flights.library import FlightLibrary
from backend.link.commands import CommandSettings
from backend.link.params import ParamSettings, float32
from backend.sim import simulate
from backend.sim.motion import Hold, choreograph
from backend.sim.params import MagParams
from backend.sim.scenarios import (
    CALIBRATION_HEADING,
    CALIBRATION_SEGMENTS,
    SCENARIOS,
    TABLE_POSITION,
    ScenarioRun,
    _time_grid,
)
from backend.sim.sensors import earth_field_ned
from estimators import quaternion as quat
from estimators.calibration import STANDARD_GRAVITY
from tests.backend.test_commands import AUTH, random_loss, rig
from tests.backend.test_params import CALIBRATION as STALE_PARAMS
from tests.backend.test_station_calibration import still_vehicle_app
from tests.waiting import wait_until

REST_S = 60.0  # s of simulation held level before the choreography: the parameter list is read meanwhile
STALE_ACCEL = accel_parameters([0.1, -0.2, 0.05], np.diag([1.01, 0.99, 1.0]))  # in force before
STALE_MAG = {name: STALE_PARAMS[name] for name in compass_names()}
STRENGTH_MGAUSS = 1000.0 * float(np.linalg.norm(earth_field_ned(MagParams())))
WHO = Requester("127.0.0.1", "pytest", "Ada")
LOSS = 0.3


def calibration_after_rest(duration, flight, flapping, rate, rng, fault_duration) -> ScenarioRun:
    """The calibration choreography after ``REST_S`` s held level (a test's scenario)."""
    segments = (Hold(REST_S), *CALIBRATION_SEGMENTS)
    t = _time_grid(sum(s.duration for s in segments) if duration is None else float(duration), rate)
    q0 = quat.from_euler(0.0, 0.0, CALIBRATION_HEADING)
    return ScenarioRun(motion=choreograph(t, segments, q0, TABLE_POSITION), baro_fault=None)


@pytest.fixture(scope="module")
def run():
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(SCENARIOS, "calibration_after_rest", calibration_after_rest)
        yield simulate("calibration_after_rest", seed=3, duration=REST_S + 400.0)  # held still at its end: the
        # link stays up while the fit is uploaded and restored


def final(r, records) -> list:
    """Wait for every set of ``records`` to end; their final records."""
    ids = [x.id for x in records]
    assert wait_until(lambda: all(r.params.get(i).state not in ("queued", "sent") for i in ids), timeout=120.0), \
        [r.params.get(i) for i in ids]
    return [r.params.get(i) for i in ids]


def read_list(r) -> None:
    r.params.request_list()
    assert wait_until(lambda: r.params.status().state != "requesting", timeout=120.0), r.params.status()
    assert r.params.status().state == "complete", r.params.status()


def test_accel_fit_apply_upload_and_restore_over_udp_with_its_history(run, tmp_path):
    library = FlightLibrary(tmp_path / "library")
    with rig(run, start_at=0.0, speed=5.0) as r:
        for name, value in STALE_ACCEL.items():
            r.vehicle.params.set(name, value)  # the vehicle flies with an old calibration
        calibrations = StationCalibrations(r.params, apply=r.ingest.apply_calibration, history=library)
        r.ingest.calibrations = calibrations
        read_list(r)
        sysid, session = calibrations.start("accel", who=WHO)
        assert sysid == 1 and session.previous == pytest.approx({k: float32(v) for k, v in STALE_ACCEL.items()})
        assert session.snapshot()["asked"] == "LEVEL"
        assert wait_until(lambda: session.snapshot()["state"] == "fitted", timeout=180.0), session.snapshot()
        fit = session.snapshot()["fit"]
        assert fit["accepted"] and fit["parameters"] == 6
        assert np.abs(np.array(fit["offset_mps2"]) - run.truth.accel_offset).max() < 0.02  # m/s^2, at 10 Hz
        assert np.abs(np.diag(fit["matrix"]) - np.diag(run.truth.accel_matrix)).max() < 2e-3

        calibrations.apply("accel")  # the station's estimator takes the fit of the force the vehicle reports
        assert wait_until(lambda: 1 in r.ingest._tracks
                          and r.ingest._tracks[1].pipeline.settings.accel_calibration is not None)
        uploaded = final(r, calibrations.upload("accel"))
        assert [s.state for s in uploaded] == ["confirmed"] * 6, uploaded
        assert {s.name: r.vehicle.params.values[s.name] for s in uploaded} == {s.name: s.stored for s in uploaded}
        assert wait_until(lambda: 1 in r.ingest._tracks
                          and r.ingest._tracks[1].pipeline.settings.accel_calibration is None)  # the vehicle does it
        poses = np.array([p["mean_mps2"] for p in session.snapshot()["poses"]])  # raw, m/s^2
        after = np.array([r.vehicle.params.corrected_accel(p) for p in poses])  # what the simulator reports now
        error = {k: np.abs(np.linalg.norm(v, axis=1) - STANDARD_GRAVITY).max()
                 for k, v in (("before", accel_corrected(poses, STALE_ACCEL)), ("after", after))}
        assert error["before"] > 0.1 and error["after"] < error["before"] / 3, error

        restored = final(r, calibrations.restore("accel"))
        assert {s.name: s.stored for s in restored} == pytest.approx({k: float32(v) for k, v in STALE_ACCEL.items()})
        assert wait_until(lambda: library.calibrations()[0]["restore_sets"][0]["state"] == "confirmed")
        assert calibrations.cancel("accel") == 1

    (record,) = library.calibrations(sysid=1, sensor="accel")
    assert (record["client"], record["user_agent"], record["operator"]) == ("127.0.0.1", "pytest", "Ada")
    assert record["state"] == "cancelled" and record["ended"] and record["verdict"] == "accepted"
    assert record["params"] == fit["params"] and record["fit"]["offset_mps2"] == fit["offset_mps2"]
    assert record["applied"] and record["unapplied"] and record["uploaded"] and record["restored"]
    assert [s["state"] for s in record["upload_sets"]] == ["confirmed"] * 6  # each set's outcome, not "queued"
    assert {s["name"] for s in record["restore_sets"]} == set(accel_names())
    assert record["previous"] == pytest.approx({k: float32(v) for k, v in STALE_ACCEL.items()})


def test_a_mag_upload_with_30_percent_loss_both_ways_completes_or_names_each_failed_set(run, tmp_path):
    library = FlightLibrary(tmp_path / "library")
    with rig(run, CommandSettings(retry_interval=0.5, retries=8), start_at=0.0, speed=5.0, lost_after=10.0,
             first_only=False, drop_up=random_loss(LOSS, 3), drop_down=random_loss(LOSS, 4),
             params=ParamSettings(retries=20)) as r:
        for name, value in STALE_MAG.items():
            r.vehicle.params.set(name, value)
        calibrations = StationCalibrations(r.params, expected_strength=lambda sysid: STRENGTH_MGAUSS,
                                           apply=r.ingest.apply_calibration, history=library)
        r.ingest.calibrations = calibrations
        read_list(r)  # the list completes: its gaps read again by index
        assert r.params.status().reads > 0
        _, session = calibrations.start("mag", who=WHO)
        assert wait_until(lambda: session.snapshot()["state"] == "fitted", timeout=240.0), session.snapshot()
        done = final(r, calibrations.upload("mag"))
        failed = [(s.name, s.state, s.text) for s in done if s.state != "confirmed"]
        assert all(state in ("timed_out", "refused", "rounded") and text for _, state, text in failed), failed
        assert [s.name for s in done] == list(compass_names())  # every set reported, by name
        confirmed = {s.name: s.stored for s in done if s.state == "confirmed"}
        assert confirmed == {k: float32(v) for k, v in session.snapshot()["fit"]["params"].items() if k in confirmed}
        assert {k: r.vehicle.params.values[k] for k in confirmed} == confirmed  # read back equal
        assert max(s.attempts for s in done) > 1  # answers were lost and the sets sent again
        assert wait_until(lambda: library.calibrations()[0]["upload_sets"][0]["state"] != "queued")
    (record,) = library.calibrations(sensor="mag")
    assert [(s["name"], s["state"]) for s in record["upload_sets"]] == [(s.name, s.state) for s in done]
    downs = [m for m in r.relay.dropped if m.get_srcSystem() == 1]  # the vehicle's; the station's are the others
    assert downs and len(downs) < len(r.relay.dropped)  # the loss hit both ways (which sets it hit is chance)


def test_rest_accel_routes_and_the_history(tmp_path):
    """The wire (the science is above): a still vehicle at 1x over real UDP through the app."""
    with still_vehicle_app("accel", tmp_path / "data", {"user-agent": "pytest-client"}) as (c, vehicle):
        bad = c.post("/api/calibration/accel", json={"parameters": 7}, headers=AUTH)
        assert bad.status_code == 422
        started = c.post("/api/calibration/accel", json={"sysid": 1, "operator": "Ada", "parameters": 9},
                         headers=AUTH)
        assert started.status_code == 201, started.json()
        body = started.json()
        assert body["sysid"] == 1 and body["state"] == "collecting" and body["parameters"] == 9
        assert body["asked"] == "LEVEL" and body["fit"] is None and body["previous_params"]["INS_ACCSCAL_X"] == 1.0
        assert wait_until(lambda: c.get("/api/calibration/accel").json()["faces"] == ["LEVEL"], timeout=60.0)
        level = c.get("/api/calibration/accel").json()
        assert level["asked"] == "LEFT" and level["still"] and level["poses"][0]["face"] == "LEVEL"

        unconfirmed = c.post("/api/calibration/accel/upload", json={}, headers=AUTH)
        assert unconfirmed.status_code == 428 and "confirm" in unconfirmed.json()["detail"]
        no_fit = c.post("/api/calibration/accel/upload", json={"confirm": True}, headers=AUTH)
        assert no_fit.status_code == 409 and "no fit yet" in no_fit.json()["detail"], no_fit.json()
        refused = c.post("/api/calibration/accel/fit", headers=AUTH).json()
        assert refused["state"] == "refused" and not refused["fit"]["accepted"] and refused["fit"]["reason"]
        not_fitted = c.post("/api/calibration/accel/apply", json={}, headers=AUTH)
        assert not_fitted.status_code == 409 and "no accepted fit" in not_fitted.json()["detail"]

        vehicle.params.set("INS_ACCOFFS_X", 0.5)  # changed behind the session's back: restore sets it back
        restored = c.post("/api/calibration/accel/restore", json={"confirm": True}, headers=AUTH)
        assert restored.status_code == 201 and len(restored.json()["sets"]) == 6, restored.json()
        ids = [s["id"] for s in restored.json()["sets"]]
        assert wait_until(lambda: all(c.get(f"/api/params/sets/{i}").json()["state"] == "confirmed" for i in ids))
        assert vehicle.params.values["INS_ACCOFFS_X"] == 0.0
        mag = c.post("/api/calibration/mag", json={"operator": "Bob"}, headers=AUTH)
        assert mag.status_code == 201 and mag.json()["vehicle_fits"] == []
        assert c.delete("/api/calibration/accel", headers=AUTH).status_code == 204
        assert c.get("/api/calibration/accel").status_code == 409

        history = c.get("/api/calibration/history").json()["calibrations"]
        assert [(h["sensor"], h["operator"]) for h in history] == [("mag", "Bob"), ("accel", "Ada")]  # newest first
        accel = history[1]
        assert accel["state"] == "cancelled" and accel["verdict"] == "refused" and accel["reason"]
        assert accel["client"] == "testclient" and accel["user_agent"] == "pytest-client"
        assert accel["restored"] and len(accel["restore_sets"]) == 6
        assert [h["sensor"] for h in c.get("/api/calibration/history?sensor=accel&sysid=1").json()["calibrations"]] \
            == ["accel"]
        assert c.get("/api/calibration/history?sysid=2").json()["calibrations"] == []
        assert c.get("/api/calibration/history?sensor=gyro").status_code == 422
        assert c.get("/api/calibration/history?flight_id=99").status_code == 404
    (closed, _) = FlightLibrary(tmp_path / "data").calibrations()
    assert closed["sensor"] == "mag" and closed["state"] == "closed" and closed["ended"]  # ended with the link


def test_the_station_collects_the_six_faces_while_the_simulator_turns_itself():
    """The wizard's "Turn the simulated vehicle for me" for the accelerometer: a vehicle at rest on the table is
    asked to turn ("accel"); the station's session, fed over UDP, finds the six faces and fits them."""
    static = simulate("static", seed=1, duration=900.0)
    with rig(static, start_at=0.0, speed=5.0) as r:
        calibrations = StationCalibrations(r.params, apply=r.ingest.apply_calibration)
        r.ingest.calibrations = calibrations
        read_list(r)
        _, session = calibrations.start("accel", who=WHO)
        r.vehicle.turn("accel")
        assert wait_until(lambda: session.snapshot()["state"] == "fitted", timeout=240.0), session.snapshot()
        snapshot = session.snapshot()
        assert snapshot["faces"] == ["LEVEL", "LEFT", "RIGHT", "NOSEDOWN", "NOSEUP", "BACK"], snapshot["faces"]
        assert snapshot["fit"]["accepted"] and snapshot["fit"]["parameters"] == 6, snapshot["fit"]
        assert np.abs(np.array(snapshot["fit"]["offset_mps2"]) - static.truth.accel_offset).max() < 0.02
