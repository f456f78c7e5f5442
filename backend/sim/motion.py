"""Truth motion of the vehicle on the IMU time grid: where the centroid and the sensor are, how the
body is oriented and turning, and the wingbeat.

Two generators share the :class:`Motion` record:

* :func:`fly` - a guidance layer flies a planar path (curvature as a function of arc length) at a
  scheduled speed and height; the attitude follows coordinated-turn physics: yaw along the
  air-relative track, pitch = flight-path angle + angle of attack, roll chosen so the centroid's
  specific force has no body-y component (``tan(phi) = V^2 / (R g)`` in a level turn). The wingbeat
  adds the fuselage heave ``dh sin(phase) + harmonics`` (vertical, NED) and a pitch oscillation at
  the wingbeat frequency; seeded Dryden-like gusts perturb position and attitude.
* :func:`choreograph` - hand-held rotations about fixed body axes with smoothstep angle profiles
  and still holds (calibration, static), position fixed.

Consistency (what the tests hold): the sensor acceleration is the second derivative of the sensor
position (analytic, or 4th-order differences of slow signals), and the body rate is the exact
kinematic rate of the attitude (ZYX Euler-rate relation for flight, ``axis * dangle/dt`` for
rotations), so integrating it reproduces the attitude.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from backend.sim.params import GRAVITY, FlappingParams, FlightParams
from backend.sim.signals import (
    Deriv,
    add,
    cumulative_integral,
    derivative,
    oscillation,
    product,
    random_sines,
    scale,
    sines,
    smoothstep,
)
from estimators import quaternion as quat

FloatArray = np.ndarray


@dataclass(frozen=True, slots=True)
class Motion:
    """Truth kinematics at the IMU rate (N samples). NED metres about the origin, body FRD."""

    t: FloatArray  # (N,) s, uniform
    q: FloatArray  # (N, 4) body -> NED, scalar first, non-negative scalar part
    omega: FloatArray  # (N, 3) rad/s body rate
    centroid_pos: FloatArray  # (N, 3) m system centroid H(t)
    centroid_vel: FloatArray  # (N, 3) m/s
    centroid_acc: FloatArray  # (N, 3) m/s^2
    heave: FloatArray  # (N,) m, sensor height above the centroid (up positive)
    heave_vel: FloatArray  # (N,) m/s
    heave_acc: FloatArray  # (N,) m/s^2
    wingbeat_freq: FloatArray  # (N,) Hz (0 with the motor stopped)
    wingbeat_phase: FloatArray  # (N,) rad, unwrapped; heave fundamental = dh sin(phase)
    flap_envelope: FloatArray  # (N,) 0..1 strength of flapping effects (0 when disabled)
    throttle: FloatArray  # (N,) 0..1
    airspeed: FloatArray  # (N,) m/s
    still: FloatArray  # (N,) bool: not moving at all (no rotation, no acceleration)

    @property
    def pos(self) -> FloatArray:
        """Sensor (fuselage) position, NED m: centroid raised by the heave."""
        return self.centroid_pos - np.outer(self.heave, [0.0, 0.0, 1.0])

    @property
    def vel(self) -> FloatArray:
        """Sensor velocity, NED m/s."""
        return self.centroid_vel - np.outer(self.heave_vel, [0.0, 0.0, 1.0])

    @property
    def acc(self) -> FloatArray:
        """Sensor acceleration, NED m/s^2 (second derivative of :attr:`pos`)."""
        return self.centroid_acc - np.outer(self.heave_acc, [0.0, 0.0, 1.0])

    @property
    def specific_force(self) -> FloatArray:
        """True specific force at the sensor in body axes, ``R^T (a - g)``, m/s^2."""
        return quat.rotate(self.q, self.acc - np.array([0.0, 0.0, GRAVITY]), inverse=True)


# --------------------------------------------------------------------------- flight
@dataclass(frozen=True)
class Path:
    """A planar path: start point (north, east m), start heading (rad from north, clockwise) and
    the curvature (1/m, positive = right turn) as a function of arc length (m)."""

    start: tuple[float, float]
    heading: float
    curvature: Callable[[FloatArray], FloatArray]
    max_curvature: float


def euler_rates_to_body(euler: FloatArray, euler_rate: FloatArray) -> FloatArray:
    """Body rate (rad/s, FRD) of ZYX Euler angles ``[roll, pitch, yaw]`` (rad) changing at
    ``euler_rate`` (rad/s): ``p = dphi - dpsi sin(theta)``, ``q = dtheta cos(phi) + dpsi sin(phi)
    cos(theta)``, ``r = -dtheta sin(phi) + dpsi cos(phi) cos(theta)``."""
    phi, theta = euler[:, 0], euler[:, 1]
    dphi, dtheta, dpsi = euler_rate[:, 0], euler_rate[:, 1], euler_rate[:, 2]
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    return np.stack([dphi - dpsi * st, dtheta * cp + dpsi * sp * ct, -dtheta * sp + dpsi * cp * ct], axis=1)


def body_to_euler_rates(euler: FloatArray, omega: FloatArray) -> FloatArray:
    """ZYX Euler-angle rates (rad/s) of body rate ``omega`` (rad/s, FRD) at ``euler`` ``[roll, pitch, yaw]``
    (rad): the inverse of :func:`euler_rates_to_body` (singular at pitch +-90 deg)."""
    phi, theta = euler[:, 0], euler[:, 1]
    p, q, r = omega[:, 0], omega[:, 1], omega[:, 2]
    sp, cp = np.sin(phi), np.cos(phi)
    turn = q * sp + r * cp
    return np.stack([p + turn * np.tan(theta), q * cp - r * sp, turn / np.cos(theta)], axis=1)


def _gust_translation(rng: np.random.Generator, t: FloatArray, flight: FlightParams) -> Deriv:
    """Gust-induced displacement of the centroid (N, 3), NED m: the vehicle's velocity follows the
    Dryden-like gust velocity by ``gust_response``; slow drift is held by the guidance (high-pass)."""
    zeros = np.zeros((t.size, 3))
    if flight.gust <= 0.0:
        return zeros, zeros.copy(), zeros.copy()
    corner = flight.cruise_speed / flight.gust_length
    columns = []
    for axis_rms in (1.0, 1.0, 0.7):
        amp, omega, phase = random_sines(rng, flight.gust * flight.gust_response * axis_rms, corner,
                                         (0.1, 6.0), 32, highpass=0.3)
        columns.append(sines(t, amp / omega, omega, phase))  # velocity amp / w = displacement amp
    return tuple(np.stack([c[i] for c in columns], axis=1) for i in range(3))  # type: ignore[return-value]


def _gust_attitude(rng: np.random.Generator, t: FloatArray, flight: FlightParams) -> Deriv:
    """Gust disturbances of (roll, pitch, yaw) (N, 3), rad, with their rates."""
    zeros = np.zeros((t.size, 3))
    if flight.gust <= 0.0:
        return zeros, zeros.copy(), zeros.copy()
    columns = []
    for rms in (flight.gust_roll, flight.gust_pitch, flight.gust_yaw):
        amp, omega, phase = random_sines(rng, rms * flight.gust, 2.0, (0.3, 20.0), 24)
        columns.append(sines(t, amp, omega, phase))
    return tuple(np.stack([c[i] for c in columns], axis=1) for i in range(3))  # type: ignore[return-value]


def _wingbeat(t: FloatArray, throttle: FloatArray, flapping: FlappingParams,
              phase0: float = 0.0) -> tuple[Deriv, Deriv, FloatArray]:
    """Wingbeat phase (rad from ``phase0`` at the first sample, with derivatives), flapping envelope (with
    derivatives) and frequency (Hz).

    f = envelope * (f_min + (f_max - f_min) throttle) (or the fixed override); the envelope ramps
    smoothly from 0 at throttle 0 to 1 at ``throttle_on``.
    """
    dt = t[1] - t[0]
    envelope = smoothstep(throttle / flapping.throttle_on)[0]
    if flapping.flap_frequency is not None:
        nominal = np.full_like(t, flapping.flap_frequency)
    else:
        nominal = flapping.flap_freq_min + (flapping.flap_freq_max - flapping.flap_freq_min) * throttle
    freq = envelope * nominal
    phase_rate = 2.0 * np.pi * freq
    phase = (phase0 + cumulative_integral(phase_rate, dt), phase_rate, derivative(phase_rate, dt))
    d_env = derivative(envelope, dt)
    env = (envelope, d_env, derivative(d_env, dt))
    return phase, env, freq


def fly(t: FloatArray, path: Path, speed: Deriv, height: Deriv, throttle: FloatArray, airborne: Deriv,
        gusty: Deriv, flight: FlightParams, flapping: FlappingParams, rng: np.random.Generator,
        phase0: float = 0.0) -> Motion:
    """Fly ``path`` at ground ``speed`` (m/s) and centroid ``height`` (m above the origin), both
    with derivatives; ``airborne`` (0 on the ground / in hand, 1 flying) gates the angle of attack
    and crab, ``gusty`` (0..1, slow ramps) the gusts; ``throttle`` (0..1) drives the wingbeat, whose
    phase starts at ``phase0`` rad."""
    dt = t[1] - t[0]
    v, dv, _ = speed
    arc = cumulative_integral(v, dt)
    kappa = path.curvature(arc)
    track_rate = kappa * v
    track = path.heading + cumulative_integral(track_rate, dt)
    ct, st = np.cos(track), np.sin(track)
    along = np.stack([ct, st, np.zeros_like(ct)], axis=1)
    left_normal = np.stack([-st, ct, np.zeros_like(ct)], axis=1)
    base_vel = v[:, None] * along
    base_vel[:, 2] = -height[1]
    base_acc = dv[:, None] * along + (v * track_rate)[:, None] * left_normal
    base_acc[:, 2] = -height[2]
    base_pos = cumulative_integral(base_vel, dt)
    base_pos[:, 0] += path.start[0]
    base_pos[:, 1] += path.start[1]
    base_pos[:, 2] = -height[0]

    gate = tuple(x[:, None] for x in gusty)
    gust = product(gate, _gust_translation(rng, t, flight))  # type: ignore[arg-type]
    pos, vel, acc = add((base_pos, base_vel, base_acc), gust)

    # air-relative track: crab into the steady wind, airspeed for angle of attack and pitot/baro
    wind_n, wind_e = flight.wind
    w_along = wind_n * ct + wind_e * st
    w_cross = -wind_n * st + wind_e * ct
    airspeed = np.hypot(v - w_along, w_cross)
    crab = airborne[0] * np.arcsin(np.clip(-w_cross / np.maximum(airspeed, 1.0), -0.5, 0.5))
    yaw_base = track + crab

    ground_speed = np.hypot(vel[:, 0], vel[:, 1])
    gamma = np.arctan2(-vel[:, 2], ground_speed)
    alpha = flight.alpha_cruise * (flight.cruise_speed**2 + flight.alpha_speed**2) / (
        airspeed**2 + flight.alpha_speed**2)
    pitch_base = airborne[0] * (gamma + alpha)

    gust_att = product(gate, _gust_attitude(rng, t, flight))  # type: ignore[arg-type]
    phase, env, freq = _wingbeat(t, throttle, flapping, phase0)
    enabled = 1.0 if flapping.heave > 0.0 else 0.0
    env = scale(env, enabled)
    pitch_wb = oscillation(scale(env, flapping.pitch_amplitude), phase, 1, flapping.pitch_phase)

    heave = oscillation(scale(env, flapping.heave), phase, 1, 0.0)
    for k, (relative, offset) in enumerate(flapping.heave_harmonics, start=2):
        heave = add(heave, oscillation(scale(env, flapping.heave * relative), phase, k, offset))

    # coordinated roll: body y-axis perpendicular to the centroid's specific force
    yaw = yaw_base + gust_att[0][:, 2]
    pitch_smooth = pitch_base + gust_att[0][:, 1]
    f = acc - np.array([0.0, 0.0, GRAVITY])
    cy, sy = np.cos(yaw), np.sin(yaw)
    f_fwd = cy * f[:, 0] + sy * f[:, 1]
    f_right = -sy * f[:, 0] + cy * f[:, 1]
    roll_coord = np.arctan2(f_right, -(f_fwd * np.sin(pitch_smooth) + f[:, 2] * np.cos(pitch_smooth)))

    euler = np.stack([roll_coord + gust_att[0][:, 0], pitch_smooth + pitch_wb[0], yaw], axis=1)
    euler_rate = np.stack([derivative(roll_coord, dt), derivative(pitch_base, dt) + pitch_wb[1],
                           derivative(yaw_base, dt)], axis=1) + gust_att[1]
    q = quat.from_euler(euler[:, 0], euler[:, 1], euler[:, 2])
    omega = euler_rates_to_body(euler, euler_rate)
    still = (v == 0.0) & (airborne[0] == 0.0) & (env[0] == 0.0) & (height[1] == 0.0)
    return Motion(t=t, q=q, omega=omega, centroid_pos=pos, centroid_vel=vel, centroid_acc=acc,
                  heave=heave[0], heave_vel=heave[1], heave_acc=heave[2], wingbeat_freq=freq,
                  wingbeat_phase=phase[0], flap_envelope=env[0], throttle=throttle,
                  airspeed=airborne[0] * airspeed, still=still)


# --------------------------------------------------------------------------- hand-held rotations
@dataclass(frozen=True)
class Hold:
    """Keep the current orientation still for ``duration`` s."""

    duration: float


@dataclass(frozen=True)
class Turn:
    """Rotate by ``angle`` rad about the fixed body ``axis`` over ``duration`` s (smoothstep profile)."""

    axis: tuple[float, float, float]
    angle: float
    duration: float


@njit(cache=True)
def _turn_rows(q_start: FloatArray, axis: FloatArray, angles: FloatArray) -> FloatArray:
    out = np.empty((angles.size, 4))
    for i in range(angles.size):
        turn = quat.from_rotation_vector_one(axis * angles[i])
        out[i] = quat.normalize_one(quat.multiply_one(q_start, turn))
    return out


def choreograph(t: FloatArray, segments: Sequence[Hold | Turn], q0: FloatArray,
                position: tuple[float, float, float]) -> Motion:
    """Hand-held motion at a fixed NED ``position`` (m): the segments in order from attitude ``q0``, the
    first starting at ``t[0]`` (a grid from 0 for a scenario, from the splice's sample for a turn the simulated
    vehicle makes later), then still until the end of ``t``. Flapping off, throttle 0."""
    n = t.size
    q = np.empty((n, 4))
    omega = np.zeros((n, 3))
    current = quat.normalize(np.asarray(q0, dtype=np.float64))
    start = float(t[0]) if n else 0.0
    for segment in segments:
        inside = (t >= start) & (t < start + segment.duration)
        if isinstance(segment, Turn):
            axis = np.asarray(segment.axis, dtype=np.float64)
            axis = axis / np.linalg.norm(axis)
            s, ds, _ = smoothstep((t[inside] - start) / segment.duration)
            q[inside] = _turn_rows(current, axis, segment.angle * s)
            omega[inside] = np.outer(segment.angle * ds / segment.duration, axis)
            current = _turn_rows(current, axis, np.array([segment.angle]))[0]
        else:
            q[inside] = current
        start += segment.duration
    q[t >= start] = current
    zeros = np.zeros(n)
    pos = np.tile(np.asarray(position, dtype=np.float64), (n, 1))
    return Motion(t=t, q=q, omega=omega, centroid_pos=pos, centroid_vel=np.zeros((n, 3)),
                  centroid_acc=np.zeros((n, 3)), heave=zeros, heave_vel=zeros.copy(), heave_acc=zeros.copy(),
                  wingbeat_freq=zeros.copy(), wingbeat_phase=zeros.copy(), flap_envelope=zeros.copy(),
                  throttle=zeros.copy(), airspeed=zeros.copy(), still=np.all(omega == 0.0, axis=1))
