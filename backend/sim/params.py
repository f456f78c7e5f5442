"""Settings of the simulator: the vehicle and its flight, the wingbeat, and each sensor's error model.

All frozen dataclasses, SI units stated per field (angles in rad, times in s, frequencies in Hz).
``simulate(**options)`` overrides fields of :class:`FlightParams` and :class:`FlappingParams` by
name (the names are unique across both); sensor settings are passed whole as ``sensors=``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ORIGIN_LLA = (22.5967, 113.9936, 20.0)
"""The sports field in Shenzhen: lat deg, lon deg, alt m (MSL). Local NED is about this point."""

GRAVITY = 9.80665
"""Standard gravity, m/s^2; gravity is ``[0, 0, +GRAVITY]`` in NED."""


@dataclass(frozen=True)
class FlightParams:
    """The Phoenix-like vehicle's flight (guidance layer and gust environment)."""

    cruise_speed: float = 6.5  # m/s ground speed on the circuit
    cruise_height: float = 25.0  # m above the origin (centroid)
    launch_height: float = 1.5  # m, held in hand before the launch
    ground_height: float = 0.15  # m, sensor height when resting on the grass after landing
    climb_rate: float = 2.0  # m/s, peak climb
    sink_rate: float = 1.5  # m/s, peak sink on the descent
    launch_time: float = 5.0  # s held still (level) before the hand launch
    launch_duration: float = 2.0  # s run-up from 0 (circuit) or the throw speed (handlaunch) to cruise speed
    throw_speed: float = 4.0  # m/s ground speed as the vehicle leaves the hand (handlaunch)
    rest_time: float = 5.0  # s resting after the ground roll at the end
    field_length: float = 158.0  # m, north-south extent of the circuit (paper's sports field)
    field_width: float = 78.0  # m, east-west extent
    corner_radius: float = 25.0  # m, radius of the constant-bank part of each corner
    corner_ramp: float = 10.0  # m of path over which the curvature (and bank) ramps in and out
    alpha_cruise: float = float(np.radians(6.0))  # rad angle of attack at cruise speed
    alpha_speed: float = 3.0  # m/s: alpha = alpha_cruise (V_c^2 + a^2) / (V^2 + a^2)
    throttle_climb: float = 0.85  # 0..1
    throttle_cruise: float = 0.55
    throttle_turn: float = 0.15  # relative extra throttle at full corner curvature
    throttle_descent: float = 0.3
    gust: float = 0.5  # m/s rms turbulence intensity (0 = calm air)
    gust_length: float = 30.0  # m, Dryden turbulence length scale at low altitude
    gust_response: float = 0.4  # vehicle velocity response per gust velocity (0..1)
    gust_roll: float = float(np.radians(2.0))  # rad rms roll disturbance per m/s of gust
    gust_pitch: float = float(np.radians(1.2))  # rad rms pitch disturbance per m/s of gust
    gust_yaw: float = float(np.radians(1.0))  # rad rms yaw disturbance per m/s of gust
    wind: tuple[float, float] = (0.0, 0.0)  # m/s steady wind (north, east) the air moves with


@dataclass(frozen=True)
class FlappingParams:
    """The crank-driven wingbeat and what it does to the fuselage (where the sensors are)."""

    heave: float = 0.03  # m amplitude of the sensor height about the centroid; 0 disables ALL
    #                      flapping effects (heave, pitch oscillation, IMU vibration, baro ripple)
    heave_harmonics: tuple[tuple[float, float], ...] = ((0.15, 0.8), (0.05, 2.1))
    #                      (amplitude relative to `heave`, phase rad) of harmonics 2, 3, ...
    pitch_amplitude: float = float(np.radians(3.0))  # rad pitch oscillation at the wingbeat frequency
    pitch_phase: float = 0.3  # rad phase of the pitch oscillation relative to the heave
    flap_freq_min: float = 3.0  # Hz wingbeat at low throttle
    flap_freq_max: float = 5.0  # Hz wingbeat at full throttle: f = f_min + (f_max - f_min) throttle
    flap_frequency: float | None = None  # Hz: fixed wingbeat frequency override (motor running)
    throttle_on: float = 0.1  # throttle over which the flapping envelope ramps from 0 to 1


@dataclass(frozen=True)
class ImuParams:
    """MPU6050-like IMU, body FRD. Vibration (a sensor error, not truth motion) amplitudes are at
    ``vibration_ref_freq`` and scale with (f / f_ref)^2; harmonics k are of the wingbeat, k = 77 is
    the motor (gear stages 7 x 11), aliased by the 200 Hz sampling like on the real vehicle."""

    rate: float = 200.0  # Hz; the truth grid rate too
    gyro_bias_sigma: float = 0.03  # rad/s per-axis initial bias (1 sigma)
    gyro_bias_walk: float = 1e-4  # rad/s/sqrt(s) bias random walk
    gyro_turn_on: float = 0.0  # rad/s: this power-up's bias change since the vehicle was calibrated,
    #                            uniform in +-gyro_turn_on per axis (0 = none)
    gyro_drift: float = 0.0  # rad/s per s: a warm-up drift of the bias, uniform in +-gyro_drift per axis
    gyro_noise_density: float = 8.7e-5  # rad/s/sqrt(Hz) (0.005 deg/s/sqrt(Hz))
    accel_noise_density: float = 3.9e-3  # m/s^2/sqrt(Hz) (400 ug/sqrt(Hz))
    accel_offset_sigma: float = 0.3  # m/s^2 per-axis offset
    accel_scale_sigma: float = 0.02  # per-axis scale error
    accel_cross_sigma: float = 0.005  # cross-axis coupling (symmetric off-diagonal terms)
    gyro_range: float = float(np.radians(2000.0))  # rad/s saturation
    accel_range: float = 16.0 * GRAVITY  # m/s^2 saturation
    gyro_lsb: float = float(np.radians(2000.0)) / 32768.0  # rad/s quantum (0 = none)
    accel_lsb: float = 16.0 * GRAVITY / 32768.0  # m/s^2 quantum (0 = none)
    vibration_ref_freq: float = 4.0  # Hz
    accel_vibration: tuple[tuple[int, float], ...] = ((2, 1.5), (3, 0.8), (4, 0.4), (77, 2.0))
    gyro_vibration: tuple[tuple[int, float], ...] = ((2, 0.05), (3, 0.03), (77, 0.02))
    vibration_axes: tuple[float, float, float] = (0.5, 0.3, 1.0)  # relative weight per body axis


@dataclass(frozen=True)
class MagParams:
    """Magnetometer in gauss, body FRD; Shenzhen field by default."""

    rate: float = 100.0  # Hz (must divide the IMU rate)
    field_strength: float = 0.45  # G
    inclination: float = float(np.radians(30.0))  # rad, field dips below horizontal (down positive)
    declination: float = -0.052  # rad, east positive
    hard_iron_sigma: float = 0.15  # G per-axis offset
    soft_iron_sigma: float = 0.05  # symmetric deviation of the soft-iron matrix from identity
    noise: float = 0.003  # G white noise per axis
    spike_rate: float = 0.1  # pulses per second
    spike_amplitude: float = 0.6  # G peak pulse magnitude
    spike_samples: tuple[int, int] = (1, 3)  # pulse length range, samples
    throttle_interference: tuple[float, float, float] = (0.0, 0.0, 0.02)  # G at full throttle (motor)


@dataclass(frozen=True)
class BaroParams:
    """Barometer: ISA pressure of the sensor height plus errors; scripted fault when one is set."""

    rate: float = 50.0  # Hz
    sea_level_pressure: float = 101325.0  # Pa, ISA reference (QNH)
    noise: float = 2.5  # Pa white
    drift_walk: float = 0.05  # Pa/sqrt(s)
    wingbeat_ripple: float = 6.0  # Pa at the wingbeat, at ripple_ref_freq, scaling with (f / f_ref)^2
    ripple_ref_freq: float = 4.0  # Hz
    ripple_phase: float = 1.0  # rad relative to the heave
    dynamic_coefficient: float = -0.05  # static-port error per Pa of dynamic pressure 0.5 rho V^2
    air_density: float = 1.2  # kg/m^3
    temperature: float = 28.0  # degC
    temperature_noise: float = 0.05  # degC
    fault_duration: float = 10.0  # s, scripted fault window length (scenario default)
    fault_step: float = 120.0  # Pa added during the fault (about -10 m of height)
    fault_ramp: float = 2.0  # s ramp in/out of the step
    fault_noise: float = 30.0  # Pa extra white noise during the fault


@dataclass(frozen=True)
class GpsParams:
    """GNSS receiver: correlated position error with honest accuracy fields, latency, dropouts.

    Position error per axis = quality(t) * (Gauss-Markov + white); the reported ``h_acc`` (per
    horizontal axis), ``v_acc`` and ``speed_acc`` (per velocity axis) are the 1-sigma of that
    error at the same time, so error / accuracy has unit standard deviation.
    """

    rate: float = 5.0  # Hz
    horizontal_correlated: float = 0.65  # m per axis, Gauss-Markov std
    horizontal_white: float = 0.25  # m per axis
    vertical_correlated: float = 1.1  # m
    vertical_white: float = 0.4  # m
    correlation_time: float = 20.0  # s
    velocity_noise: float = 0.12  # m/s per axis, white
    quality_spread: float = 0.2  # log-std of the slowly varying quality factor
    quality_time: float = 60.0  # s correlation time of the quality factor
    latency: float = 0.1  # s from validity time to delivery
    latency_jitter: float = 0.02  # s, uniform extra delivery delay
    dropout_rate: float = 0.5  # dropouts per minute
    dropout_duration: tuple[float, float] = (1.0, 4.0)  # s range


@dataclass(frozen=True)
class SensorParams:
    """All sensor models plus the throttle log rate."""

    imu: ImuParams = field(default_factory=ImuParams)
    mag: MagParams = field(default_factory=MagParams)
    baro: BaroParams = field(default_factory=BaroParams)
    gps: GpsParams = field(default_factory=GpsParams)
    throttle_rate: float = 50.0  # Hz
