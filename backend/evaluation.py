"""Fly a simulated scenario through the whole estimator pipeline and score it against the truth.

The procedure is the paper's: calibrate first (the same simulated vehicle - same seed - flies the
``calibration`` scenario: accelerometer and magnetometer fits; the gyro bias from the still seconds
before launch, or, for a flight recorded from the throw on (``handlaunch``), from the calibration
run's still start, which this power-up's bias has since left), then run the pipeline over the flight
and compare with the simulator's truth:

* attitude: roll / pitch / yaw, inclination and heading (BROAD's definitions) RMS error (deg) against
  the true body attitude, from ``SETTLE_TIME`` after the first estimate, or for a flight that starts
  in the air from ``IN_FLIGHT_SETTLE`` after the launch (the gyro bias has to be learned in flight);
* gyro bias: the largest per-axis error of the calibrated-and-estimated bias against the truth (deg/s)
  at ``BIAS_TIMES`` after the launch (issue 9's bar: < 0.05 deg/s at ``BIAS_DEADLINE``), each body axis's
  error there, and the largest from ``BIAS_DEADLINE`` on (the simulated gyro's bias random walk keeps that
  one above 0.05 deg/s even for an ideal filter fed these references: README, "handlaunch");
* position: horizontal and vertical RMS error (m) against the system centroid (what the estimator must
  estimate: ESTIMATORS.md section 3), in the truth's NED frame;
* the periodic-equivalent correction: the vertical RMS of the same run with the correction off, and the
  RMS of the height estimate in the wingbeat band (``WINGBEAT_BAND`` Hz) with and without it (the bars
  decided for issue 2: vertical velocity RMS cut >= 50 %, the wingbeat band of the height removed,
  vertical position <= 0.5 m);
* the scripted barometer fault: delay from its start to the switch to GPS height, and the vertical
  error inside the fault window.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy import signal

from backend.sim import SimResult, simulate
from estimators import quaternion
from estimators.attitude import AttitudeSettings
from estimators.calibration import CalibrationResult, calibrate_accel, calibrate_gyro, calibrate_mag
from estimators.geodesy import lla_to_ned
from estimators.metrics import attitude_errors
from estimators.pipeline import PipelineSettings, StateTrack, run_pipeline
from estimators.position import HEIGHT_SOURCES

SETTLE_TIME = 5.0  # s after the first estimate excluded from the scores (initial convergence)
IN_FLIGHT_SETTLE = 60.0  # s after the launch excluded from the scores of a flight that starts in the air
GYRO_CALIBRATION_TIME = 4.0  # s of still samples at the start of the flight used for the gyro bias
BIAS_TIMES = (10.0, 30.0, 60.0, 90.0, 120.0, 180.0, 240.0)  # s after the launch: bias error reported
BIAS_DEADLINE = 120.0  # s after the launch from which the bias error is held to its bar
WINGBEAT_BAND = (3.0, 6.0)  # Hz: the flapping band (Phoenix 3-5 Hz) and its neighbourhood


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
    inclination_rms: float
    heading_rms: float
    scored_from: float  # s, the first time scored
    bias_error: tuple[tuple[float, float], ...]  # (s after the launch, largest per-axis error deg/s)
    bias_error_after_deadline: float  # deg/s, the largest per-axis error from BIAS_DEADLINE on
    bias_axis_error: tuple[float, float, float] | None  # deg/s, body x, y, z error (estimate - truth) at BIAS_DEADLINE
    bias_converged_at: float | None  # s after the launch the bias was first reported converged
    horizontal_rms: float
    vertical_rms: float
    vertical_rms_without_periodic: float
    height_band_rms: float  # m, our height estimate in the WINGBEAT_BAND
    height_band_rms_without_periodic: float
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
    def periodic_band_gain(self) -> float:
        """Fraction of the height estimate's wingbeat-band RMS removed by the periodic-equivalent correction."""
        return 1.0 - self.height_band_rms / self.height_band_rms_without_periodic

    @property
    def periodic_climb_gain(self) -> float:
        """Fraction of the vertical velocity RMS error removed by the periodic-equivalent correction."""
        return 1.0 - self.climb_rms / self.climb_rms_without_periodic


def calibrate_vehicle(flight: SimResult) -> Calibrations:
    """Fit accelerometer and magnetometer on the same vehicle's calibration run, the gyro bias on the
    still start of ``flight``, or of the calibration run when the flight starts in the air."""
    cal = simulate("calibration", seed=flight.seed).sensors
    accel = calibrate_accel(cal.accel, t=cal.imu_t)
    mag = calibrate_mag(cal.mag, units="gauss")
    log = cal if starts_in_flight(flight) else flight.sensors
    still = log.imu_t < log.imu_t[0] + GYRO_CALIBRATION_TIME
    gyro = calibrate_gyro(log.imu_t[still], log.gyro[still], accel.apply(log.accel[still]))
    for result in (gyro, accel, mag):
        if not result.accepted:
            raise RuntimeError(f"{result.sensor} calibration refused: {result.reason}")
    return Calibrations(gyro, accel, mag)


def starts_in_flight(flight: SimResult) -> bool:
    """Whether the recording has no still seconds before the launch to learn the gyro bias on."""
    launch = flight.truth.launch_t
    return launch is not None and launch < flight.truth.t[0] + GYRO_CALIBRATION_TIME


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
    height and the truth are zeroed by their mean difference over the still seconds before launch (over
    the first seconds of a flight that starts in the air: the home is where the recording starts).
    """
    truth = flight.truth
    idx = np.searchsorted(truth.t, track.t)
    euler = np.degrees(quaternion.wrap_angle(quaternion.to_euler(track.q) - quaternion.to_euler(truth.q[idx])))
    offset = lla_to_ned(track.origin_lla, truth.origin_lla)
    home = track.t < track.t[0] + GYRO_CALIBRATION_TIME
    if not starts_in_flight(flight):
        home &= truth.still[idx]
    offset[2] = np.mean(truth.pos_ned[idx[home], 2] - track.pos_ned[home, 2])
    position = track.pos_ned + offset - truth.centroid_pos_ned[idx]
    velocity = track.vel_ned - truth.centroid_vel_ned[idx]
    return euler, position, velocity, track.t >= _scored_from(flight, track)


def band_rms(t: np.ndarray, x: np.ndarray, band: tuple[float, float] = WINGBEAT_BAND) -> float:
    """RMS of ``x`` (sampled at ``t``, s, about uniformly) in the frequency band ``band`` (Hz): a zero-phase
    4th-order Butterworth band-pass."""
    fs = 1.0 / float(np.median(np.diff(t)))
    sos = signal.butter(4, band, btype="bandpass", fs=fs, output="sos")
    return _rms(signal.sosfiltfilt(sos, x - np.mean(x)))


def _scored_from(flight: SimResult, track: StateTrack) -> float:
    if starts_in_flight(flight):
        return max(float(track.t[0]) + SETTLE_TIME, float(flight.truth.launch_t) + IN_FLIGHT_SETTLE)
    return float(track.t[0]) + SETTLE_TIME


def bias_errors(flight: SimResult, track: StateTrack, cal: Calibrations) -> np.ndarray:
    """Per estimate, the error of the gyro bias the pipeline applies (calibrated offset + its in-flight
    estimate) against the true bias, rad/s body (N, 3)."""
    idx = np.searchsorted(flight.truth.t, track.t)
    return cal.gyro.offset + track.gyro_bias - flight.truth.gyro_bias[idx]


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

    launch = flight.truth.launch_t if flight.truth.launch_t is not None else float(track.t[0])
    axes = np.degrees(bias_errors(flight, track, cal))
    worst = np.max(np.abs(axes), axis=1)
    since = track.t - launch
    at_deadline = None
    if since[-1] >= BIAS_DEADLINE:
        at_deadline = tuple(float(x) for x in axes[np.searchsorted(since, BIAS_DEADLINE)])
    bias_error = tuple((float(s), float(worst[np.searchsorted(since, s)])) for s in BIAS_TIMES
                       if s <= since[-1])
    late = since >= BIAS_DEADLINE
    converged = since[track.bias_converged]
    idx = np.searchsorted(flight.truth.t, track.t)
    broad = attitude_errors(track.q[mask], flight.truth.q[idx[mask]])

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
        inclination_rms=_rms(np.degrees(broad["inclination"])), heading_rms=_rms(np.degrees(broad["heading"])),
        scored_from=_scored_from(flight, track), bias_error=bias_error,
        bias_error_after_deadline=float(np.max(worst[late])) if late.any() else float("nan"),
        bias_axis_error=at_deadline,
        bias_converged_at=float(converged[0]) if converged.size else None,
        horizontal_rms=_rms(np.hypot(position[mask, 0], position[mask, 1])),
        vertical_rms=_rms(position[mask, 2]), vertical_rms_without_periodic=_rms(plain_position[mask, 2]),
        height_band_rms=band_rms(track.t[mask], track.pos_ned[mask, 2]),
        height_band_rms_without_periodic=band_rms(plain.t[mask], plain.pos_ned[mask, 2]),
        climb_rms=_rms(velocity[mask, 2]), climb_rms_without_periodic=_rms(plain_velocity[mask, 2]),
        baro_fault=fault, switch_delay=switch_delay, fault_vertical_max=fault_max, calibrations=cal,
        seconds_estimated=seconds)


def format_report(ev: Evaluation) -> str:
    """The accuracy table, with the acceptance bars of issues 2 and 9 beside each figure."""
    rows = [
        ("roll RMS", f"{ev.roll_rms:.2f} deg", "<= 1.0 deg"),
        ("pitch RMS", f"{ev.pitch_rms:.2f} deg", "<= 1.0 deg"),
        ("yaw RMS", f"{ev.yaw_rms:.2f} deg", "<= 2.0 deg"),
        ("inclination RMS", f"{ev.inclination_rms:.2f} deg", "<= 0.5 deg"),
        ("heading RMS", f"{ev.heading_rms:.2f} deg", "<= 2.0 deg"),
        ("horizontal position RMS", f"{ev.horizontal_rms:.2f} m", "<= 1.0 m"),
        ("vertical position RMS", f"{ev.vertical_rms:.3f} m", "<= 0.5 m"),
        ("  without the periodic correction", f"{ev.vertical_rms_without_periodic:.3f} m", ""),
        ("  cut by the periodic correction", f"{100 * ev.periodic_gain:.0f} %", ""),
        ("vertical velocity RMS", f"{ev.climb_rms:.3f} m/s", ""),
        ("  without the periodic correction", f"{ev.climb_rms_without_periodic:.3f} m/s", ""),
        ("  cut by the periodic correction", f"{100 * ev.periodic_climb_gain:.0f} %", ">= 50 %"),
        (f"height estimate, {WINGBEAT_BAND[0]:g}-{WINGBEAT_BAND[1]:g} Hz RMS", f"{100 * ev.height_band_rms:.2f} cm",
         ""),
        ("  without the periodic correction", f"{100 * ev.height_band_rms_without_periodic:.2f} cm", ""),
        ("  removed by the periodic correction", f"{100 * ev.periodic_band_gain:.0f} %", ">= 90 %"),
    ]
    if ev.baro_fault is not None:
        rows.append(("baro fault -> GPS height after", f"{ev.switch_delay:.2f} s", "<= 1.0 s"))
        rows.append(("max vertical error during the fault", f"{ev.fault_vertical_max:.2f} m", "<= 1.5 m"))
    for after, error in ev.bias_error:
        rows.append((f"gyro bias error {after:.0f} s after launch", f"{error:.3f} deg/s",
                     "< 0.05 deg/s" if after == BIAS_DEADLINE else ""))
        if after == BIAS_DEADLINE and ev.bias_axis_error is not None:
            rows.append(("  body x / y / z, deg/s", " ".join(f"{e:+.3f}" for e in ev.bias_axis_error), ""))
    rows.append((f"  largest from {BIAS_DEADLINE:.0f} s on", f"{ev.bias_error_after_deadline:.3f} deg/s", ""))
    at = ev.bias_converged_at
    rows.append(("  reported converged", "never" if at is None else
                 f"{abs(at):.0f} s {'after' if at >= 0.0 else 'before'} launch", ""))
    cal = ev.calibrations
    rows += [
        ("gyro bias (calibrated)", " ".join(f"{np.degrees(b):+.3f}" for b in cal.gyro.offset) + " deg/s", ""),
        ("accel fit RMS", f"{cal.accel.fitness:.4f} {cal.accel.units}", "< 0.32"),
        ("mag fit RMS", f"{1000 * cal.mag.fitness:.2f} mG", "<= 16 mG"),
    ]
    width = max(len(r[0]) for r in rows)
    lines = [f"{ev.scenario} (seed {ev.seed}), {ev.duration:.0f} s of flight estimated in "
             f"{ev.seconds_estimated:.2f} s; attitude scored from t = {ev.scored_from:.0f} s", ""]
    lines += [f"  {name:<{width}}  {value:>20}  {bar}" for name, value, bar in rows]
    return "\n".join(lines)
