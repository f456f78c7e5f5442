"""Flapping-wing flight simulator with the truth kept: a Phoenix-like vehicle (680 g, 2.2 m span,
3-5 Hz wingbeat following the throttle) flying scripted scenarios, and seeded sensor models
(MPU6050-like IMU, magnetometer, barometer, GNSS) producing an ``estimators.samples.SensorLog``.

Public surface: :func:`simulate`, :data:`SCENARIOS`, :class:`SimResult`, :class:`Truth`,
:func:`write_csv` and the settings dataclasses.
"""

from backend.sim.export import write_csv
from backend.sim.params import (
    ORIGIN_LLA,
    BaroParams,
    FlappingParams,
    FlightParams,
    GpsParams,
    ImuParams,
    MagParams,
    SensorParams,
)
from backend.sim.scenarios import SCENARIOS
from backend.sim.simulate import SimResult, Truth, simulate

__all__ = [
    "ORIGIN_LLA",
    "SCENARIOS",
    "BaroParams",
    "FlappingParams",
    "FlightParams",
    "GpsParams",
    "ImuParams",
    "MagParams",
    "SensorParams",
    "SimResult",
    "Truth",
    "simulate",
    "write_csv",
]
