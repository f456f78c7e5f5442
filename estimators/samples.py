"""Typed sensor samples and the columnar flight record, all in SI units with their own timestamps.

Every sample carries ``t``: float64 seconds on the flight's one monotonic time base (the vehicle's boot
clock for logs and links, simulation time for the simulator). Vectors are numpy arrays of shape (3,).
Frames: body = FRD (x forward, y right, z down); navigation = local NED.

Conversion from MAVLink / DataFlash / ULog units happens once, in ``backend/link/decode.py``; the
simulator produces these records directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FloatArray = np.ndarray


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One inertial measurement.

    gyro: angular rate, rad/s, body FRD. accel: specific force f = a - g, m/s^2, body FRD
    (a level vehicle at rest reads about [0, 0, -9.81]).
    """

    t: float
    gyro: FloatArray
    accel: FloatArray


@dataclass(frozen=True, slots=True)
class MagSample:
    """Magnetic field, body FRD, in gauss (1 G = 100 uT = 1000 mG)."""

    t: float
    field: FloatArray


@dataclass(frozen=True, slots=True)
class BaroSample:
    """Static pressure in Pa and temperature in degC."""

    t: float
    pressure: float
    temperature: float = 15.0


@dataclass(frozen=True, slots=True)
class GpsSample:
    """A GNSS fix.

    lat, lon in degrees (WGS84); alt in m above mean sea level; vel_ned in m/s; h_acc, v_acc in m and
    speed_acc in m/s are the receiver's 1-sigma accuracy estimates; fix_type follows MAVLink
    GPS_FIX_TYPE (3 = 3D); ``t`` is the measurement time (latency already removed where known).
    """

    t: float
    lat: float
    lon: float
    alt: float
    vel_ned: FloatArray
    h_acc: float
    v_acc: float
    speed_acc: float
    fix_type: int = 3
    satellites: int = 10


@dataclass(frozen=True, slots=True)
class ThrottleSample:
    """Motor command, 0..1; the wingbeat frequency follows it on a crank-driven flapper."""

    t: float
    throttle: float


Sample = ImuSample | MagSample | BaroSample | GpsSample | ThrottleSample


@dataclass(slots=True)
class SensorLog:
    """A whole flight's sensor streams as columns (the batch form of a sample stream).

    Each stream has its own time vector, seconds, on the same base as the samples. Missing streams
    are empty arrays of the right width.
    """

    imu_t: FloatArray = field(default_factory=lambda: np.empty(0))
    gyro: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    accel: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    mag_t: FloatArray = field(default_factory=lambda: np.empty(0))
    mag: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    baro_t: FloatArray = field(default_factory=lambda: np.empty(0))
    pressure: FloatArray = field(default_factory=lambda: np.empty(0))
    temperature: FloatArray = field(default_factory=lambda: np.empty(0))
    gps_t: FloatArray = field(default_factory=lambda: np.empty(0))
    gps_lla: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    gps_vel: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    gps_acc: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    throttle_t: FloatArray = field(default_factory=lambda: np.empty(0))
    throttle: FloatArray = field(default_factory=lambda: np.empty(0))

    def samples(self) -> list[Sample]:
        """The streams as one time-ordered list of typed samples (ties: IMU, mag, GPS, baro, throttle)."""
        items: list[tuple[float, int, Sample]] = []
        for i, t in enumerate(self.imu_t):
            items.append((t, 0, ImuSample(float(t), self.gyro[i].copy(), self.accel[i].copy())))
        for i, t in enumerate(self.mag_t):
            items.append((t, 1, MagSample(float(t), self.mag[i].copy())))
        for i, t in enumerate(self.baro_t):
            items.append((t, 3, BaroSample(float(t), float(self.pressure[i]), float(self.temperature[i]))))
        for i, t in enumerate(self.gps_t):
            lat, lon, alt = self.gps_lla[i]
            h_acc, v_acc, s_acc = self.gps_acc[i]
            items.append((t, 2, GpsSample(float(t), float(lat), float(lon), float(alt),
                                          self.gps_vel[i].copy(), float(h_acc), float(v_acc),
                                          float(s_acc))))
        for i, t in enumerate(self.throttle_t):
            items.append((t, 4, ThrottleSample(float(t), float(self.throttle[i]))))
        items.sort(key=lambda item: (item[0], item[1]))
        return [item[2] for item in items]
