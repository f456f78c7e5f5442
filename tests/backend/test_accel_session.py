"""The station-side accelerometer calibration on the simulator's calibration run: the still poses found through
the vehicle's own (stale) correction, the faces collected in ArduPilot's order and the one asked for next, the 6-
and 9-parameter fits recovering the injected offsets, scales and cross-axis terms, the verdict, the parameters
and the fit of the REPORTED force for the station's estimators."""

from __future__ import annotations

import numpy as np
import pytest

from backend.calibration.accel_session import FACES, TILTED, AccelSession, AccelSessionSettings, face_of
from backend.calibration.ardupilot_params import accel_corrected, accel_names, accel_parameters
from backend.sim import simulate
from estimators.calibration import STANDARD_GRAVITY

# what the vehicle applies before the operator calibrates: a stale calibration of another day
STALE = accel_parameters([0.1, -0.2, 0.05], np.diag([1.01, 0.99, 1.0]))


@pytest.fixture(scope="module")
def run():
    return simulate("calibration", seed=3)


def feed(session: AccelSession, run, params: dict | None, every: int = 100) -> list[str | None]:
    """The run's specific force as a vehicle with ``params`` reports it, sample by sample; the poses asked for
    (each change, sampled every ``every`` samples)."""
    reported = accel_corrected(run.sensors.accel, params) if params is not None else run.sensors.accel
    asked: list[str | None] = []
    for i, (t, accel) in enumerate(zip(run.sensors.imu_t, reported, strict=True)):
        session.add(float(t), accel)
        if i % every == 0 and (not asked or asked[-1] != session.snapshot()["asked"]):
            asked.append(session.snapshot()["asked"])
    return asked


def test_six_faces_asked_in_order_and_the_six_parameter_fit(run):
    session = AccelSession(vehicle_params=STALE)
    assert session.snapshot()["asked"] == "LEVEL" and session.snapshot()["faces"] == []
    asked = feed(session, run, STALE)
    snap = session.snapshot()
    # the run holds level, right side down, back, left side down, nose up, nose down: each asked face is the
    # first not yet held (ArduPilot's order), until all six are
    assert asked == ["LEVEL", "LEFT", "NOSEDOWN", None], asked
    assert snap["faces"] == [name for name, _ in FACES] and snap["state"] == "fitted"
    assert len(snap["poses"]) == 11  # the six faces and the five tilted poses
    assert sum(p["face"] is not None for p in snap["poses"]) == 6
    fit = snap["fit"]
    assert fit["accepted"] and fit["reason"] is None and fit["parameters"] == 6 and fit["poses_used"] == 6
    assert np.abs(np.array(fit["offset_mps2"]) - run.truth.accel_offset).max() < 0.005  # m/s^2
    assert np.abs(np.diag(fit["matrix"]) - np.diag(run.truth.accel_matrix)).max() < 1e-3
    # six poses for six parameters pass through them; the tilted poses check it: the run's cross-axis terms
    # (which a 6-parameter fit cannot hold) show there
    assert fit["residual_mps2"] < 1e-6 and 0.01 < fit["residual_all_mps2"] < 0.1
    assert fit["residual_mg"] == pytest.approx(1000.0 * fit["residual_mps2"] / STANDARD_GRAVITY)
    assert set(fit["params"]) == set(accel_names()) and fit["params_reason"] is None
    assert snap["previous_params"] == STALE and snap["still"]  # the run ends held still


def test_the_nine_parameter_fit_recovers_the_cross_axis_terms_and_cannot_be_uploaded(run):
    session = AccelSession(vehicle_params=STALE, settings=AccelSessionSettings(parameters=9))
    asked = feed(session, run, STALE)
    assert asked[-2:] == [TILTED, None], asked  # after the six faces: any other pose, until nine are held
    snap = session.snapshot()
    fit = snap["fit"]
    assert snap["state"] == "fitted" and fit["parameters"] == 9 and fit["poses_used"] == 11
    assert np.abs(np.array(fit["matrix"]) - run.truth.accel_matrix).max() < 5e-4
    assert np.abs(np.array(fit["offset_mps2"]) - run.truth.accel_offset).max() < 0.005
    assert 0.0 < fit["residual_mps2"] < 0.005  # two poses more than parameters: the noise of the pose means
    assert fit["params"] is None and "cross-axis" in fit["params_reason"]
    with pytest.raises(ValueError, match="cross-axis"):
        session.accept()
    assert session.snapshot()["state"] == "fitted"  # not accepted: ArduPilot cannot hold it


def test_accept_gives_the_parameters_that_make_the_force_g(run):
    session = AccelSession(vehicle_params=None)
    feed(session, run, None)
    params = session.accept()
    assert session.snapshot()["state"] == "accepted"
    poses = np.array([p["mean_mps2"] for p in session.snapshot()["poses"]])
    corrected = accel_corrected(poses, params)
    before = np.abs(np.linalg.norm(poses, axis=1) - STANDARD_GRAVITY).max()
    after = np.abs(np.linalg.norm(corrected, axis=1) - STANDARD_GRAVITY).max()
    assert before > 0.1 and after < 0.1 and after < before / 3, (before, after)
    seen = session.snapshot()["samples_kept"]
    session.add(1e6, np.array([0.0, 0.0, -9.8]))
    assert session.snapshot()["samples_kept"] == seen  # collection ended with the operator's accept


def test_the_station_calibration_of_the_reported_force_equals_the_raw_fit(run):
    session = AccelSession(vehicle_params=STALE)
    with pytest.raises(ValueError, match="no accepted fit"):
        session.station_calibration()
    feed(session, run, STALE)
    station = session.station_calibration()
    raw = run.sensors.accel[:500]
    assert station.units == "m/s^2" and station.sensor == "accel"
    assert station.apply(accel_corrected(raw, STALE)) == pytest.approx(session.fit.apply(raw), abs=1e-9)


def test_a_still_vehicle_holds_one_face_and_nothing_can_be_accepted():
    still = simulate("static", seed=1, duration=20.0)
    session = AccelSession()
    feed(session, still, None)
    snap = session.snapshot()
    assert snap["faces"] == ["LEVEL"] and snap["asked"] == "LEFT" and snap["state"] == "collecting"
    assert snap["still"] and len(snap["poses"]) == 1
    with pytest.raises(ValueError, match="no fit yet"):
        session.accept()
    refused = session.fit_now()
    assert not refused.accepted and "distinct still orientations" in refused.reason
    assert session.snapshot()["state"] == "refused"


def test_faces_bad_samples_and_settings():
    assert face_of(np.array([0.0, 0.0, -9.8]), np.radians(20.0)) == "LEVEL"
    assert face_of(np.array([0.0, 9.8, 0.0]), np.radians(20.0)) == "LEFT"  # left side down: +y points up
    assert face_of(np.array([-9.8, 0.0, 0.0]), np.radians(20.0)) == "NOSEDOWN"
    assert face_of(np.array([0.0, 7.0, -7.0]), np.radians(20.0)) is None  # 45 deg: a tilted pose
    session = AccelSession()
    session.add(0.0, np.array([np.nan, 0.0, -9.8]))
    session.add(0.0, np.array([0.0, -9.8]))
    assert session.snapshot()["samples_seen"] == 0
    session.add(1.0, np.array([0.0, 0.0, -9.8]))
    session.add(0.5, np.array([0.0, 0.0, -9.8]))  # back in time: dropped
    assert session.snapshot()["samples_dropped"] == 1 and session.snapshot()["samples_kept"] == 1
    with pytest.raises(ValueError, match="parameters"):
        AccelSessionSettings(parameters=7)
