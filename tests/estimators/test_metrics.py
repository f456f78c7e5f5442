"""Metric identities: BROAD error split, RMSE masking, frame conversion, NEES/NIS."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.metrics import (
    attitude_errors,
    attitude_rmse,
    euler_rmse,
    ned_to_enu,
    nees,
    nis,
    position_rmse,
)
from estimators.quaternion import from_euler, multiply, rotate

RNG = np.random.default_rng(3)
Q_REF = from_euler(RNG.uniform(-1, 1, 50), RNG.uniform(-0.7, 0.7, 50), RNG.uniform(-3, 3, 50))


def test_identical_quaternions_give_zero():
    err = attitude_errors(Q_REF, Q_REF)
    for value in err.values():
        np.testing.assert_allclose(value, 0.0, atol=1e-7)
    assert attitude_errors(Q_REF, -Q_REF)["total"].max() < 2e-8  # q and -q are one rotation


def test_pure_yaw_offset_is_heading_only():
    offset = np.radians(7.0)
    q_est = multiply(from_euler(0.0, 0.0, offset), Q_REF)  # about the earth vertical
    err = attitude_errors(q_est, Q_REF)
    np.testing.assert_allclose(err["heading"], offset, atol=1e-9)
    np.testing.assert_allclose(err["total"], offset, atol=1e-7)
    np.testing.assert_allclose(err["inclination"], 0.0, atol=1e-7)


def test_pure_tilt_is_inclination_only():
    tilt = np.radians(4.0)
    q_est = multiply(from_euler(tilt, 0.0, 0.0), Q_REF)  # about the earth north axis
    err = attitude_errors(q_est, Q_REF)
    np.testing.assert_allclose(err["inclination"], tilt, atol=1e-7)
    np.testing.assert_allclose(err["heading"], 0.0, atol=1e-12)


def test_rmse_skips_nan_reference_and_uses_mask():
    q_ref = Q_REF.copy()
    q_est = multiply(from_euler(0.0, 0.0, np.radians(2.0)), Q_REF)
    q_est[:10] = multiply(from_euler(0.0, 0.0, np.radians(20.0)), Q_REF[:10])
    q_ref[10] = np.nan
    mask = np.arange(50) >= 10
    r = attitude_rmse(q_est, q_ref, mask)
    assert r["heading"] == pytest.approx(2.0, abs=1e-6)
    assert r["total"] == pytest.approx(2.0, abs=1e-5)
    assert attitude_rmse(q_est, q_ref)["heading"] > 5.0  # the unmasked 20 deg rows count
    with pytest.raises(ValueError):
        attitude_rmse(q_est, q_ref[:3])


def test_euler_rmse_of_a_yaw_offset():
    q_est = multiply(from_euler(0.0, 0.0, np.radians(3.0)), from_euler(0.0, 0.0, Q_REF[:, 0] * 0 + 0.3))
    r = euler_rmse(q_est, from_euler(0.0, 0.0, Q_REF[:, 0] * 0 + 0.3))
    assert r["yaw"] == pytest.approx(3.0, abs=1e-9) and r["roll"] < 1e-9 and r["pitch"] < 1e-9


def test_ned_to_enu():
    q_enu = ned_to_enu(np.array([1.0, 0.0, 0.0, 0.0]))  # body axes = NED axes
    np.testing.assert_allclose(rotate(q_enu, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)  # north
    np.testing.assert_allclose(rotate(q_enu, [0.0, 1.0, 0.0]), [1.0, 0.0, 0.0], atol=1e-15)  # east
    np.testing.assert_allclose(rotate(q_enu, [0.0, 0.0, 1.0]), [0.0, 0.0, -1.0], atol=1e-15)  # down
    # a heading error stays a heading error after conversion (both frames have a vertical z)
    q_est = multiply(from_euler(0.0, 0.0, 0.1), Q_REF)
    np.testing.assert_allclose(attitude_errors(ned_to_enu(q_est), ned_to_enu(Q_REF))["heading"], 0.1,
                               atol=1e-9)


def test_position_rmse():
    p_ref = RNG.normal(size=(100, 3))
    r = position_rmse(p_ref + [3.0, 4.0, 0.0], p_ref)
    assert r["horizontal"] == pytest.approx(5.0) and r["down"] == pytest.approx(0.0)
    assert r["total"] == pytest.approx(5.0)


def test_nees_and_nis():
    err = RNG.normal(size=(20, 3))
    np.testing.assert_allclose(nees(err, np.eye(3)), np.sum(err * err, axis=1))
    P = np.tile(np.diag([4.0, 1.0, 0.25]), (20, 1, 1))
    np.testing.assert_allclose(nees(err, P), err[:, 0] ** 2 / 4 + err[:, 1] ** 2 + err[:, 2] ** 2 * 4)
    assert nis(np.array([2.0]), np.array([[4.0]])) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        nees(err, np.eye(2))
    with pytest.raises(ValueError):
        nis(np.array([np.nan]), np.array([[1.0]]))
