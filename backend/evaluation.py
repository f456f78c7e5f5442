"""Fly a simulated scenario through the whole estimator pipeline and score it against the truth.

The procedure is the paper's: calibrate first (the same simulated vehicle - same seed - flies the
``calibration`` scenario: accelerometer and magnetometer fits; the gyro bias from the still seconds
before launch), then run the pipeline over the flight and compare with the simulator's truth:

* attitude: roll / pitch / yaw RMS error (deg) against the true body attitude;
* position: horizontal and vertical RMS error (m) against the system centroid (what the estimator must
  estimate: ESTIMATORS.md section 3), in the truth's NED frame;
* the periodic-equivalent correction: the vertical RMS of the same run with the correction off;
* the scripted barometer fault: delay from its start to the switch to GPS height, and the vertical
  error inside the fault window.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from backend.sim import SimResult, simulate
from estimators import quaternion
from estimators.attitude import AttitudeSettings
from estimators.calibration import CalibrationResult, calibrate_accel, calibrate_gyro, calibrate_mag
from estimators.geodesy import lla_to_ned
from estimators.pipeline import PipelineSettings, StateTrack, run_pipeline
from estimators.position import HEIGHT_SOURCES

SETTLE_TIME = 5.0  # s after the first estimate excluded from the scores (initial convergence)
GYRO_CALIBRATION_TIME = 4.0  # s of still samples at the start of the flight used for the gyro bias


@dataclass(frozen=True, slots=True)
class Calibrations:
    """The three fitted calibrations of one simulated vehicle."""

    gyro: CalibrationResult
    accel: CalibrationResult
    mag: CalibrationResult


@dataclass(frozen=True, slots=True)
class Evaluation:
    """Scores of one run (angles deg, distances m, times s)."""

    scenario: str
    seed: int
    duration: float
    roll_rms: float
    pitch_rms: float
    yaw_rms: float
    horizontal_rms: float
    vertical_rms: float
    vertical_rms_without_periodic: float
    climb_rms: float
    climb_rms_without_periodic: float
    baro_fault: tuple[float, float] | None
    switch_delay: float | None
    fault_vertical_max: float | None
    calibrations: Calibrations
    seconds_estimated: float

    @property
    def periodic_gain(self) -> float:
        """Fraction of the vertical position RMS error removed by the periodic-equivalent correction."""
        return 1.0 - self.vertical_rms / self.vertical_rms_without_periodic

    @property
    def periodic_climb_gain(self) -> float:
        """Fraction of the vertical velocity RMS error removed by the periodic-equivalent correction."""
        return 1.0 - self.climb_rms / self.climb_rms_without_periodic


def calibrate_vehicle(flight: SimResult) -> Calibrations:
    """Fit accelerometer and magnetometer on the same vehicle's calibration run, the gyro bias on the
    still start of ``flight``."""
    cal = simulate("calibration", seed=flight.seed).sensors
    accel = calibrate_accel(cal.accel, t=cal.imu_t)
    mag = calibrate_mag(cal.mag, units="gauss")
    log = flight.sensors
    still = log.imu_t < log.imu_t[0] + GYRO_CALIBRATION_TIME
    gyro = calibrate_gyro(log.imu_t[still], log.gyro[still], accel.apply(log.accel[still]))
    for result in (gyro, accel, mag):
        if not result.accepted:
            raise RuntimeError(f"{result.sensor} calibration refused: {result.reason}")
    return Calibrations(gyro, accel, mag)


def pipeline_settings(flight: SimResult, cal: Calibrations, **changes: object) -> PipelineSettings:
    """The settings a user would fly this vehicle with: its calibrations and the local declination."""
    settings = PipelineSettings(attitude=AttitudeSettings(declination=flight.truth.declination),
                                gyro_calibration=cal.gyro, accel_calibration=cal.accel,
                                mag_calibration=cal.mag)
    return dataclasses.replace(settings, **changes)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _errors(flight: SimResult, track: StateTrack) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per estimate: Euler error (deg, (N, 3)), centroid position and velocity errors (m, m/s, (N, 3)),
    and the score mask.

    Horizontal position is absolute: our NED origin (the first GPS fix) is placed in the truth's frame.
    Height is relative to the ground before launch, as the barometer knows it (a GCS's home): both our
    height and the truth are zeroed by their mean difference over the still seconds before launch.
    """
    truth = flight.truth
    idx = np.searchsorted(truth.t, track.t)
    euler = np.degrees(quaternion.wrap_angle(quaternion.to_euler(track.q) - quaternion.to_euler(truth.q[idx])))
    offset = lla_to_ned(track.origin_lla, truth.origin_lla)
    on_ground = truth.still[idx] & (track.t < track.t[0] + GYRO_CALIBRATION_TIME)
    offset[2] = np.mean(truth.pos_ned[idx[on_ground], 2] - track.pos_ned[on_ground, 2])
    position = track.pos_ned + offset - truth.centroid_pos_ned[idx]
    velocity = track.vel_ned - truth.centroid_vel_ned[idx]
    return euler, position, velocity, track.t >= track.t[0] + SETTLE_TIME


def evaluate(flight: SimResult) -> Evaluation:
    """Calibrate, run the pipeline with and without the periodic correction, score against truth."""
    import time

    cal = calibrate_vehicle(flight)
    started = time.perf_counter()
    track = run_pipeline(flight.sensors, pipeline_settings(flight, cal))
    seconds = time.perf_counter() - started
    euler, position, velocity, mask = _errors(flight, track)
    plain = run_pipeline(flight.sensors, pipeline_settings(flight, cal, periodic=None))
    _, plain_position, plain_velocity, _ = _errors(flight, plain)

    fault = flight.truth.baro_fault
    switch_delay = fault_max = None
    if fault is not None:
        to_gps = track.position.switch_t[track.position.switch_to == HEIGHT_SOURCES.index("gps")]
        after = to_gps[to_gps >= fault[0] - 1.0]
        switch_delay = float(after[0] - fault[0]) if after.size else float("inf")
        inside = (track.t >= fault[0]) & (track.t <= fault[1])
        fault_max = float(np.max(np.abs(position[inside, 2]))) if inside.any() else None
    return Evaluation(
        scenario=flight.scenario, seed=flight.seed, duration=float(track.t[-1] - track.t[0]),
        roll_rms=_rms(euler[mask, 0]), pitch_rms=_rms(euler[mask, 1]), yaw_rms=_rms(euler[mask, 2]),
        horizontal_rms=_rms(np.hypot(position[mask, 0], position[mask, 1])),
        vertical_rms=_rms(position[mask, 2]), vertical_rms_without_periodic=_rms(plain_position[mask, 2]),
        climb_rms=_rms(velocity[mask, 2]), climb_rms_without_periodic=_rms(plain_velocity[mask, 2]),
        baro_fault=fault, switch_delay=switch_delay, fault_vertical_max=fault_max, calibrations=cal,
        seconds_estimated=seconds)


def format_report(ev: Evaluation) -> str:
    """The accuracy table, with the acceptance bar of issue 2 beside each figure."""
    rows = [
        ("roll RMS", f"{ev.roll_rms:.2f} deg", "<= 1.0 deg"),
        ("pitch RMS", f"{ev.pitch_rms:.2f} deg", "<= 1.0 deg"),
        ("yaw RMS", f"{ev.yaw_rms:.2f} deg", "<= 2.0 deg"),
        ("horizontal position RMS", f"{ev.horizontal_rms:.2f} m", "<= 1.0 m"),
        ("vertical position RMS", f"{ev.vertical_rms:.3f} m", "<= 0.5 m"),
        ("  without the periodic correction", f"{ev.vertical_rms_without_periodic:.3f} m", ""),
        ("  cut by the periodic correction", f"{100 * ev.periodic_gain:.0f} %", ">= 30 %"),
        ("vertical velocity RMS", f"{ev.climb_rms:.3f} m/s", ""),
        ("  without the periodic correction", f"{ev.climb_rms_without_periodic:.3f} m/s", ""),
        ("  cut by the periodic correction", f"{100 * ev.periodic_climb_gain:.0f} %", ""),
    ]
    if ev.baro_fault is not None:
        rows.append(("baro fault -> GPS height after", f"{ev.switch_delay:.2f} s", "<= 1.0 s"))
        rows.append(("max vertical error during the fault", f"{ev.fault_vertical_max:.2f} m", "<= 1.5 m"))
    cal = ev.calibrations
    rows += [
        ("gyro bias (calibrated)", " ".join(f"{np.degrees(b):+.3f}" for b in cal.gyro.offset) + " deg/s", ""),
        ("accel fit RMS", f"{cal.accel.fitness:.4f} {cal.accel.units}", "< 0.32"),
        ("mag fit RMS", f"{1000 * cal.mag.fitness:.2f} mG", "<= 16 mG"),
    ]
    width = max(len(r[0]) for r in rows)
    lines = [f"{ev.scenario} (seed {ev.seed}), {ev.duration:.0f} s of flight estimated in "
             f"{ev.seconds_estimated:.2f} s", ""]
    lines += [f"  {name:<{width}}  {value:>20}  {bar}" for name, value, bar in rows]
    return "\n".join(lines)
