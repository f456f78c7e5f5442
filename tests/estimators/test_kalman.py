"""Kalman core: equal to filterpy, variants reduce to it, Joseph form stays SPD, gating and H-inf flag."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter as FilterpyKF

from estimators.kalman import KalmanFilter, hinf_update, is_positive_definite, spd_inverse, update


def _random_system(rng: np.random.Generator, n: int = 4, m: int = 2):
    f = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    b = rng.standard_normal((n, 1))
    h = rng.standard_normal((m, n))
    a = rng.standard_normal((n, n))
    q = 0.01 * (a @ a.T + np.eye(n))
    c = rng.standard_normal((m, m))
    r = 0.1 * (c @ c.T + np.eye(m))
    x0 = rng.standard_normal(n)
    p0 = np.eye(n) * 2.0
    return f, b, h, q, r, x0, p0


def _run(kf: KalmanFilter, rng: np.random.Generator, f, b, h, q, r, steps: int = 200):
    xs, ps = [], []
    for _ in range(steps):
        u = rng.standard_normal(1)
        z = rng.standard_normal(h.shape[0])
        kf.predict(f, q, b @ u)
        kf.update(z, h, r)
        xs.append(kf.x.copy())
        ps.append(kf.P.copy())
    return np.array(xs), np.array(ps)


def test_matches_filterpy_step_by_step() -> None:
    rng = np.random.default_rng(1)
    f, b, h, q, r, x0, p0 = _random_system(rng)
    ours = KalmanFilter(x0, p0)
    ref = FilterpyKF(dim_x=4, dim_z=2, dim_u=1)
    ref.x, ref.P, ref.F, ref.B, ref.H, ref.Q, ref.R = x0.copy(), p0.copy(), f, b, h, q, r
    for _ in range(300):
        u = rng.standard_normal(1)
        z = h @ ours.x + rng.standard_normal(2)
        ours.predict(f, q, b @ u)
        ref.predict(u=u)
        np.testing.assert_allclose(ours.x, ref.x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ours.P, ref.P, rtol=1e-10, atol=1e-12)
        rec = ours.update(z, h, r)
        ref.update(z)  # filterpy also uses the Joseph form
        np.testing.assert_allclose(ours.x, ref.x, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ours.P, ref.P, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(rec.innovation, ref.y, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(rec.covariance, ref.S, rtol=1e-10, atol=1e-12)
        assert rec.accepted


def test_fading_with_lambda_one_is_kalman_exactly() -> None:
    rng = np.random.default_rng(2)
    f, b, h, q, r, x0, p0 = _random_system(rng)
    kf = KalmanFilter(x0, p0, "kalman")
    fm = KalmanFilter(x0, p0, "fading", fading=1.0)
    xa, pa = _run(kf, np.random.default_rng(5), f, b, h, q, r)
    xb, pb = _run(fm, np.random.default_rng(5), f, b, h, q, r)
    np.testing.assert_array_equal(xa, xb)
    np.testing.assert_array_equal(pa, pb)


def test_fading_inflates_prior_and_gain() -> None:
    rng = np.random.default_rng(3)
    f, b, h, q, r, x0, p0 = _random_system(rng)
    kf = KalmanFilter(x0, p0, "kalman")
    fm = KalmanFilter(x0, p0, "fading", fading=1.05)
    kf.predict(f, q)
    fm.predict(f, q)
    np.testing.assert_allclose(fm.P - q, 1.05**2 * (kf.P - q), rtol=1e-12)


def test_hinf_theta_zero_is_kalman() -> None:
    rng = np.random.default_rng(4)
    f, b, h, q, r, x0, p0 = _random_system(rng)
    xa, pa = _run(KalmanFilter(x0, p0, "kalman"), np.random.default_rng(6), f, b, h, q, r)
    xb, pb = _run(KalmanFilter(x0, p0, "hinf", theta=0.0), np.random.default_rng(6), f, b, h, q, r)
    np.testing.assert_allclose(xb, xa, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(pb, pa, rtol=1e-9, atol=1e-11)


def test_hinf_is_more_conservative_and_flags_an_unachievable_bound() -> None:
    x = np.zeros(2)
    p = np.eye(2)
    h = np.array([[1.0, 0.0]])
    r = np.array([[1.0]])
    z = np.array([1.0])
    xk, pk = x.copy(), p.copy()
    update(xk, pk, z, h, r, np.inf)
    xh, ph = x.copy(), p.copy()
    *_, accepted, bound_ok = hinf_update(xh, ph, z, h, r, 0.5, np.eye(2), np.inf)
    assert accepted and bound_ok
    assert ph[0, 0] > pk[0, 0] and abs(xh[0]) > abs(xk[0])  # larger covariance, larger gain
    # P^-1 - theta I + H^T R^-1 H = diag(2 - theta, 1 - theta): not PD for theta = 1.5
    xf, pf = x.copy(), p.copy()
    *_, accepted, bound_ok = hinf_update(xf, pf, z, h, r, 1.5, np.eye(2), np.inf)
    assert accepted and not bound_ok
    np.testing.assert_allclose(xf, xk)  # fell back to the Kalman step
    np.testing.assert_allclose(pf, pk)


def test_joseph_form_keeps_p_symmetric_positive_definite() -> None:
    rng = np.random.default_rng(7)
    n = 3
    kf = KalmanFilter(np.zeros(n), np.diag([1e4, 1e-6, 1e2]))
    f = np.array([[1.0, 0.01, -5e-5], [0.0, 1.0, -0.01], [0.0, 0.0, 1.0]])
    q = np.diag([1e-12, 1e-10, 1e-14])
    h = np.array([[1.0, 0.0, 0.0]])
    for _ in range(5000):
        kf.predict(f, q)
        kf.update(rng.standard_normal(1) * 1e-3, h, np.array([[1e-8]]))  # very precise: stresses P
        assert np.array_equal(kf.P, kf.P.T)
        assert is_positive_definite(kf.P)


def test_gate_rejects_outlier_and_records_ratio() -> None:
    kf = KalmanFilter(np.zeros(1), np.eye(1))
    rec = kf.update(np.array([10.0]), np.eye(1), np.eye(1), gate=5.0)  # S = 2, NIS = 50
    assert not rec.accepted
    assert rec.nis == pytest.approx(50.0)
    assert rec.test_ratio == pytest.approx(2.0)
    np.testing.assert_array_equal(kf.x, [0.0])
    np.testing.assert_array_equal(kf.P, [[1.0]])
    rec = kf.update(np.array([3.0]), np.eye(1), np.eye(1), gate=5.0)
    assert rec.accepted and kf.x[0] == pytest.approx(1.5)


def test_spd_inverse_and_bad_input() -> None:
    a = np.array([[4.0, 1.0], [1.0, 3.0]])
    inv, ok = spd_inverse(a)
    assert ok
    np.testing.assert_allclose(inv @ a, np.eye(2), atol=1e-14)
    assert not spd_inverse(np.array([[1.0, 2.0], [2.0, 1.0]]))[1]
    with pytest.raises(ValueError):
        KalmanFilter(np.zeros(2), -np.eye(2))
    kf = KalmanFilter(np.zeros(2), np.eye(2))
    with pytest.raises(ValueError):
        kf.update(np.array([np.nan]), np.array([[1.0, 0.0]]), np.eye(1))
    with pytest.raises(ValueError):
        kf.predict(np.eye(3), np.eye(2))
    with pytest.raises(ValueError):
        KalmanFilter(np.zeros(2), np.eye(2), "ukf")  # type: ignore[arg-type]
