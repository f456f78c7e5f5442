"""What the simulated vehicle flies when the operator picks a mode, and the turns it makes when asked to
calibrate itself: each builds a new truth :class:`~backend.sim.motion.Motion` from sample ``i`` of the
motion flown so far to the end of its time grid, and :func:`splice` joins the two.

Phases (NED metres about the origin, heights of the centroid above it, ``FlightParams`` for speeds,
heights and radii):

========== =====================================================================================
phase       flight from the state at the splice
========== =====================================================================================
LEVEL       wings level on the current track, holding the current height at cruise speed (MANUAL,
            STABILIZE: the sticks centred)
TAKEOFF     from the ground or hand: run-up to cruise speed and climb; in the air: climb. Straight
            on to ``cruise_height``, then a loiter circle there (ArduPlane's TAKEOFF mode)
CRUISE      laps of the paper's circuit (``field_length`` x ``field_width`` rounded rectangle, clockwise)
            starting where it is, along its track, at ``cruise_height``
LOITER      a clockwise circle of ``corner_radius`` entered where it is (its centre that far to the
            right), holding the current height
RTL         a turn towards home, straight to it, then a loiter circle about home at ``cruise_height``
LAND        straight ahead: descent at ``sink_rate`` to ``ground_height``, touchdown, 2 s ground roll,
            throttle cut; at rest after it
REST        still where it is (on the ground, no mode flies it)
========== =====================================================================================

Continuity: :func:`splice` cross-fades the old motion into the new over ``blend`` s with a septic
smoothstep weight ``w`` - positions, velocities, accelerations by the product rule (so acceleration stays
the second derivative of position), attitude through the ZYX Euler angles and their rates (so the body
rate stays the kinematic rate of the attitude), the wingbeat phase continuing (the new flight starts from
the old phase). Turns (:func:`turn_motion`) start from rest and need no blend.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from backend.sim.motion import Hold, Motion, Path, Turn, body_to_euler_rates, choreograph, euler_rates_to_body, fly
from backend.sim.params import FlappingParams, FlightParams
from backend.sim.scenarios import corner_shape, rectangle_circuit
from backend.sim.signals import (
    SMOOTHSTEP_PEAK_SLOPE,
    Deriv,
    FloatArray,
    add,
    cumulative_integral,
    product,
    ramp_schedule,
    smoothstep,
)
from estimators import quaternion as quat

PHASES = ("LEVEL", "TAKEOFF", "CRUISE", "LOITER", "RTL", "LAND", "REST")
BLEND_S = 3.0  # s over which a new phase takes over from the motion flown
FLYING_AIRSPEED = 1.0  # m/s: faster through the air counts as flying
ROLL_S = 2.0  # s of ground roll after touchdown


@dataclass(frozen=True)
class State:
    """The truth at one sample: time s, centroid north/east m and height m (up), ground speed m/s, track
    rad (from north, clockwise; the yaw when at rest), whether it flies, throttle 0..1, unwrapped
    wingbeat phase rad."""

    t: float
    north: float
    east: float
    height: float
    speed: float
    track: float
    flying: bool
    throttle: float
    phase: float


def state_at(motion: Motion, i: int) -> State:
    """The :class:`State` of ``motion`` at sample ``i``."""
    p, v = motion.centroid_pos[i], motion.centroid_vel[i]
    speed = float(math.hypot(v[0], v[1]))
    yaw = float(quat.to_euler(motion.q[i:i + 1])[0, 2])
    track = float(math.atan2(v[1], v[0])) if speed > 0.5 else yaw
    return State(t=float(motion.t[i]), north=float(p[0]), east=float(p[1]), height=float(-p[2]), speed=speed,
                 track=track, flying=bool(motion.airspeed[i] > FLYING_AIRSPEED), throttle=float(motion.throttle[i]),
                 phase=float(motion.wingbeat_phase[i]))


def _constant(kappa: float) -> Path:
    return Path(start=(0.0, 0.0), heading=0.0, curvature=lambda arc: np.full_like(arc, kappa),
                max_curvature=abs(kappa))


def _arcs(t: FloatArray, speed: Deriv) -> FloatArray:
    return cumulative_integral(speed[0], float(t[1] - t[0]))


def _loiter_after(arc0: float, radius: float, ramp: float):  # noqa: ANN202 - a curvature function
    """Curvature (1/m) of a path straight until arc length ``arc0`` m, then ramping into a clockwise circle."""
    return lambda arc: np.where(arc > arc0, 0.5 * (1.0 - np.cos(np.pi * np.clip((arc - arc0) / ramp, 0.0, 1.0))),
                                0.0) / radius


def _turn_curvature(angle: float, radius: float, ramp: float) -> tuple[float, float, float]:
    """(length m, peak curvature 1/m signed, ramp m) of a smooth turn by ``angle`` rad (positive right)."""
    if abs(angle) * radius >= ramp:
        return abs(angle) * radius + ramp, math.copysign(1.0 / radius, angle), ramp
    length = 2.0 * ramp  # a small turn: full ramps, lower peak
    return length, angle / ramp, ramp


def _path_end(start: tuple[float, float], heading: float, length: float, kappa: float, ramp: float,
              ) -> tuple[float, float, float]:
    """Where a smooth turn of ``length`` m (peak ``kappa``) from ``start`` heading ``heading`` ends: N, E, heading."""
    u = np.linspace(0.0, length, 2001)
    h = heading + cumulative_integral(kappa * corner_shape(u, length, ramp), u[1] - u[0])
    du = u[1] - u[0]
    return (start[0] + float(np.trapezoid(np.cos(h), dx=du)), start[1] + float(np.trapezoid(np.sin(h), dx=du)),
            float(h[-1]))


def _home_path(s: State, home: tuple[float, float], radius: float, ramp: float) -> Path:
    """Turn onto the line passing ``radius`` m left of home, straight along it, then the clockwise circle about
    home (its ramp-in centred where the line touches the circle)."""
    turn, length, kappa, end = 0.0, 2.0 * ramp, 0.0, (s.north, s.east, s.track)
    straight = 0.0
    for _ in range(8):  # the turn moves the vehicle, so the heading is solved for a few times
        dn, de = home[0] - end[0], home[1] - end[1]
        distance = max(math.hypot(dn, de), radius)
        heading = math.atan2(de, dn) - math.asin(radius / distance)  # home to the right by the radius
        turn += math.remainder(heading - end[2], 2.0 * math.pi)
        length, kappa, _ = _turn_curvature(turn, radius, ramp)
        end = _path_end((s.north, s.east), s.track, length, kappa, ramp)
        straight = math.sqrt(max(distance**2 - radius**2, 0.0))
    loiter = _loiter_after(length + max(straight - 0.5 * ramp, 0.0), radius, ramp)
    turn_length = length

    def curvature(arc: FloatArray) -> FloatArray:
        in_turn = kappa * corner_shape(np.clip(arc, 0.0, turn_length), turn_length, ramp)
        return np.where(arc < turn_length, in_turn, loiter(arc))

    return Path(start=(s.north, s.east), heading=s.track, curvature=curvature, max_curvature=1.0 / radius)


def phase_motion(phase: str, motion: Motion, i: int, flight: FlightParams, flapping: FlappingParams,
                 rng: np.random.Generator, home: tuple[float, float] = (0.0, 0.0)) -> Motion:
    """The motion of ``phase`` (one of :data:`PHASES`) from sample ``i`` of ``motion`` to the end of its grid
    (samples ``i`` on); ``home`` is the north, east m RTL returns to."""
    if phase not in PHASES:
        raise ValueError(f"unknown phase {phase!r}; one of {PHASES}")
    s = state_at(motion, i)
    t = motion.t[i:]
    if phase == "REST" or (not s.flying and phase not in ("TAKEOFF",)):
        q0 = motion.q[i]
        pos = tuple(float(x) for x in motion.centroid_pos[i])
        return choreograph(t, (), q0, pos)  # type: ignore[arg-type]
    t0, radius, ramp = s.t, flight.corner_radius, flight.corner_ramp
    launch = not s.flying
    cruise = flight.cruise_speed
    ramps_speed: list[tuple[float, float, float]] = [(t0, BLEND_S, cruise)]
    if launch:
        ramps_speed = [(t0 + 1.0, flight.launch_duration, cruise)]
    target_height = {"LEVEL": s.height, "LOITER": s.height, "LAND": flight.ground_height}.get(phase,
                                                                                          flight.cruise_height)
    dh = target_height - s.height
    rate = flight.climb_rate if dh > 0.0 else flight.sink_rate
    climb_start = t0 + (2.0 if launch else 1.0)
    climb_time = max(SMOOTHSTEP_PEAK_SLOPE * abs(dh) / rate, 1.0)
    height = ramp_schedule(t, s.height, [(climb_start, climb_time, target_height)])
    throttle_target = flight.throttle_climb if dh > 1.0 else flight.throttle_descent if dh < -1.0 \
        else flight.throttle_cruise
    throttle_ramps = [(t0 + (0.5 if launch else 0.0), 1.0 if launch else BLEND_S, throttle_target)]
    if dh > 1.0:
        throttle_ramps.append((climb_start + climb_time - 3.0, 3.0, flight.throttle_cruise))
    airborne = ramp_schedule(t, 1.0, []) if not launch else ramp_schedule(t, 0.0, [(t0 + 1.0,
                                                                                    flight.launch_duration, 1.0)])
    gusty = ramp_schedule(t, 1.0, []) if not launch else ramp_schedule(t, 0.0, [(t0 + 1.0, 5.0, 1.0)])
    if phase == "LAND":
        touchdown = climb_start + climb_time
        ramps_speed = [(t0, 4.0, 0.7 * cruise), (touchdown, ROLL_S, 0.0)]
        airborne = ramp_schedule(t, 1.0, [(touchdown - 0.5, 1.0, 0.0)])
        gusty = ramp_schedule(t, 1.0, [(max(touchdown - 5.0, t0), min(5.0, touchdown - t0), 0.0)])
        throttle_ramps = [(t0, 3.0, flight.throttle_descent), (max(touchdown - 3.0, t0 + 3.0), 2.0, 0.0)]
    speed = ramp_schedule(t, s.speed, ramps_speed)
    throttle = np.clip(ramp_schedule(t, s.throttle, throttle_ramps)[0], 0.0, 1.0)
    if phase in ("LEVEL", "LAND"):
        path = _constant(0.0)
    elif phase == "LOITER":
        path = Path(start=(0.0, 0.0), heading=0.0, curvature=_loiter_after(0.0, radius, ramp),
                    max_curvature=1.0 / radius)
    elif phase == "TAKEOFF":
        arcs = _arcs(t, speed)
        climbed = float(np.interp(climb_start + climb_time, t, arcs))
        path = Path(start=(0.0, 0.0), heading=0.0, curvature=_loiter_after(climbed, radius, ramp),
                    max_curvature=1.0 / radius)
    elif phase == "CRUISE":
        path = rectangle_circuit(flight)
    else:  # RTL
        path = _home_path(s, home, radius, ramp)
    path = replace(path, start=(s.north, s.east), heading=s.track)
    return fly(t, path, speed, height, throttle, airborne, gusty, flight, flapping, rng, phase0=s.phase)


def turn_motion(segments: Sequence[Hold | Turn], motion: Motion, i: int) -> Motion:
    """Hand-held ``segments`` from sample ``i`` of ``motion`` (at rest there: its attitude and place), then still."""
    pos = tuple(float(x) for x in motion.centroid_pos[i])
    return choreograph(motion.t[i:], segments, motion.q[i], pos)  # type: ignore[arg-type]


def _cross_fade(old: Deriv, new: Deriv, w: Deriv) -> Deriv:
    """``old + w (new - old)`` with derivatives; ``w`` broadcasts against the signals."""
    diff = (new[0] - old[0], new[1] - old[1], new[2] - old[2])
    return add(old, product(w, diff))


def splice(old: Motion, new: Motion, i: int, blend: float = BLEND_S) -> Motion:
    """``old`` up to sample ``i``, then ``new`` (samples ``i`` on, as :func:`phase_motion` makes them),
    cross-faded over ``blend`` s (0: joined as they are, for a new motion starting from rest)."""
    n = old.t.size - i
    if new.t.size != n:
        raise ValueError(f"the new motion has {new.t.size} samples, the grid from {i} on {n}")
    m = min(int(np.searchsorted(old.t, old.t[i] + blend, side="right")) - i, n) if blend > 0.0 else 0
    end = i + m  # the cross-fade covers samples i .. end - 1; the new motion alone from end on
    x, dx, ddx = smoothstep((old.t[i:end] - old.t[i]) / blend) if m else (np.zeros(0),) * 3
    w = (x, dx / blend, ddx / blend**2) if m else (x, dx, ddx)  # of time
    w3 = tuple(x[:, None] for x in w)
    centroid = _cross_fade((old.centroid_pos[i:end], old.centroid_vel[i:end], old.centroid_acc[i:end]),
                           (new.centroid_pos[:m], new.centroid_vel[:m], new.centroid_acc[:m]),
                           w3)  # type: ignore[arg-type]
    heave = _cross_fade((old.heave[i:end], old.heave_vel[i:end], old.heave_acc[i:end]),
                        (new.heave[:m], new.heave_vel[:m], new.heave_acc[:m]), w)
    e_old, e_new = quat.to_euler(old.q[i:end]), quat.to_euler(new.q[:m])
    r_old, r_new = body_to_euler_rates(e_old, old.omega[i:end]), body_to_euler_rates(e_new, new.omega[:m])
    diff = e_new - e_old
    diff[:, 0] = np.unwrap(quat.wrap_angle(diff[:, 0]))
    diff[:, 2] = np.unwrap(quat.wrap_angle(diff[:, 2]))
    euler = e_old + w3[0] * diff
    rates = r_old + w3[0] * (r_new - r_old) + w3[1] * diff
    q = quat.from_euler(euler[:, 0], euler[:, 1], euler[:, 2])
    q = np.where(q[:, :1] < 0.0, -q, q)
    omega = euler_rates_to_body(euler, rates)

    def join(a: FloatArray, faded: FloatArray, b: FloatArray) -> FloatArray:
        return np.concatenate([a[:i], faded, b[m:]])

    def fade(a: FloatArray, b: FloatArray) -> FloatArray:
        return join(a, a[i:end] + w[0] * (b[:m] - a[i:end]), b)

    return Motion(t=old.t, q=join(old.q, q, new.q), omega=join(old.omega, omega, new.omega),
                  centroid_pos=join(old.centroid_pos, centroid[0], new.centroid_pos),
                  centroid_vel=join(old.centroid_vel, centroid[1], new.centroid_vel),
                  centroid_acc=join(old.centroid_acc, centroid[2], new.centroid_acc),
                  heave=join(old.heave, heave[0], new.heave), heave_vel=join(old.heave_vel, heave[1], new.heave_vel),
                  heave_acc=join(old.heave_acc, heave[2], new.heave_acc),
                  wingbeat_freq=fade(old.wingbeat_freq, new.wingbeat_freq),
                  wingbeat_phase=fade(old.wingbeat_phase, new.wingbeat_phase),
                  flap_envelope=fade(old.flap_envelope, new.flap_envelope),
                  throttle=fade(old.throttle, new.throttle), airspeed=fade(old.airspeed, new.airspeed),
                  still=join(old.still, new.still[:m] & old.still[i:end], new.still))
