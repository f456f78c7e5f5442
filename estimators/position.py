"""Position and velocity: one [p v b] Kalman filter per NED axis, GPS/baro fusion, baro->GPS switching.

Model (ESTIMATORS.md section 4), per axis, state ``x = [p v b]`` (position m, velocity m/s, accelerometer
bias m/s^2, all NED), input ``a_k`` = inertial NED acceleration (m/s^2, gravity removed: ``R f + g``)::

    F = [[1, dt, -dt^2/2], [0, 1, -dt], [0, 0, 1]]     B = [dt^2/2, dt, 0]^T
    Q = D(a) [[dt^4/4, dt^3/2, 0], [dt^3/2, dt^2, 0], [0, 0, 0]] + diag(0, 0, q_b dt)

The position/velocity block of Q is eq. 37 from the acceleration variance D(a) (per IMU sample). The
bias row of eq. 37 as printed (``dt^2/2, dt, 1``) is NOT used: it would make the bias a random walk of
variance D(a) per sample, which absorbs the whole measured acceleration; the paper's own tuned Q has a
bias term of 1e-6 independent of D(a). The bias is a random walk of rate ``q_b`` ((m/s^2)^2/s).

The filter predicts at IMU rate with each sample's own dt (``dt <= 0`` rejected; a gap > ``max_gap_s``
re-anchors: the time base jumps, no propagation over the gap, and the position/velocity covariance is
reset to P0 so the next fixes pull the state back). Variants (``kalman.py``): "kalman"; "fading", with
``P- = lambda_step^2 F P F^T + Q`` where ``lambda_step = lambda^(dt / fading_period_s)`` so the memory
length does not depend on the IMU rate; "hinf", the H-infinity update with bound ``theta`` at every
measurement, weighting position and velocity (``L = [I 0]``, ``S_bar = diag(1, 1, 0)``).

Measurements, each with its own validity time ``t_m``:

* GPS, horizontal axes: ``z = [pos, vel]``, ``H = [[1,0,0],[0,1,0]]``, ``R = diag(h_acc^2, speed_acc^2)``
  from the receiver (floored; the paper's R_horizontal = diag(1, 0.04) when the receiver gives none).
* GPS, vertical axis: ``z = [pos_d, vel_d]`` with ``R = diag(v_acc^2, speed_acc^2)`` while the height
  source is "gps"; while it is "baro", the vertical velocity alone (``fuse_gps_vertical_velocity``).
* Barometer: ``z = offset - height`` (NED down), ``H = [1 0 0]``, ``R = D(baro)``, gated at
  ``baro_gate`` sigma. ``offset`` is the baro height of the NED origin, estimated by a scalar random-
  walk Kalman filter from GPS altitude vs the latest baro height while the baro is healthy (so slow
  baro drift is removed) and held while it is not.

Height-source switching: the baro is declared faulty after ``baro_fail_count`` consecutive gate
failures or when the low-passed normalised innovation ``nu / sqrt(S)`` of the fused samples (time
constant ``baro_trend_tau_s``) exceeds ``baro_trend_limit``; the vertical axis then fuses GPS altitude. Baro
innovations keep being computed (not fused); after ``baro_recover_s`` of consecutive innovations within
``baro_recover_gate`` sigma the baro is used again, with its offset shifted by the mean innovation of
that window so that the switch back causes no jump.

Latency. A measurement valid at ``t_m`` is fused into the state at the filter time ``t_f`` (the last IMU
sample) through the transition over ``tau = t_m - t_f``: ``H_eff = H F(tau)``,
``z_eff = z - H B(tau) a_last`` (exact for a constant acceleration over ``tau``). The batch form
processes all samples in validity-time order, so ``|tau|`` is at most one IMU period; a streaming
caller may pass late GPS samples (``t_m`` up to ``max_latency_s`` behind) and they are fused with this
backward transition (older ones are recorded and rejected).

Event order (batch, and what a streaming caller must do to get the same result): by timestamp; at equal
t, the IMU sample first (predict), then GPS, then baro. Output row i of the batch form is the state after
every event with timestamp <= imu_t[i].

Layers: njit step kernels over plain arrays (state ``x`` (3, 3), ``P`` (3, 3, 3), scalar state ``s``,
parameters ``prm``) shared by ``PositionFilter`` (streaming) and ``run_position`` (batch).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from estimators.kalman import VARIANTS, Innovation, Variant, hinf_update, update

FloatArray = np.ndarray
Vec3 = tuple[float, float, float]

# sources of innovation records
SRC_GPS_N, SRC_GPS_E, SRC_GPS_D, SRC_GPS_VD, SRC_BARO = 0, 1, 2, 3, 4
SOURCE_NAMES: tuple[str, ...] = ("gps_n", "gps_e", "gps_d", "gps_vd", "baro")
HEIGHT_BARO, HEIGHT_GPS = 0, 1
HEIGHT_SOURCES: tuple[str, ...] = ("baro", "gps")

# scalar state s[...]
(S_T, S_HAVE_T, S_HAVE_GPS, S_HAVE_BARO, S_SOURCE, S_FAILS, S_TREND, S_REC_T0, S_REC_N, S_REC_SUM,
 S_OFF, S_OFF_VAR, S_OFF_T, S_BARO_H, S_BARO_T, S_AX, S_AY, S_AZ, S_GAPS, S_BAD_DT, S_REJ_T0, _, _,
 S_REJECTING, _, _, S_GPS_RESETS, S_GBIAS, S_GBIAS_T, S_ANCHOR_N, S_OFF_REF, S_RETURNING,
 S_GPS_SWITCHED) = range(33)
N_SCALARS = S_GPS_SWITCHED + 1  # the last index above: numba does not bounds-check

# parameters prm[...] (flattened PositionSettings)
(P_VARIANT, P_LAMBDA, P_FADE_PERIOD, P_THETA, P_ACC_VAR, _, _, P_BIAS_RW, _, _, P_P0, _, _, _, _, _, _, _,
 _, P_USE_RX, P_R_POS, P_R_VEL, P_R_ALT, P_R_BARO, P_MIN_H, P_MIN_V, P_MIN_SPD, P_GPS_GATE, P_BARO_GATE,
 P_FUSE_VD, P_FAIL_N, P_TREND_TAU, P_TREND_LIM, P_REC_S, P_REC_GATE, P_OFF_RW, P_MAX_GAP,
 P_MAX_LAT, P_GPS_RESET, P_OFF_P0, P_GBIAS_TAU, P_ANCHOR_N, P_RETURN_TAU, P_RETURN_MAX,
 P_BARO_TIMEOUT) = range(45)
N_PARAMS = P_BARO_TIMEOUT + 1

# innovation record row rec[...]
(R_T, R_SRC, R_DIM, R_NU0, R_NU1, R_S00, R_S01, R_S11, R_NIS, R_RATIO, R_ACC, R_BOUND) = range(12)
REC_WIDTH = 12


@dataclass(frozen=True, slots=True)
class PositionSettings:
    """Position filter settings (units in the names' comments); defaults are the tuned ones.

    Paper values (ESTIMATORS.md section 4, OCR-uncertain) are the starting points: P0 per axis as below,
    R_horizontal = diag(1, 0.04), R_baro = 1.524 m^2, R_gps_alt = 9 m^2, bias term of Q 1e-6.
    """

    variant: Variant = "kalman"
    fading_lambda: float = 1.02  # paper's lambda, applied per fading_period_s
    fading_period_s: float = 0.01  # s, the paper's filter cycle
    hinf_theta: float = 0.01  # bound, S_bar = diag(1, 1, 0)
    accel_var: Vec3 = (0.25, 0.25, 0.25)  # D(a), (m/s^2)^2 per IMU sample, N E D
    bias_rw: Vec3 = (1e-4, 1e-4, 1e-4)  # (m/s^2)^2/s
    p0_n: Vec3 = (8.0, 0.18, 6.4e-5)  # m^2, (m/s)^2, (m/s^2)^2
    p0_e: Vec3 = (32.0, 0.5, 6.4e-5)
    p0_d: Vec3 = (125.0, 338.0, 1e-4)
    use_receiver_accuracy: bool = True  # R from h_acc, v_acc, speed_acc when they are > 0
    r_gps_pos: float = 1.0  # m^2, horizontal position when no receiver accuracy
    r_gps_vel: float = 0.04  # (m/s)^2
    r_gps_alt: float = 9.0  # m^2
    r_baro: float = 0.3  # m^2, D(baro) (paper: 1.524); the simulated baro: 0.2 m noise + 0.35 m ripple RMS
    min_h_acc: float = 0.3  # m, floor on the receiver's 1-sigma accuracies
    min_v_acc: float = 0.5  # m
    min_speed_acc: float = 0.05  # m/s
    gps_gate: float = 10.0  # sigma
    baro_gate: float = 5.0  # sigma
    fuse_gps_vertical_velocity: bool = True
    baro_fail_count: int = 3  # consecutive gate failures -> GPS height (60 ms at 50 Hz)
    baro_trend_tau_s: float = 1.0  # s
    baro_trend_limit: float = 2.5  # low-passed nu / sqrt(S)
    baro_recover_s: float = 2.0  # s of consistent innovations -> baro height again
    baro_recover_gate: float = 3.0  # sigma
    baro_offset_rw: float = 1e-6  # m^2/s, drift of the baro offset (weather), corrected from GPS altitude
    # over tens of minutes: GPS altitude errors are correlated over ~20 s, so a faster offset follows them
    baro_offset_p0: float = 1e-4  # m^2: the baro is zeroed where the filter starts (the origin), as at home
    baro_anchor_samples: int = 25  # baro samples averaged for that zero (not fused meanwhile)
    baro_return_tau_s: float = 20.0  # s: after a fault, the baro zero glides back to its pre-fault value
    baro_return_max_m: float = 3.0  # m: ... unless it moved more than this (then the baro changed)
    baro_timeout_s: float = 1.0  # s without a baro sample (or none at all): GPS height
    gps_height_bias_tau_s: float = 10.0  # s, low-pass of GPS down minus the estimate while the baro is used
    max_gap_s: float = 0.5  # s, IMU gap that re-anchors
    max_latency_s: float = 0.5  # s, older (or newer) measurements are rejected
    gps_reset_s: float = 2.0  # s of continuous GPS rejection on an axis -> reset it to GPS

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        for name in ("accel_var", "bias_rw", "p0_n", "p0_e", "p0_d"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(f"{name} must be three finite positive values, got {getattr(self, name)}")
        positive = ("fading_period_s", "r_gps_pos", "r_gps_vel", "r_gps_alt", "r_baro", "min_h_acc",
                    "min_v_acc", "min_speed_acc", "gps_gate", "baro_gate", "baro_trend_tau_s",
                    "baro_trend_limit", "baro_recover_s", "baro_recover_gate", "baro_offset_rw",
                    "baro_offset_p0", "gps_height_bias_tau_s", "baro_return_tau_s", "baro_return_max_m",
                    "baro_timeout_s", "max_gap_s", "max_latency_s", "gps_reset_s")
        for name in positive:
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not (np.isfinite(self.fading_lambda) and self.fading_lambda >= 1.0):
            raise ValueError(f"fading_lambda must be >= 1, got {self.fading_lambda}")
        if not (np.isfinite(self.hinf_theta) and self.hinf_theta >= 0.0):
            raise ValueError(f"hinf_theta must be >= 0, got {self.hinf_theta}")
        if self.baro_anchor_samples < 1:
            raise ValueError(f"baro_anchor_samples must be >= 1, got {self.baro_anchor_samples}")
        if self.baro_fail_count < 1:
            raise ValueError(f"baro_fail_count must be >= 1, got {self.baro_fail_count}")

    def as_array(self) -> FloatArray:
        """The settings flattened for the njit kernels (index constants P_*)."""
        prm = np.zeros(N_PARAMS)
        prm[P_VARIANT] = VARIANTS.index(self.variant)
        prm[P_LAMBDA] = self.fading_lambda
        prm[P_FADE_PERIOD] = self.fading_period_s
        prm[P_THETA] = self.hinf_theta
        prm[P_ACC_VAR:P_ACC_VAR + 3] = self.accel_var
        prm[P_BIAS_RW:P_BIAS_RW + 3] = self.bias_rw
        prm[P_P0:P_P0 + 9] = np.concatenate([self.p0_n, self.p0_e, self.p0_d])
        prm[P_USE_RX] = float(self.use_receiver_accuracy)
        prm[P_R_POS], prm[P_R_VEL], prm[P_R_ALT] = self.r_gps_pos, self.r_gps_vel, self.r_gps_alt
        prm[P_R_BARO] = self.r_baro
        prm[P_MIN_H], prm[P_MIN_V], prm[P_MIN_SPD] = self.min_h_acc, self.min_v_acc, self.min_speed_acc
        prm[P_GPS_GATE], prm[P_BARO_GATE] = self.gps_gate, self.baro_gate
        prm[P_FUSE_VD] = float(self.fuse_gps_vertical_velocity)
        prm[P_FAIL_N] = self.baro_fail_count
        prm[P_TREND_TAU], prm[P_TREND_LIM] = self.baro_trend_tau_s, self.baro_trend_limit
        prm[P_REC_S], prm[P_REC_GATE] = self.baro_recover_s, self.baro_recover_gate
        prm[P_OFF_RW], prm[P_OFF_P0] = self.baro_offset_rw, self.baro_offset_p0
        prm[P_GBIAS_TAU] = self.gps_height_bias_tau_s
        prm[P_ANCHOR_N] = self.baro_anchor_samples
        prm[P_RETURN_TAU], prm[P_RETURN_MAX] = self.baro_return_tau_s, self.baro_return_max_m
        prm[P_BARO_TIMEOUT] = self.baro_timeout_s
        prm[P_MAX_GAP], prm[P_MAX_LAT] = self.max_gap_s, self.max_latency_s
        prm[P_GPS_RESET] = self.gps_reset_s
        return prm


# --------------------------------------------------------------------------- model
@njit(cache=True)
def transition(dt: float, f: FloatArray) -> None:
    """Fill F(dt) (3, 3) of the [p v b] model."""
    f[0, 0], f[0, 1], f[0, 2] = 1.0, dt, -0.5 * dt * dt
    f[1, 0], f[1, 1], f[1, 2] = 0.0, 1.0, -dt
    f[2, 0], f[2, 1], f[2, 2] = 0.0, 0.0, 1.0


@njit(cache=True)
def process_noise(dt: float, accel_var: float, bias_rw: float, q: FloatArray) -> None:
    """Fill Q(dt) (3, 3): eq. 37's position/velocity block from D(a), bias random walk q_b dt."""
    dt2 = dt * dt
    q[0, 0], q[0, 1], q[0, 2] = accel_var * dt2 * dt2 / 4.0, accel_var * dt2 * dt / 2.0, 0.0
    q[1, 0], q[1, 1], q[1, 2] = q[0, 1], accel_var * dt2, 0.0
    q[2, 0], q[2, 1], q[2, 2] = 0.0, 0.0, bias_rw * dt


@njit(cache=True, inline="always")
def predict_axis(x: FloatArray, p: FloatArray, dt: float, accel: float, accel_var: float, bias_rw: float,
                 fading: float) -> None:
    """``kalman.predict`` for this model's F(dt), B a, Q(dt), in closed form (the IMU-rate hot loop;
    tested equal to the generic kernel). x (3,), P (3, 3) in place; fading is lambda_step."""
    h = 0.5 * dt * dt
    x[0] += dt * x[1] - h * x[2] + h * accel  # x- = F x + B a
    x[1] += -dt * x[2] + dt * accel
    p00, p01, p02 = p[0, 0], p[0, 1], p[0, 2]
    p11, p12, p22 = p[1, 1], p[1, 2], p[2, 2]
    a00 = p00 + dt * p01 - h * p02  # rows of F P
    a01 = p01 + dt * p11 - h * p12
    a02 = p02 + dt * p12 - h * p22
    b1 = p11 - dt * p12
    b2 = p12 - dt * p22
    lam2 = fading * fading
    dt2 = dt * dt
    n00 = lam2 * (a00 + dt * a01 - h * a02) + accel_var * dt2 * dt2 / 4.0  # P- = lambda^2 F P F^T + Q
    n01 = lam2 * (a01 - dt * a02) + accel_var * dt2 * dt / 2.0
    n02 = lam2 * a02
    n11 = lam2 * (b1 - dt * b2) + accel_var * dt2
    n12 = lam2 * b2
    n22 = lam2 * p22 + bias_rw * dt
    p[0, 0], p[0, 1], p[0, 2] = n00, n01, n02
    p[1, 0], p[1, 1], p[1, 2] = n01, n11, n12
    p[2, 0], p[2, 1], p[2, 2] = n02, n12, n22


@njit(cache=True)
def _reset_pv_covariance(p: FloatArray, prm: FloatArray, axis: int) -> None:
    for i in range(3):
        for j in range(3):
            if i != j and (i < 2 or j < 2):
                p[axis, i, j] = 0.0
    p[axis, 0, 0] = prm[P_P0 + 3 * axis]
    p[axis, 1, 1] = prm[P_P0 + 3 * axis + 1]


@njit(cache=True)
def init_state(prm: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Zero state, P0 per axis, empty scalar state."""
    x = np.zeros((3, 3))
    p = np.zeros((3, 3, 3))
    for a in range(3):
        for k in range(3):
            p[a, k, k] = prm[P_P0 + 3 * a + k]
    s = np.zeros(N_SCALARS)
    return x, p, s


@njit(cache=True, inline="always")
def imu_step(x: FloatArray, p: FloatArray, s: FloatArray, prm: FloatArray, t: float,
             accel: FloatArray) -> int:
    """Predict every axis to ``t`` with the NED acceleration (3,).
    Returns 0 predicted, 1 first sample (anchors time), 2 rejected (dt <= 0), 3 gap re-anchor."""
    if s[S_HAVE_T] == 0.0:
        s[S_T], s[S_HAVE_T], s[S_BARO_T] = t, 1.0, t  # (baro timeout counts from here)
        s[S_AX], s[S_AY], s[S_AZ] = accel[0], accel[1], accel[2]
        return 1
    dt = t - s[S_T]
    if not dt > 0.0:
        s[S_BAD_DT] += 1.0
        return 2
    s[S_AX], s[S_AY], s[S_AZ] = accel[0], accel[1], accel[2]
    s[S_T] = t
    if dt > prm[P_MAX_GAP]:
        s[S_GAPS] += 1.0
        for a in range(3):
            _reset_pv_covariance(p, prm, a)
        return 3
    fading = 1.0
    if prm[P_VARIANT] == 1.0:
        fading = prm[P_LAMBDA] ** (dt / prm[P_FADE_PERIOD])
    for a in range(3):
        predict_axis(x[a], p[a], dt, accel[a], prm[P_ACC_VAR + a], prm[P_BIAS_RW + a], fading)
    return 0


@njit(cache=True)
def _fuse(x: FloatArray, p: FloatArray, s: FloatArray, prm: FloatArray, axis: int, t: float,
          z: FloatArray, h: FloatArray, r: FloatArray, gate: float, source: int, rec: FloatArray) -> bool:
    """Latency-compensated update of one axis (or only its record for gate = 0); fills ``rec``."""
    tau = t - s[S_T]
    if abs(tau) > prm[P_MAX_LAT]:
        gate = 0.0
    h_eff = np.empty_like(h)  # H F(tau), F(tau) = [[1, tau, -tau^2/2], [0, 1, -tau], [0, 0, 1]]
    for i in range(h.shape[0]):
        h_eff[i, 0] = h[i, 0]
        h_eff[i, 1] = h[i, 0] * tau + h[i, 1]
        h_eff[i, 2] = -0.5 * tau * tau * h[i, 0] - tau * h[i, 1] + h[i, 2]
    acc = s[S_AX + axis]
    z_eff = np.empty_like(z)  # z - H B(tau) a
    for i in range(z.shape[0]):
        z_eff[i] = z[i] - h[i, 0] * (0.5 * tau * tau * acc) - h[i, 1] * (tau * acc)
    if prm[P_VARIANT] == 2.0:
        s_bar = np.zeros((3, 3))  # L = [I 0]: the bound is on position and velocity, not the bias
        s_bar[0, 0], s_bar[1, 1] = 1.0, 1.0
        nu, cov, nis, ratio, ok, bound = hinf_update(x[axis], p[axis], z_eff, h_eff, r, prm[P_THETA],
                                                     s_bar, gate)
    else:
        nu, cov, nis, ratio, ok = update(x[axis], p[axis], z_eff, h_eff, r, gate)
        bound = True
    m = z.shape[0]
    rec[:] = 0.0
    rec[R_T], rec[R_SRC], rec[R_DIM] = t, source, m
    rec[R_NU0], rec[R_S00] = nu[0], cov[0, 0]
    if m == 2:
        rec[R_NU1], rec[R_S01], rec[R_S11] = nu[1], cov[0, 1], cov[1, 1]
    rec[R_NIS], rec[R_RATIO] = nis, ratio
    rec[R_ACC] = 1.0 if ok else 0.0
    rec[R_BOUND] = 1.0 if bound else 0.0
    return ok


@njit(cache=True, inline="always")
def _update_scalar3(x: FloatArray, p: FloatArray, z: float, h0: float, h1: float, h2: float, r: float,
                    gate: float) -> tuple[float, float, float, float, bool]:
    """``kalman.update`` of one axis (x (3,), P (3, 3)) with one scalar measurement, H = [h0 h1 h2], as
    ``kalman._update_scalar`` computes it (the same operations in the same order: the same bits) but without
    an array: (nu, S, nis, test_ratio, accepted). The IMU-rate filter's baro and vertical-velocity path."""
    pht0 = p[0, 0] * h0 + p[0, 1] * h1 + p[0, 2] * h2  # P- h^T
    pht1 = p[1, 0] * h0 + p[1, 1] * h1 + p[1, 2] * h2
    pht2 = p[2, 0] * h0 + p[2, 1] * h1 + p[2, 2] * h2
    nu = z - h0 * x[0] - h1 * x[1] - h2 * x[2]
    s = r + h0 * pht0 + h1 * pht1 + h2 * pht2
    if not s > 0.0:
        return nu, s, np.inf, np.inf, False
    nis = nu * nu / s
    ratio = nis / (gate * gate) if gate > 0.0 else np.inf
    if not ratio <= 1.0:
        return nu, s, nis, ratio, False
    g0, g1, g2 = pht0 / s, pht1 / s, pht2 / s  # K = P- h^T / S
    x[0] += g0 * nu
    x[1] += g1 * nu
    x[2] += g2 * nu
    # (I - K h) P-, row by row, then P = (I - K h) P- (I - K h)^T + K r K^T (Joseph form), symmetric
    a00 = p[0, 0] - g0 * h0 * p[0, 0] - g0 * h1 * p[1, 0] - g0 * h2 * p[2, 0]
    a01 = p[0, 1] - g0 * h0 * p[0, 1] - g0 * h1 * p[1, 1] - g0 * h2 * p[2, 1]
    a02 = p[0, 2] - g0 * h0 * p[0, 2] - g0 * h1 * p[1, 2] - g0 * h2 * p[2, 2]
    a10 = p[1, 0] - g1 * h0 * p[0, 0] - g1 * h1 * p[1, 0] - g1 * h2 * p[2, 0]
    a11 = p[1, 1] - g1 * h0 * p[0, 1] - g1 * h1 * p[1, 1] - g1 * h2 * p[2, 1]
    a12 = p[1, 2] - g1 * h0 * p[0, 2] - g1 * h1 * p[1, 2] - g1 * h2 * p[2, 2]
    a20 = p[2, 0] - g2 * h0 * p[0, 0] - g2 * h1 * p[1, 0] - g2 * h2 * p[2, 0]
    a21 = p[2, 1] - g2 * h0 * p[0, 1] - g2 * h1 * p[1, 1] - g2 * h2 * p[2, 1]
    a22 = p[2, 2] - g2 * h0 * p[0, 2] - g2 * h1 * p[1, 2] - g2 * h2 * p[2, 2]
    n00 = a00 + r * g0 * g0 - a00 * h0 * g0 - a01 * h1 * g0 - a02 * h2 * g0
    n01 = a01 + r * g0 * g1 - a00 * h0 * g1 - a01 * h1 * g1 - a02 * h2 * g1
    n02 = a02 + r * g0 * g2 - a00 * h0 * g2 - a01 * h1 * g2 - a02 * h2 * g2
    n11 = a11 + r * g1 * g1 - a10 * h0 * g1 - a11 * h1 * g1 - a12 * h2 * g1
    n12 = a12 + r * g1 * g2 - a10 * h0 * g2 - a11 * h1 * g2 - a12 * h2 * g2
    n22 = a22 + r * g2 * g2 - a20 * h0 * g2 - a21 * h1 * g2 - a22 * h2 * g2
    p[0, 0], p[0, 1], p[0, 2] = n00, n01, n02
    p[1, 0], p[1, 1], p[1, 2] = n01, n11, n12
    p[2, 0], p[2, 1], p[2, 2] = n02, n12, n22
    return nu, s, nis, ratio, True


@njit(cache=True)
def _fuse_scalar(x: FloatArray, p: FloatArray, s: FloatArray, prm: FloatArray, axis: int, t: float, z: float,
                 h0: float, h1: float, h2: float, r: float, gate: float, source: int, rec: FloatArray) -> bool:
    """:func:`_fuse` of a scalar measurement (H = [h0 h1 h2], R = r) without allocating: the same result."""
    if prm[P_VARIANT] == 2.0:  # (the H-infinity update has no scalar form here: the general path)
        h = np.empty((1, 3))
        h[0, 0], h[0, 1], h[0, 2] = h0, h1, h2
        return _fuse(x, p, s, prm, axis, t, np.full(1, z), h, np.full((1, 1), r), gate, source, rec)
    tau = t - s[S_T]
    if abs(tau) > prm[P_MAX_LAT]:
        gate = 0.0
    e0 = h0  # H F(tau)
    e1 = h0 * tau + h1
    e2 = -0.5 * tau * tau * h0 - tau * h1 + h2
    acc = s[S_AX + axis]
    z_eff = z - h0 * (0.5 * tau * tau * acc) - h1 * (tau * acc)  # z - H B(tau) a
    nu, cov, nis, ratio, ok = _update_scalar3(x[axis], p[axis], z_eff, e0, e1, e2, r, gate)
    rec[:] = 0.0
    rec[R_T], rec[R_SRC], rec[R_DIM] = t, source, 1.0
    rec[R_NU0], rec[R_S00] = nu, cov
    rec[R_NIS], rec[R_RATIO] = nis, ratio
    rec[R_ACC] = 1.0 if ok else 0.0
    rec[R_BOUND] = 1.0
    return ok


@njit(cache=True)
def _variance(acc: float, floor: float, fallback: float, use_rx: bool) -> float:
    if use_rx and acc > 0.0:
        a = max(acc, floor)
        return a * a
    return fallback


@njit(cache=True)
def _update_baro_offset(s: FloatArray, prm: FloatArray, t: float, gps_down: float, r_alt: float) -> None:
    """Scalar Kalman filter of the baro offset from GPS altitude vs the latest baro height."""
    if (s[S_HAVE_BARO] == 0.0 or s[S_SOURCE] != HEIGHT_BARO or abs(t - s[S_BARO_T]) > prm[P_MAX_LAT]
            or s[S_ANCHOR_N] < prm[P_ANCHOR_N]):
        return
    xo = np.array([s[S_OFF]])
    po = np.array([[s[S_OFF_VAR] + prm[P_OFF_RW] * max(t - s[S_OFF_T], 0.0)]])
    z = np.array([s[S_BARO_H] + gps_down])  # offset implied by this pair: down = offset - height
    update(xo, po, z, np.ones((1, 1)), np.array([[r_alt + prm[P_R_BARO]]]), prm[P_BARO_GATE])
    s[S_OFF], s[S_OFF_VAR], s[S_OFF_T] = xo[0], po[0, 0], t


@njit(cache=True)
def _watch_rejection(x: FloatArray, p: FloatArray, s: FloatArray, prm: FloatArray, axis: int, t: float,
                     accepted: bool, pos: float, vel: float, with_pos: bool) -> None:
    """Reset an axis to the GPS fix after ``gps_reset_s`` of continuous rejection (a diverged filter
    would otherwise gate out every fix for ever)."""
    if accepted:
        s[S_REJECTING + axis] = 0.0
        return
    if s[S_REJECTING + axis] == 0.0:
        s[S_REJECTING + axis], s[S_REJ_T0 + axis] = 1.0, t
        return
    if t - s[S_REJ_T0 + axis] >= prm[P_GPS_RESET]:
        lag = s[S_T] - t
        if with_pos:
            x[axis, 0] = pos + vel * lag
        x[axis, 1] = vel
        _reset_pv_covariance(p, prm, axis)
        s[S_REJECTING + axis] = 0.0
        s[S_GPS_RESETS] += 1.0


@njit(cache=True)
def gps_step(x: FloatArray, p: FloatArray, s: FloatArray, prm: FloatArray, t: float, pos: FloatArray,
             vel: FloatArray, h_acc: float, v_acc: float, speed_acc: float, recs: FloatArray) -> int:
    """Fuse one GPS fix (NED position m, velocity m/s, 1-sigma accuracies); fills ``recs`` (3, W) and
    returns the number of records. The first fix initialises position and velocity."""
    if s[S_HAVE_T] == 0.0:
        s[S_T], s[S_HAVE_T], s[S_BARO_T] = t, 1.0, t  # (baro timeout counts from here)
    use_rx = prm[P_USE_RX] != 0.0
    r_pos = _variance(h_acc, prm[P_MIN_H], prm[P_R_POS], use_rx)
    r_alt = _variance(v_acc, prm[P_MIN_V], prm[P_R_ALT], use_rx)
    r_vel = _variance(speed_acc, prm[P_MIN_SPD], prm[P_R_VEL], use_rx)
    if s[S_HAVE_GPS] == 0.0:
        lag = s[S_T] - t
        for a in range(3):
            x[a, 0] = pos[a] + vel[a] * lag
            x[a, 1] = vel[a]
            _reset_pv_covariance(p, prm, a)
        s[S_HAVE_GPS] = 1.0
        s[S_ANCHOR_N] = 0.0  # zero the baro again, about the position the first fix gave
    else:
        _update_baro_offset(s, prm, t, pos[2], r_alt)
    baro_fresh = t - s[S_BARO_T] <= prm[P_BARO_TIMEOUT]
    if s[S_SOURCE] == HEIGHT_BARO and not baro_fresh:  # no baro (at all, or any more): GPS height
        s[S_SOURCE], s[S_GPS_SWITCHED] = HEIGHT_GPS, 1.0
        s[S_OFF_REF], s[S_RETURNING] = s[S_OFF], 0.0
        s[S_REC_N], s[S_REC_SUM] = 0.0, 0.0
    if s[S_SOURCE] == HEIGHT_BARO:  # GPS height's bias against the baro-held estimate, for a fault
        alpha = min(max(t - s[S_GBIAS_T], 0.0) / prm[P_GBIAS_TAU], 1.0) if s[S_GBIAS_T] > 0.0 else 1.0
        s[S_GBIAS] += alpha * (pos[2] - x[2, 0] - s[S_GBIAS])
        s[S_GBIAS_T] = t
    h2 = np.zeros((2, 3))
    h2[0, 0], h2[1, 1] = 1.0, 1.0
    r2 = np.zeros((2, 2))
    r2[0, 0], r2[1, 1] = r_pos, r_vel
    for a in range(2):
        ok = _fuse(x, p, s, prm, a, t, np.array([pos[a], vel[a]]), h2, r2, prm[P_GPS_GATE], a, recs[a])
        _watch_rejection(x, p, s, prm, a, t, ok, pos[a], vel[a], True)
    if s[S_SOURCE] == HEIGHT_GPS:
        r2[0, 0] = r_alt
        ok = _fuse(x, p, s, prm, 2, t, np.array([pos[2] - s[S_GBIAS], vel[2]]), h2, r2, prm[P_GPS_GATE],
                   SRC_GPS_D, recs[2])
        _watch_rejection(x, p, s, prm, 2, t, ok, pos[2], vel[2], True)
        return 3
    if prm[P_FUSE_VD] != 0.0:
        ok = _fuse_scalar(x, p, s, prm, 2, t, vel[2], 0.0, 1.0, 0.0, r_vel, prm[P_GPS_GATE], SRC_GPS_VD, recs[2])
        _watch_rejection(x, p, s, prm, 2, t, ok, pos[2], vel[2], False)
        return 3
    return 2


@njit(cache=True)
def baro_step(x: FloatArray, p: FloatArray, s: FloatArray, prm: FloatArray, t: float, height: float,
              rec: FloatArray) -> int:
    """Fuse (or, while the height source is GPS, only check) one baro height (m, up); fills ``rec``.
    Returns 0, or 1 when the height source switched to GPS, 2 when it switched back to baro."""
    if s[S_HAVE_T] == 0.0:
        s[S_T], s[S_HAVE_T], s[S_BARO_T] = t, 1.0, t  # (baro timeout counts from here)
    dt_baro = t - s[S_BARO_T] if s[S_HAVE_BARO] != 0.0 else 0.0
    s[S_HAVE_BARO] = 1.0
    s[S_BARO_H], s[S_BARO_T] = height, t
    if s[S_ANCHOR_N] < prm[P_ANCHOR_N]:  # zeroing: the offset is the mean of height + estimated down
        s[S_ANCHOR_N] += 1.0
        s[S_OFF] += (height + x[2, 0] - s[S_OFF]) / s[S_ANCHOR_N]
        s[S_OFF_VAR], s[S_OFF_T] = prm[P_OFF_P0], t
        rec[:] = 0.0
        rec[R_T], rec[R_SRC], rec[R_DIM] = t, SRC_BARO, 1.0
        return 0
    z = s[S_OFF] - height  # H = [1 0 0], R = D(baro)
    r = prm[P_R_BARO]
    if s[S_SOURCE] == HEIGHT_BARO:
        if s[S_RETURNING] != 0.0:  # glide the zero back: the estimate follows smoothly, no jump
            s[S_OFF] += (s[S_OFF_REF] - s[S_OFF]) * min(max(dt_baro, 0.0) / prm[P_RETURN_TAU], 1.0)
            z = s[S_OFF] - height
        ok = _fuse_scalar(x, p, s, prm, 2, t, z, 1.0, 0.0, 0.0, r, prm[P_BARO_GATE], SRC_BARO, rec)
        s[S_FAILS] = 0.0 if ok else s[S_FAILS] + 1.0
        if ok:  # trend of the fused innovations (a gated spike is not a trend)
            alpha = min(max(dt_baro, 0.0) / prm[P_TREND_TAU], 1.0)
            s[S_TREND] += alpha * (rec[R_NU0] / np.sqrt(rec[R_S00]) - s[S_TREND])
        if s[S_FAILS] >= prm[P_FAIL_N] or abs(s[S_TREND]) > prm[P_TREND_LIM]:
            s[S_SOURCE] = HEIGHT_GPS
            s[S_OFF_REF], s[S_RETURNING] = s[S_OFF], 0.0  # the healthy zero, to return to
            s[S_FAILS], s[S_TREND], s[S_REC_N], s[S_REC_SUM] = 0.0, 0.0, 0.0, 0.0
            return 1
        return 0
    _fuse_scalar(x, p, s, prm, 2, t, z, 1.0, 0.0, 0.0, r, 0.0, SRC_BARO, rec)  # record only
    # Recovery: the baro is self-consistent again - every innovation of the window within the gate of
    # the window's mean (an offset against the GPS-held estimate is allowed: GPS height drifts).
    nu, sigma = rec[R_NU0], np.sqrt(rec[R_S00])
    if s[S_REC_N] == 0.0 or abs(nu - s[S_REC_SUM] / s[S_REC_N]) > prm[P_REC_GATE] * sigma:
        s[S_REC_T0], s[S_REC_N], s[S_REC_SUM] = t, 0.0, 0.0
    s[S_REC_N] += 1.0
    s[S_REC_SUM] += nu
    if t - s[S_REC_T0] >= prm[P_REC_S]:
        s[S_OFF] -= s[S_REC_SUM] / s[S_REC_N]  # re-anchor: the mean innovation becomes zero (no jump)
        s[S_OFF_T] = t
        # The GPS-held height drifted during the fault; if the baro's own zero is still plausible,
        # glide back to it (the baro is the better relative height), else keep the new one.
        s[S_RETURNING] = 1.0 if abs(s[S_OFF] - s[S_OFF_REF]) <= prm[P_RETURN_MAX] else 0.0
        s[S_SOURCE] = HEIGHT_BARO
        s[S_REC_N], s[S_REC_SUM] = 0.0, 0.0
        return 2
    return 0


# --------------------------------------------------------------------------- records
@dataclass(frozen=True, slots=True)
class PositionState:
    """Filter state at time ``t`` (s): pos m, vel m/s, bias m/s^2 (NED, (3,)); ``p_diag`` (3 axes N E D,
    3 states p v b) the covariance diagonals; ``height_source`` "baro" | "gps"."""

    t: float
    pos: FloatArray
    vel: FloatArray
    bias: FloatArray
    p_diag: FloatArray
    height_source: str


@dataclass(frozen=True, slots=True)
class InnovationLog:
    """Innovation records of a batch run, one row per fusion attempt.

    t (s); source code (``SOURCE_NAMES``); dim 1 or 2; nu (K, 2) and S (K, 2, 2), zero beyond dim;
    components: gps_n/e/d (pos, vel), gps_vd (vel), baro (down position). nis, test_ratio, accepted,
    bound_ok as in ``kalman.Innovation``. Baro rows while the height source is GPS are checks only
    (accepted False, test_ratio inf); measurements more than ``max_latency_s`` from the filter time too.
    """

    t: FloatArray
    source: FloatArray
    dim: FloatArray
    nu: FloatArray
    S: FloatArray
    nis: FloatArray
    test_ratio: FloatArray
    accepted: FloatArray
    bound_ok: FloatArray

    @staticmethod
    def from_rows(rows: FloatArray) -> InnovationLog:
        s = np.zeros((rows.shape[0], 2, 2))
        s[:, 0, 0], s[:, 0, 1], s[:, 1, 0], s[:, 1, 1] = (rows[:, R_S00], rows[:, R_S01], rows[:, R_S01],
                                                          rows[:, R_S11])
        return InnovationLog(rows[:, R_T].copy(), rows[:, R_SRC].astype(np.int8),
                             rows[:, R_DIM].astype(np.int8), rows[:, R_NU0:R_NU1 + 1].copy(), s,
                             rows[:, R_NIS].copy(), rows[:, R_RATIO].copy(), rows[:, R_ACC] != 0.0,
                             rows[:, R_BOUND] != 0.0)


def _innovation_of_row(row: FloatArray) -> Innovation:
    m = int(row[R_DIM])
    nu = row[R_NU0:R_NU0 + m].copy()
    cov = np.array([[row[R_S00], row[R_S01]], [row[R_S01], row[R_S11]]])[:m, :m]
    return Innovation(nu, cov, float(row[R_NIS]), float(row[R_RATIO]), bool(row[R_ACC]),
                      bool(row[R_BOUND]), float(row[R_T]), SOURCE_NAMES[int(row[R_SRC])])


@dataclass(frozen=True, slots=True)
class PositionTrack:
    """Batch output at IMU rate (rows = imu_t): pos, vel, bias (N, 3) NED; p_diag (N, 3, 3);
    height_source (N,) int8 (0 baro, 1 gps); innovations; switch_t (s) and switch_to (height source
    code after each switch); imu_rejected (dt <= 0), gaps (re-anchors) and gps_resets counts."""

    t: FloatArray
    pos: FloatArray
    vel: FloatArray
    bias: FloatArray
    p_diag: FloatArray
    height_source: FloatArray
    innovations: InnovationLog
    switch_t: FloatArray
    switch_to: FloatArray
    imu_rejected: int = 0
    gaps: int = 0
    gps_resets: int = 0


# --------------------------------------------------------------------------- streaming
def _vector(name: str, v: FloatArray, n: int = 3) -> FloatArray:
    out = np.ascontiguousarray(v, dtype=np.float64)
    if out.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} contains non-finite values: {out}")
    return out


def _scalar(name: str, v: float) -> float:
    out = float(v)
    if not np.isfinite(out):
        raise ValueError(f"{name} must be finite, got {v}")
    return out


class PositionFilter:
    """Streaming position filter: call ``predict`` per IMU sample and ``update_gps`` / ``update_baro`` per
    measurement, in timestamp order (see the module docstring for the tie rule and late GPS)."""

    def __init__(self, settings: PositionSettings | None = None) -> None:
        self.settings = settings or PositionSettings()
        self._prm = self.settings.as_array()
        self._x, self._p, self._s = init_state(self._prm)
        self._recs = np.zeros((3, REC_WIDTH))
        self.switches: list[tuple[float, str]] = []

    def predict(self, t: float, accel_ned: FloatArray) -> None:
        """Propagate to ``t`` (s) with the inertial NED acceleration (m/s^2, gravity removed)."""
        imu_step(self._x, self._p, self._s, self._prm, _scalar("t", t),
                 _vector("accel_ned", accel_ned))

    def update_gps(self, t: float, pos_ned: FloatArray, vel_ned: FloatArray, h_acc: float, v_acc: float,
                   speed_acc: float) -> list[Innovation]:
        """Fuse a GPS fix valid at ``t``: NED position m, velocity m/s, 1-sigma accuracies (m, m, m/s;
        <= 0 means unknown)."""
        n = gps_step(self._x, self._p, self._s, self._prm, _scalar("t", t), _vector("pos_ned", pos_ned),
                     _vector("vel_ned", vel_ned), _scalar("h_acc", h_acc), _scalar("v_acc", v_acc),
                     _scalar("speed_acc", speed_acc), self._recs)
        if self._s[S_GPS_SWITCHED] != 0.0:
            self.switches.append((float(t), self.height_source))
            self._s[S_GPS_SWITCHED] = 0.0
        return [_innovation_of_row(self._recs[i]) for i in range(n)]

    def update_baro(self, t: float, height_m: float) -> Innovation:
        """Fuse a barometric height (m, up, any fixed zero) valid at ``t``."""
        event = baro_step(self._x, self._p, self._s, self._prm, _scalar("t", t),
                          _scalar("height_m", height_m), self._recs[0])
        if event:
            self.switches.append((float(t), self.height_source))
        return _innovation_of_row(self._recs[0])

    @property
    def height_source(self) -> str:
        """"baro" or "gps": what the vertical axis fuses for height."""
        return HEIGHT_SOURCES[int(self._s[S_SOURCE])]

    @property
    def baro_offset(self) -> float:
        """Baro height (m) of the NED origin: NED down = baro_offset - baro height."""
        return float(self._s[S_OFF])

    @property
    def state(self) -> PositionState:
        return PositionState(float(self._s[S_T]), self._x[:, 0].copy(), self._x[:, 1].copy(),
                             self._x[:, 2].copy(), np.diagonal(self._p, axis1=1, axis2=2).copy(),
                             self.height_source)

    @property
    def imu_rejected(self) -> int:
        return int(self._s[S_BAD_DT])

    @property
    def gaps(self) -> int:
        return int(self._s[S_GAPS])

    @property
    def gps_resets(self) -> int:
        return int(self._s[S_GPS_RESETS])


# --------------------------------------------------------------------------- batch
@njit(cache=True)
def _drain(x, p, s, prm, gps_t, gps_pos, gps_vel, gps_acc, baro_t, baro_h, recs, switch_t, switch_to,
           t_limit, inclusive, ig, ib, n_rec, n_sw):
    """Process the measurements with t < t_limit (or <= when ``inclusive``), GPS first at equal t."""
    while True:
        tg = gps_t[ig] if ig < gps_t.shape[0] else np.inf
        tb = baro_t[ib] if ib < baro_t.shape[0] else np.inf
        tm = min(tg, tb)
        if tm == np.inf or tm > t_limit or (tm == t_limit and not inclusive):
            return ig, ib, n_rec, n_sw
        if tg <= tb:
            n_rec += gps_step(x, p, s, prm, tg, gps_pos[ig], gps_vel[ig], gps_acc[ig, 0], gps_acc[ig, 1],
                              gps_acc[ig, 2], recs[n_rec:n_rec + 3])
            if s[S_GPS_SWITCHED] != 0.0:
                switch_t[n_sw], switch_to[n_sw] = tg, HEIGHT_GPS
                n_sw += 1
                s[S_GPS_SWITCHED] = 0.0
            ig += 1
        else:
            if baro_step(x, p, s, prm, tb, baro_h[ib], recs[n_rec]) != 0:
                switch_t[n_sw], switch_to[n_sw] = tb, s[S_SOURCE]
                n_sw += 1
            n_rec += 1
            ib += 1


@njit(cache=True, nogil=True)
def _run_kernel(x, p, s, prm, imu_t, accel, gps_t, gps_pos, gps_vel, gps_acc, baro_t, baro_h,
                out_pos, out_vel, out_bias, out_pdiag, out_src, recs, switch_t, switch_to):
    ig, ib, n_rec, n_sw = 0, 0, 0, 0
    n_gps, n_baro = gps_t.shape[0], baro_t.shape[0]
    keep_p = out_pdiag.shape[0] > 0  # (an empty out_pdiag: the covariance diagonals are not kept)
    for i in range(imu_t.shape[0]):
        t_next = min(gps_t[ig] if ig < n_gps else np.inf, baro_t[ib] if ib < n_baro else np.inf)
        if t_next < imu_t[i]:  # (checked here: a call per IMU sample would cost more than the filter)
            ig, ib, n_rec, n_sw = _drain(x, p, s, prm, gps_t, gps_pos, gps_vel, gps_acc, baro_t, baro_h,
                                         recs, switch_t, switch_to, imu_t[i], False, ig, ib, n_rec, n_sw)
        imu_step(x, p, s, prm, imu_t[i], accel[i])
        t_next = min(gps_t[ig] if ig < n_gps else np.inf, baro_t[ib] if ib < n_baro else np.inf)
        if t_next <= imu_t[i]:
            ig, ib, n_rec, n_sw = _drain(x, p, s, prm, gps_t, gps_pos, gps_vel, gps_acc, baro_t, baro_h,
                                         recs, switch_t, switch_to, imu_t[i], True, ig, ib, n_rec, n_sw)
        for a in range(3):
            out_pos[i, a], out_vel[i, a], out_bias[i, a] = x[a, 0], x[a, 1], x[a, 2]
            if keep_p:
                for k in range(3):
                    out_pdiag[i, a, k] = p[a, k, k]
        out_src[i] = s[S_SOURCE]
    ig, ib, n_rec, n_sw = _drain(x, p, s, prm, gps_t, gps_pos, gps_vel, gps_acc, baro_t, baro_h, recs,
                                 switch_t, switch_to, np.inf, True, ig, ib, n_rec, n_sw)
    return n_rec, n_sw


def _column(name: str, v: FloatArray, width: int | None, n: int | None = None) -> FloatArray:
    out = np.ascontiguousarray(v, dtype=np.float64)
    shape_ok = out.ndim == 1 if width is None else (out.ndim == 2 and out.shape[1] == width)
    if not shape_ok or (n is not None and out.shape[0] != n):
        want = f"({n if n is not None else 'N'},{'' if width is None else f' {width}'})"
        raise ValueError(f"{name} must have shape {want}, got {out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} contains non-finite values")
    return out


def run_position(imu_t: FloatArray, accel_ned: FloatArray, gps_t: FloatArray, gps_pos_ned: FloatArray,
                 gps_vel_ned: FloatArray, gps_acc: FloatArray, baro_t: FloatArray, baro_height: FloatArray,
                 settings: PositionSettings | None = None, covariance: bool = True) -> PositionTrack:
    """Batch position filter over whole streams (same kernels as ``PositionFilter``).

    imu_t (N,) s and accel_ned (N, 3) m/s^2 inertial NED acceleration; gps_t (G,) validity times,
    gps_pos_ned (G, 3) m, gps_vel_ned (G, 3) m/s, gps_acc (G, 3) = (h_acc m, v_acc m, speed_acc m/s);
    baro_t (B,), baro_height (B,) m up. GPS and baro are processed in validity-time order (stable sort).
    covariance: keep the covariance diagonals per sample (``p_diag``; else it is (0, 3, 3): 72 bytes a sample
    not written, 50 MB for an hour at 200 Hz).
    """
    settings = settings or PositionSettings()
    imu_t = _column("imu_t", imu_t, None)
    n = imu_t.shape[0]
    accel = _column("accel_ned", accel_ned, 3, n)
    gps_t = _column("gps_t", gps_t, None)
    g = gps_t.shape[0]
    gps_pos = _column("gps_pos_ned", gps_pos_ned, 3, g)
    gps_vel = _column("gps_vel_ned", gps_vel_ned, 3, g)
    gps_accuracy = _column("gps_acc", gps_acc, 3, g)
    baro_t = _column("baro_t", baro_t, None)
    baro_h = _column("baro_height", baro_height, None, baro_t.shape[0])
    og = np.argsort(gps_t, kind="stable")
    ob = np.argsort(baro_t, kind="stable")
    prm = settings.as_array()
    x, p, s = init_state(prm)
    out_pos, out_vel, out_bias = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    out_pdiag = np.empty((n if covariance else 0, 3, 3))
    out_src = np.empty(n, dtype=np.int8)
    recs = np.zeros((3 * g + baro_t.shape[0], REC_WIDTH))
    switch_t = np.zeros(baro_t.shape[0] + g)
    switch_to = np.zeros(baro_t.shape[0] + g)
    n_rec, n_sw = _run_kernel(x, p, s, prm, imu_t, accel, gps_t[og], np.ascontiguousarray(gps_pos[og]),
                              np.ascontiguousarray(gps_vel[og]), np.ascontiguousarray(gps_accuracy[og]),
                              baro_t[ob], baro_h[ob], out_pos, out_vel, out_bias, out_pdiag, out_src,
                              recs, switch_t, switch_to)
    return PositionTrack(imu_t, out_pos, out_vel, out_bias, out_pdiag, out_src,
                         InnovationLog.from_rows(recs[:n_rec]), switch_t[:n_sw].copy(),
                         switch_to[:n_sw].astype(np.int8), int(s[S_BAD_DT]), int(s[S_GAPS]),
                         int(s[S_GPS_RESETS]))
