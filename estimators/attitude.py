"""Attitude: the paper's explicit complementary filter, plus the robustness a flapping wing needs.

The plain filter (ESTIMATORS.md section 2; Mahony, Hamel and Pflimlin 2008), each sample with gyro
w (rad/s), specific force f (m/s^2) and field m (any unit), all body axes:

    v   = R^T [0 0 1]                                estimated "down" in body              (eq. 11)
    u   = -f / |f|                                   measured "down" in body               (eq. 13)
    e1  = u x v                                      gravity error                         (eq. 14)
    dpsi = wrap(atan2(m_ned_y, m_ned_x) - D),  m_ned = R m                                  (eq. 15-17)
    e2  = R^T [0 0 -dpsi]                            heading error, about NED down         (eq. 18)
    delta = Kp (e1 + e2) + Ki integral(e1 + e2) dt                                          (eq. 19)
    q  <- normalise(q + 1/2 q (x) [0, w + delta] dt)  with each sample's measured dt        (eq. 2-3)

A non-finite result is discarded and the previous q kept. Initial alignment from a still
accelerometer and magnetometer follows eq. 20-25 (:func:`align`). ``R = R(q)`` maps body -> NED and
``q`` is scalar-first Hamilton (estimators/quaternion.py). The integral term is kept as a gyro bias
estimate ``b = -Ki integral(e) dt`` subtracted from the gyro, which is the same thing. Ours sets
``Ki = 0`` and learns ``b`` with a Kalman filter instead (``motion_bias``, below).

Robustness options, each a separate setting of :class:`AttitudeSettings` (all off in
:data:`PAPER_SETTINGS`):

* ``accel_tau`` - the gravity reference is the specific force rotated to NED by the current estimate
  and low-pass filtered there (first order, time constant ``accel_tau``). The filtered vector is
  co-rotated with the filter's own corrections, so the NED frame it lives in is the gyro-propagated
  ("near-inertial") frame of VQF (Laidig and Seel 2023): the correction sees the present attitude error
  without lag, while the vehicle's oscillating accelerations (wingbeat heave, translations) average
  out. In the body frame they would not: a heave times a pitch oscillation leaves a steady tilt bias.
* ``accel_norm_tolerance`` - samples whose |f| deviates from g by more than this fraction are kept
  out of the gravity reference; ``accel_gate`` - the gravity correction is rejected while the
  reference is more than this angle from the estimated vertical (bounded gain), and accepted again
  after ``accel_recovery_time`` of continuous rejection, so the filter can never lock out for good.
* ``gps_compensation`` - with GPS velocity fixes (``vel_ned``, given on the first sample after each
  fix), the vehicle's own acceleration is removed from the gravity reference over matched intervals,
  as ArduPilot's DCM does: the rotated specific force is integrated between two fixes and the
  velocity change over that interval taken off, ``(sum(R f dt) - dv) / T = -g`` when the attitude is
  right; the reference is then updated once per fix with that interval's mean. A causal difference of
  the velocities would lag the acceleration by half its baseline, which in a fixed-wing turn (14 m/s^2
  rotating at 0.6 rad/s) leaves several degrees of false tilt; matching the intervals leaves none (on
  the ArduPlane SITL flight, with the true attitude: 5-7 deg RMS -> 1.0 deg). Without fixes for
  ``gps_timeout`` the reference goes back to per-sample updates. ``gps_vertical`` off keeps the
  vertical velocity change out (a flapping wing's heave, aliased by 5 Hz fixes).
* ``gps_heading`` - a vehicle that logs no magnetometer (and flies where it points: a fixed or
  flapping wing, not a rotor) takes its heading from the GPS course, as ArduPilot's DCM does: the yaw
  is set to the first course of a fix faster than ``gps_heading_min_speed``, then corrected towards
  each new one with ``kp_mag`` (the course is held until the next fix). Wind crab stays as an error.
* ``mag_rejection`` - the field is used for heading only (e2 is about NED down), and rejected when its
  norm or dip angle departs from a reference learned while undisturbed; a disturbance that outlasts
  ``mag_max_rejection_time`` becomes the new reference.
* ``rest_bias`` - while the gyro and accelerometer are still for ``rest_min_time`` (and the horizontal
  GPS speed, when fixes come, is below ``rest_max_speed``), the gyro bias is pulled to the low-passed gyro
  reading (the only way to learn the vertical bias without a compass); its variance drops to
  ``rest_bias_sigma^2``, so a still start makes the in-motion filter below start converged.
* ``gps_coast_time`` - when the fixes stop (``gps_timeout``) while the vehicle was moving faster than
  ``rest_max_speed``, its own acceleration is unknown: the gravity correction pauses (the gyro, its
  bias learned, carries the attitude) for up to this long before per-sample updates resume. A turn
  flown through a GPS dropout would otherwise lean the estimate by the turn's bank.
* ``motion_bias`` - the gyro bias b (body, rad/s) is learned in flight by a small Kalman filter (VQF's
  in-motion bias estimation, Laidig and Seel 2023) fed by the correction signal. With the bias error
  beta = b_true - b applied to the gyro, a misalignment from the references is linear in it, m = L[R beta],
  where L is a correction loop - the drift R beta dt enters the true misalignment, the NED reference takes
  it up by its low-pass steps (``accel_tau``, or once per GPS interval), and a proportional correction
  removes k m dt. The filter does not measure through our own loop (gains kp, kp_mag) but through a loop
  of its own, gains ``bias_loop_gain`` (tilt) and ``bias_loop_gain_mag`` (heading): a second estimate that
  differs from ours by the small NED angle d (state ``_S_VD``), which takes up our correction and its own,
  d += (kp m - k_v (m + d)) dt, so that its misalignment is m_v = m + d. The kernel runs a model of that
  loop (state ``_S_LW``.. ``_S_LBD``) driven by R's columns and by R b, step for step with the same gains
  and gating, so that y = m_v + L[R b] = L[R] b_true for a constant bias whatever b did meanwhile: the
  measurement does not depend on the estimate, nor on our gains. Why a loop of its own: a loop's
  correction takes up the reference's noise below its gain, so the measured misalignment holds the noise
  high-passed at that gain, and the filter, which takes its noise as white, is right about it only near
  the loop's bandwidth. Our kp (1/s) is 10-100 times the bandwidth the bias needs (its random walk against
  the references' slow errors: 0.01-0.1 Hz): through it the filter's own steady 1-sigma was 0.055 deg/s;
  through a 0.2/s loop the hand launch's bias error at 120 s is 0.012-0.040 deg/s (was up to 0.064), close
  to a linear filter fed ideal angle measurements with the same reference errors (README). Before the
  filter feeds (a start, a re-anchor, a transient) its loop runs at kp, so it forgets the start as fast as
  ours does; until the bias is converged its gains are raised in proportion to the largest bias 1-sigma
  over ``bias_converged_sigma`` (up to kp), so that the loop stays near the reference while a large bias
  is learned (a linear model of a loop 10 deg off mis-states its rows: 2.5 deg/s unlearned overshot by 0.7
  deg/s through a 0.2/s loop). Scalar updates per used channel (north and east tilt when the gravity
  correction was applied, down when the heading was): K = P h / (h P h + w), w = noise_density^2 / dt
  (``bias_tilt_noise``; for the heading from ``bias_heading_noise_clean`` for a field like the learned
  reference to ``bias_heading_noise`` for one at the rejection bounds, :func:`_heading_noise`); P grows by
  ``bias_walk^2 dt`` up to ``bias_sigma_init^2``. Without any heading reference (no field, no course) the
  tilt updates leave the body-z bias alone: the heading error then grows without bound, and with it the
  error of a GPS-compensated tilt reference (heading error x acceleration / g), which the model does not
  hold (in a compass-less circling test the vertical bias ran away, and the tilt with it). The first
  ``bias_settle_time`` s after a start, a re-anchor, a tilt transient, a gap or a typical sample interval
  above ``bias_max_dt`` are not fed: an alignment error's own decay, the gyro integrated across a gap, or
  a rate sampled at 10 Hz or less (telemetry) and integrated, which misses the vehicle's own rate changes,
  is not in the model (a 4 Hz QuadPlane tlog learned 2-8 deg/s of false bias, and both 10 Hz ArduPlane
  SITL tlogs scored worse with the bias learned than without). A transient (:func:`_is_transient`) is a
  correction faster than ``bias_max_rate``, unless steady - an unlearned bias is corrected steadily at its
  own rate - and then one faster than that plus ``bias_transient_sigmas`` times the largest bias 1-sigma;
  a heading transient (a field pulse that the norm and dip test let through: 30 deg of heading for a few
  samples) stops only its own samples, which neither feed the filter nor correct its loop. A gap is a
  sample interval above ``bias_gap_ratio`` times the typical one (samples a link lost, :func:`_is_gap`). A
  re-anchor restarts the loop model, a yaw set from the GPS course its heading part. Roll and pitch bias
  are observable from gravity, the heading axis from the compass or the GPS course; without one the
  vertical bias keeps its uncertainty. The bias, its 1-sigma and ``bias_converged`` (every 1-sigma below
  ``bias_converged_sigma``) are published (:attr:`AttitudeFilter.gyro_bias_sigma`,
  :func:`track_attitude`).

Input convention: ``accel`` is specific force f = a - g in m/s^2 (it points up at rest: a level FRD
vehicle reads [0, 0, -9.81]; an IMU whose z axis points up reads +9.81 on z - the same quantity, so
data of either kind is given unchanged). Body axes may be any right-handed set as recorded; the result
maps those axes to NED. The magnetometer may use any unit (thresholds on it are relative).

Speed: the per-sample kernel works on scalars, not small arrays, because an allocation per rotation
costs more than the whole filter (an array-kernel loop ran at 3 MS/s against 28 MS/s scalar); the
scalar rotation formulas are the ones of ``quaternion.matrix_one`` and ``quaternion.multiply_one``.
The streaming :class:`AttitudeFilter` and the batch :func:`estimate_attitude` call the same kernel.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from numba import njit

from estimators.quaternion import from_euler_one, multiply_one, normalize_one, rotate_one

FloatArray = np.ndarray

STANDARD_GRAVITY = 9.80665  # m/s^2


@dataclass(frozen=True, slots=True)
class AttitudeSettings:
    """Parameters of the complementary filter; defaults are our best single set (BROAD, all trials).

    Gains are in rad/s per rad of error (1/s), Ki in 1/s^2; times in s; angles in rad.
    """

    kp: float = 1.0  # gravity (inclination) correction gain, 1/s
    kp_mag: float = 0.1  # magnetic heading correction gain, 1/s
    ki: float = 0.0  # the paper's integral (gyro bias) gain, 1/s^2 (ours learns the bias with motion_bias)
    bias_limit: float = 0.35  # bound on each gyro bias component, rad/s (MPU6050 zero-rate offset: +-20 deg/s)
    declination: float = 0.0  # magnetic declination D, rad, east positive (Shenzhen: -0.052)
    gravity: float = STANDARD_GRAVITY  # m/s^2
    max_dt: float = 0.5  # longer gaps between samples are not integrated (the next sample may re-anchor q), s
    reanchor_accel_tolerance: float = 0.1  # the sample after a gap re-anchors q only if ||f|/g - 1| is within
    reanchor_max_rate: float = 0.1  # this and its |w - b| within this, rad/s: a vehicle that looks still. In
    # flight one sample's f is not gravity (a flapping wing's heave swings it from -6 g to +1.5 g, its
    # direction with it): q is kept and propagated on from the gap instead
    accel_tau: float = 2.0  # NED-frame low-pass time constant of the gravity reference, s (0 = off)
    accel_norm_tolerance: float = np.inf  # reject samples with ||f|/g - 1| above this (inf = off)
    accel_gate: float = np.inf  # reject the correction while the reference is this far off, rad
    accel_recovery_time: float = 5.0  # accept the gravity correction after this much rejection, s
    gps_compensation: bool = True  # remove the GPS-measured acceleration from the reference (matched intervals)
    gps_vertical: bool = False  # ... and its vertical part (on for rotors and fixed wings; a flapping wing's
    # heave is sampled by 5 Hz fixes, so it is left to the reference's low-pass)
    gps_timeout: float = 1.0  # s without a fix (or a longer interval) before per-sample updates resume
    gps_coast_time: float = 5.0  # s after the timeout a vehicle moving at the last fix coasts on the gyro
    gps_delay: float = 0.1  # s the GPS velocity lags its delivery (u-blox, ArduPilot SITL: 0.1-0.2)
    gps_heading: bool = False  # without a magnetometer, heading from the GPS course (wings, not rotors)
    gps_heading_min_speed: float = 5.0  # m/s of horizontal GPS speed for a course to count
    mag_rejection: bool = True  # reject fields whose norm or dip departs from the reference
    mag_norm_tolerance: float = 0.06  # relative deviation of |m| from the reference norm
    mag_dip_tolerance: float = np.radians(10.0)  # deviation of the dip angle from the reference, rad
    mag_ref_tau: float = 20.0  # time constant of the learned field reference, s
    mag_max_rejection_time: float = 60.0  # a longer disturbance becomes the new reference, s
    rest_bias: bool = True  # estimate the gyro bias while at rest
    rest_gyro_threshold: float = np.radians(2.0)  # max |w - lowpass(w)| at rest, rad/s
    rest_accel_threshold: float = 0.5  # max |f - lowpass(f)| at rest, m/s^2
    rest_min_time: float = 1.5  # stillness needed before the bias is learned, s
    rest_tau: float = 0.5  # low-pass time constant of the rest detector and bias update, s
    rest_max_speed: float = 1.0  # m/s: a horizontal GPS speed above this is not rest (a steady turn looks
    # still); vertical GPS velocity is left out: GPS_RAW_INT has none, differenced altitudes are noisy
    rest_bias_sigma: float = np.radians(0.03)  # 1-sigma of the bias learned at rest, rad/s
    motion_bias: bool = True  # learn the gyro bias in motion: a Kalman filter fed by the correction signal
    bias_sigma_init: float = np.radians(1.0)  # initial 1-sigma of each bias component, rad/s
    bias_walk: float = np.radians(0.01)  # bias random walk, rad/s/sqrt(s) (VQF: 0.1 deg/s per 100 s)
    bias_tilt_noise: float = 0.008  # noise density of the measured tilt error, rad sqrt(s)
    bias_heading_noise: float = 0.15  # noise density of the measured heading error, rad sqrt(s), from a field
    # at the rejection bounds (norm, dip), without field rejection, or from the GPS course
    bias_heading_noise_clean: float = 0.008  # ... from a field just like the reference (in between: quadratic)
    bias_settle_time: float = 5.0  # s after a start, re-anchor, tilt transient or gap before the correction
    # feeds the bias
    bias_max_rate: float = np.radians(2.0)  # rad/s: a correction (gain x error) above this is a transient,
    # unless steady (its 1 s mean held half this for bias_settle_time); then only above this plus
    bias_transient_sigmas: float = 3.0  # this many of the largest bias 1-sigma (a steady correction within
    # that is a bias not yet learned: 2-3 deg/s after a hand launch must feed the filter, not block it)
    bias_gap_ratio: float = 3.0  # a sample interval above this many times the typical one (a lost stretch
    # of a link) is a transient too: the gyro integrated across it misses the wingbeat's rates
    bias_loop_gain: float = 0.2  # 1/s, tilt gain of the loop the bias filter measures through (not ours: kp);
    # raised in proportion to the largest bias 1-sigma over bias_converged_sigma, up to kp, until converged
    bias_loop_gain_mag: float = 0.2  # 1/s, its heading gain (not ours: kp_mag), raised likewise
    bias_max_dt: float = 0.05  # s: with the typical sample interval above this (telemetry, 10 Hz or less) nothing
    # feeds the bias in motion: a rate sampled that seldom, integrated, misses the vehicle's own rate changes
    bias_converged_sigma: float = np.radians(0.1)  # every bias 1-sigma below this: converged, rad/s

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool):
                continue
            if np.isnan(value) or (value < 0.0 and f.name != "declination"):
                raise ValueError(f"AttitudeSettings.{f.name} must be >= 0 and not NaN, got {value}")
        for name in ("gravity", "max_dt", "mag_ref_tau", "rest_tau"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"AttitudeSettings.{name} must be > 0, got {getattr(self, name)}")


#: The paper's filter as written: one gain for gravity and heading, all robustness options off.
PAPER_SETTINGS = AttitudeSettings(
    kp=0.74, kp_mag=0.74, ki=0.0012, bias_limit=np.inf, accel_tau=0.0,
    accel_norm_tolerance=np.inf, accel_gate=np.inf, gps_compensation=False,
    mag_rejection=False, rest_bias=False, motion_bias=False)


@dataclass(frozen=True, slots=True)
class AttitudeFlags:
    """What the filter did with the last sample (for the UI)."""

    initialised: bool
    accel_rejected: bool  # no gravity correction this sample (norm test, gate, or no usable f)
    mag_rejected: bool  # a field was given but failed the norm / dip test
    mag_used: bool  # a heading correction was applied this sample
    at_rest: bool  # the rest detector is learning the gyro bias
    bias_converged: bool  # every gyro bias component's 1-sigma is below bias_converged_sigma
    sample_skipped: bool  # non-finite gyro, dt <= 0 or dt > max_dt: q not propagated


# ----------------------------------------------------------------------------------- kernel layout
# parameter vector indices
_P_KP, _P_KPM, _P_KI, _P_BLIM, _P_DECL, _P_G, _P_MAXDT = 0, 1, 2, 3, 4, 5, 6
_P_ATAU, _P_ANORM, _P_AGATE, _P_AREC, _P_LINACC = 7, 8, 9, 10, 11
_P_MREJ, _P_MNORM, _P_MDIP, _P_MTAU, _P_MMAXREJ = 12, 13, 14, 15, 16
_P_REST, _P_RGYR, _P_RACC, _P_RMINT, _P_RTAU = 17, 18, 19, 20, 21
_P_GPSV, _P_GPST, _P_RVEL, _P_GPSD, _P_GHDG, _P_GHDGV = 22, 23, 24, 25, 26, 27
_P_RSIG, _P_MB, _P_BP0, _P_BWALK, _P_BNH, _P_BND, _P_BSET, _P_BCONV = 28, 29, 30, 31, 32, 33, 34, 35
_P_GPSHOLD, _P_BMAXR, _P_ANCHORTOL, _P_ANCHORW, _P_BTRS, _P_BGAP, _P_BNDC = 36, 37, 38, 39, 40, 41, 42
_P_BKV, _P_BKVM, _P_BMAXDT = 43, 44, 45
_N_PARAMS = _P_BMAXDT + 1

# state vector indices
_S_Q = 0  # 0..3 quaternion body -> NED
_S_B = 4  # 4..6 gyro bias, rad/s
_S_LP = 7  # 7..9 low-passed gravity reference in NED, m/s^2
_S_LPOK = 10  # 1 once the reference holds a sample
_S_AREJ_T = 11  # time the gravity correction has been rejected, s
_S_MREF = 12  # 12 norm, 13 dip (rad), 14 valid flag
_S_MCAND = 15  # 15 norm, 16 dip of the disturbed field (candidate reference)
_S_MREJ_T = 17  # time the field has been rejected, s
_S_RGYR = 18  # 18..20 low-passed gyro (rest detector), rad/s
_S_RACC = 21  # 21..23 low-passed accel (rest detector), m/s^2
_S_REST_T = 24  # time at rest, s
_S_RESTOK = 25  # 1 once the rest low-passes hold a sample
_S_FSUM = 26  # 26..28 integral of R f dt since the last GPS fix, m/s
_S_FSUMT = 29  # time integrated since the last fix, s
_S_VPREV = 30  # 30..32 velocity of the last fix, NED m/s
_S_VOK = 33  # 1 once a fix was seen
_S_GPSAGE = 34  # time since the last fix, s
_S_PSUM = 35  # 35..37 the previous interval's integral of R f dt, m/s
_S_PSUMT = 38  # the previous interval's length, s
_S_MAGSEEN = 39  # 1 once a magnetometer field was given (then GPS course is never the heading)
_S_CRS = 40  # GPS course of the last fix fast enough to have one, rad
_S_CRSOK = 41  # 1 when the last fix had a course
_S_HDGOK = 42  # 1 once the yaw was set from a GPS course
_S_BP = 43  # 43..48 bias covariance, (rad/s)^2: xx, yy, zz, xy, xz, yz (body)
_S_LW = 49  # 49..54 loop model, reference stage, of R's columns: rows n (x, y, z), e (x, y, z), s
_S_LU = 55  # 55..60 loop model, error stage, of R's columns, rows n, e, s
_S_LD = 61  # 61..63 loop model of R's row d (heading), s
_S_LBW = 64  # 64, 65 loop model, reference stage, of R b (n, e), rad
_S_LBU = 66  # 66, 67 loop model, error stage, of R b (n, e), rad
_S_LBD = 68  # loop model of (R b)_d, rad
_S_BT = 69  # time since the start, the last re-anchor or the last transient, s
_S_BHI = 70  # time the mean correction has held half bias_max_rate without a break, s
_S_DTLP = 71  # typical sample interval (mean over about 1 / _DT_WEIGHT samples), s; 0 until the first step
_S_MDIST = 72  # the last accepted field's departure from the reference, fraction of the rejection bounds
_S_CLP = 73  # 73..75 mean correction rate over _CORRECTION_TAU, NED (tilt n, e; heading d), rad/s
_S_VD = 76  # 76..78 bias loop: its estimate's misalignment from ours, NED (tilt n, e; heading d), rad
_N_STATE = _S_VD + 3

_CORRECTION_TAU = 1.0  # s, time constant of the mean correction the transient guard tests
_DT_WEIGHT = 0.01  # weight of each sample in the typical interval the bias filter's gap test compares with
# (per sample, not per second: a time-weighted mean would be dominated by the gaps themselves)

# flag bits returned by the step kernel
_F_ACC_REJ, _F_MAG_REJ, _F_MAG_USED, _F_REST, _F_SKIP = 1, 2, 4, 8, 16


def _params(s: AttitudeSettings) -> FloatArray:
    p = np.empty(_N_PARAMS)
    p[_P_KP], p[_P_KPM], p[_P_KI], p[_P_BLIM] = s.kp, s.kp_mag, s.ki, s.bias_limit
    p[_P_DECL], p[_P_G], p[_P_MAXDT] = s.declination, s.gravity, s.max_dt
    p[_P_ATAU], p[_P_ANORM], p[_P_AGATE] = s.accel_tau, s.accel_norm_tolerance, s.accel_gate
    p[_P_AREC], p[_P_LINACC] = s.accel_recovery_time, float(s.gps_compensation)
    p[_P_MREJ], p[_P_MNORM], p[_P_MDIP] = float(s.mag_rejection), s.mag_norm_tolerance, s.mag_dip_tolerance
    p[_P_MTAU], p[_P_MMAXREJ] = s.mag_ref_tau, s.mag_max_rejection_time
    p[_P_REST], p[_P_RGYR], p[_P_RACC] = float(s.rest_bias), s.rest_gyro_threshold, s.rest_accel_threshold
    p[_P_RMINT], p[_P_RTAU] = s.rest_min_time, s.rest_tau
    p[_P_GPSV], p[_P_GPST], p[_P_RVEL] = float(s.gps_vertical), s.gps_timeout, s.rest_max_speed
    p[_P_GPSD], p[_P_GHDG], p[_P_GHDGV] = s.gps_delay, float(s.gps_heading), s.gps_heading_min_speed
    p[_P_RSIG], p[_P_MB], p[_P_BP0] = s.rest_bias_sigma, float(s.motion_bias), s.bias_sigma_init ** 2
    p[_P_BWALK], p[_P_BNH], p[_P_BND] = s.bias_walk, s.bias_tilt_noise, s.bias_heading_noise
    p[_P_BSET], p[_P_BCONV], p[_P_GPSHOLD] = s.bias_settle_time, s.bias_converged_sigma, s.gps_coast_time
    p[_P_BMAXR], p[_P_ANCHORTOL], p[_P_ANCHORW] = s.bias_max_rate, s.reanchor_accel_tolerance, s.reanchor_max_rate
    p[_P_BTRS], p[_P_BGAP], p[_P_BNDC] = s.bias_transient_sigmas, s.bias_gap_ratio, s.bias_heading_noise_clean
    p[_P_BKV], p[_P_BKVM], p[_P_BMAXDT] = s.bias_loop_gain, s.bias_loop_gain_mag, s.bias_max_dt
    return p


def _new_state(q: FloatArray, p: FloatArray) -> FloatArray:
    s = np.zeros(_N_STATE)
    s[_S_Q:_S_Q + 4] = q
    s[_S_GPSAGE] = np.inf
    s[_S_BP:_S_BP + 3] = p[_P_BP0]
    return s


# ----------------------------------------------------------------------------------- kernels
@njit(cache=True)
def align_one(accel: FloatArray, mag: FloatArray, declination: float) -> FloatArray:
    """Initial attitude (ESTIMATORS.md eq. 20-25) from a still specific force and field (body, (3,)).

    roll = atan2(-f_y, -f_z), pitch = asin(f_x / |f|); the tilt-compensated field gives
    yaw = atan2(-Yh, Xh) + D. A non-finite ``mag`` gives yaw = 0 (tilt only).
    """
    n = np.sqrt(accel[0] ** 2 + accel[1] ** 2 + accel[2] ** 2)
    roll = np.arctan2(-accel[1], -accel[2])
    pitch = np.arcsin(min(1.0, max(-1.0, accel[0] / n)))
    yaw = 0.0
    if np.isfinite(mag[0]) and np.isfinite(mag[1]) and np.isfinite(mag[2]):
        cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
        xh = mag[0] * cp + mag[1] * sp * sr + mag[2] * sp * cr
        yh = mag[1] * cr - mag[2] * sr
        yaw = np.arctan2(-yh, xh) + declination
    return from_euler_one(roll, pitch, yaw)


@njit(cache=True)
def _wrap(a: float) -> float:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True)
def _mag_reference(s: FloatArray, norm: float, dip: float, alpha: float) -> None:
    s[_S_MREF] += alpha * (norm - s[_S_MREF])
    s[_S_MREF + 1] += alpha * (dip - s[_S_MREF + 1])


@njit(cache=True)
def _low_pass(s: FloatArray, p: FloatArray, dt: float, fn: float, fe: float, fd: float) -> None:
    """Update the NED gravity reference with ``f`` (m/s^2) held for ``dt`` s (first order, accel_tau);
    the bias loop model (:func:`_bias_step`) takes the same step."""
    k = 1.0
    if p[_P_ATAU] > 0.0 and s[_S_LPOK] > 0.0:
        k = 1.0 - np.exp(-dt / p[_P_ATAU])
        s[_S_LP] += k * (fn - s[_S_LP])
        s[_S_LP + 1] += k * (fe - s[_S_LP + 1])
        s[_S_LP + 2] += k * (fd - s[_S_LP + 2])
    else:
        s[_S_LP], s[_S_LP + 1], s[_S_LP + 2] = fn, fe, fd
        s[_S_LPOK] = 1.0
    # the reference moves by k of its distance to the sample: the lag w = x - u passes k of itself to u
    for j in range(6):
        move = k * s[_S_LW + j]
        s[_S_LU + j] += move
        s[_S_LW + j] -= move
    for j in range(2):
        move = k * s[_S_LBW + j]
        s[_S_LBU + j] += move
        s[_S_LBW + j] -= move


@njit(cache=True)
def _bias_measure(s: FloatArray, h0: float, h1: float, h2: float, r: float, w: float, lim: float) -> None:
    """Scalar Kalman update of the gyro bias (state b, covariance P, body, rad/s): measurement row h
    (s), innovation r (rad), noise variance w (rad^2): K = P h / (h P h + w), b += K r, P -= K h P."""
    i = _S_BP
    ph0 = s[i] * h0 + s[i + 3] * h1 + s[i + 4] * h2
    ph1 = s[i + 3] * h0 + s[i + 1] * h1 + s[i + 5] * h2
    ph2 = s[i + 4] * h0 + s[i + 5] * h1 + s[i + 2] * h2
    den = h0 * ph0 + h1 * ph1 + h2 * ph2 + w
    if not den > 0.0:
        return
    g = r / den
    s[_S_B] = min(lim, max(-lim, s[_S_B] + ph0 * g))
    s[_S_B + 1] = min(lim, max(-lim, s[_S_B + 1] + ph1 * g))
    s[_S_B + 2] = min(lim, max(-lim, s[_S_B + 2] + ph2 * g))
    s[i] -= ph0 * ph0 / den
    s[i + 1] -= ph1 * ph1 / den
    s[i + 2] -= ph2 * ph2 / den
    s[i + 3] -= ph0 * ph1 / den
    s[i + 4] -= ph0 * ph2 / den
    s[i + 5] -= ph1 * ph2 / den


@njit(cache=True)
def _limit_bias_variance(s: FloatArray, var: float) -> None:
    """P <- D P D with D diagonal, so that no variance exceeds ``var`` (stays positive semi-definite)."""
    d0 = np.sqrt(var / s[_S_BP]) if s[_S_BP] > var else 1.0
    d1 = np.sqrt(var / s[_S_BP + 1]) if s[_S_BP + 1] > var else 1.0
    d2 = np.sqrt(var / s[_S_BP + 2]) if s[_S_BP + 2] > var else 1.0
    s[_S_BP] *= d0 * d0
    s[_S_BP + 1] *= d1 * d1
    s[_S_BP + 2] *= d2 * d2
    s[_S_BP + 3] *= d0 * d1
    s[_S_BP + 4] *= d0 * d2
    s[_S_BP + 5] *= d1 * d2


@njit(cache=True)
def _bias_step(s: FloatArray, p: FloatArray, dt: float, kp: float, kpm: float,
               mn: float, me: float, md: float, r00: float, r01: float, r02: float, r10: float, r11: float,
               r12: float, r20: float, r21: float, r22: float) -> None:
    """One step of the in-motion gyro bias filter (the variances grow by the walk even when off).

    ``mn, me`` the measured tilt misalignment (rad, NED, the reference's), ``md`` the measured
    heading misalignment (rad, about NED down), both minus the unweighted errors e of this step;
    ``kp``, ``kpm`` the gains their corrections were applied with this step (1/s; 0: not applied, and
    then not measured); ``r..`` R(q) body -> NED at the step's start. The filter's own loop (its
    misalignment ``m + d``) and its model L (the module docstring) are advanced by this step's corrections
    and drift after the update.
    """
    tilt_used, heading_used = kp > 0.0, kpm > 0.0
    walk = p[_P_BWALK] * p[_P_BWALK] * dt
    for j in range(3):  # random walk; a variance grows back to the initial one at most
        if s[_S_BP + j] < p[_P_BP0]:
            s[_S_BP + j] = min(p[_P_BP0], s[_S_BP + j] + walk)
    s[_S_BT] += dt
    transient = _is_transient(s, p, dt, kp * mn, kp * me, kpm * md)
    if _is_gap(s, p, dt) or (transient & 1) != 0 or s[_S_DTLP] > p[_P_BMAXDT]:
        s[_S_BT] = 0.0
    feeding = p[_P_MB] > 0.0 and s[_S_BT] >= p[_P_BSET]
    lim = p[_P_BLIM]
    # the bias loop's gains: kp before the filter feeds (it forgets the start quickly), then its own, raised
    # while the bias is not converged by its largest 1-sigma over bias_converged_sigma (up to kp)
    kv, kvm = p[_P_KP], p[_P_KP]
    spread = max(s[_S_BP], s[_S_BP + 1], s[_S_BP + 2])
    conv = p[_P_BCONV] * p[_P_BCONV]
    if feeding and spread <= conv:
        kv, kvm = p[_P_BKV], p[_P_BKVM]
    elif feeding and conv > 0.0:
        raise_by = np.sqrt(spread / conv)
        kv, kvm = min(kv, p[_P_BKV] * raise_by), min(kvm, p[_P_BKVM] * raise_by)
    vn, ve, vd = mn + s[_S_VD], me + s[_S_VD + 1], md + s[_S_VD + 2]
    heading_loop = heading_used  # whether the bias loop corrects its heading this step
    if tilt_used and feeding:
        w = p[_P_BNH] * p[_P_BNH] / dt
        for row in range(2):
            j = _S_LU + 3 * row
            h0, h1, h2 = s[j], s[j + 1], s[j + 2]
            if s[_S_MAGSEEN] == 0.0 and s[_S_HDGOK] == 0.0:  # no heading reference: body z left alone
                h2 = 0.0
            y = (vn if row == 0 else ve) + s[_S_LBU + row]
            _bias_measure(s, h0, h1, h2, y - (h0 * s[_S_B] + h1 * s[_S_B + 1] + h2 * s[_S_B + 2]), w, lim)
    if heading_used and (transient & 2) != 0:  # a heading far off (a field pulse): not measured, not corrected
        heading_loop = False
    elif heading_used and feeding:
        h0, h1, h2 = s[_S_LD], s[_S_LD + 1], s[_S_LD + 2]
        y = vd + s[_S_LBD]
        _bias_measure(s, h0, h1, h2, y - (h0 * s[_S_B] + h1 * s[_S_B + 1] + h2 * s[_S_B + 2]),
                      _heading_noise(s, p) ** 2 / dt, lim)
    # the loop model: this step's correction of the bias loop, then the drift R b dt of the propagation;
    # its misalignment from ours takes our correction
    if tilt_used:
        c = 1.0 - kv * dt
        for j in range(6):
            s[_S_LU + j] *= c
        s[_S_LBU] *= c
        s[_S_LBU + 1] *= c
        s[_S_VD] += (kp * mn - kv * vn) * dt
        s[_S_VD + 1] += (kp * me - kv * ve) * dt
    if heading_used:
        s[_S_VD + 2] += kpm * md * dt
    if heading_loop:
        c = 1.0 - kvm * dt
        s[_S_LD] *= c
        s[_S_LD + 1] *= c
        s[_S_LD + 2] *= c
        s[_S_LBD] *= c
        s[_S_VD + 2] -= kvm * vd * dt
    b0, b1, b2 = s[_S_B], s[_S_B + 1], s[_S_B + 2]
    s[_S_LW] += r00 * dt
    s[_S_LW + 1] += r01 * dt
    s[_S_LW + 2] += r02 * dt
    s[_S_LW + 3] += r10 * dt
    s[_S_LW + 4] += r11 * dt
    s[_S_LW + 5] += r12 * dt
    s[_S_LBW] += (r00 * b0 + r01 * b1 + r02 * b2) * dt
    s[_S_LBW + 1] += (r10 * b0 + r11 * b1 + r12 * b2) * dt
    s[_S_LD] += r20 * dt
    s[_S_LD + 1] += r21 * dt
    s[_S_LD + 2] += r22 * dt
    s[_S_LBD] += (r20 * b0 + r21 * b1 + r22 * b2) * dt


@njit(cache=True)
def _heading_noise(s: FloatArray, p: FloatArray) -> float:
    """Noise density (rad sqrt(s)) of this step's heading error for the bias filter: from
    ``bias_heading_noise_clean`` for a field like the reference to ``bias_heading_noise`` at the rejection
    bounds (a field that departs from the Earth's is disturbed: indoors, near iron), the latter too for a
    heading from the GPS course (wind crab) or without field rejection (nothing to compare with)."""
    d = min(1.0, s[_S_MDIST]) if p[_P_MREJ] > 0.0 and s[_S_MAGSEEN] > 0.0 else 1.0
    return p[_P_BNDC] + (p[_P_BND] - p[_P_BNDC]) * d * d


@njit(cache=True)
def _is_gap(s: FloatArray, p: FloatArray, dt: float) -> bool:
    """Whether ``dt`` (s) exceeds ``bias_gap_ratio`` x the typical sample interval (a running mean per
    sample), which then takes it in. Samples lost on a link leave the gyro integrated with one rate
    across the gap: on a flapping wing (4 Hz, tens of deg/s) an attitude error that is not a bias."""
    typical = s[_S_DTLP]
    s[_S_DTLP] = dt if typical == 0.0 else typical + _DT_WEIGHT * (dt - typical)
    return typical > 0.0 and dt > p[_P_BGAP] * typical


@njit(cache=True)
def _is_transient(s: FloatArray, p: FloatArray, dt: float, cn: float, ce: float, cd: float) -> int:
    """Whether this step's correction, NED rates ``cn, ce`` (tilt) and ``cd`` (heading) in rad/s, is a
    transient (alignment, the reference catching up, an acceleration the compensation missed, a wingbeat
    the reference did not average out: not in the model).

    A correction faster than ``bias_max_rate`` is, unless it is steady: its mean over ``_CORRECTION_TAU``
    (an oscillation averages out, a bias error does not) has held at least half ``bias_max_rate`` for
    ``bias_settle_time`` - an unlearned bias of 2-3 deg/s after a hand launch, which must feed the filter.
    A steady one is a transient only above ``bias_max_rate`` + ``bias_transient_sigmas`` x the largest bias
    1-sigma: faster than the bias error can be. Returns bit 1 for the tilt, bit 2 for the heading.
    """
    k = min(1.0, dt / _CORRECTION_TAU)
    s[_S_CLP] += k * (cn - s[_S_CLP])
    s[_S_CLP + 1] += k * (ce - s[_S_CLP + 1])
    s[_S_CLP + 2] += k * (cd - s[_S_CLP + 2])
    limit = p[_P_BMAXR] * p[_P_BMAXR]
    if s[_S_CLP] ** 2 + s[_S_CLP + 1] ** 2 + s[_S_CLP + 2] ** 2 >= 0.25 * limit:
        s[_S_BHI] += dt
    else:
        s[_S_BHI] = 0.0
    if s[_S_BHI] >= p[_P_BSET]:
        bound = p[_P_BMAXR] + p[_P_BTRS] * np.sqrt(max(s[_S_BP], s[_S_BP + 1], s[_S_BP + 2], 0.0))
        limit = bound * bound
    return (1 if cn * cn + ce * ce > limit else 0) | (2 if cd * cd > limit else 0)


@njit(cache=True)
def _bias_converged(s: FloatArray, p: FloatArray) -> bool:
    """Whether every gyro bias variance of state ``s`` is below ``bias_converged_sigma^2``."""
    conv = p[_P_BCONV] * p[_P_BCONV]
    return s[_S_BP] <= conv and s[_S_BP + 1] <= conv and s[_S_BP + 2] <= conv


@njit(cache=True)
def _restart_bias_model(s: FloatArray) -> None:
    """The attitude was set anew: the loop model starts again from no misalignment, the settle time anew."""
    s[_S_LW:_S_BHI + 1] = 0.0
    s[_S_CLP:_S_CLP + 3] = 0.0
    s[_S_VD:_S_VD + 3] = 0.0


@njit(cache=True)
def _reanchor(s: FloatArray, p: FloatArray, gyro: FloatArray, accel: FloatArray, mag: FloatArray) -> None:
    """After a gap longer than max_dt the gyro cannot carry the attitude across: a sample that looks still
    (finite, |f| within ``reanchor_accel_tolerance`` of g, bias-corrected rate below ``reanchor_max_rate``)
    sets the tilt from its specific force and the heading from its field (eq. 20-25), or keeps the heading
    without one, and the gravity reference restarts from it. Any other sample leaves the state as it is."""
    wx, wy, wz = gyro[0] - s[_S_B], gyro[1] - s[_S_B + 1], gyro[2] - s[_S_B + 2]
    if not (np.isfinite(accel[0]) and np.isfinite(accel[1]) and np.isfinite(accel[2])) \
            or not abs(np.sqrt(accel[0] ** 2 + accel[1] ** 2 + accel[2] ** 2) / p[_P_G] - 1.0) <= p[_P_ANCHORTOL] \
            or not wx * wx + wy * wy + wz * wz <= p[_P_ANCHORW] ** 2:
        return
    q = align_one(accel, mag, p[_P_DECL])
    if not (np.isfinite(mag[0]) and np.isfinite(mag[1]) and np.isfinite(mag[2])):
        q0, q1, q2, q3 = s[0], s[1], s[2], s[3]
        yaw = np.arctan2(2.0 * (q1 * q2 + q0 * q3), 2.0 * (q0 * q0 + q1 * q1) - 1.0)
        roll = np.arctan2(-accel[1], -accel[2])
        pitch = np.arcsin(min(1.0, max(-1.0, accel[0] / np.sqrt(accel[0] ** 2 + accel[1] ** 2 + accel[2] ** 2))))
        q = from_euler_one(roll, pitch, yaw)
    s[0], s[1], s[2], s[3] = q[0], q[1], q[2], q[3]
    # the reference as this sample has it (R f points down by construction), smoothing the next ones
    s[_S_LP], s[_S_LP + 1] = 0.0, 0.0
    s[_S_LP + 2] = -np.sqrt(accel[0] ** 2 + accel[1] ** 2 + accel[2] ** 2)
    s[_S_LPOK] = 1.0
    _restart_bias_model(s)


@njit(cache=True)
def _advance(x: float, y: float, z: float, wx: float, wy: float, wz: float, dt: float
             ) -> tuple[float, float, float]:
    """A body vector one step later, as seen from the start-of-step axes: x + dt (w x x)."""
    return x + dt * (wy * z - wz * y), y + dt * (wz * x - wx * z), z + dt * (wx * y - wy * x)


@njit(cache=True)
def step_one(s: FloatArray, p: FloatArray, dt: float, gyro: FloatArray, accel: FloatArray,
             mag: FloatArray, vel_ned: FloatArray) -> int:
    """Advance the filter state ``s`` by one sample in place; returns the flag bits.

    ``dt`` s since the previous sample; ``gyro`` rad/s, ``accel`` specific force m/s^2, ``mag`` (any
    unit, NaN = no new field), all body (3,); ``vel_ned`` a GPS velocity fix received since the
    previous sample, NED m/s (NaN = none). Non-finite gyro or dt <= 0: nothing changes but the flag;
    dt > max_dt: q is re-anchored on this sample if it looks still (``_reanchor``, with Kp > 0), else kept;
    flagged skipped either way.
    """
    gx, gy, gz = gyro[0], gyro[1], gyro[2]
    if dt > p[_P_MAXDT]:
        if p[_P_KP] > 0.0:
            _reanchor(s, p, gyro, accel, mag)
        return _F_SKIP
    if not (dt > 0.0 and np.isfinite(gx) and np.isfinite(gy) and np.isfinite(gz)):
        return _F_SKIP
    flags = 0
    q0, q1, q2, q3 = s[0], s[1], s[2], s[3]
    # R(q), body -> NED (quaternion.matrix_one, eq. 1)
    r00 = 2.0 * (q0 * q0 + q1 * q1) - 1.0
    r01 = 2.0 * (q1 * q2 - q0 * q3)
    r02 = 2.0 * (q1 * q3 + q0 * q2)
    r10 = 2.0 * (q1 * q2 + q0 * q3)
    r11 = 2.0 * (q0 * q0 + q2 * q2) - 1.0
    r12 = 2.0 * (q2 * q3 - q0 * q1)
    r20 = 2.0 * (q1 * q3 - q0 * q2)
    r21 = 2.0 * (q2 * q3 + q0 * q1)
    r22 = 2.0 * (q0 * q0 + q3 * q3) - 1.0
    ax, ay, az = accel[0], accel[1], accel[2]
    acc_ok = np.isfinite(ax) and np.isfinite(ay) and np.isfinite(az)
    has_fix = np.isfinite(vel_ned[0]) and np.isfinite(vel_ned[1]) and np.isfinite(vel_ned[2])
    s[_S_GPSAGE] += dt

    # ---- rest detection and rest gyro bias
    if p[_P_REST] > 0.0 and acc_ok:
        if s[_S_RESTOK] == 0.0:
            s[_S_RGYR], s[_S_RGYR + 1], s[_S_RGYR + 2] = gx, gy, gz
            s[_S_RACC], s[_S_RACC + 1], s[_S_RACC + 2] = ax, ay, az
            s[_S_RESTOK] = 1.0
        k = 1.0 - np.exp(-dt / p[_P_RTAU])
        s[_S_RGYR] += k * (gx - s[_S_RGYR])
        s[_S_RGYR + 1] += k * (gy - s[_S_RGYR + 1])
        s[_S_RGYR + 2] += k * (gz - s[_S_RGYR + 2])
        s[_S_RACC] += k * (ax - s[_S_RACC])
        s[_S_RACC + 1] += k * (ay - s[_S_RACC + 1])
        s[_S_RACC + 2] += k * (az - s[_S_RACC + 2])
        dg = (gx - s[_S_RGYR]) ** 2 + (gy - s[_S_RGYR + 1]) ** 2 + (gz - s[_S_RGYR + 2]) ** 2
        da = (ax - s[_S_RACC]) ** 2 + (ay - s[_S_RACC + 1]) ** 2 + (az - s[_S_RACC + 2]) ** 2
        moving = s[_S_GPSAGE] <= p[_P_GPST] and s[_S_VPREV] ** 2 + s[_S_VPREV + 1] ** 2 > p[_P_RVEL] ** 2
        if dg < p[_P_RGYR] ** 2 and da < p[_P_RACC] ** 2 and not moving:
            s[_S_REST_T] += dt
        else:
            s[_S_REST_T] = 0.0
        if s[_S_REST_T] >= p[_P_RMINT]:
            flags |= _F_REST
            for j in range(3):
                s[_S_B + j] += k * (s[_S_RGYR + j] - s[_S_B + j])
            _limit_bias_variance(s, p[_P_RSIG] ** 2)

    # ---- time alignment (with the NED-frame reference only): f and m are measured at the end of the
    # step, R(q) is the attitude at its start; rotate them by the step's gyro increment first,
    # R(q_end) x ~ R(q) (x + dt w x x). Without it, the wingbeat's rate times its acceleration
    # leaves a steady tilt bias in the reference (0.6 deg for 10 deg, 2 g, 4 Hz at 200 Hz).
    align_time = p[_P_ATAU] > 0.0
    wcx, wcy, wcz = gx - s[_S_B], gy - s[_S_B + 1], gz - s[_S_B + 2]
    if align_time and acc_ok:
        ax, ay, az = _advance(ax, ay, az, wcx, wcy, wcz, dt)

    # ---- gravity error e1, computed in NED: e1_ned = u_ned x [0 0 1], body e1 = R^T e1_ned
    eax, eay = 0.0, 0.0  # gravity part (horizontal), NED
    acc_used = False
    if acc_ok:
        fn, fe, fd = r00 * ax + r01 * ay + r02 * az, r10 * ax + r11 * ay + r12 * az, \
            r20 * ax + r21 * ay + r22 * az
        fnorm = np.sqrt(fn * fn + fe * fe + fd * fd)  # |f|, or with GPS the interval's |mean(R f) - dv/T|
        s[_S_FSUM] += fn * dt
        s[_S_FSUM + 1] += fe * dt
        s[_S_FSUM + 2] += fd * dt
        s[_S_FSUMT] += dt
        if has_fix:
            span = s[_S_FSUMT]
            if p[_P_LINACC] > 0.0 and s[_S_VOK] > 0.0 and span <= p[_P_GPST]:
                # the fixes' interval is [t_prev - delay, t - delay]: the last `delay` s of the previous
                # interval and this one's but its last `delay` s (each at its mean rate)
                lag = min(p[_P_GPSD], span, s[_S_PSUMT])
                wp = lag / s[_S_PSUMT] if s[_S_PSUMT] > 0.0 else 0.0
                wc = 1.0 - lag / span
                xn = (wp * s[_S_PSUM] + wc * s[_S_FSUM] - (vel_ned[0] - s[_S_VPREV])) / span
                xe = (wp * s[_S_PSUM + 1] + wc * s[_S_FSUM + 1] - (vel_ned[1] - s[_S_VPREV + 1])) / span
                xd = (wp * s[_S_PSUM + 2] + wc * s[_S_FSUM + 2]
                      - p[_P_GPSV] * (vel_ned[2] - s[_S_VPREV + 2])) / span
                _low_pass(s, p, span, xn, xe, xd)
                fnorm = np.sqrt(xn * xn + xe * xe + xd * xd)
            s[_S_PSUM], s[_S_PSUM + 1], s[_S_PSUM + 2] = s[_S_FSUM], s[_S_FSUM + 1], s[_S_FSUM + 2]
            s[_S_PSUMT] = span
            s[_S_FSUM], s[_S_FSUM + 1], s[_S_FSUM + 2], s[_S_FSUMT] = 0.0, 0.0, 0.0, 0.0
            s[_S_VPREV], s[_S_VPREV + 1], s[_S_VPREV + 2] = vel_ned[0], vel_ned[1], vel_ned[2]
            s[_S_VOK], s[_S_GPSAGE] = 1.0, 0.0  # this fix starts the next interval
        # a vehicle that was moving when the fixes stopped: its acceleration is unknown, coast on the gyro
        coasting = (p[_P_LINACC] > 0.0 and s[_S_VOK] > 0.0 and s[_S_LPOK] > 0.0
                    and p[_P_GPST] < s[_S_GPSAGE] <= p[_P_GPST] + p[_P_GPSHOLD]
                    and s[_S_VPREV] ** 2 + s[_S_VPREV + 1] ** 2 > p[_P_RVEL] ** 2)
        if not (coasting or (p[_P_LINACC] > 0.0 and s[_S_GPSAGE] <= p[_P_GPST] and s[_S_LPOK] > 0.0)):
            _low_pass(s, p, dt, fn, fe, fd)  # no fixes: every sample updates the reference
        ln = np.sqrt(s[_S_LP] ** 2 + s[_S_LP + 1] ** 2 + s[_S_LP + 2] ** 2)
        if ln > 0.0 and not coasting:
            # u_ned = -lp/|lp|; u x [0 0 1] = [u_e, -u_n, 0]
            un, ue, ud = -s[_S_LP] / ln, -s[_S_LP + 1] / ln, -s[_S_LP + 2] / ln
            angle = np.arctan2(np.sqrt(un * un + ue * ue), ud)
            ok = abs(fnorm / p[_P_G] - 1.0) <= p[_P_ANORM] and angle <= p[_P_AGATE]
            if ok or s[_S_AREJ_T] >= p[_P_AREC]:
                eax, eay = ue, -un
                acc_used = True
    if acc_used:
        s[_S_AREJ_T] = 0.0
    else:
        s[_S_AREJ_T] += dt
        flags |= _F_ACC_REJ
    ex, ey = p[_P_KP] * eax, p[_P_KP] * eay  # Kp-weighted gravity correction, NED

    # ---- magnetic heading error e2 = R^T [0 0 -dpsi]
    mx, my, mz = mag[0], mag[1], mag[2]
    if align_time:
        mx, my, mz = _advance(mx, my, mz, wcx, wcy, wcz, dt)
    edz = 0.0
    yaw_reset = 0.0
    if np.isfinite(mx) and np.isfinite(my) and np.isfinite(mz):
        s[_S_MAGSEEN] = 1.0
        mn, me, md = r00 * mx + r01 * my + r02 * mz, r10 * mx + r11 * my + r12 * mz, \
            r20 * mx + r21 * my + r22 * mz
        norm = np.sqrt(mn * mn + me * me + md * md)
        if norm > 0.0:
            dip = np.arcsin(min(1.0, max(-1.0, md / norm)))
            use = True
            if p[_P_MREJ] > 0.0:
                k = 1.0 - np.exp(-dt / p[_P_MTAU])
                if s[_S_MREF + 2] == 0.0:
                    s[_S_MREF], s[_S_MREF + 1], s[_S_MREF + 2] = norm, dip, 1.0
                dn, dd = abs(norm / s[_S_MREF] - 1.0), abs(dip - s[_S_MREF + 1])
                if dn <= p[_P_MNORM] and dd <= p[_P_MDIP]:
                    # how far inside the bounds (0 .. 1): the heading's noise for the bias filter
                    s[_S_MDIST] = max(dn / p[_P_MNORM] if dn > 0.0 else 0.0, dd / p[_P_MDIP] if dd > 0.0 else 0.0)
                    _mag_reference(s, norm, dip, k)
                    s[_S_MREJ_T] = 0.0
                else:
                    if s[_S_MREJ_T] == 0.0:
                        s[_S_MCAND], s[_S_MCAND + 1] = norm, dip
                    s[_S_MCAND] += k * (norm - s[_S_MCAND])
                    s[_S_MCAND + 1] += k * (dip - s[_S_MCAND + 1])
                    s[_S_MREJ_T] += dt
                    if s[_S_MREJ_T] >= p[_P_MMAXREJ]:
                        s[_S_MREF], s[_S_MREF + 1] = s[_S_MCAND], s[_S_MCAND + 1]
                        s[_S_MREJ_T] = 0.0
                    use = False
                    flags |= _F_MAG_REJ
            if use and mn * mn + me * me > 1e-12 * norm * norm:
                dpsi = _wrap(np.arctan2(me, mn) - p[_P_DECL])
                edz = -dpsi
                flags |= _F_MAG_USED
    elif p[_P_GHDG] > 0.0 and s[_S_MAGSEEN] == 0.0:
        if has_fix:
            fast = vel_ned[0] ** 2 + vel_ned[1] ** 2 >= p[_P_GHDGV] ** 2
            s[_S_CRSOK] = 1.0 if fast else 0.0
            if fast:
                s[_S_CRS] = np.arctan2(vel_ned[1], vel_ned[0])
        if s[_S_CRSOK] > 0.0 and s[_S_GPSAGE] <= p[_P_GPST]:
            dpsi = _wrap(np.arctan2(r10, r00) - s[_S_CRS])
            if s[_S_HDGOK] == 0.0:
                yaw_reset = -dpsi
                s[_S_HDGOK] = 1.0
            else:
                edz = -dpsi
                flags |= _F_MAG_USED
    ez = p[_P_KPM] * edz

    # ---- PI correction in body: delta = R^T e_ned (Kp parts), integral held as the bias b
    dbx = r00 * ex + r10 * ey + r20 * ez
    dby = r01 * ex + r11 * ey + r21 * ez
    dbz = r02 * ex + r12 * ey + r22 * ez
    if p[_P_KI] > 0.0:
        # integral of the unweighted errors, as eq. 19: Ki * integral(e1 + e2)
        ix, iy, iz = eax, eay, edz
        bx = r00 * ix + r10 * iy + r20 * iz
        by = r01 * ix + r11 * iy + r21 * iz
        bz = r02 * ix + r12 * iy + r22 * iz
        lim = p[_P_BLIM]
        s[_S_B] = min(lim, max(-lim, s[_S_B] - p[_P_KI] * bx * dt))
        s[_S_B + 1] = min(lim, max(-lim, s[_S_B + 1] - p[_P_KI] * by * dt))
        s[_S_B + 2] = min(lim, max(-lim, s[_S_B + 2] - p[_P_KI] * bz * dt))
    heading_used = (flags & _F_MAG_USED) != 0
    _bias_step(s, p, dt, p[_P_KP] if acc_used else 0.0, p[_P_KPM] if heading_used else 0.0, -eax, -eay, -edz,
               r00, r01, r02, r10, r11, r12, r20, r21, r22)
    wx = gx - s[_S_B] + dbx  # the bias may have moved with the integral term: read it again
    wy = gy - s[_S_B + 1] + dby
    wz = gz - s[_S_B + 2] + dbz

    # ---- q <- normalise(q + 1/2 q (x) [0, w] dt)   (quaternion.multiply_one with a pure quaternion)
    h = 0.5 * dt
    n0 = q0 + h * (-q1 * wx - q2 * wy - q3 * wz)
    n1 = q1 + h * (q0 * wx + q2 * wz - q3 * wy)
    n2 = q2 + h * (q0 * wy - q1 * wz + q3 * wx)
    n3 = q3 + h * (q0 * wz + q1 * wy - q2 * wx)
    nn = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    if not (np.isfinite(nn) and nn > 0.0):
        return flags | _F_SKIP
    if n0 < 0.0:
        nn = -nn
    s[0], s[1], s[2], s[3] = n0 / nn, n1 / nn, n2 / nn, n3 / nn

    # ---- keep the gravity reference in the propagated frame: rotate it by the NED correction e dt
    if s[_S_LPOK] > 0.0 and p[_P_ATAU] > 0.0:
        lx, ly, lz = s[_S_LP], s[_S_LP + 1], s[_S_LP + 2]
        s[_S_LP] = lx + dt * (ey * lz - ez * ly)
        s[_S_LP + 1] = ly + dt * (ez * lx - ex * lz)
        s[_S_LP + 2] = lz + dt * (ex * ly - ey * lx)
    if yaw_reset != 0.0:  # q <- rotation about NED down by yaw_reset (x) q; the heading loop restarts
        s[_S_LD:_S_LD + 3] = 0.0
        s[_S_LBD] = 0.0
        s[_S_VD + 2] = 0.0
        c, z = np.cos(0.5 * yaw_reset), np.sin(0.5 * yaw_reset)
        q0, q1, q2, q3 = s[0], s[1], s[2], s[3]
        s[0], s[1], s[2], s[3] = c * q0 - z * q3, c * q1 - z * q2, c * q2 + z * q1, c * q3 + z * q0
        if s[0] < 0.0:
            s[0], s[1], s[2], s[3] = -s[0], -s[1], -s[2], -s[3]
    return flags


@njit(cache=True, nogil=True)
def _run(s: FloatArray, p: FloatArray, t: FloatArray, gyro: FloatArray, accel: FloatArray,
         mag: FloatArray, vel_ned: FloatArray, out: FloatArray, bias: FloatArray) -> None:
    """Batch loop over :func:`step_one`: row 0 is the initial q, then one step per sample. ``bias``
    (N, 7) receives the bias, its 1-sigma and the converged flag of each row, or is (0, 7): not kept."""
    nan3 = np.full(3, np.nan)
    has_mag = mag.shape[0] > 0
    has_vel = vel_ned.shape[0] > 0
    keep = bias.shape[0] > 0
    out[0] = s[:4]
    if keep:
        _bias_row(s, p, bias[0])
    for i in range(1, t.shape[0]):
        step_one(s, p, t[i] - t[i - 1], gyro[i], accel[i], mag[i] if has_mag else nan3,
                 vel_ned[i] if has_vel else nan3)
        out[i] = s[:4]
        if keep:
            _bias_row(s, p, bias[i])


@njit(cache=True)
def _bias_row(s: FloatArray, p: FloatArray, row: FloatArray) -> None:
    """[b (3), sigma (3), converged] of state ``s``: rad/s, rad/s, 0 or 1."""
    for j in range(3):
        row[j] = s[_S_B + j]
        row[3 + j] = np.sqrt(max(s[_S_BP + j], 0.0))
    row[6] = 1.0 if _bias_converged(s, p) else 0.0


# ----------------------------------------------------------------------------------- public API
def _vector(x: FloatArray | None, name: str) -> FloatArray:
    if x is None:
        return np.full(3, np.nan)
    v = np.asarray(x, dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {v.shape}")
    return v


def _mean_rows(x: FloatArray, name: str) -> FloatArray:
    arr = np.atleast_2d(np.asarray(x, dtype=np.float64))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (3,) or (N, 3), got {np.shape(x)}")
    rows = arr[np.all(np.isfinite(arr), axis=1)]
    if rows.shape[0] == 0:
        raise ValueError(f"{name} has no finite sample")
    return rows.mean(axis=0)


def align(accel: FloatArray, mag: FloatArray | None = None, declination: float = 0.0) -> FloatArray:
    """Initial attitude q (4,), body -> NED, from a still vehicle (ESTIMATORS.md eq. 20-25).

    ``accel``: specific force, m/s^2, (3,) or (N, 3) averaged; ``mag``: field, any unit, (3,) or
    (N, 3) averaged over finite rows, or None (yaw 0); ``declination``: rad, east positive.
    """
    f = _mean_rows(accel, "accel")
    if not np.linalg.norm(f) > 0.0:
        raise ValueError("accel must not be zero for alignment")
    m = np.full(3, np.nan) if mag is None else _mean_rows(mag, "mag")
    return align_one(f, m, float(declination))


def _quaternion(q: FloatArray, name: str) -> FloatArray:
    v = np.asarray(q, dtype=np.float64)
    if v.shape != (4,) or not np.all(np.isfinite(v)) or not np.linalg.norm(v) > 0.0:
        raise ValueError(f"{name} must be a finite non-zero quaternion (4,), got {q!r}")
    v = v / np.linalg.norm(v)
    return -v if v[0] < 0.0 else v


class AttitudeFilter:
    """Streaming complementary filter: one :meth:`step` per IMU sample, same kernel as the batch form.

    Until it is initialised (by :meth:`initialize`, :meth:`set_attitude` or the first sample with a
    finite accelerometer, aligned by eq. 20-25), :meth:`step` only records the sample time.
    """

    def __init__(self, settings: AttitudeSettings = AttitudeSettings()) -> None:
        self.settings = settings
        self._p = _params(settings)
        self._s = _new_state(np.array([1.0, 0.0, 0.0, 0.0]), self._p)
        self._t: float | None = None
        self._initialised = False
        self._bits = 0

    @property
    def q(self) -> FloatArray:
        """Current attitude, body -> NED, scalar first (4,)."""
        return self._s[:4].copy()

    @property
    def gyro_bias(self) -> FloatArray:
        """Current gyro bias estimate, rad/s, body (3,)."""
        return self._s[_S_B:_S_B + 3].copy()

    @property
    def gyro_bias_sigma(self) -> FloatArray:
        """1-sigma uncertainty of each gyro bias component, rad/s, body (3,)."""
        return np.sqrt(np.maximum(self._s[_S_BP:_S_BP + 3], 0.0))

    @property
    def flags(self) -> AttitudeFlags:
        """What the filter did with the last sample."""
        b = self._bits
        return AttitudeFlags(initialised=self._initialised, accel_rejected=bool(b & _F_ACC_REJ),
                             mag_rejected=bool(b & _F_MAG_REJ), mag_used=bool(b & _F_MAG_USED),
                             at_rest=bool(b & _F_REST), sample_skipped=bool(b & _F_SKIP),
                             bias_converged=bool(_bias_converged(self._s, self._p)))

    def initialize(self, accel: FloatArray, mag: FloatArray | None = None) -> FloatArray:
        """Align from still samples (eq. 20-25): accel m/s^2 and mag, (3,) or (N, 3); returns q."""
        return self.set_attitude(align(accel, mag, self.settings.declination))

    def set_attitude(self, q: FloatArray) -> FloatArray:
        """Start from a known attitude q (4,), body -> NED; the other filter states are reset."""
        self._s = _new_state(_quaternion(q, "q"), self._p)
        self._initialised = True
        return self.q

    def set_declination(self, declination: float) -> FloatArray:
        """Use the magnetic declination ``declination`` (rad, east positive) from now on; returns q.

        Once initialised, the heading was referred to the old declination: the attitude and the NED
        vectors the filter holds (gravity reference, GPS-interval integrals) turn about NED down by the
        change, so the heading agrees with the new declination at once instead of converging to it at
        ``kp_mag``. The gyro bias and the field reference (norm, dip) do not depend on it."""
        declination = float(declination)
        if not np.isfinite(declination):
            raise ValueError(f"declination must be finite, got {declination}")
        change = declination - self.settings.declination
        self.settings = replace(self.settings, declination=declination)
        self._p[_P_DECL] = declination
        if self._initialised and change != 0.0:
            turn = from_euler_one(0.0, 0.0, change)  # about NED down: yaw += change
            self._s[_S_Q:_S_Q + 4] = normalize_one(multiply_one(turn, self._s[_S_Q:_S_Q + 4]))
            for i in (_S_LP, _S_FSUM, _S_PSUM):
                self._s[i:i + 3] = rotate_one(turn, self._s[i:i + 3])
            c, z = np.cos(change), np.sin(change)  # the bias loop model's north and east rows turn too
            for n_row, e_row in ((_S_LW, _S_LW + 3), (_S_LW + 1, _S_LW + 4), (_S_LW + 2, _S_LW + 5),
                                 (_S_LU, _S_LU + 3), (_S_LU + 1, _S_LU + 4), (_S_LU + 2, _S_LU + 5),
                                 (_S_LBW, _S_LBW + 1), (_S_LBU, _S_LBU + 1), (_S_VD, _S_VD + 1)):
                north, east = self._s[n_row], self._s[e_row]
                self._s[n_row], self._s[e_row] = c * north - z * east, z * north + c * east
        return self.q

    def step(self, t: float, gyro: FloatArray, accel: FloatArray, mag: FloatArray | None = None,
             vel_ned: FloatArray | None = None) -> FloatArray:
        """Process one sample and return q (4,), body -> NED.

        ``t`` s; ``gyro`` rad/s, ``accel`` specific force m/s^2, ``mag`` any unit (None or NaN: no new
        field this sample), all body (3,); ``vel_ned``: a GPS velocity fix (NED m/s) received since the
        previous sample, or None. Non-finite gyro, or a time step <= 0: q is kept; a step > ``max_dt``:
        q is re-anchored on this sample's specific force (and field) if it looks still (|f| near g, rate
        near zero: ``reanchor_accel_tolerance``, ``reanchor_max_rate``), else kept; both flag
        ``sample_skipped``.
        """
        t = float(t)
        if not np.isfinite(t):
            raise ValueError(f"t must be finite, got {t}")
        g, f = _vector(gyro, "gyro"), _vector(accel, "accel")
        m, v = _vector(mag, "mag"), _vector(vel_ned, "vel_ned")
        if not self._initialised:
            if not (np.all(np.isfinite(f)) and np.linalg.norm(f) > 0.0):
                self._bits = _F_SKIP
                return self.q
            self._s = _new_state(align_one(f, m, self.settings.declination), self._p)
            self._initialised = True
        if self._t is None:
            self._t, self._bits = t, 0
            return self.q
        self._bits = step_one(self._s, self._p, t - self._t, g, f, m, v)
        if t > self._t:
            self._t = t
        return self.q


def _rows(x: FloatArray, n: int, name: str, allow_nan: bool) -> FloatArray:
    arr = np.ascontiguousarray(np.asarray(x, dtype=np.float64))
    if arr.shape != (n, 3):
        raise ValueError(f"{name} must have shape ({n}, 3), got {arr.shape}")
    if not allow_nan and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


@dataclass(frozen=True, slots=True)
class AttitudeTrack:
    """Batch output with the bias: q (N, 4) body -> NED; gyro_bias and gyro_bias_sigma (N, 3) rad/s,
    body; bias_converged (N,) bool (every component's 1-sigma below ``bias_converged_sigma``)."""

    q: FloatArray
    gyro_bias: FloatArray
    gyro_bias_sigma: FloatArray
    bias_converged: FloatArray


def estimate_attitude(t: FloatArray, gyro: FloatArray, accel: FloatArray, mag: FloatArray | None = None,
                      settings: AttitudeSettings = AttitudeSettings(),
                      vel_ned: FloatArray | None = None, q0: FloatArray | None = None) -> FloatArray:
    """Batch form: attitude q (N, 4), body -> NED, for a whole recording (same kernel as the stream).
    Arguments as :func:`track_attitude`, which also returns the gyro bias."""
    return _batch(t, gyro, accel, mag, settings, vel_ned, q0, False).q


def track_attitude(t: FloatArray, gyro: FloatArray, accel: FloatArray, mag: FloatArray | None = None,
                   settings: AttitudeSettings = AttitudeSettings(),
                   vel_ned: FloatArray | None = None, q0: FloatArray | None = None) -> AttitudeTrack:
    """Batch form with the gyro bias, its uncertainty and convergence after each sample.

    ``t`` (N,) s, finite; ``gyro`` (N, 3) rad/s; ``accel`` (N, 3) specific force, m/s^2; ``mag``
    (N, 3) any unit with NaN rows where no new field, or None; ``vel_ned`` (N, 3) GPS velocity fixes,
    NED m/s, on the first sample after each (NaN rows elsewhere), or None; ``q0`` initial attitude, or None to align on
    the first sample (eq. 20-25). Row 0 is the initial attitude. Non-finite gyro/accel rows and
    non-increasing or over-long time steps keep the previous attitude, as in the streaming filter.
    """
    return _batch(t, gyro, accel, mag, settings, vel_ned, q0, True)


def _batch(t: FloatArray, gyro: FloatArray, accel: FloatArray, mag: FloatArray | None,
           settings: AttitudeSettings, vel_ned: FloatArray | None, q0: FloatArray | None,
           keep_bias: bool) -> AttitudeTrack:
    tt = np.ascontiguousarray(np.asarray(t, dtype=np.float64))
    if tt.ndim != 1 or tt.shape[0] == 0:
        raise ValueError(f"t must be a non-empty (N,) array, got shape {tt.shape}")
    if not np.all(np.isfinite(tt)):
        raise ValueError("t contains non-finite values")
    n = tt.shape[0]
    g = _rows(gyro, n, "gyro", True)
    f = _rows(accel, n, "accel", True)
    m = np.empty((0, 3)) if mag is None else _rows(mag, n, "mag", True)
    v = np.empty((0, 3)) if vel_ned is None else _rows(vel_ned, n, "vel_ned", True)
    if q0 is None:
        if not (np.all(np.isfinite(f[0])) and np.linalg.norm(f[0]) > 0.0):
            raise ValueError("the first accel sample is not usable for alignment: give q0")
        start = align_one(f[0], m[0] if m.shape[0] else np.full(3, np.nan), settings.declination)
    else:
        start = _quaternion(q0, "q0")
    p = _params(settings)
    out = np.empty((n, 4))
    bias = np.empty((n if keep_bias else 0, 7))
    _run(_new_state(start, p), p, tt, g, f, m, v, out, bias)
    if not keep_bias:
        empty = np.empty((0, 3))
        return AttitudeTrack(out, empty, empty, np.empty(0, dtype=bool))
    return AttitudeTrack(out, bias[:, :3], bias[:, 3:6], bias[:, 6] > 0.0)
