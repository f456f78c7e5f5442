"""Named scenarios: each turns (duration, settings, rng) into the truth :class:`Motion`.

* ``circuit`` - held still, hand launch with a run-up, climb to the cruise height, clockwise laps of
  the paper's 158 m x 78 m sports-field rectangle (rounded corners, coordinated turns, 6.5 m/s),
  descent, touchdown and ground roll, rest. Default 300 s. Scripted barometer fault mid-flight.
* ``calibration`` - hand-held, flapping off: still (gyro bias), the six accelerometer faces held
  3 s each, five tilted still orientations (so a 9-parameter fit is possible), then a slow tumble
  about six axes covering the sphere (magnetometer), still at the end.
* ``static`` - sitting still and level on a table, flapping off. Default 60 s.
* ``handlaunch`` - the same circuit, recorded from the moment the vehicle leaves the hand: flying at
  ``throw_speed`` and climbing from t = 0, no still seconds at all. Its vehicle was calibrated on an
  earlier power-up; this one's gyro bias differs by up to 1 deg/s per axis and drifts as it warms up
  (``SCENARIO_SENSORS``). Default 300 s, no barometer fault.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from backend.sim.motion import Hold, Motion, Path, Turn, choreograph, fly
from backend.sim.params import FlappingParams, FlightParams, ImuParams, SensorParams
from backend.sim.signals import SMOOTHSTEP_PEAK_SLOPE, FloatArray, cumulative_integral, ramp_schedule
from estimators import quaternion as quat

TABLE_POSITION = (0.0, 0.0, -1.0)  # NED m: where the calibration and static scenarios happen


@dataclass(frozen=True)
class ScenarioRun:
    """A scenario's truth motion, its scripted barometer fault window (start s, end s) or None, and
    when the vehicle leaves the hand (s; None when it never flies)."""

    motion: Motion
    baro_fault: tuple[float, float] | None
    launch_t: float | None = None


Scenario = Callable[[float | None, FlightParams, FlappingParams, float, np.random.Generator, float],
                    ScenarioRun]


def _time_grid(duration: float, rate: float) -> FloatArray:
    if not np.isfinite(duration) or duration <= 0.0:
        raise ValueError(f"duration must be a positive number of seconds, got {duration}")
    return np.arange(int(round(duration * rate)) + 1) / rate


# --------------------------------------------------------------------------- circuit
def corner_shape(u: FloatArray, turn_length: float, ramp: float) -> FloatArray:
    """Curvature profile of one corner, 0..1, at path length u (m) into it: raised-cosine ramps."""
    rise = 0.5 * (1.0 - np.cos(np.pi * np.clip(u / ramp, 0.0, 1.0)))
    fall = 0.5 * (1.0 - np.cos(np.pi * np.clip((turn_length - u) / ramp, 0.0, 1.0)))
    return np.minimum(rise, fall)


def rectangle_circuit(flight: FlightParams) -> Path:
    """Clockwise rounded rectangle centred on the origin, ``field_length`` north-south by
    ``field_width`` east-west (its bounding box), starting at the south end of the west leg heading
    north. Each corner turns 90 deg with peak curvature ``1 / corner_radius``."""
    radius, ramp = flight.corner_radius, flight.corner_ramp
    if ramp <= 0.0 or ramp > 0.5 * np.pi * radius:
        raise ValueError(f"corner_ramp must be in (0, pi R / 2] m, got {ramp} for R = {radius}")
    turn_length = 0.5 * np.pi * radius + ramp  # integral of the curvature = pi / 2
    u = np.linspace(0.0, turn_length, 20001)
    heading = cumulative_integral(corner_shape(u, turn_length, ramp) / radius, u[1] - u[0])
    corner = np.trapezoid(np.cos(heading), u)  # advance along the entry direction (= lateral offset)
    leg_ns, leg_ew = flight.field_length - 2.0 * corner, flight.field_width - 2.0 * corner
    if min(leg_ns, leg_ew) <= 0.0:
        raise ValueError(f"corner radius {radius} m is too large for a {flight.field_length} x "
                         f"{flight.field_width} m circuit")
    legs = np.array([leg_ns, turn_length, leg_ew, turn_length] * 2)
    bounds = np.concatenate([[0.0], np.cumsum(legs)])
    lap = bounds[-1]

    def curvature(arc: FloatArray) -> FloatArray:
        s = np.mod(arc, lap)
        segment = np.clip(np.searchsorted(bounds, s, side="right") - 1, 0, legs.size - 1)
        in_turn = segment % 2 == 1
        return np.where(in_turn, corner_shape(s - bounds[segment], turn_length, ramp) / radius, 0.0)

    return Path(start=(-0.5 * leg_ns, -0.5 * flight.field_width), heading=0.0, curvature=curvature,
                max_curvature=1.0 / radius)


def _laps(t: FloatArray, flight: FlightParams, flapping: FlappingParams, rate: float, rng: np.random.Generator,
          launch: float, launch_speed: float) -> tuple[Motion, float, float]:
    """Laps of the sports field from the hand at ``launch`` s (speed ``launch_speed`` m/s there, held still
    before it when it is later than the first sample), descent, touchdown, rest. Returns the motion and
    the end of the climb and the start of the descent (s)."""
    duration = float(t[-1])
    climb_height = flight.cruise_height - flight.launch_height
    climb_time = SMOOTHSTEP_PEAK_SLOPE * climb_height / flight.climb_rate
    descent_time = SMOOTHSTEP_PEAK_SLOPE * (flight.cruise_height - flight.ground_height) / flight.sink_rate
    roll_time = 2.0
    touchdown = duration - flight.rest_time - roll_time
    descent = touchdown - descent_time
    climb_start = launch + 1.0 if launch > 0.0 else 0.0  # thrown: climbing as it leaves the hand
    if descent < climb_start + climb_time + 10.0:
        shortest = climb_start + climb_time + 10.0 + descent_time + roll_time + flight.rest_time
        raise ValueError(f"this flight needs a duration of at least {shortest:.0f} s, got {duration}")
    height = ramp_schedule(t, flight.launch_height, [(climb_start, climb_time, flight.cruise_height),
                                                      (descent, descent_time, flight.ground_height)])
    approach = 0.7 * flight.cruise_speed
    speed = ramp_schedule(t, launch_speed, [(launch, flight.launch_duration, flight.cruise_speed),
                                            (touchdown - 8.0, 6.0, approach), (touchdown, roll_time, 0.0)])
    in_flight = 1.0 if launch <= t[0] else 0.0
    airborne = ramp_schedule(t, in_flight, [(launch, flight.launch_duration, 1.0), (touchdown - 0.5, 1.0, 0.0)])
    gusty = ramp_schedule(t, in_flight, [(launch, 5.0, 1.0), (touchdown - 5.0, 5.0, 0.0)])
    path = rectangle_circuit(flight)
    throttle_plan = ramp_schedule(t, flight.throttle_climb * in_flight,
                                  [(launch - 0.5, 1.0, flight.throttle_climb),
                                   (climb_start + climb_time - 3.0, 3.0, flight.throttle_cruise),
                                   (descent, 3.0, flight.throttle_descent),
                                   (touchdown - 3.0, 2.0, 0.0)])[0]
    turning = path.curvature(cumulative_integral(speed[0], 1.0 / rate)) / path.max_curvature
    throttle = np.clip(throttle_plan * (1.0 + flight.throttle_turn * turning * airborne[0]), 0.0, 1.0)
    motion = fly(t, path, speed, height, throttle, airborne, gusty, flight, flapping, rng)
    return motion, climb_start + climb_time, descent


def circuit(duration: float | None, flight: FlightParams, flapping: FlappingParams, rate: float,
            rng: np.random.Generator, fault_duration: float) -> ScenarioRun:
    """Take-off, laps of the sports field, landing; ``duration`` s (default 300, at least ~80)."""
    t = _time_grid(300.0 if duration is None else float(duration), rate)
    motion, climbed, descent = _laps(t, flight, flapping, rate, rng, flight.launch_time, 0.0)
    middle = 0.5 * (climbed + descent)
    fault = (middle - 0.5 * fault_duration, middle + 0.5 * fault_duration)
    return ScenarioRun(motion=motion, baro_fault=fault, launch_t=flight.launch_time)


def handlaunch(duration: float | None, flight: FlightParams, flapping: FlappingParams, rate: float,
               rng: np.random.Generator, fault_duration: float) -> ScenarioRun:
    """The circuit recorded from the throw on: in flight at ``throw_speed`` from t = 0 (default 300 s)."""
    t = _time_grid(300.0 if duration is None else float(duration), rate)
    motion, _, _ = _laps(t, flight, flapping, rate, rng, 0.0, flight.throw_speed)
    return ScenarioRun(motion=motion, baro_fault=None, launch_t=0.0)


# --------------------------------------------------------------------------- hand-held
X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
QUARTER, HALF, FULL = 0.5 * np.pi, np.pi, 2.0 * np.pi
ACCEL_FACES: tuple[Hold | Turn, ...] = (
    # six accelerometer faces from level (right side down, upside down, left side down, level, nose up,
    # nose down, level), each held 3 s
    Turn(X, QUARTER, 2.5), Hold(3.0), Turn(X, QUARTER, 2.5), Hold(3.0), Turn(X, QUARTER, 2.5), Hold(3.0),
    Turn(X, QUARTER, 2.5), Hold(3.0), Turn(Y, QUARTER, 2.5), Hold(3.0), Turn(Y, HALF, 4.0), Hold(3.0),
    Turn(Y, QUARTER, 2.5), Hold(3.0),
)
MAG_TUMBLE: tuple[Hold | Turn, ...] = (
    # slow tumble for the magnetometer: full turns about six axes (45 deg/s mean), back where it started
    Turn(Z, FULL, 8.0), Turn(X, FULL, 8.0), Turn(Y, FULL, 8.0), Turn((1.0, 1.0, 1.0), FULL, 8.0),
    Turn((1.0, -1.0, 0.0), FULL, 8.0), Turn((0.0, 1.0, -1.0), FULL, 8.0),
)
MAG_TURNS: tuple[Hold | Turn, ...] = (
    # the tumble the simulated vehicle turns itself through when asked (backend.sim.vehicle.TURNS): MAG_TUMBLE
    # and full turns about six more axes, so a compass calibration's sphere coverage passes 0.9
    *MAG_TUMBLE, Turn((1.0, 0.0, 1.0), FULL, 8.0), Turn((0.0, 1.0, 1.0), FULL, 8.0),
    Turn((1.0, 1.0, 0.0), FULL, 8.0), Turn((-1.0, 1.0, 1.0), FULL, 8.0), Turn((1.0, -1.0, 1.0), FULL, 8.0),
    Turn((1.0, 1.0, -1.0), FULL, 8.0),
)
CALIBRATION_SEGMENTS: tuple[Hold | Turn, ...] = (
    Hold(5.0),  # gyro bias: still and level
    *ACCEL_FACES,
    # tilted still orientations for the 9-parameter fit
    Turn(X, 0.25 * np.pi, 2.0), Hold(3.0), Turn(Y, 0.25 * np.pi, 2.0), Hold(3.0),
    Turn(X, -0.5 * np.pi, 2.0), Hold(3.0), Turn(Y, -0.5 * np.pi, 2.0), Hold(3.0),
    Turn(X, 0.75 * np.pi, 3.0), Hold(3.0),
    *MAG_TUMBLE,
    Hold(3.0),
)
CALIBRATION_HEADING = 0.5  # rad, initial yaw of the calibration and static scenarios


def calibration(duration: float | None, flight: FlightParams, flapping: FlappingParams, rate: float,
                rng: np.random.Generator, fault_duration: float) -> ScenarioRun:
    """The calibration choreography (about 120 s); a longer ``duration`` holds still at the end,
    a shorter one cuts it."""
    natural = sum(segment.duration for segment in CALIBRATION_SEGMENTS)
    t = _time_grid(natural if duration is None else float(duration), rate)
    q0 = quat.from_euler(0.0, 0.0, CALIBRATION_HEADING)
    return ScenarioRun(motion=choreograph(t, CALIBRATION_SEGMENTS, q0, TABLE_POSITION), baro_fault=None)


def static(duration: float | None, flight: FlightParams, flapping: FlappingParams, rate: float,
           rng: np.random.Generator, fault_duration: float) -> ScenarioRun:
    """Still and level on a table for ``duration`` s (default 60)."""
    t = _time_grid(60.0 if duration is None else float(duration), rate)
    q0 = quat.from_euler(0.0, 0.0, CALIBRATION_HEADING)
    return ScenarioRun(motion=choreograph(t, (), q0, TABLE_POSITION), baro_fault=None)


SCENARIOS: dict[str, Scenario] = {"circuit": circuit, "calibration": calibration, "static": static,
                                  "handlaunch": handlaunch}
"""Scenario name -> function ``(duration, flight, flapping, imu_rate, rng, fault_duration)``."""

SCENARIO_SENSORS: dict[str, SensorParams] = {
    "handlaunch": SensorParams(imu=ImuParams(gyro_turn_on=float(np.radians(1.0)),
                                             gyro_drift=float(np.radians(0.05)) / 60.0)),
}
"""The sensors a scenario flies with unless ``simulate(sensors=...)`` says otherwise (else the defaults):
the hand-launched vehicle's gyro bias is up to 1 deg/s per axis off its calibration and drifts by up
to 0.05 deg/s per minute (a warm-up), besides the random walk every gyro has."""
