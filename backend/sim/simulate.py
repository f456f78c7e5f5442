"""``simulate(scenario)``: truth motion -> sensor log, with every truth kept.

    result = simulate("circuit", seed=3, duration=600.0, heave=0.05, gust=1.0)
    result.sensors   # estimators.samples.SensorLog: raw IMU, mag, baro, GPS, throttle columns
    result.truth     # Truth: attitude, rates, positions (sensor and centroid), wingbeat, errors

Options are fields of :class:`~backend.sim.params.FlightParams` or
:class:`~backend.sim.params.FlappingParams` by name (``heave=0`` turns every flapping effect off,
``flap_frequency=4.0`` fixes the wingbeat, ``gust=0`` calms the air, ``wind=(2, 0)``), plus
``sensors=SensorParams(...)`` (default: the scenario's own, ``SCENARIO_SENSORS``, else
``SensorParams()``), ``origin=(lat, lon, alt)`` and ``baro_fault`` (True: the scenario's scripted
window; False/None: none; ``(start, end)`` s: that window).

:func:`resimulate` senses another truth motion on the same grid with the same vehicle, sensors and seed
(every random draw the same): the simulated vehicle flies the operator's modes that way, its sensor
biases and noise carried over where the motions part.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from types import MappingProxyType
from typing import Any

import numpy as np

from backend.sim.motion import Motion
from backend.sim.params import ORIGIN_LLA, FlappingParams, FlightParams, SensorParams
from backend.sim.scenarios import SCENARIO_SENSORS, SCENARIOS
from backend.sim.sensors import (
    earth_field_ned,
    simulate_baro,
    simulate_gps,
    simulate_imu,
    simulate_mag,
    stride,
)
from estimators import quaternion as quat
from estimators.samples import SensorLog

FloatArray = np.ndarray


@dataclass(frozen=True, slots=True)
class Truth:
    """Everything true about a simulated flight. Arrays are at the IMU rate (N samples, time ``t``).

    Frames: NED metres about ``origin_lla``; body FRD; ``q`` body -> NED, scalar first.
    """

    t: FloatArray  # (N,) s
    q: FloatArray  # (N, 4) true body attitude, including the wingbeat pitch oscillation
    euler: FloatArray  # (N, 3) rad ZYX [roll, pitch, yaw]
    omega: FloatArray  # (N, 3) rad/s true body rate (exact kinematic rate of q)
    pos_ned: FloatArray  # (N, 3) m sensor (fuselage) position = centroid + heave
    vel_ned: FloatArray  # (N, 3) m/s sensor velocity
    accel_ned: FloatArray  # (N, 3) m/s^2 sensor acceleration (second derivative of pos_ned)
    specific_force: FloatArray  # (N, 3) m/s^2 true body specific force R^T (accel_ned - g)
    centroid_pos_ned: FloatArray  # (N, 3) m system centroid H(t) (smooth)
    centroid_vel_ned: FloatArray  # (N, 3) m/s
    heave: FloatArray  # (N,) m sensor height above the centroid (eq. 9: dh sin(phase) + harmonics)
    wingbeat_freq: FloatArray  # (N,) Hz, 0 with the motor stopped
    wingbeat_phase: FloatArray  # (N,) rad in [0, 2 pi); heave fundamental = dh sin(phase)
    throttle: FloatArray  # (N,) 0..1
    airspeed: FloatArray  # (N,) m/s
    still: FloatArray  # (N,) bool, no motion at all
    gyro_bias: FloatArray  # (N, 3) rad/s true gyro bias (initial + turn-on change + drift + random walk)
    launch_t: float | None  # s, when the vehicle leaves the hand (None: it never flies)
    origin_lla: FloatArray  # (3,) deg, deg, m MSL
    declination: float  # rad, east positive
    mag_field_ned: FloatArray  # (3,) G earth field
    baro_fault: tuple[float, float] | None  # (start s, end s) of the scripted barometer fault
    accel_offset: FloatArray  # (3,) m/s^2; calibrated accel = accel_matrix @ (raw - accel_offset)
    accel_matrix: FloatArray  # (3, 3)
    mag_hard_iron: FloatArray  # (3,) G; calibrated mag = mag_soft_iron @ (raw - mag_hard_iron)
    mag_soft_iron: FloatArray  # (3, 3)
    mag_throttle_interference: FloatArray  # (3,) G body field added at full throttle
    mag_spike_t: FloatArray  # (S,) s, magnetometer samples hit by a pulse
    gps_dropouts: tuple[tuple[float, float], ...]  # (start s, end s) windows without GPS fixes
    sea_level_pressure: float  # Pa, the ISA reference the barometer model used


@dataclass(frozen=True, slots=True)
class SimResult:
    """A simulated flight: raw sensor log, truth, and GPS delivery times (``sensors.gps_t`` is the
    validity time; ``gps_arrival_t`` when each fix reached the autopilot); ``motion`` the truth motion it
    sensed and ``options`` the options it was simulated with (for :func:`resimulate`)."""

    scenario: str
    seed: int
    sensors: SensorLog
    truth: Truth
    gps_arrival_t: FloatArray
    motion: Motion | None = None
    options: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))


_FLIGHT_FIELDS = {f.name for f in fields(FlightParams)}
_FLAPPING_FIELDS = {f.name for f in fields(FlappingParams)}
_OTHER_OPTIONS = {"sensors", "origin", "baro_fault"}


def _check_options(options: dict[str, Any]) -> None:
    unknown = set(options) - _FLIGHT_FIELDS - _FLAPPING_FIELDS - _OTHER_OPTIONS
    if unknown:
        raise ValueError(f"unknown simulate options {sorted(unknown)}; accepted: "
                         f"{sorted(_FLIGHT_FIELDS | _FLAPPING_FIELDS | _OTHER_OPTIONS)}")
    for name in ("heave", "gust", "pitch_amplitude"):
        if name in options and not (np.isfinite(options[name]) and options[name] >= 0.0):
            raise ValueError(f"{name} must be finite and >= 0, got {options[name]}")
    frequency = options.get("flap_frequency")
    if frequency is not None and not (np.isfinite(frequency) and frequency > 0.0):
        raise ValueError(f"flap_frequency must be a positive number of Hz, got {frequency}")


def simulate(scenario: str, *, seed: int = 0, duration: float | None = None, **options: Any) -> SimResult:
    """Simulate ``scenario`` (a key of ``SCENARIOS``) for ``duration`` s (scenario default when
    None), deterministically for ``seed``. See the module docstring for ``options``."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose one of {sorted(SCENARIOS)}")
    _check_options(options)
    flight, flapping = flight_settings(options)
    sensors = _sensor_params(scenario, options)
    motion_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(6)[0])
    run = SCENARIOS[scenario](duration, flight, flapping, sensors.imu.rate, motion_rng, sensors.baro.fault_duration)
    requested = options.get("baro_fault", True)
    fault = run.baro_fault if requested is True else (None if requested in (False, None) else
                                                     (float(requested[0]), float(requested[1])))
    return _sense(scenario, seed, run.motion, fault, run.launch_t, options)


def flight_settings(options: Mapping[str, Any]) -> tuple[FlightParams, FlappingParams]:
    """The flight and flapping settings of ``options`` (the defaults overridden by name)."""
    flight = replace(FlightParams(), **{k: v for k, v in options.items() if k in _FLIGHT_FIELDS})
    flapping = replace(FlappingParams(), **{k: v for k, v in options.items() if k in _FLAPPING_FIELDS})
    return flight, flapping


def _sensor_params(scenario: str, options: Mapping[str, Any]) -> SensorParams:
    return options.get("sensors", SCENARIO_SENSORS.get(scenario, SensorParams()))


def resimulate(flight: SimResult, motion: Motion) -> SimResult:
    """``flight``'s vehicle and sensors over another truth ``motion`` on the same time grid: the same seed
    and options, so every random draw is the same - where the motions agree the logs agree, and the biases,
    noise, pulses and dropouts carry on where they part."""
    if flight.motion is None or motion.t.size != flight.truth.t.size or motion.t[0] != flight.truth.t[0]:
        raise ValueError("resimulate needs a flight made by simulate() and a motion on its time grid")
    return _sense(flight.scenario, flight.seed, motion, flight.truth.baro_fault, flight.truth.launch_t,
                  flight.options)


def _sense(scenario: str, seed: int, motion: Motion, fault: tuple[float, float] | None, launch_t: float | None,
           options: Mapping[str, Any]) -> SimResult:
    """The sensors of ``motion`` (the generators after the motion's own, from ``seed``)."""
    sensors = _sensor_params(scenario, options)
    origin = np.asarray(options.get("origin", ORIGIN_LLA), dtype=np.float64)
    rate = sensors.imu.rate
    imu_rng, mag_rng, baro_rng, gps_rng, power_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(6)[1:])
    imu = simulate_imu(motion, sensors.imu, imu_rng, power_rng)
    mag = simulate_mag(motion, sensors.mag, rate, mag_rng)
    baro = simulate_baro(motion, sensors.baro, rate, float(origin[2]), fault, baro_rng)
    gps = simulate_gps(motion, sensors.gps, rate, origin, gps_rng)
    throttle_idx = np.arange(0, motion.t.size, stride(rate, sensors.throttle_rate, "throttle"))

    log = SensorLog(imu_t=motion.t.copy(), gyro=imu.gyro, accel=imu.accel, mag_t=mag.t, mag=mag.field,
                    baro_t=baro.t, pressure=baro.pressure, temperature=baro.temperature,
                    gps_t=gps.t, gps_lla=gps.lla, gps_vel=gps.vel, gps_acc=gps.acc,
                    throttle_t=motion.t[throttle_idx], throttle=motion.throttle[throttle_idx])
    truth = Truth(
        t=motion.t, q=quat.normalize(motion.q), euler=quat.to_euler(motion.q), omega=motion.omega,
        pos_ned=motion.pos, vel_ned=motion.vel, accel_ned=motion.acc, specific_force=motion.specific_force,
        centroid_pos_ned=motion.centroid_pos, centroid_vel_ned=motion.centroid_vel, heave=motion.heave,
        wingbeat_freq=motion.wingbeat_freq, wingbeat_phase=np.mod(motion.wingbeat_phase, 2.0 * np.pi),
        throttle=motion.throttle, airspeed=motion.airspeed, still=motion.still, gyro_bias=imu.gyro_bias,
        launch_t=launch_t,
        origin_lla=origin, declination=sensors.mag.declination, mag_field_ned=earth_field_ned(sensors.mag),
        baro_fault=fault, accel_offset=imu.accel_offset, accel_matrix=imu.accel_matrix,
        mag_hard_iron=mag.hard_iron, mag_soft_iron=mag.soft_iron,
        mag_throttle_interference=np.asarray(sensors.mag.throttle_interference, dtype=np.float64),
        mag_spike_t=mag.spike_t, gps_dropouts=gps.dropouts,
        sea_level_pressure=sensors.baro.sea_level_pressure)
    return SimResult(scenario=scenario, seed=seed, sensors=log, truth=truth, gps_arrival_t=gps.arrival_t,
                     motion=motion, options=MappingProxyType(dict(options)))
