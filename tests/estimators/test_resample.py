"""The one-pass kernels of the analysis against the numpy forms they replace: sample-and-hold
(estimators/resample.py), the attitude and track metrics in one pass (estimators/metrics.py), and the position
filter's allocation-free scalar update (estimators/position.py) against kalman.update, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.kalman import update
from estimators.metrics import attitude_metrics, attitude_rmse, euler_rmse, track_errors
from estimators.position import _update_scalar3
from estimators.quaternion import to_euler
from estimators.resample import count_before, hold, index_at_or_before, latest_index

RNG = np.random.default_rng(8)


def reference_index(src_t: np.ndarray, t: np.ndarray, max_age: float) -> np.ndarray:
    """The numpy form: searchsorted, and -1 where too old."""
    if src_t.size == 0:
        return np.full(t.size, -1)
    idx = np.searchsorted(src_t, t, side="right") - 1
    ok = (idx >= 0) & (t - src_t[np.maximum(idx, 0)] <= max_age)
    return np.where(ok, idx, -1)


@pytest.mark.parametrize("ordered", [True, False])
def test_latest_index_and_hold_are_searchsorted_and_fancy_indexing(ordered):
    src_t = np.sort(RNG.uniform(0.0, 100.0, 700))
    src_t[100:104] = src_t[100]  # (ties: the last of them is the latest)
    t = np.sort(RNG.uniform(-5.0, 110.0, 5000))
    t[:50] = src_t[:50]  # (exact hits)
    if not ordered:
        RNG.shuffle(t)
        t[7] = np.nan
    idx = latest_index(src_t, t, 0.3)
    np.testing.assert_array_equal(idx, reference_index(src_t, t, 0.3))
    assert (idx == -1).any() and (idx >= 0).any()
    values = RNG.normal(size=(src_t.size, 4))
    want = np.full((t.size, 4), np.nan)
    want[idx >= 0] = values[idx[idx >= 0]]
    np.testing.assert_array_equal(hold(values, idx), want)
    np.testing.assert_array_equal(hold(values[:, 0], idx)[:, 0], want[:, 0])
    none = latest_index(np.empty(0), t)
    assert (none == -1).all() and hold(np.empty((0, 3)), none).shape == (t.size, 3)
    with pytest.raises(ValueError, match="past"):
        hold(values[:10], idx)


def random_quaternions(n: int) -> np.ndarray:
    q = RNG.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True) * RNG.uniform(0.9, 1.1, (n, 1))  # (not quite unit)


def test_attitude_metrics_are_attitude_rmse_and_euler_rmse_in_one_pass():
    a, b = random_quaternions(20_000), random_quaternions(20_000)
    b[5] = np.nan
    a[9, 2] = np.inf
    mask = RNG.uniform(size=a.shape[0]) > 0.2
    broad, euler, n = attitude_metrics(a, b, mask)
    assert n == int((mask & np.isfinite(a).all(1) & np.isfinite(b).all(1)).sum())
    assert broad == pytest.approx(attitude_rmse(a, b, mask), rel=1e-12)
    assert euler == pytest.approx(euler_rmse(a, b, mask), rel=1e-12)
    with_angles = attitude_metrics(a, b, mask, to_euler(a), to_euler(b))
    assert with_angles[:2] == (broad, euler)  # (the same angles, given or computed: the same sums)
    none, euler_only, _ = attitude_metrics(a, b, None, broad=False)
    assert none is None and euler_only == pytest.approx(euler_rmse(a, b), rel=1e-12)
    nothing = attitude_metrics(a[:3], b[:3], np.zeros(3, bool))
    assert nothing[2] == 0 and all(np.isnan(v) for v in (*nothing[0].values(), *nothing[1].values()))


def test_track_errors_are_the_rms_of_the_finite_rows():
    pe, pr, ve, vr = (RNG.normal(size=(5000, 3)) * 10 for _ in range(4))
    pr[:100, 2] = np.nan
    pr[200:210, 0] = np.nan
    vr[300:320] = np.nan
    position, velocity = track_errors(pe, pr, ve, vr)

    def rms(x: np.ndarray) -> float:
        x = x[np.isfinite(x)]
        return float(np.sqrt(np.mean(x * x)))

    d = pe - pr
    offset = float(np.nanmedian(d[:, 2]))
    assert position == pytest.approx({"horizontal_rms": rms(np.hypot(d[:, 0], d[:, 1])), "vertical_rms": rms(d[:, 2]),
                                      "vertical_median_offset": offset,
                                      "vertical_rms_offset_removed": rms(d[:, 2] - offset)}, rel=1e-12)
    assert velocity == pytest.approx(rms(np.linalg.norm(ve - vr, axis=1)), rel=1e-12)
    nan = np.full((4, 3), np.nan)
    assert track_errors(nan, nan, nan, nan) == ({"horizontal_rms": None, "vertical_rms": None,
                                                 "vertical_median_offset": None,
                                                 "vertical_rms_offset_removed": None}, None)


@pytest.mark.parametrize("gate", [5.0, 0.0, 1e-3])
def test_the_scalar_update_is_kalman_update_bit_for_bit(gate):
    for _ in range(200):
        x = RNG.normal(size=3)
        m = RNG.normal(size=(3, 3))
        p = m @ m.T + 0.1 * np.eye(3)
        h = RNG.normal(size=3) * (RNG.uniform(size=3) > 0.3)
        z, r = float(RNG.normal()), float(RNG.uniform(0.01, 2.0))
        x1, p1 = x.copy(), p.copy()
        nu, cov, nis, ratio, ok = update(x1, p1, np.array([z]), h[None, :], np.array([[r]]), gate)
        x2, p2 = x.copy(), p.copy()
        got = _update_scalar3(x2, p2, z, h[0], h[1], h[2], r, gate)
        assert got == (nu[0], cov[0, 0], nis, ratio, ok)
        np.testing.assert_array_equal(x2, x1)
        np.testing.assert_array_equal(p2, p1)


def test_run_position_without_the_covariance_track_is_the_same_track():
    from estimators.position import PositionSettings, run_position

    n = 4000
    t = np.arange(n) * 0.005
    accel = RNG.normal(size=(n, 3)) * 0.3
    gps_t = np.arange(0.0, t[-1], 0.2)
    gps_pos = np.cumsum(RNG.normal(size=(gps_t.size, 3)), axis=0) * 0.1
    gps_vel, gps_acc = RNG.normal(size=(gps_t.size, 3)) * 0.1, np.ones((gps_t.size, 3))
    baro_t = np.arange(0.0, t[-1], 0.02)
    baro_h = RNG.normal(size=baro_t.size) * 0.3
    for variant in ("kalman", "fading", "hinf"):
        args = (t, accel, gps_t, gps_pos, gps_vel, gps_acc, baro_t, baro_h, PositionSettings(variant=variant))
        full, lean = run_position(*args), run_position(*args, covariance=False)
        assert full.p_diag.shape == (n, 3, 3) and lean.p_diag.shape == (0, 3, 3)
        for name in ("pos", "vel", "bias", "height_source", "switch_t", "switch_to"):
            np.testing.assert_array_equal(getattr(lean, name), getattr(full, name))
        np.testing.assert_array_equal(lean.innovations.nis, full.innovations.nis)


def test_count_before_is_searchsorted_left() -> None:
    """Walked in one pass when both are sorted, else searched: np.searchsorted(src_t, t, side="left") either way
    (ties count as not before; unsorted or NaN times take the search)."""
    rng = np.random.default_rng(3)
    src = np.sort(np.round(rng.uniform(0.0, 10.0, 400), 2))  # (ties with t below)
    t = np.sort(np.round(rng.uniform(-1.0, 11.0, 1000), 2))
    shuffled, with_nan = rng.permutation(t), t.copy()
    with_nan[10] = np.nan
    for s, q in ((src, t), (src, shuffled), (src, with_nan), (src[::-1], t), (src[:0], t), (src, t[:0])):
        assert np.array_equal(count_before(s, q), np.searchsorted(s, q, side="left"))
    assert count_before(src, t).dtype == np.int64


def test_index_at_or_before_is_searchsorted_right_less_one() -> None:
    """The wingbeat's query kernel: np.searchsorted(src_t, t, side="right") - 1, walked when both are sorted
    (ties: the last equal one), searched when either is not."""
    rng = np.random.default_rng(4)
    src = np.sort(np.round(rng.uniform(0.0, 10.0, 400), 2))
    t = np.sort(np.round(rng.uniform(-1.0, 11.0, 1000), 2))
    unsorted_src = src.copy()
    unsorted_src[[5, 50]] = unsorted_src[[50, 5]]
    for s, q in ((src, t), (src, rng.permutation(t)), (unsorted_src, t), (src, src), (src[:0], t), (src, t[:0])):
        assert np.array_equal(index_at_or_before(s, q), np.searchsorted(s, q, side="right") - 1)
