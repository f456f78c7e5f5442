"""The station-side magnetometer calibration on the simulator's calibration run: the injected hard and soft iron
recovered through the vehicle's own correction, coverage growing, pulses left out, the verdict and its parameters."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from backend.calibration.ardupilot_params import compass_corrected, compass_parameters
from backend.calibration.mag_session import MagSession, MagSessionSettings
from backend.link.decode import MagCalReport
from backend.link.spec import mavlink
from backend.sim import simulate
from backend.sim.params import MagParams
from backend.sim.sensors import earth_field_ned

NOISE_MGAUSS = 1000.0 * MagParams().noise  # per axis
STRENGTH_MGAUSS = 1000.0 * float(np.linalg.norm(earth_field_ned(MagParams())))
# what the vehicle applies before the operator calibrates: a stale calibration of another day
STALE = compass_parameters([30.0, -20.0, 10.0], [[1.02, 0.01, 0.0], [0.01, 0.99, 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def run():
    return simulate("calibration", seed=3)


def feed(session: MagSession, run, params: dict | None) -> list[float]:
    """The run's field as a vehicle with ``params`` reports it (gauss), sample by sample; the coverage seen."""
    raw_mgauss = 1000.0 * run.sensors.mag
    reported = compass_corrected(raw_mgauss, params) / 1000.0 if params is not None else run.sensors.mag
    coverage = []
    for t, field in zip(run.sensors.mag_t, reported, strict=True):
        session.add(float(t), field)
        coverage.append(session.snapshot()["coverage"]) if len(coverage) < 1 or t % 5 < 0.01 else None
    return coverage


def test_the_fit_recovers_the_injected_iron_through_the_vehicles_own_correction(run):
    session = MagSession(vehicle_params=STALE, expected_strength_mgauss=STRENGTH_MGAUSS)
    coverage = feed(session, run, STALE)
    snap = session.snapshot()
    assert snap["state"] == "fitted", snap["fit"]
    assert coverage[-1] >= 0.7 and coverage == sorted(coverage)  # coverage only grows
    fit = snap["fit"]
    assert fit["accepted"] and fit["reason"] is None
    hard_mgauss = 1000.0 * run.truth.mag_hard_iron
    assert np.abs(np.array(fit["offset_mgauss"]) - hard_mgauss).max() < 2.0  # the bar: 2 mG
    soft = np.array(fit["matrix"])
    assert np.abs(soft - run.truth.mag_soft_iron).max() / np.abs(run.truth.mag_soft_iron).max() < 0.01  # 1 %
    assert fit["fitness_mgauss"] == pytest.approx(NOISE_MGAUSS, rel=0.2)  # within 20 % of the injected noise
    assert snap["outliers"] > 0  # the run's pulses were left out
    assert snap["previous_params"] == STALE
    assert len(snap["points_mgauss"]) == min(snap["samples_kept"], 2000)


def test_accept_gives_the_parameters_that_remove_the_error(run):
    session = MagSession(vehicle_params=None, expected_strength_mgauss=STRENGTH_MGAUSS)
    feed(session, run, None)
    params = session.accept()
    assert session.snapshot()["state"] == "accepted"
    corrected = compass_corrected(1000.0 * run.sensors.mag, params)
    norms = np.linalg.norm(corrected, axis=1)
    clean = ~np.isin(run.sensors.mag_t, run.truth.mag_spike_t)
    smooth = np.convolve(norms[clean], np.ones(50) / 50, mode="valid")  # 0.5 s: the turns, not the 3 mG noise
    assert np.ptp(smooth) / smooth.mean() < 0.01
    before = np.convolve(np.linalg.norm(1000.0 * run.sensors.mag[clean], axis=1), np.ones(20) / 20, mode="valid")
    assert np.ptp(before) / before.mean() > 0.1


def test_a_still_vehicle_fills_no_bins_and_nothing_can_be_accepted():
    still = simulate("static", seed=1, duration=20.0)
    session = MagSession()
    for t, field in zip(still.sensors.mag_t, still.sensors.mag, strict=True):
        session.add(float(t), field)
    snap = session.snapshot()
    assert snap["state"] == "collecting" and snap["samples_kept"] < 20 and snap["coverage"] < 0.1
    with pytest.raises(ValueError, match="no fit yet"):
        session.accept()
    refused = session.fit_now()
    assert not refused.accepted and refused.reason
    assert session.snapshot()["state"] == "refused"
    with pytest.raises(ValueError, match="refused"):
        session.accept()


def test_bad_samples_are_ignored_and_settings_checked():
    session = MagSession()
    session.add(0.0, np.array([np.nan, 0.1, 0.2]))
    session.add(0.0, np.array([0.1, 0.2]))
    assert session.snapshot()["samples_seen"] == 0
    with pytest.raises(ValueError, match="target_coverage"):
        MagSessionSettings(target_coverage=0.0)


def test_the_station_calibration_of_the_reported_field_equals_the_raw_fit(run):
    """Applied on the station, the fit corrects the field as the vehicle reports it (through its stale
    parameters) exactly as the raw fit corrects the raw field."""
    session = MagSession(vehicle_params=STALE, expected_strength_mgauss=STRENGTH_MGAUSS)
    with pytest.raises(ValueError, match="no accepted fit"):
        session.station_calibration()
    feed(session, run, STALE)
    station = session.station_calibration()
    raw = run.sensors.mag[:500]
    reported = compass_corrected(1000.0 * raw, STALE) / 1000.0
    assert station.units == "gauss" and station.accepted
    assert station.apply(reported) == pytest.approx(session.fit.apply(1000.0 * raw) / 1000.0, abs=1e-9)


def test_the_vehicles_own_fit_is_kept_beside_the_stations_as_reported_and_as_our_model():
    session = MagSession()
    assert session.snapshot()["vehicle_fits"] == []
    report = MagCalReport(t=12.0, compass_id=0, cal_status=mavlink.MAG_CAL_SUCCESS, autosaved=False, fitness=4.5,
                          offsets=np.array([-120.0, 85.0, -40.0]), diag=np.array([1.04, 0.97, 1.01]),
                          offdiag=np.array([0.03, -0.02, 0.015]), scale_factor=1.0)
    session.vehicle_report(report)
    session.vehicle_report(dataclasses.replace(report, compass_id=1, cal_status=mavlink.MAG_CAL_FAILED))
    first, second = session.snapshot()["vehicle_fits"]
    assert first["compass_id"] == 0 and first["status"] == "SUCCESS" and second["status"] == "FAILED"
    assert first["offsets_mgauss"] == [-120.0, 85.0, -40.0] and first["fitness_mgauss"] == 4.5
    assert first["offset_mgauss"] == [120.0, -85.0, 40.0]  # ArduPilot adds its offsets: ours are the negation
    assert first["matrix"] == [[1.04, 0.03, -0.02], [0.03, 0.97, 0.015], [-0.02, 0.015, 1.01]]
