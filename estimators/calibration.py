"""Sensor calibration: gyroscope bias, magnetometer and accelerometer ellipsoid fits (paper section 2.3).

Every sensor uses one model, in its own units and body axes (FRD)::

    calibrated = matrix @ (raw - offset)

* Gyroscope (rad/s): ``matrix`` is the identity and ``offset`` the bias. The vehicle must be still:
  stillness is checked on the gyro norm, the gyro spread and the accelerometer-norm spread, and a moving
  record is refused with the measured figures. The bias starts as the mean of the first samples and is
  refined by a scalar Kalman filter per axis with the random-constant model
  ``b_k = b_{k-1} (+ w_k)``, ``z_k = b_k + v_k`` (``w`` an optional random walk, ``v`` the sensor noise).
  With no random walk the filter's estimate is the mean of all samples, the minimum-variance estimate
  of a constant in white noise; a random walk weights recent samples more (slow thermal drift).
* Magnetometer (any field unit): hard-iron offset ``c`` and symmetric soft-iron matrix ``W`` such that
  ``|W (m - c)|`` equals the field strength. An algebraic least-squares quadric fit gives the start, a
  nonlinear least-squares fit of the radial residual ``|S (m - c)| - 1`` (``S`` symmetric) refines it so
  the offsets are unbiased. The fitted radius is ``det(S)^(-1/3)``, the radius of the sphere with the
  ellipsoid's volume; ``W = strength * S`` with ``strength`` the fitted radius, or the expected local
  field strength when given.
* Accelerometer (m/s^2): the same radial fit with the radius fixed to g, on the means of still
  orientations. Nine parameters (3 offsets, 3 scales on the diagonal, 3 cross-axis terms off the
  diagonal of a SYMMETRIC matrix - the symmetric factor removes the rotation that the norm cannot see)
  from at least nine distinct orientations; six axis-aligned parameters (offsets and a diagonal matrix,
  like ArduPilot's 6-position calibration) from six to eight.

A symmetric matrix is the polar factor of any distortion: the calibrated vector is right up to a fixed
rotation of the sensor axes, which no norm-based calibration can observe.

Acceptance (``accepted`` False with a ``reason`` naming each failed criterion and its figures):

* magnetometer, ArduPilot-like limits in milligauss whatever the input unit (``units`` is one of
  ``"gauss"``, ``"mgauss"``, ``"uT"``): fitness <= 16 mG, fitted radius 150-950 mG, diagonal of the
  unit-determinant soft-iron shape 0.2-5, its off-diagonal terms below 1 in magnitude, and coverage of
  the sphere of calibrated directions: 80 equal-area bins (8 bands of equal height in z - equal area by
  Archimedes' hat-box theorem - times 10 longitude sectors), a bin occupied when it holds at least 2
  samples (one glitch does not count), at least 30 of 80 occupied (ArduPilot's rule of thumb);
* accelerometer: RMS of ``|calibrated| - g`` below 0.32 m/s^2, scales (matrix diagonal) in 0.9-1.1, and
  orientations that spread enough to make the fit well-conditioned.

Pure numerics: no I/O, no clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

FloatArray = np.ndarray
IntArray = np.ndarray

STANDARD_GRAVITY = 9.80665  # m/s^2

MILLIGAUSS_PER_UNIT: dict[str, float] = {"gauss": 1000.0, "mgauss": 1.0, "uT": 10.0}
"""Milligauss in one unit of each supported magnetic field unit (1 uT = 10 mG)."""

_COVERAGE_BANDS = 8
_COVERAGE_SECTORS = 10


class CalibrationInputError(ValueError):
    """The samples given to a calibration are malformed (shape, non-finite values, time base)."""


# --------------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """A calibration: ``calibrated = matrix @ (raw - offset)``.

    sensor: "gyro", "accel" or "mag". offset: (3,) in ``units``. matrix: (3, 3), dimensionless for the
    gyro and accelerometer; for the magnetometer it maps raw field to calibrated field in the same unit.
    fitness: RMS residual in ``units`` (gyro: residual std about the bias; accel: RMS of
    ``|calibrated| - g``; mag: RMS of ``|calibrated| - strength``). accepted: whether every acceptance
    criterion passed; reason: None when accepted, otherwise the failed criteria with their figures.
    The offset and matrix of a refused fit are kept for inspection; do not apply them.
    """

    sensor: str
    offset: FloatArray
    matrix: FloatArray
    fitness: float
    units: str
    accepted: bool
    reason: str | None

    def __post_init__(self) -> None:
        offset = np.array(self.offset, dtype=np.float64).reshape(3)
        matrix = np.array(self.matrix, dtype=np.float64).reshape(3, 3)
        offset.setflags(write=False)
        matrix.setflags(write=False)
        object.__setattr__(self, "offset", offset)
        object.__setattr__(self, "matrix", matrix)
        object.__setattr__(self, "fitness", float(self.fitness))

    def apply(self, raw: FloatArray) -> FloatArray:
        """Calibrated vector(s) ``matrix @ (raw - offset)`` for raw (3,) or (N, 3), in ``units``."""
        arr = np.asarray(raw, dtype=np.float64)
        if arr.shape[-1:] != (3,) or arr.ndim > 2:
            raise CalibrationInputError(f"expected raw of shape (3,) or (N, 3), got {arr.shape}")
        return (arr - self.offset) @ self.matrix.T

    def to_json_dict(self) -> dict:
        """JSON-ready ``{"sensor", "offset": [3], "matrix": [[3],[3],[3]], "fitness", "units",
        "accepted", "reason"}`` (plain floats, bools, None)."""
        return {
            "sensor": self.sensor,
            "offset": [float(v) for v in self.offset],
            "matrix": [[float(v) for v in row] for row in self.matrix],
            "fitness": self.fitness,
            "units": self.units,
            "accepted": bool(self.accepted),
            "reason": self.reason,
        }


# --------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class GyroCalibrationSettings:
    """Stillness thresholds and bias-filter tuning for :func:`calibrate_gyro`.

    max_rate: rad/s, largest allowed |gyro| of any sample, bias included (the MPU6050's zero-rate
    tolerance is +-20 deg/s = 0.35 rad/s). max_rate_std: rad/s, largest per-axis std of the gyro about
    its mean (noise ~0.005 rad/s at 200 Hz; rotation or handling shows as spread).
    max_accel_norm_std: m/s^2, largest std of |accel| (bumps, handling). min_duration: s, shortest
    record. initial_samples: samples averaged for the filter's initial bias. bias_random_walk:
    rad/s/sqrt(s), random-walk density of the bias in the Kalman filter; 0 is the random-constant model.
    """

    max_rate: float = 0.35
    max_rate_std: float = 0.02
    max_accel_norm_std: float = 0.1
    min_duration: float = 2.0
    initial_samples: int = 100
    bias_random_walk: float = 0.0


@dataclass(frozen=True)
class MagCalibrationSettings:
    """Acceptance limits for :func:`calibrate_mag`; field limits in milligauss whatever the input unit.

    max_fitness_mgauss: mG, largest RMS of ``|calibrated| - strength``. min_radius_mgauss,
    max_radius_mgauss: mG, range of the fitted radius (Earth's field is 250-650 mG). min_diagonal,
    max_diagonal: range of the diagonal of the unit-determinant soft-iron shape; max_off_diagonal: its
    largest off-diagonal magnitude. min_coverage: fraction of the 80 equal-area direction bins that
    must hold at least min_samples_per_bin samples. min_samples: fewest samples to fit.
    """

    max_fitness_mgauss: float = 16.0
    min_radius_mgauss: float = 150.0
    max_radius_mgauss: float = 950.0
    min_diagonal: float = 0.2
    max_diagonal: float = 5.0
    max_off_diagonal: float = 1.0
    min_coverage: float = 30.0 / 80.0
    min_samples_per_bin: int = 2
    min_samples: int = 50


@dataclass(frozen=True)
class AccelCalibrationSettings:
    """Still-segment detection and acceptance for :func:`still_orientations` / :func:`calibrate_accel`.

    still_window: s, window of the moving per-axis std. still_max_std: m/s^2, largest per-axis std in a
    window for it to count as still (noise ~0.02 m/s^2). min_still_duration: s, shortest still segment.
    min_separation: rad, still segments closer than this in direction are one orientation (merged).
    nominal_rate: Hz, sample rate assumed when no time stamps are given. max_rms_residual: m/s^2,
    largest RMS of ``|calibrated| - g``. min_scale, max_scale: range of the matrix diagonal.
    min_rcond: smallest reciprocal condition number of the column-normalised fit Jacobian; below it
    the orientations are too similar to separate offsets from scales.
    """

    still_window: float = 0.25
    still_max_std: float = 0.1
    min_still_duration: float = 1.0
    min_separation: float = math.radians(15.0)
    nominal_rate: float = 200.0
    max_rms_residual: float = 0.32
    min_scale: float = 0.9
    max_scale: float = 1.1
    min_rcond: float = 0.05


# --------------------------------------------------------------------------- input checks
def _vectors(name: str, x: FloatArray, min_rows: int = 1) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise CalibrationInputError(f"{name}: expected shape (N, 3), got {arr.shape}")
    if arr.shape[0] < min_rows:
        raise CalibrationInputError(f"{name}: need at least {min_rows} samples, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationInputError(f"{name}: contains non-finite values")
    return np.ascontiguousarray(arr)


def _times(t: FloatArray, n: int) -> FloatArray:
    arr = np.asarray(t, dtype=np.float64)
    if arr.shape != (n,):
        raise CalibrationInputError(f"t: expected shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationInputError("t: contains non-finite values")
    if n > 1 and np.any(np.diff(arr) <= 0.0):
        raise CalibrationInputError("t: time stamps must be strictly increasing")
    return arr


# --------------------------------------------------------------------------- gyroscope
@njit(cache=True)
def _random_constant_kf(z: FloatArray, dt: FloatArray, x0: float, p0: float, r: float,
                        q_density: float) -> tuple[float, float]:
    """Scalar Kalman filter of a (random-walk) constant from measurements z (N,); returns (x, P)."""
    x, p = x0, p0
    for k in range(z.shape[0]):
        p = p + q_density * dt[k]  # predict: b_k = b_{k-1} + w, Var(w) = q dt
        gain = p / (p + r)  # K = P- / (P- + R)
        x = x + gain * (z[k] - x)  # x = x- + K (z - x-)
        p = (1.0 - gain) * p  # P = (1 - K) P-
    return x, p


def _stillness_failures(gyro: FloatArray, accel: FloatArray, s: GyroCalibrationSettings) -> list[str]:
    failures = []
    peak_rate = float(np.max(np.linalg.norm(gyro, axis=1)))
    if peak_rate > s.max_rate:
        failures.append(f"gyro norm peaks at {peak_rate:.4f} rad/s > {s.max_rate:.4f} rad/s")
    rate_std = gyro.std(axis=0)
    axis = int(np.argmax(rate_std))
    if rate_std[axis] > s.max_rate_std:
        failures.append(f"gyro {'xyz'[axis]} std {rate_std[axis]:.4f} rad/s > {s.max_rate_std:.4f} rad/s")
    accel_norm_std = float(np.linalg.norm(accel, axis=1).std())
    if accel_norm_std > s.max_accel_norm_std:
        failures.append(f"accel norm std {accel_norm_std:.4f} m/s^2 > {s.max_accel_norm_std:.4f} m/s^2")
    return failures


def calibrate_gyro(t: FloatArray, gyro: FloatArray, accel: FloatArray,
                   settings: GyroCalibrationSettings = GyroCalibrationSettings()) -> CalibrationResult:
    """Gyroscope bias from a still record.

    t: (N,) s, strictly increasing. gyro: (N, 3) rad/s, body FRD. accel: (N, 3) m/s^2 specific force,
    body FRD, same instants. Returns offset = bias (rad/s), identity matrix, fitness = RMS of the
    residual ``gyro - bias`` over all axes (rad/s, the noise level). Refused, with the figures, when
    the record is too short or the vehicle moved (see :class:`GyroCalibrationSettings`).
    """
    gyro = _vectors("gyro", gyro, min_rows=2)
    accel = _vectors("accel", accel)
    if accel.shape[0] != gyro.shape[0]:
        raise CalibrationInputError(f"accel has {accel.shape[0]} rows, gyro {gyro.shape[0]}")
    t = _times(t, gyro.shape[0])

    n0 = min(max(settings.initial_samples, 1), gyro.shape[0])
    residual_var = gyro.var(axis=0)
    dt = np.diff(t)
    bias = np.empty(3)
    for axis in range(3):
        x0 = float(gyro[:n0, axis].mean())
        r = max(float(residual_var[axis]), 1e-30)  # R: measurement noise variance, (rad/s)^2
        bias[axis], _ = _random_constant_kf(gyro[n0:, axis], dt[n0 - 1:], x0, r / n0, r,
                                            settings.bias_random_walk**2)
    fitness = float(np.sqrt(np.mean((gyro - bias) ** 2)))

    failures = []
    duration = float(t[-1] - t[0])
    if duration < settings.min_duration:
        failures.append(f"record lasts {duration:.2f} s < {settings.min_duration:.2f} s")
    moving = _stillness_failures(gyro, accel, settings)
    if moving:
        failures.append("vehicle moving: " + "; ".join(moving))
    return CalibrationResult("gyro", bias, np.eye(3), fitness, "rad/s", not failures,
                             "; ".join(failures) if failures else None)


# --------------------------------------------------------------------------- ellipsoid fits
def _symmetric(p: FloatArray) -> FloatArray:
    """Symmetric 3x3 from [s00, s11, s22, s01, s02, s12]."""
    return np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])


def _radial_fit(x: FloatArray, center: FloatArray, shape: FloatArray, radius: float,
                diagonal: bool) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Nonlinear least squares of ``|S (x - c)| - radius`` over c (3,) and symmetric (or diagonal) S.

    x: (N, 3) samples; center, shape: the start. Returns (c, S, Jacobian at the solution).
    """
    def unpack(p: FloatArray) -> tuple[FloatArray, FloatArray]:
        s = np.diag(p[3:6]) if diagonal else _symmetric(p[3:9])
        return p[:3], s

    def residual(p: FloatArray) -> FloatArray:
        c, s = unpack(p)
        return np.linalg.norm((x - c) @ s, axis=1) - radius  # S symmetric: S d = d S

    def jacobian(p: FloatArray) -> FloatArray:
        c, s = unpack(p)
        d = x - c
        y = d @ s
        u = y / np.linalg.norm(y, axis=1, keepdims=True)  # d|y|/dy
        cols = [-(u @ s)]  # d|S(x - c)|/dc = -u^T S
        cols.append(u * d)  # diagonal terms S_jj
        if not diagonal:  # off-diagonal S_jk = S_kj: u_j d_k + u_k d_j
            cols.append(np.stack([u[:, j] * d[:, k] + u[:, k] * d[:, j]
                                  for j, k in ((0, 1), (0, 2), (1, 2))], axis=1))
        return np.concatenate(cols, axis=1)

    from scipy.optimize import least_squares  # (imported here: scipy.optimize is ~0.5 s to import, and the
    # pipeline, which imports this module for CalibrationResult, never fits)

    p0 = np.concatenate([center, np.diag(shape)] if diagonal else
                        [center, np.diag(shape), shape[[0, 0, 1], [1, 2, 2]]])
    solution = least_squares(residual, p0, jac=jacobian, method="lm", xtol=1e-14, ftol=1e-14,
                             gtol=1e-14, max_nfev=200 * p0.size)
    c, s = unpack(solution.x)
    return c, s, jacobian(solution.x)


def _algebraic_ellipsoid(x: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """Linear least-squares quadric fit; (center (3,), M (3, 3)) with (x-c)^T M (x-c) = 1, or None.

    Solves D p = 1 for a x^2 + b y^2 + c z^2 + 2d xy + 2e xz + 2f yz + 2g x + 2h y + 2i z = 1 on
    samples that should already be centred and scaled to about unit size. None when the quadric is
    not an ellipsoid (degenerate coverage).
    """
    d = np.column_stack([x[:, 0] ** 2, x[:, 1] ** 2, x[:, 2] ** 2, 2 * x[:, 0] * x[:, 1],
                         2 * x[:, 0] * x[:, 2], 2 * x[:, 1] * x[:, 2], 2 * x[:, 0], 2 * x[:, 1],
                         2 * x[:, 2]])
    p, *_ = np.linalg.lstsq(d, np.ones(x.shape[0]), rcond=None)
    a = _symmetric(p[[0, 1, 2, 3, 4, 5]])
    if np.any(np.linalg.eigvalsh(a) <= 0.0):
        return None
    center = -np.linalg.solve(a, p[6:9])
    k = 1.0 + center @ a @ center
    return (center, a / k) if k > 0.0 else None


def _sqrtm_spd(m: FloatArray) -> FloatArray:
    w, v = np.linalg.eigh(m)
    return (v * np.sqrt(w)) @ v.T


def sphere_bin_edges() -> tuple[FloatArray, FloatArray]:
    """The coverage bins' edges: z of the 8 equal-height bands (9 values, -1 .. 1; equal height is equal area)
    and longitude ``atan2(y, x)`` of the 10 sectors (11 values, rad, -pi .. pi)."""
    return np.linspace(-1.0, 1.0, _COVERAGE_BANDS + 1), np.linspace(-np.pi, np.pi, _COVERAGE_SECTORS + 1)


def sphere_bins(directions: FloatArray) -> IntArray:
    """Rows of (N, 3) vectors (normalised here) in each of the 80 equal-area bins of the unit sphere, (8, 10):
    [band, sector] with the bands and sectors of :func:`sphere_bin_edges`."""
    u = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    band = np.minimum(((u[:, 2] + 1.0) * 0.5 * _COVERAGE_BANDS).astype(int), _COVERAGE_BANDS - 1)
    lon = np.arctan2(u[:, 1], u[:, 0]) + np.pi
    sector = np.minimum((lon / (2.0 * np.pi) * _COVERAGE_SECTORS).astype(int), _COVERAGE_SECTORS - 1)
    counts = np.bincount(band * _COVERAGE_SECTORS + sector, minlength=_COVERAGE_BANDS * _COVERAGE_SECTORS)
    return counts.reshape(_COVERAGE_BANDS, _COVERAGE_SECTORS)


def sphere_coverage(directions: FloatArray, min_samples_per_bin: int = 2) -> float:
    """Fraction of the 80 equal-area bins of the unit sphere (:func:`sphere_bins`) holding at least
    ``min_samples_per_bin`` of the (N, 3) vectors ``directions``."""
    return float(np.mean(sphere_bins(directions) >= min_samples_per_bin))


def calibrate_mag(field: FloatArray, settings: MagCalibrationSettings = MagCalibrationSettings(),
                  expected_strength: float | None = None, units: str = "gauss") -> CalibrationResult:
    """Hard- and soft-iron calibration from raw magnetometer samples turned through many directions.

    field: (N, 3) raw field, body axes, in ``units`` ("gauss", "mgauss" or "uT"). expected_strength:
    local field strength in ``units`` (e.g. from a world magnetic model); None uses the fitted radius.
    Returns offset c (``units``), symmetric W with ``|W (m - c)| ~ strength``, fitness = RMS of
    ``|W (m - c)| - strength`` in ``units``; acceptance as in the module docstring (limits in mG; the
    radius limits apply to the fitted radius and the diagonal/off-diagonal limits to the
    unit-determinant shape ``W / det(W)^(1/3)``, whether or not expected_strength is given).
    """
    if units not in MILLIGAUSS_PER_UNIT:
        raise CalibrationInputError(f"units must be one of {sorted(MILLIGAUSS_PER_UNIT)}, got {units!r}")
    if expected_strength is not None and not (math.isfinite(expected_strength) and expected_strength > 0):
        raise CalibrationInputError(f"expected_strength must be finite and > 0, got {expected_strength}")
    m = _vectors("field", field, min_rows=1)
    to_mg = MILLIGAUSS_PER_UNIT[units]
    if m.shape[0] < max(settings.min_samples, 10):  # 9 parameters to fit
        mean = m.mean(axis=0)
        return CalibrationResult("mag", mean, np.eye(3), 0.0, units, False,
                                 f"{m.shape[0]} samples < {max(settings.min_samples, 10)}")

    # Centre and scale to about unit size so both fits are well-conditioned, then map back.
    mean = m.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((m - mean) ** 2, axis=1))))
    if scale == 0.0:
        return CalibrationResult("mag", mean, np.eye(3), 0.0, units, False, "all samples are identical")
    xn = (m - mean) / scale
    start = _algebraic_ellipsoid(xn)
    if start is None:
        r = np.linalg.norm(m - mean, axis=1)
        return CalibrationResult("mag", mean, np.eye(3), float(np.sqrt(np.mean((r - r.mean()) ** 2))),
                                 units, False, "samples do not lie on an ellipsoid (too little rotation)")
    cn, sn, _ = _radial_fit(xn, start[0], _sqrtm_spd(start[1]), 1.0, diagonal=False)
    offset = mean + scale * cn
    s = sn / scale  # |S (m - c)| = 1 in the input units
    fitted_radius = float(np.linalg.det(s)) ** (-1.0 / 3.0)
    strength = fitted_radius if expected_strength is None else float(expected_strength)
    matrix = strength * s
    calibrated = (m - offset) @ matrix.T
    fitness = float(np.sqrt(np.mean((np.linalg.norm(calibrated, axis=1) - strength) ** 2)))

    shape = s * fitted_radius  # unit determinant
    failures = []
    if fitness * to_mg > settings.max_fitness_mgauss:
        failures.append(f"fitness {fitness * to_mg:.1f} mG > {settings.max_fitness_mgauss:.1f} mG")
    if not settings.min_radius_mgauss <= fitted_radius * to_mg <= settings.max_radius_mgauss:
        failures.append(f"radius {fitted_radius * to_mg:.1f} mG outside "
                        f"{settings.min_radius_mgauss:.0f}-{settings.max_radius_mgauss:.0f} mG")
    diag = np.diag(shape)
    if np.any(diag < settings.min_diagonal) or np.any(diag > settings.max_diagonal):
        failures.append(f"soft-iron diagonal {np.round(diag, 3).tolist()} outside "
                        f"{settings.min_diagonal}-{settings.max_diagonal}")
    off = float(np.max(np.abs(shape[[0, 0, 1], [1, 2, 2]])))
    if off >= settings.max_off_diagonal:
        failures.append(f"soft-iron off-diagonal {off:.3f} >= {settings.max_off_diagonal}")
    coverage = sphere_coverage(calibrated, settings.min_samples_per_bin)
    if coverage < settings.min_coverage:
        n_bins = _COVERAGE_BANDS * _COVERAGE_SECTORS
        failures.append(f"sphere coverage {round(coverage * n_bins)}/{n_bins} bins < "
                        f"{math.ceil(settings.min_coverage * n_bins)}/{n_bins}")
    return CalibrationResult("mag", offset, matrix, fitness, units, not failures,
                             "; ".join(failures) if failures else None)


# --------------------------------------------------------------------------- accelerometer
def _still_mask(accel: FloatArray, window: int, max_std: float) -> FloatArray:
    """Samples every window of ``window`` samples containing them has per-axis std <= max_std."""
    n = accel.shape[0]
    if n < window:
        return np.zeros(n, dtype=bool)
    x = accel - accel.mean(axis=0)
    c1 = np.concatenate([np.zeros((1, 3)), np.cumsum(x, axis=0)])
    c2 = np.concatenate([np.zeros((1, 3)), np.cumsum(x * x, axis=0)])
    mean = (c1[window:] - c1[:-window]) / window
    var = np.maximum((c2[window:] - c2[:-window]) / window - mean * mean, 0.0)
    moving = np.sqrt(var.max(axis=1)) > max_std  # window starting at i, i = 0 .. n - window
    cum = np.concatenate([[0], np.cumsum(moving)])
    j = np.arange(n)
    lo = np.maximum(j - window + 1, 0)
    hi = np.minimum(j, moving.size - 1)
    return (cum[hi + 1] - cum[lo]) == 0


def still_orientations(accel: FloatArray, t: FloatArray | None = None,
                       settings: AccelCalibrationSettings = AccelCalibrationSettings()) -> FloatArray:
    """Mean specific force (K, 3) of each distinct still orientation in a record, m/s^2.

    accel: (N, 3) m/s^2, body axes. t: (N,) s, or None for samples at ``settings.nominal_rate``.
    Still segments (every ``still_window`` window around a sample below ``still_max_std`` on every
    axis, lasting at least ``min_still_duration``) are averaged; segments within ``min_separation`` of
    an earlier orientation are merged into it (sample-weighted). Rows are in order of first appearance.
    """
    accel = _vectors("accel", accel)
    n = accel.shape[0]
    t = np.arange(n) / settings.nominal_rate if t is None else _times(t, n)
    dt = float(np.median(np.diff(t))) if n > 1 else 1.0 / settings.nominal_rate
    window = max(2, round(settings.still_window / dt))
    still = _still_mask(accel, window, settings.still_max_std)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(np.int8), [0]])))
    sums: list[FloatArray] = []
    counts: list[int] = []
    cos_sep = math.cos(settings.min_separation)
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        if t[stop - 1] - t[start] < settings.min_still_duration:
            continue
        seg_sum, seg_n = accel[start:stop].sum(axis=0), stop - start
        seg_dir = seg_sum / np.linalg.norm(seg_sum)
        for i, total in enumerate(sums):
            if seg_dir @ total / np.linalg.norm(total) > cos_sep:
                sums[i] = total + seg_sum
                counts[i] += seg_n
                break
        else:
            sums.append(seg_sum)
            counts.append(seg_n)
    if not sums:
        return np.empty((0, 3))
    return np.array(sums) / np.array(counts)[:, None]


def _rcond(jacobian: FloatArray) -> float:
    """Reciprocal condition number of the Jacobian with unit-norm columns."""
    norms = np.linalg.norm(jacobian, axis=0)
    sv = np.linalg.svd(jacobian / np.where(norms > 0.0, norms, 1.0), compute_uv=False)
    return float(sv[-1] / sv[0])


def _distinct_count(means: FloatArray, min_separation: float) -> int:
    u = means / np.linalg.norm(means, axis=1, keepdims=True)
    cos_sep = math.cos(min_separation)
    kept: list[FloatArray] = []
    for row in u:
        if all(row @ k <= cos_sep for k in kept):
            kept.append(row)
    return len(kept)


def calibrate_accel(accel: FloatArray, settings: AccelCalibrationSettings = AccelCalibrationSettings(),
                    gravity: float = STANDARD_GRAVITY, t: FloatArray | None = None,
                    orientation_means: bool = False) -> CalibrationResult:
    """Accelerometer offsets, scales and cross-axis terms from still orientations.

    accel: (N, 3) m/s^2 raw specific force, body axes - a record turned through still orientations
    (segmented by :func:`still_orientations`, with time stamps ``t`` (N,) s or None), or, with
    ``orientation_means=True``, one mean per orientation. gravity: m/s^2, the local |g| the calibrated
    norm must match. Nine-parameter symmetric fit with >= 9 distinct orientations (falling back to six
    parameters if the nine are ill-conditioned), six axis-aligned parameters with 6-8; refused with
    fewer than six or orientations too similar to condition the fit. fitness = RMS of
    ``|calibrated| - gravity`` over the orientations, m/s^2.
    """
    if not (math.isfinite(gravity) and gravity > 0.0):
        raise CalibrationInputError(f"gravity must be finite and > 0, got {gravity}")
    means = _vectors("accel", accel, min_rows=0 if orientation_means else 1)
    if not orientation_means:
        means = still_orientations(means, t, settings)
    distinct = _distinct_count(means, settings.min_separation) if means.shape[0] else 0
    if distinct < 6:
        return CalibrationResult("accel", np.zeros(3), np.eye(3), 0.0, "m/s^2", False,
                                 f"{distinct} distinct still orientations < 6 (at least "
                                 f"{math.degrees(settings.min_separation):.0f} deg apart)")

    start_scale = gravity / float(np.mean(np.linalg.norm(means, axis=1)))
    for diagonal in (False, True) if distinct >= 9 else (True,):  # nine parameters, else six
        offset, matrix, jac = _radial_fit(means, np.zeros(3), start_scale * np.eye(3), gravity, diagonal)
        rcond = _rcond(jac)
        if rcond >= settings.min_rcond:
            break
    residual = np.linalg.norm((means - offset) @ matrix.T, axis=1) - gravity
    fitness = float(np.sqrt(np.mean(residual**2)))

    failures = []
    if rcond < settings.min_rcond:
        failures.append(f"orientations too similar: fit conditioning {rcond:.3g} < {settings.min_rcond:.3g}")
    if fitness > settings.max_rms_residual:
        failures.append(f"RMS residual {fitness:.3f} m/s^2 > {settings.max_rms_residual:.3f} m/s^2")
    scales = np.diag(matrix)
    if np.any(scales < settings.min_scale) or np.any(scales > settings.max_scale):
        failures.append(f"scales {np.round(scales, 4).tolist()} outside "
                        f"{settings.min_scale}-{settings.max_scale}")
    return CalibrationResult("accel", offset, matrix, fitness, "m/s^2", not failures,
                             "; ".join(failures) if failures else None)
