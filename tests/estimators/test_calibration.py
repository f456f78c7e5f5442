"""Calibration against simulated sensors with known truth (seeded), and every refusal case."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimators.calibration import (
    STANDARD_GRAVITY,
    AccelCalibrationSettings,
    CalibrationInputError,
    CalibrationResult,
    GyroCalibrationSettings,
    MagCalibrationSettings,
    calibrate_accel,
    calibrate_gyro,
    calibrate_mag,
    sphere_coverage,
    still_orientations,
)

G = STANDARD_GRAVITY
DEG = np.pi / 180.0

# --------------------------------------------------------------------------- simulated sensors
GYRO_BIAS = np.array([2.38, 1.70, 1.34]) * DEG  # rad/s, the paper's Table 1 raw readings
GYRO_NOISE = 0.005  # rad/s per sample at 200 Hz


def still_imu(seed: int, duration: float = 10.0, rate: float = 200.0):
    """A still IMU: (t, gyro, accel) with GYRO_BIAS and white noise, level (f = [0, 0, -g])."""
    rng = np.random.default_rng(seed)
    n = int(duration * rate)
    t = np.arange(n) / rate
    gyro = GYRO_BIAS + rng.normal(scale=GYRO_NOISE, size=(n, 3))
    accel = np.array([0.42, 0.04, -10.19]) + rng.normal(scale=0.02, size=(n, 3))
    return t, gyro, accel


MAG_OFFSET = np.array([0.12, -0.08, 0.20])  # gauss, hard iron
MAG_SOFT = np.array([[1.05, 0.03, -0.02], [0.03, 0.95, 0.04], [-0.02, 0.04, 1.02]])  # symmetric, SPD
MAG_STRENGTH = 0.5  # gauss


def unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def raw_mag(directions: np.ndarray, rng: np.random.Generator, noise: float,
            strength: float = MAG_STRENGTH) -> np.ndarray:
    """Raw readings whose calibration is MAG_SOFT @ (raw - MAG_OFFSET) = strength * directions."""
    return (strength * directions) @ np.linalg.inv(MAG_SOFT).T + MAG_OFFSET + rng.normal(
        scale=noise, size=directions.shape)


ACC_OFFSET = np.array([0.30, -0.20, 0.45])  # m/s^2
ACC_CROSS = np.array([[1.02, 0.01, 0.005], [0.01, 0.98, -0.008], [0.005, -0.008, 1.01]])
ACC_DIAG = np.diag(np.diag(ACC_CROSS))
FACES = [[0, 0, -1], [0, 0, 1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]
TILTED = [[1, 1, -1], [-1, 1, 1], [1, -1, 1], [-1, -1, -1], [1, 0, -1], [0, 1, 1]]


def accel_record(directions, matrix: np.ndarray, seed: int, still: float = 2.0, move: float = 1.0,
                 rate: float = 200.0) -> np.ndarray:
    """Raw accel held still (noise 0.02 m/s^2) in each direction of f, turned in between (shaky)."""
    rng = np.random.default_rng(seed)
    dirs = [np.asarray(d, float) / np.linalg.norm(d) for d in directions]
    parts = []
    for i, d in enumerate(dirs):
        parts.append(np.tile(G * d, (int(still * rate), 1)))
        if i + 1 < len(dirs):
            s = np.linspace(0.0, 1.0, int(move * rate))[:, None]
            v = (1.0 - s) * d + s * dirs[i + 1] + 0.05
            parts.append(G * v / np.linalg.norm(v, axis=1, keepdims=True)
                         + rng.normal(scale=0.3, size=v.shape))
    f = np.concatenate(parts)
    return f @ np.linalg.inv(matrix).T + ACC_OFFSET + rng.normal(scale=0.02, size=f.shape)


# --------------------------------------------------------------------------- result type
def test_result_apply_and_json_shape() -> None:
    r = CalibrationResult("mag", [1.0, 2.0, 3.0], 2.0 * np.eye(3), 0.01, "gauss", True, None)
    np.testing.assert_allclose(r.apply([2.0, 2.0, 2.0]), [2.0, 0.0, -2.0])
    np.testing.assert_allclose(r.apply(np.ones((4, 3))), np.tile([0.0, -2.0, -4.0], (4, 1)))
    d = json.loads(json.dumps(r.to_json_dict()))
    assert list(d) == ["sensor", "offset", "matrix", "fitness", "units", "accepted", "reason"]
    assert d["offset"] == [1.0, 2.0, 3.0] and d["matrix"][0] == [2.0, 0.0, 0.0]
    assert d["accepted"] is True and d["reason"] is None and d["units"] == "gauss"
    with pytest.raises(ValueError):
        r.apply(np.ones((4, 2)))
    with pytest.raises(ValueError):
        r.offset[0] = 5.0  # read-only


# --------------------------------------------------------------------------- gyroscope
def test_gyro_bias_within_0p01_deg_s() -> None:
    # 30 s: the 10 s record's mean has sigma 0.0064 deg/s per axis, so 0.01 deg/s is only 1.6 sigma
    # there (see the statistics test below); 30 s puts the target at 2.7 sigma.
    t, gyro, accel = still_imu(seed=7, duration=30.0)
    r = calibrate_gyro(t, gyro, accel)
    assert r.accepted and r.reason is None
    assert r.sensor == "gyro" and r.units == "rad/s"
    np.testing.assert_array_equal(r.matrix, np.eye(3))
    assert np.max(np.abs(r.offset - GYRO_BIAS)) < 0.01 * DEG
    assert r.fitness == pytest.approx(GYRO_NOISE, rel=0.05)
    calibrated = r.apply(gyro).mean(axis=0)
    assert np.max(np.abs(calibrated)) < 0.01 * DEG


def test_gyro_bias_error_is_the_mean_of_white_noise_statistics() -> None:
    """Over many seeds the error matches sigma / sqrt(N) (an efficient estimator), not a lucky seed."""
    errors = np.array([calibrate_gyro(*still_imu(seed)).offset - GYRO_BIAS for seed in range(40)])
    expected = GYRO_NOISE / np.sqrt(2000)  # 10 s at 200 Hz
    assert np.max(np.abs(errors)) < 4 * expected
    assert np.sqrt(np.mean(errors**2)) == pytest.approx(expected, rel=0.2)
    assert abs(errors.mean()) < 3 * expected / np.sqrt(errors.size)  # unbiased


def test_gyro_random_constant_filter_equals_the_mean() -> None:
    t, gyro, accel = still_imu(seed=3)
    r = calibrate_gyro(t, gyro, accel, GyroCalibrationSettings(initial_samples=50))
    np.testing.assert_allclose(r.offset, gyro.mean(axis=0), rtol=0, atol=1e-12)


def test_gyro_random_walk_option_tracks_a_drifting_bias() -> None:
    t, gyro, accel = still_imu(seed=4)
    drift = np.outer(t / t[-1], [0.002, -0.002, 0.001])  # slow thermal drift, rad/s
    final = GYRO_BIAS + drift[-1]
    constant = calibrate_gyro(t, gyro + drift, accel)
    walking = calibrate_gyro(t, gyro + drift, accel, GyroCalibrationSettings(bias_random_walk=2e-4))
    assert np.linalg.norm(walking.offset - final) < 0.5 * np.linalg.norm(constant.offset - final)


@pytest.mark.parametrize("case, words", [
    ("rotating", "gyro z std"),
    ("fast_turn", "gyro norm"),
    ("bumped", "accel norm std"),
    ("short", "lasts"),
])
def test_gyro_refuses_when_moving_or_short(case: str, words: str) -> None:
    t, gyro, accel = still_imu(seed=5)
    if case == "rotating":
        gyro[:, 2] += 0.2 * np.sin(2 * np.pi * 0.5 * t)
    elif case == "fast_turn":
        gyro[:, 2] += 0.5
    elif case == "bumped":
        accel[1000:1100] += np.random.default_rng(0).normal(scale=1.0, size=(100, 3))
    else:
        t, gyro, accel = t[:200], gyro[:200], accel[:200]
    r = calibrate_gyro(t, gyro, accel)
    assert not r.accepted
    assert words in r.reason


def test_gyro_rejects_bad_input() -> None:
    t, gyro, accel = still_imu(seed=6, duration=3.0)
    with pytest.raises(CalibrationInputError):
        calibrate_gyro(t, gyro[:, :2], accel)
    with pytest.raises(ValueError):
        calibrate_gyro(t[::-1], gyro, accel)
    bad = gyro.copy()
    bad[10, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        calibrate_gyro(t, bad, accel)


# --------------------------------------------------------------------------- magnetometer
@pytest.mark.parametrize("noise", [0.002, 0.005])
def test_mag_recovers_hard_and_soft_iron(noise: float) -> None:
    rng = np.random.default_rng(11)
    u = unit_vectors(rng, 1000)
    raw = raw_mag(u, rng, noise)
    r = calibrate_mag(raw, expected_strength=MAG_STRENGTH)
    assert r.accepted, r.reason
    assert np.max(np.abs(r.offset - MAG_OFFSET)) < 0.002  # 2 mG
    assert np.linalg.norm(r.matrix - MAG_SOFT) / np.linalg.norm(MAG_SOFT) < 0.01
    assert np.max(np.abs(r.matrix - MAG_SOFT)) < 0.01 * np.max(np.abs(MAG_SOFT))
    np.testing.assert_allclose(r.matrix, r.matrix.T, atol=1e-12)
    # noise through the soft iron, radial component only: sigma * |W^T u| per sample
    expected_fitness = noise * np.sqrt(np.mean(np.sum((u @ MAG_SOFT) ** 2, axis=1)))
    assert r.fitness == pytest.approx(expected_fitness, rel=0.2)
    assert np.linalg.norm(r.apply(raw), axis=1).mean() == pytest.approx(MAG_STRENGTH, rel=1e-3)


def test_mag_fitted_radius_and_units() -> None:
    rng = np.random.default_rng(12)
    raw = raw_mag(unit_vectors(rng, 800), rng, 0.003)
    gauss = calibrate_mag(raw)
    truth_unit_det = MAG_SOFT / np.linalg.det(MAG_SOFT) ** (1 / 3)
    shape = gauss.matrix / np.linalg.det(gauss.matrix) ** (1 / 3)
    assert np.linalg.norm(shape - truth_unit_det) / np.linalg.norm(truth_unit_det) < 0.01
    # fitted radius = strength of the volume-equivalent sphere of the raw ellipsoid
    radius = MAG_STRENGTH / np.linalg.det(MAG_SOFT) ** (1 / 3)
    assert np.linalg.norm(gauss.apply(raw), axis=1).mean() == pytest.approx(radius, rel=1e-3)
    micro_tesla = calibrate_mag(raw * 100.0, units="uT")
    milli_gauss = calibrate_mag(raw * 1000.0, units="mgauss")
    for r, scale in ((micro_tesla, 100.0), (milli_gauss, 1000.0)):
        assert r.accepted and r.units in ("uT", "mgauss")
        np.testing.assert_allclose(r.offset, gauss.offset * scale, rtol=1e-6)
        np.testing.assert_allclose(r.matrix, gauss.matrix, rtol=1e-6)
        assert r.fitness == pytest.approx(gauss.fitness * scale, rel=1e-6)


def test_sphere_coverage_bins() -> None:
    rng = np.random.default_rng(13)
    assert sphere_coverage(unit_vectors(rng, 5000)) == 1.0
    u = unit_vectors(rng, 5000)
    assert sphere_coverage(u[u[:, 2] > 0]) == pytest.approx(0.5)  # a hemisphere: 4 of 8 bands
    assert sphere_coverage(np.tile([0.0, 0.0, 1.0], (10, 1))) == pytest.approx(1 / 80)


def _yaw_only_ring(rng: np.random.Generator) -> np.ndarray:
    yaw = rng.uniform(0, 2 * np.pi, 600)
    tilt = rng.normal(scale=0.05, size=600)
    u = np.column_stack([np.cos(yaw), np.sin(yaw), np.tan(1.0 + tilt)])
    return u / np.linalg.norm(u, axis=1, keepdims=True)


@pytest.mark.parametrize("case, words", [
    ("cap", "coverage"),
    ("ring", ""),
    ("noisy", "fitness"),
    ("weak", "radius"),
    ("strong", "radius"),
    ("few", "samples"),
])
def test_mag_refusals(case: str, words: str) -> None:
    rng = np.random.default_rng(14)
    u = unit_vectors(rng, 1000)
    if case == "cap":
        raw = raw_mag(u[u[:, 2] > np.cos(60 * DEG)], rng, 0.003)  # a 60 deg cap: 25 % of the sphere
    elif case == "ring":
        raw = raw_mag(_yaw_only_ring(rng), rng, 0.003)  # turned about yaw only
    elif case == "noisy":
        raw = raw_mag(u, rng, 0.030)
    elif case == "weak":
        raw = raw_mag(u, rng, 0.003, strength=0.10)
    elif case == "strong":
        raw = raw_mag(u, rng, 0.003, strength=1.20)
    else:
        raw = raw_mag(u[:20], rng, 0.003)
    r = calibrate_mag(raw)
    assert not r.accepted
    assert words in r.reason
    assert np.all(np.isfinite(r.offset)) and np.all(np.isfinite(r.matrix)) and np.isfinite(r.fitness)


def test_mag_refuses_strong_soft_iron() -> None:
    rng = np.random.default_rng(15)
    squash = np.diag([1.0, 1.0, 20.0])  # raw z axis shrunk 20x
    raw = (MAG_STRENGTH * unit_vectors(rng, 1000)) @ np.linalg.inv(squash).T
    r = calibrate_mag(raw + rng.normal(scale=0.001, size=raw.shape))
    assert not r.accepted and "diagonal" in r.reason


def test_mag_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="units"):
        calibrate_mag(np.ones((100, 3)), units="tesla")
    with pytest.raises(ValueError):
        calibrate_mag(np.ones((100, 2)))
    with pytest.raises(ValueError):
        calibrate_mag(np.ones((100, 3)), expected_strength=-1.0)


# --------------------------------------------------------------------------- accelerometer
def test_still_orientations_finds_each_held_orientation() -> None:
    raw = accel_record(FACES + [FACES[0]], ACC_DIAG, seed=20)  # back to the first face at the end
    means = still_orientations(raw)
    assert means.shape == (6, 3)  # the repeat is merged
    expected = (G * np.array(FACES, float)) @ np.linalg.inv(ACC_DIAG).T + ACC_OFFSET
    np.testing.assert_allclose(means, expected, atol=0.01)
    t = np.arange(raw.shape[0]) / 200.0 + 100.0
    np.testing.assert_array_equal(still_orientations(raw, t), means)


def test_accel_six_faces_six_parameter_fit() -> None:
    r = calibrate_accel(accel_record(FACES, ACC_DIAG, seed=21))
    assert r.accepted, r.reason
    assert r.units == "m/s^2" and r.sensor == "accel"
    assert np.max(np.abs(r.offset - ACC_OFFSET)) < 0.01
    np.testing.assert_array_equal(r.matrix, np.diag(np.diag(r.matrix)))  # axis-aligned
    assert np.max(np.abs(np.diag(r.matrix) / np.diag(ACC_DIAG) - 1.0)) < 1e-3


def test_accel_nine_parameter_fit_with_cross_axis_terms() -> None:
    r = calibrate_accel(accel_record(FACES + TILTED, ACC_CROSS, seed=22))
    assert r.accepted, r.reason
    assert np.max(np.abs(r.offset - ACC_OFFSET)) < 0.01
    assert np.max(np.abs(np.diag(r.matrix) / np.diag(ACC_CROSS) - 1.0)) < 1e-3
    assert np.max(np.abs(r.matrix - ACC_CROSS)) < 1e-3
    assert r.fitness < 0.01
    level = r.apply(ACC_OFFSET + np.linalg.inv(ACC_CROSS) @ [0.0, 0.0, -G])
    np.testing.assert_allclose(level, [0.0, 0.0, -G], atol=0.01)


def test_accel_falls_back_to_six_parameters_when_nine_are_unobservable() -> None:
    # no orientation has both x and y components: the x-y cross-axis term cannot be observed
    s, c = np.sin(30 * DEG), np.cos(30 * DEG)
    tilted = [[s, 0, -c], [0, s, -c], [-s, 0, -c]]
    r = calibrate_accel(accel_record(FACES + tilted, ACC_DIAG, seed=24))
    assert r.accepted, r.reason
    np.testing.assert_array_equal(r.matrix, np.diag(np.diag(r.matrix)))
    assert np.max(np.abs(r.offset - ACC_OFFSET)) < 0.01
    assert np.max(np.abs(np.diag(r.matrix) / np.diag(ACC_DIAG) - 1.0)) < 1e-3


def test_accel_accepts_per_orientation_means() -> None:
    means = (G * np.array(FACES, float)) @ np.linalg.inv(ACC_DIAG).T + ACC_OFFSET
    r = calibrate_accel(means, orientation_means=True)
    assert r.accepted
    np.testing.assert_allclose(r.offset, ACC_OFFSET, atol=1e-9)
    np.testing.assert_allclose(r.matrix, ACC_DIAG, atol=1e-9)


def _cone(half_angle: float) -> list[list[float]]:
    """Seven orientations within half_angle of level (f pointing up the body z axis)."""
    out = [[0.0, 0.0, -1.0]]
    for k in range(6):
        az = k * np.pi / 3
        out.append([np.sin(half_angle) * np.cos(az), np.sin(half_angle) * np.sin(az), -np.cos(half_angle)])
    return out


@pytest.mark.parametrize("case, words", [
    ("four_faces", "distinct still orientations"),
    ("repeated", "distinct still orientations"),
    ("too_similar", "too similar"),
    ("bad_scale", "scales"),
    ("not_still", "distinct still orientations"),
])
def test_accel_refusals(case: str, words: str) -> None:
    if case == "four_faces":
        raw = accel_record(FACES[:4], ACC_DIAG, seed=23)
    elif case == "repeated":  # six holds but only three distinct orientations
        raw = accel_record(FACES[:3] * 2, ACC_DIAG, seed=23)
    elif case == "too_similar":
        raw = accel_record(_cone(30 * DEG), ACC_DIAG, seed=23)
    elif case == "bad_scale":
        raw = accel_record(FACES, np.diag([1.2, 1.0, 1.0]), seed=23)
    else:
        raw = accel_record(FACES, ACC_DIAG, seed=23)
        raw += np.random.default_rng(1).normal(scale=0.5, size=raw.shape)  # never still
    r = calibrate_accel(raw)
    assert not r.accepted
    assert words in r.reason


def test_accel_refuses_large_residual() -> None:
    rng = np.random.default_rng(2)
    means = G * unit_vectors(rng, 30) + rng.normal(scale=0.6, size=(30, 3))  # inconsistent holds
    r = calibrate_accel(means, AccelCalibrationSettings(min_scale=0.5, max_scale=1.5),
                        orientation_means=True)
    assert not r.accepted and "RMS residual" in r.reason


def test_accel_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        calibrate_accel(np.ones((100, 4)))
    with pytest.raises(ValueError):
        calibrate_accel(np.full((100, 3), np.inf))
    with pytest.raises(ValueError):
        calibrate_accel(np.ones((100, 3)), gravity=0.0)
    with pytest.raises(ValueError):
        still_orientations(np.ones((100, 3)), t=np.zeros(100))


def test_settings_are_frozen() -> None:
    with pytest.raises(AttributeError):
        MagCalibrationSettings().max_fitness_mgauss = 1.0  # type: ignore[misc]
