"""The one place that wires the estimators: calibration -> filters -> attitude -> periodic -> position.

Per sample, in timestamp order (ties: IMU, mag, GPS, baro, throttle - ``SensorLog.samples``):

* IMU: gyro and accelerometer calibrations applied (``calibrated = matrix @ (raw - offset)``); the
  attitude filter steps with the magnetometer sample that arrived since the previous IMU sample (if
  any) and the vehicle's own horizontal acceleration from GPS velocity (turn compensation); the
  inertial acceleration ``a = R(q) f + g`` (NED, m/s^2) has its wingbeat component removed by the
  periodic-equivalent estimator and drives the position filter's prediction.
* Magnetometer: calibration applied, sliding mean against pulses; held for the next IMU step.
* GPS (fix_type >= ``min_fix_type``): the first fix sets the NED origin; fixes are converted to NED,
  their wingbeat heave removed (the antenna rides on the fuselage), and fused.
* Barometer: ISA pressure altitude (m, up), its wingbeat component removed, fused (the position
  filter estimates the baro's offset to GPS altitude and switches to GPS height when it misbehaves).

Start-up: the first ``align_time`` seconds of IMU and magnetometer samples are averaged for the initial
attitude (ESTIMATORS.md eq. 20-25); the filters start at the first IMU sample after that window, and
measurements before it only set the origin and the GPS acceleration history. A window that is not
still (a log that starts on the take-off run: a specific-force sample differs from the window's mean
by more than ``align_still_tolerance`` g, or the mean is that far off g) cannot give the tilt: the
vehicle is taken as level, on the ground or a launcher, and the heading still comes from the field.

Two forms, one behaviour: :class:`Pipeline` (streaming, ``step(sample) -> VehicleState``) and
:func:`run_pipeline` (batch over a :class:`~estimators.samples.SensorLog`) call the same estimator
kernels in the same order; a test holds them equal.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from estimators import quaternion
from estimators.attitude import AttitudeFilter, AttitudeSettings, AttitudeTrack, align, track_attitude
from estimators.calibration import CalibrationResult
from estimators.filters import SlidingWindowFilter, SlidingWindowSettings
from estimators.geodesy import lla_to_ned, pressure_altitude
from estimators.periodic import WingbeatEstimator, WingbeatSettings, estimate_wingbeat
from estimators.position import HEIGHT_SOURCES, PositionFilter, PositionSettings, PositionTrack, run_position
from estimators.resample import count_before, hold
from estimators.samples import BaroSample, GpsSample, ImuSample, MagSample, Sample, SensorLog

FloatArray = np.ndarray

GRAVITY_NED = np.array([0.0, 0.0, 9.80665])  # m/s^2, NED


@dataclass(frozen=True, slots=True)
class PipelineSettings:
    """Everything the pipeline needs; each estimator keeps its own settings object."""

    attitude: AttitudeSettings = AttitudeSettings()
    position: PositionSettings = PositionSettings()
    gyro_calibration: CalibrationResult | None = None
    accel_calibration: CalibrationResult | None = None
    mag_calibration: CalibrationResult | None = None
    mag_window: SlidingWindowSettings | None = SlidingWindowSettings(window=5, statistic="mean")
    periodic: WingbeatSettings | None = WingbeatSettings()  # None: no periodic-equivalent correction
    align_time: float = 1.0  # s of samples averaged for the initial attitude
    align_still_tolerance: float = 0.05  # a sample of f this far (fraction of g) from the mean: not still
    min_fix_type: int = 3  # GPS_FIX_TYPE below which fixes are ignored (3 = 3D)

    def __post_init__(self) -> None:
        if not self.align_time >= 0.0:
            raise ValueError(f"align_time must be >= 0 s, got {self.align_time}")


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The pipeline's estimate after a sample.

    t: s; q: body -> NED (4,), scalar first; euler: roll, pitch, yaw rad; gyro_bias rad/s body;
    pos_ned m, vel_ned m/s, accel_bias m/s^2 (NED, about ``origin_lla``); height_source "baro"|"gps";
    wingbeat_freq: Hz while the periodic-equivalent tracker is locked on a wingbeat, else NaN;
    gyro_bias_sigma: 1-sigma of each gyro bias component, rad/s body; bias_converged: every one of
    them below ``AttitudeSettings.bias_converged_sigma``;
    aligned: False until the initial attitude is set (then everything else is meaningless).
    """

    t: float
    aligned: bool
    q: FloatArray
    euler: FloatArray
    gyro_bias: FloatArray
    pos_ned: FloatArray
    vel_ned: FloatArray
    accel_bias: FloatArray
    height_source: str
    origin_lla: FloatArray | None
    wingbeat_freq: float = float("nan")
    gyro_bias_sigma: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    bias_converged: bool = False


@dataclass(frozen=True, slots=True)
class StateTrack:
    """Batch output at IMU rate from the first filtered sample on: t (N,) s, q (N, 4) body -> NED,
    pos/vel/accel_bias (N, 3) NED, height_source (N,) codes into ``HEIGHT_SOURCES``, the position
    filter's track (innovations, height-source switches; without its per-sample covariance ``p_diag``, which
    is (0, 3, 3): ``run_position``'s own) and the NED origin (lat deg, lon deg, alt m);
    gyro_bias and gyro_bias_sigma (N, 3) rad/s body, bias_converged (N,) bool (as in VehicleState)."""

    t: FloatArray
    q: FloatArray
    pos_ned: FloatArray
    vel_ned: FloatArray
    accel_bias: FloatArray
    height_source: FloatArray
    position: PositionTrack
    origin_lla: FloatArray | None
    extras: dict[str, FloatArray] = field(default_factory=dict)
    gyro_bias: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    gyro_bias_sigma: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    bias_converged: FloatArray = field(default_factory=lambda: np.empty(0, dtype=bool))


def _calibrate(result: CalibrationResult | None, raw: FloatArray) -> FloatArray:
    return raw if result is None else result.apply(raw)


class Pipeline:
    """Streaming pipeline: feed samples in timestamp order, read the state after each."""

    def __init__(self, settings: PipelineSettings = PipelineSettings()) -> None:
        self.settings = settings
        self.attitude = AttitudeFilter(settings.attitude)
        self.position = PositionFilter(settings.position)
        self._mag_filter = SlidingWindowFilter(settings.mag_window) if settings.mag_window else None
        self.wingbeat = WingbeatEstimator(settings.periodic) if settings.periodic else None
        self._wingbeat_freq = np.nan
        self._pending_vel: FloatArray | None = None  # a GPS velocity for the attitude filter's next step
        #: the latest test ratio (NIS / gate^2; accepted when <= 1) of each measurement component fused
        #: (``estimators.position.SOURCE_NAMES``: gps_n, gps_e, gps_d, gps_vd, baro)
        self.test_ratios: dict[str, float] = {}
        self._pending_mag: FloatArray | None = None
        self._align_accel: list[FloatArray] = []
        self._align_mag: list[FloatArray] = []
        self._t_first: float | None = None
        self._aligned = False
        self._t = np.nan
        self.origin_lla: FloatArray | None = None

    def step(self, sample: Sample) -> VehicleState:
        """Process one sample; returns the state after it."""
        if isinstance(sample, ImuSample):
            self._imu(sample)
        elif isinstance(sample, MagSample):
            self._mag(sample)
        elif isinstance(sample, GpsSample):
            self._gps(sample)
        elif isinstance(sample, BaroSample):
            self._baro(sample)
        return self.state

    def set_declination(self, declination: float) -> None:
        """Use the magnetic declination ``declination`` (rad, east positive) from now on (e.g. the one a
        link reports, or the World Magnetic Model's at the first GPS fix). Before alignment the initial
        heading is taken with it; after, the attitude turns about NED down by the change
        (:meth:`AttitudeFilter.set_declination`), so the heading is not left on the old declination."""
        self.attitude.set_declination(declination)
        self.settings = replace(self.settings, attitude=self.attitude.settings)

    @property
    def state(self) -> VehicleState:
        """The current estimate."""
        q = self.attitude.q
        pos = self.position.state
        return VehicleState(self._t, self._aligned, q, quaternion.to_euler(q), self.attitude.gyro_bias,
                            pos.pos, pos.vel, pos.bias, self.position.height_source, self.origin_lla,
                            self._wingbeat_freq, self.attitude.gyro_bias_sigma,
                            self.attitude.flags.bias_converged)

    def _imu(self, s: ImuSample) -> None:
        gyro = _calibrate(self.settings.gyro_calibration, s.gyro)
        accel = _calibrate(self.settings.accel_calibration, s.accel)
        self._t = s.t
        if not self._aligned:
            if self._t_first is None:
                self._t_first = s.t
            if s.t < self._t_first + self.settings.align_time:
                self._align_accel.append(accel)
                return
            self.attitude.set_attitude(_initial_attitude(self._align_accel, self._align_mag, accel,
                                                         self.settings))
            self._aligned = True
        mag, self._pending_mag = self._pending_mag, None
        vel, self._pending_vel = self._pending_vel, None
        q = self.attitude.step(s.t, gyro, accel, mag, vel)
        a_ned = quaternion.rotate(q, accel) + GRAVITY_NED
        if self.wingbeat is not None:
            beat = self.wingbeat.update(s.t, a_ned[2])
            a_ned[2] -= beat.accel_correction
            self._wingbeat_freq = beat.freq_hz if beat.locked else np.nan
        self.position.predict(s.t, a_ned)

    def _mag(self, s: MagSample) -> None:
        field_ = _calibrate(self.settings.mag_calibration, s.field)
        if self._mag_filter is not None:
            field_ = self._mag_filter.update(field_)
        if self._aligned:
            self._pending_mag = field_
        else:
            self._align_mag.append(field_)

    def _gps(self, s: GpsSample) -> None:
        if s.fix_type < self.settings.min_fix_type:
            return
        lla = np.array([s.lat, s.lon, s.alt])
        if self.origin_lla is None:
            self.origin_lla = lla
        self._pending_vel = s.vel_ned
        if self._aligned:
            pos, vel = lla_to_ned(lla, self.origin_lla), s.vel_ned.copy()
            if self.wingbeat is not None:  # the antenna heaves with the fuselage: NED down = -height
                pos[2] += self.wingbeat.height_correction(s.t)
                vel[2] += self.wingbeat.velocity_correction(s.t)
            for innovation in self.position.update_gps(s.t, pos, vel, s.h_acc, s.v_acc, s.speed_acc):
                self.test_ratios[innovation.source] = innovation.test_ratio

    def _baro(self, s: BaroSample) -> None:
        if self._aligned:
            height = float(pressure_altitude(s.pressure))
            if self.wingbeat is not None:
                height -= self.wingbeat.height_correction(s.t)
            innovation = self.position.update_baro(s.t, height)
            self.test_ratios[innovation.source] = innovation.test_ratio


def _initial_attitude(accel: list[FloatArray], mag: list[FloatArray], fallback_accel: FloatArray,
                      settings: PipelineSettings) -> FloatArray:
    """Eq. 20-25 alignment from the averaged start-up window (the current sample if the window is empty)."""
    a = np.asarray(accel) if accel else np.asarray([fallback_accel])
    m = np.asarray(mag) if mag else None
    mean = a.mean(axis=0)
    g, tolerance = settings.attitude.gravity, settings.align_still_tolerance * settings.attitude.gravity
    if abs(np.linalg.norm(mean) - g) > tolerance or np.max(np.linalg.norm(a - mean, axis=1)) > tolerance:
        a = np.array([[0.0, 0.0, -g]])  # accelerating: level, f = -g along body z
    return align(a, m, settings.attitude.declination)


def _latest(event_t: FloatArray, values: FloatArray, imu_t: FloatArray, fresh_only: bool) -> FloatArray:
    """Per IMU sample, the value of the last event strictly before it (events at equal t come after the
    IMU sample); with ``fresh_only``, only an event since the previous IMU sample counts. NaN rows where
    there is none: what a streaming consumer holds when the IMU sample arrives."""
    if event_t.size == 0:
        return np.full((imu_t.shape[0], values.shape[1]), np.nan)
    idx = count_before(event_t, imu_t) - 1
    if fresh_only:
        previous = np.concatenate([[-np.inf], imu_t[:-1]])
        idx[~(event_t[np.maximum(idx, 0)] >= previous)] = -1
    return hold(values, idx)


@dataclass(frozen=True, slots=True)
class AttitudeStage:
    """The first part of :func:`run_pipeline`: the attitude over the filtered samples. t (N,) s; accel (N, 3)
    the calibrated specific force at t (m/s^2, body); attitude: the attitude filter's track (q (N, 4) body ->
    NED, gyro bias and its 1-sigma); origin: the NED origin (the first GPS fix: lat deg, lon deg, alt m) or None."""

    t: FloatArray
    accel: FloatArray
    attitude: AttitudeTrack
    origin: FloatArray | None


def attitude_stage(log: SensorLog, settings: PipelineSettings = PipelineSettings()) -> AttitudeStage:
    """:func:`run_pipeline`'s alignment and attitude filter (its q is ``StateTrack.q``): a caller may use the
    attitude while :func:`position_stage` runs."""
    imu_t = np.ascontiguousarray(log.imu_t, dtype=np.float64)
    if imu_t.size == 0:
        raise ValueError("the log has no IMU samples")
    gyro = _calibrate(settings.gyro_calibration, log.gyro)
    accel = _calibrate(settings.accel_calibration, log.accel)
    mag = _calibrate(settings.mag_calibration, log.mag) if log.mag_t.size else np.empty((0, 3))
    if settings.mag_window is not None and log.mag_t.size:
        mag = SlidingWindowFilter(settings.mag_window).run(mag)

    start = int(np.searchsorted(imu_t, imu_t[0] + settings.align_time, side="left"))
    if start >= imu_t.size:
        raise ValueError(f"the log is shorter than the {settings.align_time} s alignment window")
    align_mag = list(mag[log.mag_t < imu_t[start]])
    q0 = _initial_attitude(list(accel[:start]), align_mag, accel[start], settings)
    origin = log.gps_lla[0].copy() if log.gps_t.size else None

    t = imu_t[start:]
    mag_at = _latest(log.mag_t, mag, imu_t, fresh_only=True)[start:]
    mag_at[0] = np.nan  # magnetometer samples before the first filtered one went into the alignment
    vel_at = _latest(log.gps_t, log.gps_vel, imu_t, fresh_only=True)[start:]
    vel_at[0] = np.nan  # fixes before the first step are not an interval's end
    attitude = track_attitude(t, gyro[start:], accel[start:], mag_at, settings.attitude, vel_at, q0)
    return AttitudeStage(t, accel[start:], attitude, origin)


def position_stage(log: SensorLog, settings: PipelineSettings, stage: AttitudeStage) -> StateTrack:
    """The rest of :func:`run_pipeline` after :func:`attitude_stage` (``stage``): the inertial acceleration,
    the periodic-equivalent correction and the position filter."""
    t, q, origin = stage.t, stage.attitude.q, stage.origin
    a_ned = quaternion.rotate(q, stage.accel) + GRAVITY_NED
    gps_t, gps_lla, gps_vel, gps_acc = log.gps_t, log.gps_lla, log.gps_vel, log.gps_acc
    use_gps = gps_t >= t[0]
    use_baro = log.baro_t >= t[0]
    gps_t, gps_vel, baro_t = gps_t[use_gps], gps_vel[use_gps].copy(), log.baro_t[use_baro]
    gps_ned = lla_to_ned(gps_lla[use_gps], origin).reshape(-1, 3) if origin is not None else np.empty((0, 3))
    baro_height = pressure_altitude(log.pressure[use_baro])
    extras: dict[str, FloatArray] = {}
    if settings.periodic is not None:
        wingbeat = estimate_wingbeat(t, a_ned[:, 2], settings.periodic)
        a_ned[:, 2] -= wingbeat.accel_correction
        baro_height = baro_height - wingbeat.height_correction(baro_t)
        gps_ned[:, 2] += wingbeat.height_correction(gps_t)
        gps_vel[:, 2] += wingbeat.velocity_correction(gps_t)
        extras = {"wingbeat_freq": wingbeat.freq_hz, "wingbeat_amplitude": wingbeat.amplitude_m,
                  "wingbeat_locked": wingbeat.locked, "wingbeat_phase": wingbeat.phase_rad,
                  "wingbeat_height": wingbeat.height_correction(t)}
    track = run_position(t, a_ned, gps_t, gps_ned, gps_vel, gps_acc[use_gps], baro_t, baro_height,
                         settings.position, covariance=False)  # (p_diag: nothing downstream reads it)
    attitude = stage.attitude
    return StateTrack(t, q, track.pos, track.vel, track.bias, track.height_source, track, origin, extras,
                      attitude.gyro_bias, attitude.gyro_bias_sigma, attitude.bias_converged)


def run_pipeline(log: SensorLog, settings: PipelineSettings = PipelineSettings()) -> StateTrack:
    """Batch form of :class:`Pipeline` over a whole flight (same kernels, same order of events):
    :func:`attitude_stage`, then :func:`position_stage`."""
    return position_stage(log, settings, attitude_stage(log, settings))


__all__ = ["HEIGHT_SOURCES", "AttitudeStage", "Pipeline", "PipelineSettings", "StateTrack", "VehicleState",
           "attitude_stage", "position_stage", "run_pipeline"]
