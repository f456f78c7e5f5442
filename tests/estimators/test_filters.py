"""Filters: streaming == batch, agreement with scipy, frequency response, retuning, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from estimators.filters import (
    FilterInputError,
    LowPassFilter,
    LowPassSettings,
    NotchFilter,
    NotchSettings,
    SlidingWindowFilter,
    SlidingWindowSettings,
    low_pass,
    notch,
    sliding_window,
)

RATE = 200.0  # Hz, the IMU rate


def sine_gain(filtered, t: np.ndarray, freq: float) -> float:
    """Amplitude of the freq component of filtered (N,) over the last half (after the transient)."""
    half = t.size // 2
    basis = np.column_stack([np.sin(2 * np.pi * freq * t[half:]), np.cos(2 * np.pi * freq * t[half:])])
    coef, *_ = np.linalg.lstsq(basis, filtered[half:], rcond=None)
    return float(np.hypot(*coef))


def response(run, freq: float, duration: float = 10.0) -> float:
    """Measured gain of a batch filter ``run(x (N, 1)) -> (N, 1)`` for a unit sine at freq Hz."""
    t = np.arange(int(duration * RATE)) / RATE
    return sine_gain(run(np.sin(2 * np.pi * freq * t)[:, None])[:, 0], t, freq)


def db(gain: float) -> float:
    return 20.0 * np.log10(gain)


@pytest.fixture(scope="module")
def noisy() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.normal(size=(1500, 3)) + np.array([0.0, 0.0, -9.81])


# --------------------------------------------------------------------------- one implementation
@pytest.mark.parametrize("make", [
    lambda: LowPassFilter(RATE),
    lambda: LowPassFilter(RATE, LowPassSettings(cutoff=7.0, order=5, start_at_first_sample=False)),
    lambda: NotchFilter(RATE, NotchSettings(center=4.0, q=3.0, harmonics=3)),
    lambda: SlidingWindowFilter(SlidingWindowSettings(window=7)),
    lambda: SlidingWindowFilter(SlidingWindowSettings(window=4, statistic="median")),
])
def test_streaming_equals_batch_and_chunks(make, noisy: np.ndarray) -> None:
    streaming = make()
    one_by_one = np.array([streaming.update(v) for v in noisy])
    whole = make().run(noisy)
    np.testing.assert_array_equal(one_by_one, whole)
    chunked = make()
    parts = np.concatenate([chunked.run(noisy[:100]), chunked.run(noisy[100:101]), chunked.run(noisy[101:])])
    np.testing.assert_array_equal(parts, whole)
    streaming.reset()
    np.testing.assert_array_equal(streaming.run(noisy), whole)


def test_batch_functions_equal_streaming_classes(noisy: np.ndarray) -> None:
    np.testing.assert_array_equal(low_pass(noisy, RATE), LowPassFilter(RATE).run(noisy))
    np.testing.assert_array_equal(notch(noisy, RATE), NotchFilter(RATE).run(noisy))
    np.testing.assert_array_equal(sliding_window(noisy), SlidingWindowFilter().run(noisy))
    np.testing.assert_array_equal(low_pass(noisy[:, 0], RATE), low_pass(noisy, RATE)[:, 0])  # (N,)


def test_retuned_notch_streaming_equals_batch(noisy: np.ndarray) -> None:
    centers = np.linspace(3.0, 5.0, noisy.shape[0])
    settings = NotchSettings(harmonics=2)
    streaming = NotchFilter(RATE, settings)
    out = []
    for v, c in zip(noisy, centers, strict=True):
        streaming.set_frequency(c)
        out.append(streaming.update(v))
    np.testing.assert_array_equal(np.array(out), notch(noisy, RATE, settings, centers))
    assert streaming.center == centers[-1]


def test_iir_filters_match_scipy(noisy: np.ndarray) -> None:
    settings = LowPassSettings(cutoff=15.0, order=4)
    lp = LowPassFilter(RATE, settings)
    sos = signal.butter(4, 15.0, fs=RATE, output="sos")
    zi = signal.sosfilt_zi(sos)[:, :, None] * noisy[0][None, None, :]
    expected, _ = signal.sosfilt(sos, noisy, axis=0, zi=zi)
    np.testing.assert_allclose(lp.run(noisy), expected, rtol=0, atol=1e-12)
    b, a = signal.iirnotch(4.5, 2.5, fs=RATE)
    sections = NotchFilter(RATE, NotchSettings(center=4.5, q=2.5)).sections
    np.testing.assert_allclose(sections[0], np.concatenate([b, a]), rtol=0, atol=1e-14)


# --------------------------------------------------------------------------- frequency response
def test_low_pass_response() -> None:
    run = LowPassFilter(RATE).run  # 20 Hz, order 2
    constant = np.full((400, 2), [3.0, -9.81])
    np.testing.assert_allclose(LowPassFilter(RATE).run(constant), constant, rtol=0, atol=1e-12)  # DC
    assert db(response(LowPassFilter(RATE).run, 1.0)) == pytest.approx(0.0, abs=0.01)
    assert db(response(LowPassFilter(RATE).run, 20.0)) == pytest.approx(-3.01, abs=0.05)
    assert db(response(run, 80.0)) < -24.0  # two octaves above the cut-off, 12 dB/octave
    order4 = LowPassSettings(cutoff=10.0, order=4)
    assert db(response(LowPassFilter(RATE, order4).run, 40.0)) < -48.0  # 24 dB/octave


def test_low_pass_removes_vibration_keeps_motion() -> None:
    t = np.arange(4000) / RATE
    motion = 2.0 * np.sin(2 * np.pi * 4.0 * t)  # wingbeat body motion, kept
    vibration = 1.0 * np.sin(2 * np.pi * 70.0 * t)  # motor/gear vibration, removed
    y = low_pass(motion + vibration, RATE)
    assert sine_gain(y, t, 70.0) < 0.1
    assert sine_gain(y, t, 4.0) == pytest.approx(2.0, rel=0.01)


def test_notch_response() -> None:
    settings = NotchSettings(center=4.0, q=2.0, harmonics=2)
    constant = np.full((400, 1), -9.81)
    np.testing.assert_allclose(NotchFilter(RATE, settings).run(constant), constant, rtol=0, atol=1e-12)
    assert db(response(NotchFilter(RATE, settings).run, 4.0)) < -60.0  # depth at the centre
    assert db(response(NotchFilter(RATE, settings).run, 8.0)) < -60.0  # the harmonic
    assert db(response(NotchFilter(RATE, settings).run, 25.0)) > -0.3  # far above: pass
    single = NotchSettings(center=4.0, q=2.0)
    assert db(response(NotchFilter(RATE, single).run, 12.0)) > -0.3
    assert db(response(NotchFilter(RATE, single).run, 0.3)) > -0.3


def test_notch_harmonics_above_nyquist_pass_through() -> None:
    flt = NotchFilter(RATE, NotchSettings(center=40.0, harmonics=4))  # 120 and 160 Hz > Nyquist
    np.testing.assert_array_equal(flt.sections[2:], [[1, 0, 0, 1, 0, 0]] * 2)
    assert db(response(flt.run, 40.0)) < -60.0
    flt.reset()
    assert db(response(flt.run, 80.0)) < -60.0


def test_notch_follows_a_changing_wingbeat() -> None:
    t = np.arange(int(20 * RATE)) / RATE
    freq = 3.0 + 2.0 * t / t[-1]  # the wingbeat speeds up from 3 to 5 Hz
    x = np.sin(2 * np.pi * np.cumsum(freq) / RATE)
    tracked = notch(x, RATE, NotchSettings(q=2.0), centers=freq)
    fixed = notch(x, RATE, NotchSettings(center=4.0, q=2.0))
    tail = t > 2.0
    rms = lambda y: float(np.sqrt(np.mean(y[tail] ** 2)))  # noqa: E731
    assert rms(tracked) < 0.02 * rms(x)
    assert rms(fixed) > 10 * rms(tracked)


# --------------------------------------------------------------------------- sliding window
def test_sliding_mean_is_a_moving_average_and_spreads_pulses() -> None:
    rng = np.random.default_rng(1)
    x = 0.5 + 0.003 * rng.normal(size=300)
    x[[50, 120, 200]] += 0.2  # isolated pulses
    y = sliding_window(x, SlidingWindowSettings(window=5))
    np.testing.assert_allclose(y[4:], np.convolve(x, np.ones(5) / 5, mode="valid"), rtol=0, atol=1e-15)
    np.testing.assert_allclose(y[:4], np.cumsum(x[:4]) / np.arange(1, 5), rtol=0, atol=1e-15)  # start-up
    assert np.max(np.abs(y - 0.5)) < 0.2 / 5 + 0.01  # pulses divided by the window
    median = sliding_window(x, SlidingWindowSettings(window=5, statistic="median"))
    assert np.max(np.abs(median[4:] - 0.5)) < 0.01  # pulses removed


# --------------------------------------------------------------------------- bad input
def test_bad_settings_and_samples_are_refused() -> None:
    with pytest.raises(FilterInputError):
        LowPassFilter(RATE, LowPassSettings(cutoff=120.0))  # above Nyquist
    with pytest.raises(ValueError):
        LowPassFilter(0.0)
    with pytest.raises(ValueError):
        LowPassFilter(RATE, LowPassSettings(order=0))
    with pytest.raises(ValueError):
        NotchFilter(RATE, NotchSettings(q=-1.0))
    with pytest.raises(ValueError):
        SlidingWindowFilter(SlidingWindowSettings(window=0))
    with pytest.raises(ValueError):
        SlidingWindowFilter(SlidingWindowSettings(statistic="mode"))  # type: ignore[arg-type]
    flt = LowPassFilter(RATE)
    flt.update(np.zeros(3))
    with pytest.raises(ValueError, match="channels"):
        flt.update(np.zeros(2))
    with pytest.raises(ValueError, match="non-finite"):
        flt.update(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError):
        flt.update(np.zeros((2, 3)))
    nf = NotchFilter(RATE)
    with pytest.raises(ValueError):
        nf.set_frequency(float("nan"))
    with pytest.raises(ValueError):
        nf.run(np.zeros((10, 1)), centers=np.full(9, 4.0))
    assert np.all(np.isfinite(flt.update(np.ones(3))))  # a refused sample leaves the state intact
