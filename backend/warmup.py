"""Compile the estimators' numba kernels before a source delivers its first sample.

A fresh install compiles them on first use (seconds on a small machine; numba then caches them on disk).
Compiled inside the first sample's call, that pause would stall the link's thread long enough for the
kernel's UDP buffer to overflow: the first seconds of a flight - the still period before take-off in
which the gyro bias is learned - would be lost. The server therefore runs one short synthetic flight
through a streaming pipeline of each vehicle kind before it opens its source.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from backend.vehicle_types import MAV_TYPE_FIXED_WING, MAV_TYPE_FLAPPING_WING, pipeline_settings_for
from estimators.pipeline import Pipeline
from estimators.samples import BaroSample, GpsSample, ImuSample, MagSample

RATE_HZ = 100.0  # IMU samples per s of the synthetic flight
DURATION_S = 1.5  # long enough to align (1 s) and to run every fusion once


@cache
def warm_up() -> None:
    """Run a still vehicle with IMU, magnetometer, GPS and barometer through a flapping-wing and a
    fixed-wing pipeline (their settings differ in which kernels run); once per process."""
    for mav_type in (MAV_TYPE_FLAPPING_WING, MAV_TYPE_FIXED_WING):
        pipeline = Pipeline(pipeline_settings_for(mav_type))
        for i in range(int(DURATION_S * RATE_HZ)):
            t = i / RATE_HZ
            pipeline.step(ImuSample(t, np.zeros(3), np.array([0.0, 0.0, -9.81])))
            if i % 2 == 0:
                pipeline.step(MagSample(t, np.array([0.2, 0.0, 0.4])))
            if i % 5 == 0:
                pipeline.step(BaroSample(t, 101325.0))
            if i % 20 == 0:
                pipeline.step(GpsSample(t, 22.6, 114.0, 30.0, np.zeros(3), 1.0, 1.5, 0.2))
