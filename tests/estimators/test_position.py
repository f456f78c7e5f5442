"""Position filter on seeded synthetic flights: accuracy, bias, baro->GPS switching, streaming == batch."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.kalman import predict
from estimators.position import (
    HEIGHT_BARO,
    HEIGHT_GPS,
    PositionFilter,
    PositionSettings,
    predict_axis,
    process_noise,
    run_position,
    transition,
)


def flight(duration: float = 60.0, seed: int = 0, bias=(0.0, 0.0, 0.0), imu_hz: float = 200.0,
           gps_hz: float = 10.0, baro_hz: float = 50.0) -> dict[str, np.ndarray]:
    """A 40 m radius circuit at 7 m/s with a slow 3 m height wave; noisy IMU (NED), GPS and baro."""
    rng = np.random.default_rng(seed)
    radius, speed = 40.0, 7.0
    w = speed / radius

    def truth(t):
        pos = np.stack([radius * np.sin(w * t), radius * (1 - np.cos(w * t)),
                        -20.0 - 3.0 * np.sin(0.1 * t)], -1)
        vel = np.stack([radius * w * np.cos(w * t), radius * w * np.sin(w * t), -0.3 * np.cos(0.1 * t)], -1)
        acc = np.stack([-radius * w * w * np.sin(w * t), radius * w * w * np.cos(w * t),
                        0.03 * np.sin(0.1 * t)], -1)
        return pos, vel, acc

    imu_t = np.arange(0.0, duration, 1.0 / imu_hz)
    pos, vel, acc = truth(imu_t)
    gps_t = np.arange(0.0, duration, 1.0 / gps_hz) + 0.0013
    gp, gv, _ = truth(gps_t)
    h_acc, v_acc, speed_acc = 1.0, 2.0, 0.2
    baro_t = np.arange(0.0, duration, 1.0 / baro_hz) + 0.0007
    bp, _, _ = truth(baro_t)
    return dict(
        imu_t=imu_t, pos=pos, vel=vel,
        accel=acc + np.asarray(bias) + 0.3 * rng.standard_normal(acc.shape),
        gps_t=gps_t,
        gps_pos=gp + rng.standard_normal(gp.shape) * np.array([h_acc / np.sqrt(2), h_acc / np.sqrt(2),
                                                                v_acc]),
        gps_vel=gv + speed_acc * rng.standard_normal(gv.shape),
        gps_acc=np.tile([h_acc, v_acc, speed_acc], (gps_t.size, 1)),
        baro_t=baro_t, baro_h=-bp[:, 2] + 57.3 + 0.5 * rng.standard_normal(baro_t.size))


def errors(tr, d: dict[str, np.ndarray], start: float = 1.0) -> np.ndarray:
    """Position error (N, 3): horizontal absolute; height relative to ``start`` s, as the filter knows it
    (the baro is zeroed where the filter starts, so the first fixes' vertical error stays in)."""
    err = tr.pos - d["pos"]
    err[:, 2] -= err[np.searchsorted(d["imu_t"], start), 2]
    return err


def run(d: dict[str, np.ndarray], settings: PositionSettings | None = None, **replace):
    args = {k: d[k] for k in ("imu_t", "accel", "gps_t", "gps_pos", "gps_vel", "gps_acc", "baro_t", "baro_h")}
    args.update(replace)
    return run_position(args["imu_t"], args["accel"], args["gps_t"], args["gps_pos"], args["gps_vel"],
                        args["gps_acc"], args["baro_t"], args["baro_h"], settings)


def rms(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(a**2, axis=0))


def test_structured_predict_equals_generic_kernel() -> None:
    rng = np.random.default_rng(3)
    a = rng.standard_normal((3, 3))
    p_ref = a @ a.T + np.eye(3)
    x_ref = rng.standard_normal(3)
    x, p = x_ref.copy(), p_ref.copy()
    f, q = np.empty((3, 3)), np.empty((3, 3))
    for dt, acc, lam in [(0.005, 1.3, 1.0), (0.0123, -4.0, 1.02), (0.3, 0.2, 1.1)]:
        transition(dt, f)
        process_noise(dt, 0.7, 1e-4, q)
        predict(x_ref, p_ref, f, np.array([0.5 * dt * dt * acc, dt * acc, 0.0]), q, lam, np.empty((3, 3)))
        predict_axis(x, p, dt, acc, 0.7, 1e-4, lam)
        np.testing.assert_allclose(x, x_ref, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(p, p_ref, rtol=1e-12, atol=1e-14)


def test_converges_with_small_error() -> None:
    d = flight(60.0)
    tr = run(d)
    late = d["imu_t"] > 15.0
    assert np.all(rms(errors(tr, d)[late]) < 0.3)
    assert np.all(rms(tr.vel[late] - d["vel"][late]) < 0.1)
    assert np.all(tr.height_source == HEIGHT_BARO) and tr.switch_t.size == 0
    assert tr.innovations.accepted.mean() > 0.99
    nis_baro = tr.innovations.nis[tr.innovations.source == 4]
    assert 0.05 < nis_baro.mean() < 2.0  # R_baro = 1.524 is conservative for 0.5 m noise, not wild
    assert np.all(tr.p_diag > 0)


def test_recovers_constant_accel_bias() -> None:
    bias = (0.2, -0.3, 0.15)
    d = flight(120.0, seed=1, bias=bias)
    tr = run(d)
    np.testing.assert_allclose(tr.bias[-2000:].mean(axis=0), bias, atol=0.04)


def test_baro_outlier_burst_switches_to_gps_and_back_without_jumps() -> None:
    d = flight(60.0, seed=2)
    bh = d["baro_h"].copy()
    burst = (d["baro_t"] > 30.0) & (d["baro_t"] < 35.0)
    bh[burst] += 25.0 + 5.0 * np.random.default_rng(9).standard_normal(burst.sum())
    bh[np.searchsorted(d["baro_t"], 15.0)] += 200.0  # a lone spike: gated, no switch
    tr = run(d, baro_h=bh)
    assert tr.switch_to.tolist() == [HEIGHT_GPS, HEIGHT_BARO]
    assert 30.0 < tr.switch_t[0] < 31.0
    assert 35.0 < tr.switch_t[1] < 35.0 + PositionSettings().baro_recover_s + 1.0
    t = d["imu_t"]
    on_gps = (t > tr.switch_t[0] + 0.01) & (t < tr.switch_t[1] - 0.01)
    assert np.all(tr.height_source[on_gps] == HEIGHT_GPS)
    assert np.all(tr.height_source[t > tr.switch_t[1] + 0.01] == HEIGHT_BARO)
    err = errors(tr, d)[:, 2]
    assert np.abs(err[t > 10.0]).max() < 1.0  # the burst never reaches the estimate
    for ts in tr.switch_t:
        before = (t > ts - 0.2) & (t < ts)
        after = (t > ts) & (t < ts + 0.2)
        assert abs(err[after].mean() - err[before].mean()) < 0.5
        i = np.searchsorted(t, ts)
        assert np.abs(np.diff(err[i - 20:i + 20])).max() < 0.1  # no step (GPS height noise: 2 m)


def test_streaming_equals_batch() -> None:
    d = flight(12.0, seed=4)
    bh = d["baro_h"].copy()
    bh[(d["baro_t"] > 5.0) & (d["baro_t"] < 6.0)] += 30.0  # exercise the switching too
    imu_t = d["imu_t"].copy()
    imu_t[500] = imu_t[499]  # a duplicate timestamp (rejected)
    imu_t[1000:] += 0.8  # a gap (re-anchor)
    settings = PositionSettings(variant="fading")
    tr = run(d, settings, baro_h=bh, imu_t=imu_t)
    assert tr.imu_rejected == 1 and tr.gaps == 1 and tr.switch_t.size == 2

    events = [(t, 0, i) for i, t in enumerate(imu_t)]
    events += [(t, 1, i) for i, t in enumerate(d["gps_t"])] + [(t, 2, i) for i, t in enumerate(d["baro_t"])]
    events.sort(key=lambda e: (e[0], e[1]))
    pf = PositionFilter(settings)
    pos = np.empty((imu_t.size, 3))
    sources = np.zeros(imu_t.size, dtype=bool)
    records = []
    row = -1
    for k, (t, kind, i) in enumerate(events):
        if kind == 0:
            pf.predict(t, d["accel"][i])
            row = i
        elif kind == 1:
            records += pf.update_gps(t, d["gps_pos"][i], d["gps_vel"][i], *d["gps_acc"][i])
        else:
            records.append(pf.update_baro(t, bh[i]))
        nxt = events[k + 1] if k + 1 < len(events) else None
        if row >= 0 and t <= imu_t[row] and (nxt is None or nxt[1] == 0 or nxt[0] > imu_t[row]):
            pos[row] = pf.state.pos
            sources[row] = pf.state.height_source == "gps"
    np.testing.assert_array_equal(pos, tr.pos)
    np.testing.assert_array_equal(sources, tr.height_source == HEIGHT_GPS)
    assert len(records) == tr.innovations.t.size
    np.testing.assert_array_equal([r.nis for r in records], tr.innovations.nis)
    np.testing.assert_array_equal([r.accepted for r in records], tr.innovations.accepted)
    assert [(t, s) for t, s in pf.switches] == [(t, ("baro", "gps")[c]) for t, c in
                                               zip(tr.switch_t, tr.switch_to, strict=True)]
    np.testing.assert_array_equal(pf.state.bias, tr.bias[-1])


def test_late_gps_is_compensated_in_streaming() -> None:
    pf = PositionFilter()
    for k in range(400):  # 2 s at 200 Hz, constant 5 m/s north, no acceleration
        pf.predict(k * 0.005, np.zeros(3))
        if k % 20 == 0 and k >= 40:  # each fix arrives 0.1 s late: valid at t - 0.1
            tv = k * 0.005 - 0.1
            pf.update_gps(tv, np.array([5.0 * tv, 0.0, 0.0]), np.array([5.0, 0.0, 0.0]), 0.5, 1.0, 0.1)
    assert pf.state.pos[0] == pytest.approx(5.0 * 399 * 0.005, abs=0.05)


def _model_error_flight() -> tuple[dict[str, np.ndarray], np.ndarray]:
    d = flight(60.0, seed=5)
    t = d["imu_t"]
    gust = np.where((t > 20) & (t < 40), 3.0 * np.sign(np.sin(2 * np.pi * t / 6.0)), 0.0)
    accel = d["accel"].copy()
    accel[:, 0] -= gust  # an unmodelled 3 m/s^2 square wave, with a too small Q
    return d, accel


def test_variants_under_model_error() -> None:
    d, accel = _model_error_flight()
    sel = (d["imu_t"] > 20) & (d["imu_t"] < 40)
    results = {}
    for variant in ("kalman", "fading", "hinf"):
        tr = run(d, PositionSettings(variant=variant, accel_var=(0.01, 0.01, 0.01), hinf_theta=0.3),
                 accel=accel)
        results[variant] = rms(tr.pos[sel, 0] - d["pos"][sel, 0])
        assert np.all(np.isfinite(tr.pos))
        if variant == "hinf":
            assert tr.innovations.bound_ok.mean() > 0.95
    assert results["fading"] < 0.5 < results["kalman"]  # fading memory follows the unmodelled input
    assert results["hinf"] < 1.2 * results["kalman"] and results["hinf"] < 5.0  # bounded


def test_bad_input_raises() -> None:
    d = flight(2.0)
    pf = PositionFilter()
    with pytest.raises(ValueError):
        pf.predict(0.0, np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError):
        pf.predict(0.0, np.zeros(2))
    with pytest.raises(ValueError):
        pf.update_baro(0.0, np.inf)
    with pytest.raises(ValueError):
        run(d, accel=d["accel"][:, :2])
    with pytest.raises(ValueError):
        PositionSettings(variant="ukf")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        PositionSettings(accel_var=(1.0, -1.0, 1.0))


def test_without_a_barometer_height_comes_from_gps() -> None:
    """A log with no baro at all (e.g. a plane logging only IMU and GPS): GPS height after the timeout."""
    d = flight(40.0, seed=5)
    tr = run(d, baro_t=np.empty(0), baro_h=np.empty(0))
    timeout = PositionSettings().baro_timeout_s
    assert tr.switch_to.tolist() == [HEIGHT_GPS]
    assert timeout < tr.switch_t[0] <= timeout + 0.2
    late = d["imu_t"] > 10.0
    assert rms(tr.pos[late, 2] - d["pos"][late, 2]) < 1.0  # GPS height: 2 m white noise, smoothed
