"""The station-side magnetometer calibration against the simulated autopilot over real UDP on 127.0.0.1: the
vehicle turned through the calibration run, its field collected through its own (stale) correction, the fit
recovering the injected hard and soft iron, uploaded as COMPASS_* and read back, the simulator's field then of
constant norm, and the old values restored."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.calibration.ardupilot_params import compass_corrected, compass_names
from backend.calibration.service import CalibrationRefused, StationCalibrations
from backend.config import Settings
from backend.link.params import float32
from backend.sim import simulate
from backend.sim.params import MagParams
from backend.sim.sensors import earth_field_ned
from backend.sim.vehicle import SimVehicle, VehicleSettings
from tests.backend.test_commands import AUTH, TOKEN, free_udp_port, rig
from tests.backend.test_params import CALIBRATION as STALE_PARAMS
from tests.waiting import wait_until

NOISE_MGAUSS = 1000.0 * MagParams().noise
STRENGTH_MGAUSS = 1000.0 * float(np.linalg.norm(earth_field_ned(MagParams())))
STALE = {name: STALE_PARAMS[name] for name in compass_names()}  # a calibration of another day, in force
TUMBLE_START_S = 62.0  # s into the calibration run: the slow tumble (full turns about six axes) follows


@pytest.fixture(scope="module")
def run():
    return simulate("calibration", seed=3, duration=400.0)  # held still after the ~120 s choreography: the link
    # stays up (at 5x) while the fit is uploaded and restored


def smooth_norm(field: np.ndarray) -> np.ndarray:
    """|field| averaged over 100 samples (1 s of the 100 Hz magnetometer)."""
    return np.convolve(np.linalg.norm(field, axis=1), np.ones(100) / 100, mode="valid")


def corrected_by(params: dict[str, float], raw_gauss: np.ndarray) -> np.ndarray:
    """The field (G) a vehicle with these COMPASS_* reports for ``raw_gauss``."""
    return compass_corrected(1000.0 * raw_gauss, params) / 1000.0


def confirmed(r, records) -> dict[str, float]:
    """Wait for every set of ``records`` to end; the values the vehicle confirmed, by name."""
    ids = [x.id for x in records]
    assert wait_until(lambda: all(r.params.get(i).state not in ("queued", "sent") for i in ids)), \
        [r.params.get(i) for i in ids]
    done = [r.params.get(i) for i in ids]
    assert all(x.state == "confirmed" for x in done), done
    return {x.name: x.stored for x in done}


@contextmanager
def still_vehicle_app(sensor: str, data_dir: Path | None = None,
                      headers: dict[str, str] | None = None) -> Iterator[tuple[TestClient, SimVehicle]]:
    """The app on a live link to a still vehicle at 1x over real UDP, its parameter list read - after checking
    that a ``sensor`` session is refused before it is (none running: 409; no token: 401; parameters unknown:
    409 saying so)."""
    static = simulate("static", seed=1, duration=300.0)
    port = free_udp_port()
    settings = Settings(link=f"udpin:127.0.0.1:{port}", token=TOKEN, ws_rate_hz=20.0, health_interval_s=0.1,
                        **({} if data_dir is None else {"data_dir": data_dir}))
    with TestClient(create_app(settings), headers=headers) as c, \
            SimVehicle(static, f"udpout:127.0.0.1:{port}", VehicleSettings(speed=1.0)) as vehicle:
        vehicle.start()
        assert wait_until(lambda: c.get("/api/params").status_code == 200), c.get("/api/params").json()
        assert c.get(f"/api/calibration/{sensor}").status_code == 409  # none running
        assert c.post(f"/api/calibration/{sensor}").status_code == 401  # a change needs the token
        early = c.post(f"/api/calibration/{sensor}", headers=AUTH)
        assert early.status_code == 409 and "read its parameter list first" in early.json()["detail"], early.json()
        assert c.post("/api/params/refresh", headers=AUTH).status_code == 202
        assert wait_until(lambda: c.get("/api/params").json()["status"]["state"] == "complete")
        yield c, vehicle


def test_fit_upload_and_restore_over_udp(run):
    with rig(run, start_at=0.0, speed=5.0) as r:
        for name, value in STALE.items():
            r.vehicle.params.set(name, value)  # the vehicle flies with an old calibration
        calibrations = StationCalibrations(r.params, expected_strength=lambda sysid: STRENGTH_MGAUSS,
                                           apply=r.ingest.apply_calibration)
        r.ingest.calibrations = calibrations
        with pytest.raises(CalibrationRefused, match="read its parameter list first"):
            calibrations.start("mag")
        r.params.request_list()
        assert wait_until(lambda: r.params.status().state == "complete", timeout=60.0), r.params.status()
        sysid, session = calibrations.start("mag")
        assert sysid == 1 and session.previous == pytest.approx({k: float32(v) for k, v in STALE.items()})
        assert wait_until(lambda: session.snapshot()["state"] == "fitted", timeout=120.0), session.snapshot()
        snap = session.snapshot()
        fit = snap["fit"]
        hard = 1000.0 * run.truth.mag_hard_iron
        assert np.abs(np.array(fit["offset_mgauss"]) - hard).max() < 2.0, (fit["offset_mgauss"], hard)
        soft = run.truth.mag_soft_iron
        assert np.abs(np.array(fit["matrix"]) - soft).max() / np.abs(soft).max() < 0.01
        assert fit["fitness_mgauss"] == pytest.approx(NOISE_MGAUSS, rel=0.2)

        # applied on the station first: the vehicle's estimator starts again with the fit of its reported field
        calibrations.apply("mag")
        assert session.snapshot()["applied"]
        assert wait_until(lambda: 1 in r.ingest._tracks
                          and r.ingest._tracks[1].pipeline.settings.mag_calibration is not None)
        uploaded = confirmed(r, calibrations.upload("mag"))
        assert not session.snapshot()["applied"] and session.snapshot()["uploaded"]  # the vehicle corrects now
        assert wait_until(lambda: 1 in r.ingest._tracks and r.ingest._tracks[1].pipeline.settings.mag_calibration
                          is None)
        assert uploaded == pytest.approx({k: float32(v) for k, v in fit["params"].items()}, rel=1e-6)
        assert session.snapshot()["state"] == "accepted"
        assert {k: r.vehicle.params.values[k] for k in uploaded} == uploaded  # read back equal

        # the norm of the field the simulator reports now, over the six full turns; averaged over 1 s (100
        # samples, 45 deg of turn) so that the 3 mG white noise of each sample does not count as variation
        clean = ~np.isin(run.sensors.mag_t, run.truth.mag_spike_t) & (run.sensors.mag_t >= TUMBLE_START_S)
        after = np.array([r.vehicle.params.corrected_field(m) for m in run.sensors.mag[clean]])
        before = np.array([corrected_by(STALE, m) for m in run.sensors.mag[clean]])
        variation = {k: np.ptp(v) / v.mean() for k, v in (("before", smooth_norm(before)),
                                                            ("after", smooth_norm(after)))}
        assert variation["before"] > 0.1 and variation["after"] < 0.01, variation

        restored = confirmed(r, calibrations.restore("mag"))
        assert restored == pytest.approx({k: float32(v) for k, v in STALE.items()})
        assert calibrations.cancel("mag") == 1
        with pytest.raises(CalibrationRefused, match="no magnetometer calibration"):
            calibrations.session("mag")


def test_rest_routes_token_confirmation_and_refusals():
    """The wire (the science is above): a still vehicle at 1x over real UDP through the app."""
    with still_vehicle_app("mag") as (c, vehicle):
        started = c.post("/api/calibration/mag", json={"sysid": 1}, headers=AUTH)
        assert started.status_code == 201, started.json()
        body = started.json()
        assert body["sysid"] == 1 and body["state"] == "collecting" and body["fit"] is None
        assert body["previous_params"]["COMPASS_DIA_X"] == 1.0
        assert wait_until(lambda: c.get("/api/calibration/mag").json()["samples_seen"] > 20)
        still = c.get("/api/calibration/mag").json()
        assert still["samples_kept"] < 20 and still["coverage"] < 0.1  # a still vehicle fills no bins

        unconfirmed = c.post("/api/calibration/mag/upload", json={}, headers=AUTH)
        assert unconfirmed.status_code == 428 and "confirm" in unconfirmed.json()["detail"]
        no_fit = c.post("/api/calibration/mag/upload", json={"confirm": True}, headers=AUTH)
        assert no_fit.status_code == 409 and "no fit yet" in no_fit.json()["detail"], no_fit.json()
        refused = c.post("/api/calibration/mag/fit", headers=AUTH).json()
        assert refused["state"] == "refused" and not refused["fit"]["accepted"] and refused["fit"]["reason"]
        assert c.post("/api/calibration/mag/upload", json={"confirm": True}, headers=AUTH).status_code == 409
        not_fitted = c.post("/api/calibration/mag/apply", json={}, headers=AUTH)
        assert not_fitted.status_code == 409 and "no accepted fit" in not_fitted.json()["detail"], not_fitted.json()

        vehicle.params.set("COMPASS_OFS_X", 55.0)  # changed behind the session's back: restore sets it back
        restored = c.post("/api/calibration/mag/restore", json={"confirm": True}, headers=AUTH)
        assert restored.status_code == 201 and len(restored.json()["sets"]) == 9, restored.json()
        ids = [s["id"] for s in restored.json()["sets"]]
        assert wait_until(lambda: all(c.get(f"/api/params/sets/{i}").json()["state"] == "confirmed" for i in ids))
        assert vehicle.params.values["COMPASS_OFS_X"] == 0.0

        bad = c.post("/api/calibration/mag", json={"sysid": 0}, headers=AUTH)
        assert bad.status_code == 422
        assert c.delete("/api/calibration/mag", headers=AUTH).status_code == 204
        assert c.get("/api/calibration/mag").status_code == 409


def test_the_vehicles_own_compass_fit_beside_the_stations(run):
    """The operator starts the vehicle's DO_START_MAG_CAL while the station collects: its MAG_CAL_REPORT (decoded
    once, routed by the ingest) is in the station session's snapshot, and both fits find the same hard iron."""
    with rig(run, start_at=0.0, speed=5.0) as r:
        calibrations = StationCalibrations(r.params, expected_strength=lambda sysid: STRENGTH_MGAUSS)
        r.ingest.calibrations = calibrations
        r.params.request_list()
        assert wait_until(lambda: r.params.status().state == "complete", timeout=60.0), r.params.status()
        _, session = calibrations.start("mag")
        onboard = r.service.submit_calibration("mag")
        assert wait_until(lambda: session.snapshot()["vehicle_fits"] and session.snapshot()["fit"], timeout=180.0), \
            (r.service.get(onboard.id), session.snapshot()["state"])
        (vehicle,) = session.snapshot()["vehicle_fits"]
        assert vehicle["status"] == "SUCCESS" and vehicle["compass_id"] == 0 and vehicle["fitness_mgauss"] < 16.0
        hard = 1000.0 * run.truth.mag_hard_iron
        station = np.array(session.snapshot()["fit"]["offset_mgauss"])
        assert np.abs(np.array(vehicle["offset_mgauss"]) - hard).max() < 5.0, (vehicle["offset_mgauss"], hard)
        assert np.abs(station - hard).max() < 5.0
        assert vehicle["offset_mgauss"] == pytest.approx([-x for x in vehicle["offsets_mgauss"]])
