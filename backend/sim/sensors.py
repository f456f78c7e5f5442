"""Sensor models: truth motion in, raw sensor columns plus the true error parameters out.

Every stream samples the truth grid (IMU rate) at an integer stride, so each sample's truth is
exact (no interpolation); each model draws from its own seeded generator, so changing one model
does not change the others' noise. Calibration conventions (DESIGN.md): ``calibrated = matrix @
(raw - offset)``; the true ``matrix``/``offset`` are returned so calibration tests can compare.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backend.sim.motion import Motion
from backend.sim.params import BaroParams, GpsParams, ImuParams, MagParams
from backend.sim.signals import FloatArray, gauss_markov, ramp_schedule
from estimators import quaternion as quat
from estimators.geodesy import altitude_pressure, ned_to_lla


def stride(imu_rate: float, rate: float, name: str) -> int:
    """Samples of the truth grid between two samples of a stream at ``rate`` Hz."""
    k = imu_rate / rate
    if rate <= 0.0 or abs(k - round(k)) > 1e-9:
        raise ValueError(f"{name} rate {rate} Hz must divide the IMU rate {imu_rate} Hz")
    return int(round(k))


def _vibration(rng: np.random.Generator, motion: Motion, harmonics: tuple[tuple[int, float], ...],
               axes: tuple[float, float, float], ref_freq: float) -> FloatArray:
    """Structural vibration (N, 3) at wingbeat harmonics, amplitude scaling with (f / f_ref)^2."""
    strength = motion.flap_envelope * (motion.wingbeat_freq / ref_freq) ** 2
    out = np.zeros((motion.t.size, 3))
    weights = np.asarray(axes) / np.linalg.norm(axes)
    for k, amplitude in harmonics:
        phases = rng.uniform(0.0, 2.0 * np.pi, 3)
        out += amplitude * weights * np.sin(k * motion.wingbeat_phase[:, None] + phases)
    return out * strength[:, None]


def _quantize(x: FloatArray, full_scale: float, lsb: float) -> FloatArray:
    x = np.clip(x, -full_scale, full_scale)
    return np.round(x / lsb) * lsb if lsb > 0.0 else x


@dataclass(frozen=True)
class ImuOutput:
    """Raw IMU columns and the true errors. ``gyro = omega + gyro_bias + noise + vibration``;
    ``accel_matrix @ (accel - accel_offset) = specific force + noise + vibration``."""

    gyro: FloatArray  # (N, 3) rad/s
    accel: FloatArray  # (N, 3) m/s^2
    gyro_bias: FloatArray  # (N, 3) rad/s true bias at each sample
    accel_offset: FloatArray  # (3,) m/s^2
    accel_matrix: FloatArray  # (3, 3)


def simulate_imu(motion: Motion, p: ImuParams, rng: np.random.Generator,
                 power_rng: np.random.Generator) -> ImuOutput:
    """Gyro and accelerometer at every truth sample, body FRD, saturated and quantised. ``power_rng``
    draws what differs between power-ups of the same vehicle (the turn-on bias change and its drift)."""
    n, dt = motion.t.size, 1.0 / p.rate
    # The vehicle's own constants come first, so a seed is one vehicle whatever the scenario and duration
    # (a calibration flight then calibrates the same sensors the circuit flies with).
    initial_bias = rng.normal(0.0, p.gyro_bias_sigma, 3)
    offset = rng.normal(0.0, p.accel_offset_sigma, 3)
    cross = rng.normal(0.0, p.accel_cross_sigma, 3)
    distortion = np.diag(1.0 + rng.normal(0.0, p.accel_scale_sigma, 3))
    distortion[0, 1] = distortion[1, 0] = cross[0]
    distortion[0, 2] = distortion[2, 0] = cross[1]
    distortion[1, 2] = distortion[2, 1] = cross[2]
    walk = np.cumsum(rng.standard_normal((n, 3)) * p.gyro_bias_walk * np.sqrt(dt), axis=0)
    turn_on = power_rng.uniform(-p.gyro_turn_on, p.gyro_turn_on, 3)
    drift = power_rng.uniform(-p.gyro_drift, p.gyro_drift, 3)
    gyro_bias = initial_bias + turn_on + np.outer(motion.t - motion.t[0], drift) + walk - walk[0]
    white = np.sqrt(0.5 * p.rate)  # noise density -> per-sample std over the Nyquist band
    gyro = (motion.omega + gyro_bias + rng.standard_normal((n, 3)) * p.gyro_noise_density * white
            + _vibration(rng, motion, p.gyro_vibration, p.vibration_axes, p.vibration_ref_freq))
    sensed = (motion.specific_force + rng.standard_normal((n, 3)) * p.accel_noise_density * white
              + _vibration(rng, motion, p.accel_vibration, p.vibration_axes, p.vibration_ref_freq))
    accel = sensed @ distortion.T + offset
    return ImuOutput(gyro=_quantize(gyro, p.gyro_range, p.gyro_lsb),
                     accel=_quantize(accel, p.accel_range, p.accel_lsb),
                     gyro_bias=gyro_bias, accel_offset=offset, accel_matrix=np.linalg.inv(distortion))


def earth_field_ned(p: MagParams) -> FloatArray:
    """Local geomagnetic field in NED, gauss, from strength, inclination and declination."""
    ci = np.cos(p.inclination)
    return p.field_strength * np.array([ci * np.cos(p.declination), ci * np.sin(p.declination),
                                        np.sin(p.inclination)])


@dataclass(frozen=True)
class MagOutput:
    """Raw magnetometer samples; ``soft_iron @ (field - hard_iron)`` is the true body field
    (+ motor interference + noise) except at the pulses."""

    t: FloatArray
    field: FloatArray  # (M, 3) G
    hard_iron: FloatArray  # (3,) G
    soft_iron: FloatArray  # (3, 3)
    spike_t: FloatArray  # (S,) s, times of the samples hit by a pulse


def simulate_mag(motion: Motion, p: MagParams, imu_rate: float, rng: np.random.Generator) -> MagOutput:
    """Magnetometer at ``p.rate``: earth field in body axes, motor interference, iron, noise, pulses."""
    idx = np.arange(0, motion.t.size, stride(imu_rate, p.rate, "magnetometer"))
    body = quat.rotate(motion.q[idx], earth_field_ned(p), inverse=True)
    body += np.outer(motion.throttle[idx], p.throttle_interference)
    hard = rng.normal(0.0, p.hard_iron_sigma, 3)
    deviation = rng.normal(0.0, p.soft_iron_sigma, (3, 3))
    soft = np.eye(3) + 0.5 * (deviation + deviation.T)
    raw = (body + rng.standard_normal(body.shape) * p.noise) @ np.linalg.inv(soft).T + hard
    duration = motion.t[-1] - motion.t[0]
    count = rng.poisson(p.spike_rate * duration)
    hit = np.zeros(idx.size, dtype=bool)
    for start in rng.integers(0, idx.size, count):
        length = rng.integers(p.spike_samples[0], p.spike_samples[1] + 1)
        direction = rng.standard_normal(3)
        pulse = p.spike_amplitude * rng.uniform(0.5, 1.0) * direction / np.linalg.norm(direction)
        raw[start:start + length] += pulse
        hit[start:start + length] = True
    return MagOutput(t=motion.t[idx], field=raw, hard_iron=hard, soft_iron=soft, spike_t=motion.t[idx][hit])


@dataclass(frozen=True)
class BaroOutput:
    """Barometer samples: static pressure Pa, temperature degC."""

    t: FloatArray
    pressure: FloatArray
    temperature: FloatArray


def simulate_baro(motion: Motion, p: BaroParams, imu_rate: float, origin_alt: float,
                  fault: tuple[float, float] | None, rng: np.random.Generator) -> BaroOutput:
    """ISA pressure of the sensor's height (``origin_alt - pos_d``, m MSL) plus noise, drift, the
    wingbeat ripple, the static-port error and, inside ``fault`` (start s, end s), a step of
    ``fault_step`` Pa with heavy noise (ramps lie inside the window)."""
    idx = np.arange(0, motion.t.size, stride(imu_rate, p.rate, "barometer"))
    t = motion.t[idx]
    pressure = altitude_pressure(origin_alt - motion.pos[idx, 2], p.sea_level_pressure)
    strength = motion.flap_envelope[idx] * (motion.wingbeat_freq[idx] / p.ripple_ref_freq) ** 2
    pressure += p.wingbeat_ripple * strength * np.sin(motion.wingbeat_phase[idx] + p.ripple_phase)
    pressure += p.dynamic_coefficient * 0.5 * p.air_density * motion.airspeed[idx] ** 2
    pressure += np.cumsum(rng.standard_normal(t.size)) * p.drift_walk * np.sqrt(1.0 / p.rate)
    pressure += rng.standard_normal(t.size) * p.noise
    if fault is not None:
        start, end = fault
        if not end - start >= 2.0 * p.fault_ramp:
            raise ValueError(f"barometer fault window {fault} s is shorter than two {p.fault_ramp} s ramps")
        ramps = [(start, p.fault_ramp, p.fault_step), (end - p.fault_ramp, p.fault_ramp, 0.0)]
        step = ramp_schedule(t, 0.0, ramps)[0]
        inside = (t >= start) & (t <= end)
        pressure += step + inside * rng.standard_normal(t.size) * p.fault_noise
    temperature = p.temperature + rng.standard_normal(t.size) * p.temperature_noise
    return BaroOutput(t=t, pressure=pressure, temperature=temperature)


@dataclass(frozen=True)
class GpsOutput:
    """GNSS fixes: ``t`` validity time, ``arrival_t`` delivery time (t + latency), both s."""

    t: FloatArray
    arrival_t: FloatArray
    lla: FloatArray  # (K, 3) deg, deg, m MSL
    vel: FloatArray  # (K, 3) m/s NED
    acc: FloatArray  # (K, 3) h_acc m, v_acc m, speed_acc m/s (1 sigma per axis)
    dropouts: tuple[tuple[float, float], ...]  # (start s, end s) windows without fixes


def simulate_gps(motion: Motion, p: GpsParams, imu_rate: float, origin: FloatArray,
                 rng: np.random.Generator) -> GpsOutput:
    """GNSS of the antenna (= sensor) position and velocity, instantaneous at the validity time (so
    the vertical velocity carries the heave), with correlated errors whose 1-sigma is reported in
    the accuracy fields, latency, and random dropouts."""
    idx = np.arange(0, motion.t.size, stride(imu_rate, p.rate, "GPS"))
    t, dt, k = motion.t[idx], 1.0 / p.rate, idx.size
    quality = np.exp(p.quality_spread * gauss_markov(rng, k, dt, p.quality_time, 1.0)[:, 0])
    sigma_h = np.hypot(p.horizontal_correlated, p.horizontal_white)
    sigma_v = np.hypot(p.vertical_correlated, p.vertical_white)
    correlated = gauss_markov(rng, k, dt, p.correlation_time, 1.0, 3) * [
        p.horizontal_correlated, p.horizontal_correlated, p.vertical_correlated]
    white = rng.standard_normal((k, 3)) * [p.horizontal_white, p.horizontal_white, p.vertical_white]
    pos = motion.pos[idx] + quality[:, None] * (correlated + white)
    vel = motion.vel[idx] + quality[:, None] * rng.standard_normal((k, 3)) * p.velocity_noise
    acc = np.stack([quality * sigma_h, quality * sigma_v, quality * p.velocity_noise], axis=1)

    keep = np.ones(k, dtype=bool)
    dropouts = []
    duration = motion.t[-1] - motion.t[0]
    count = rng.poisson(p.dropout_rate * duration / 60.0)
    for start in np.sort(rng.uniform(motion.t[0], motion.t[-1], count)):
        end = start + rng.uniform(*p.dropout_duration)
        dropouts.append((float(start), float(end)))
        keep &= ~((t >= start) & (t < end))
    arrival = t + p.latency + rng.uniform(0.0, p.latency_jitter, k)
    return GpsOutput(t=t[keep], arrival_t=arrival[keep], lla=ned_to_lla(pos[keep], origin), vel=vel[keep],
                     acc=acc[keep], dropouts=tuple(dropouts))
