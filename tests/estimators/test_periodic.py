"""Wingbeat tracker on seeded synthetic heave: frequency, amplitude, height correction, no false lock."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.periodic import WingbeatEstimator, WingbeatSettings, estimate_wingbeat


def heave(duration: float = 60.0, fs: float = 200.0, dh: float = 0.05, f0: float = 3.0, f1: float = 5.0,
          accel_noise: float = 0.5, height_noise: float = 0.01, seed: int = 0):
    """h(t) = H(t) + dh sin(psi), f drifting linearly f0 -> f1; returns t, f, a_down, H, sensed h."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1.0 / fs)
    fdot = (f1 - f0) / duration
    f = f0 + fdot * t
    psi = 2 * np.pi * (f0 * t + 0.5 * fdot * t * t) + 0.7
    big_h = 10.0 + 2.0 * np.sin(0.2 * t)
    big_h_dd = -0.08 * np.sin(0.2 * t)
    w, w_dot = 2 * np.pi * f, 2 * np.pi * fdot
    h_dd = big_h_dd + dh * (-w * w * np.sin(psi) + w_dot * np.cos(psi))
    a_down = -h_dd + accel_noise * rng.standard_normal(t.size)
    h = big_h + dh * np.sin(psi) + height_noise * rng.standard_normal(t.size)
    return t, f, a_down, big_h, h


def test_tracks_drifting_wingbeat_and_corrects_height() -> None:
    t, f, a, big_h, h = heave()
    tr = estimate_wingbeat(t, a)
    settled = t > 5.0
    assert np.all(tr.locked[settled])
    assert np.abs(tr.freq_hz[settled] - f[settled]).max() < 0.05
    assert np.abs(tr.amplitude_m[settled] / 0.05 - 1.0).max() < 0.10
    corrected = h - tr.height_correction(t)
    before = np.sqrt(np.mean((h - big_h)[settled] ** 2))
    after = np.sqrt(np.mean((corrected - big_h)[settled] ** 2))
    assert after < 0.4 * before
    # the corrected acceleration is the centroid's: periodic part gone
    centroid = a - tr.accel_correction
    assert np.std(centroid[settled]) < 0.2 * np.std(a[settled])


def test_second_harmonic_does_not_disturb_the_lock() -> None:
    t, f, a, big_h, h = heave()
    psi = 2 * np.pi * (3.0 * t + 0.5 * (2.0 / 60.0) * t * t) + 0.7
    dh2 = 0.004  # a 2nd harmonic of 30 % of the fundamental's acceleration
    a = a + (2 * 2 * np.pi * f) ** 2 * dh2 * np.sin(2 * psi + 0.3)
    h = h + dh2 * np.sin(2 * psi + 0.3)
    tr = estimate_wingbeat(t, a)
    settled = t > 5.0
    assert np.abs(tr.freq_hz[settled] - f[settled]).max() < 0.05
    assert np.abs(tr.amplitude_m[settled] / 0.05 - 1.0).max() < 0.10
    residual = h - tr.height_correction(t) - big_h
    assert np.sqrt(np.mean(residual[settled] ** 2)) < 0.4 * np.sqrt(np.mean((h - big_h)[settled] ** 2))
    single = estimate_wingbeat(t, a, WingbeatSettings(harmonics=1))
    assert np.abs(single.freq_hz[settled] - f[settled]).max() > 0.1  # why the second resonator exists


def test_height_correction_between_samples() -> None:
    t, f, a, big_h, h = heave(duration=20.0, f0=4.0, f1=4.0)
    tr = estimate_wingbeat(t, a)
    tq = t[t > 10.0][:-1] + 0.002  # baro samples between IMU samples
    psi = 2 * np.pi * 4.0 * tq + 0.7
    np.testing.assert_allclose(tr.height_correction(tq), 0.05 * np.sin(psi), atol=0.006)


def test_no_false_wingbeat_on_noise() -> None:
    t = np.arange(0.0, 30.0, 0.005)
    a = 0.5 * np.random.default_rng(3).standard_normal(t.size) + 0.3 * np.sin(0.3 * t)
    tr = estimate_wingbeat(t, a)
    assert not tr.locked.any() and tr.amplitude_m.max() == 0.0
    raw = estimate_wingbeat(t, a, WingbeatSettings(lock_accel_mps2=1e-9))  # reporting forced on
    assert raw.amplitude_m[t > 2.0].max() < 0.005


def test_streaming_equals_batch_and_hint() -> None:
    t, f, a, big_h, h = heave(duration=8.0)
    tr = estimate_wingbeat(t, a, hint_hz=np.full(t.size, 3.0))
    est = WingbeatEstimator()
    est.set_frequency_hint(3.0)
    freq, corr = [], []
    for ti, ai in zip(t, a, strict=True):
        s = est.update(ti, ai)
        freq.append(s.freq_hz)
        corr.append(s.accel_correction)
    np.testing.assert_array_equal(freq, tr.freq_hz)
    np.testing.assert_array_equal(corr, tr.accel_correction)
    assert est.height_correction(t[-1] + 0.003) == pytest.approx(tr.height_correction(t[-1] + 0.003)[0])
    assert abs(tr.freq_hz[400] - f[400]) < 0.1  # the hint starts it at the right frequency


def test_gaps_and_bad_input() -> None:
    t, f, a, big_h, h = heave(duration=10.0, f0=4.0, f1=4.0)
    t = t.copy()
    t[1000:] += 2.0  # a 2 s gap: the observer restarts and locks again
    tr = estimate_wingbeat(t, a)
    assert tr.locked[999] and not tr.locked[1000]
    assert abs(tr.amplitude_m[-1] / 0.05 - 1.0) < 0.1
    est = WingbeatEstimator()
    est.update(0.0, 1.0)
    first = est.update(0.0, 2.0)  # dt = 0: skipped
    assert first.amplitude_m == 0.0
    with pytest.raises(ValueError):
        est.update(0.01, np.nan)
    with pytest.raises(ValueError):
        estimate_wingbeat(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError):
        WingbeatSettings(min_freq_hz=5.0, max_freq_hz=4.0)
