"""One rule picks the estimator settings of a vehicle type, for analyze and for the server's ingest."""

from __future__ import annotations

import numpy as np
import pytest

from backend.ingest import Ingest
from backend.link.decode import Heartbeat
from backend.store import StateStore
from backend.vehicle_types import MAV_TYPE_FIXED_WING, MAV_TYPE_FLAPPING_WING, pipeline_settings_for
from estimators.samples import ImuSample


@pytest.mark.parametrize(("mav_type", "periodic", "gps_vertical", "gps_heading"), [
    (MAV_TYPE_FLAPPING_WING, True, False, True), (MAV_TYPE_FIXED_WING, False, True, True),
    (2, False, True, False), (None, False, True, False)])
def test_settings_by_vehicle_type(mav_type, periodic, gps_vertical, gps_heading) -> None:
    settings = pipeline_settings_for(mav_type, declination=0.1)
    assert (settings.periodic is not None, settings.attitude.gps_vertical, settings.attitude.gps_heading) == (
        periodic, gps_vertical, gps_heading)
    assert settings.attitude.declination == 0.1


def test_ingest_estimates_each_vehicle_with_the_settings_of_its_type() -> None:
    ingest = Ingest(StateStore())
    for sysid, mav_type in ((1, MAV_TYPE_FLAPPING_WING), (2, MAV_TYPE_FIXED_WING)):
        ingest.on_record(Heartbeat(0.0, sysid, 1, mav_type, 3, 0, 0, False))
        ingest.on_record(ImuSample(0.01, np.zeros(3), np.array([0.0, 0.0, -9.81])))
    pipelines = {sysid: ingest._tracks[sysid].pipeline for sysid in (1, 2)}
    assert pipelines[1].settings.periodic is not None and pipelines[2].settings.periodic is None
    assert ingest.errors == 0


def test_samples_before_the_first_heartbeat_do_not_fix_the_settings() -> None:
    """A link's held messages may be decoded sensor first: the heartbeat then restarts the pipeline."""
    ingest = Ingest(StateStore())
    ingest.on_record(ImuSample(0.01, np.zeros(3), np.array([0.0, 0.0, -9.81])))
    assert ingest._tracks[1].pipeline.settings.periodic is None  # type unknown yet
    ingest.on_record(Heartbeat(0.02, 1, 1, MAV_TYPE_FLAPPING_WING, 3, 0, 0, False))
    ingest.on_record(ImuSample(0.03, np.zeros(3), np.array([0.0, 0.0, -9.81])))
    assert ingest._tracks[1].pipeline.settings.periodic is not None
