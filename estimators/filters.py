"""Signal filters for sensor channels: sliding mean/median, Butterworth low-pass, retunable notch.

The paper (section 2.3) filters the magnetometer with a sliding mean against pulse noise and the
accelerometer and gyroscope with a low-pass against flapping vibration, without orders or cut-offs;
here they are parameters, with defaults documented on each settings class. A notch (optionally with
harmonics) removes the wingbeat itself and can follow a changing wingbeat frequency.

Every filter works on k channels at once (a (k,) vector per sample) and has two forms sharing ONE
numba kernel:

* streaming: ``f = LowPassFilter(rate, settings); y = f.update(x)`` with x of shape (k,); ``run`` takes a
  chunk (N, k) and continues the same state;
* batch: ``low_pass(x, rate, settings)`` for a whole (N, k) (or (N,)) array: a fresh filter's ``run``.

IIR filters are cascades of second-order sections in transposed direct form II (the form of
``scipy.signal.sosfilt``); per section, with input v and output y::

    y   = b0 v + z0
    z0' = b1 v - a1 y + z1
    z1' = b2 v - a2 y

By default the state starts at the steady state of the first sample (as if the input had always been
that value), so a gravity-sized accelerometer channel does not ring at start-up. The filters assume the
nominal sample rate they were designed for; resample or redesign if the rate changes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit

FloatArray = np.ndarray


class FilterInputError(ValueError):
    """A sample or setting given to a filter is malformed (shape, non-finite, out of range)."""


# --------------------------------------------------------------------------- kernels
@njit(cache=True)
def _sos_run(coeffs: FloatArray, x: FloatArray, state: FloatArray) -> FloatArray:
    """Run second-order sections over x (N, k); state (S, 2, k) is updated in place.

    coeffs: (1, S, 6) fixed, or (N, S, 6) one set per sample (a retuned filter); rows
    [b0, b1, b2, 1, a1, a2].
    """
    n, k = x.shape
    y = np.empty_like(x)
    varying = coeffs.shape[0] > 1
    for i in range(n):
        c = coeffs[i] if varying else coeffs[0]
        for ch in range(k):
            v = x[i, ch]
            for s in range(c.shape[0]):
                out = c[s, 0] * v + state[s, 0, ch]
                state[s, 0, ch] = c[s, 1] * v - c[s, 4] * out + state[s, 1, ch]
                state[s, 1, ch] = c[s, 2] * v - c[s, 5] * out
                v = out
            y[i, ch] = v
    return y


@njit(cache=True, nogil=True)
def _sliding_run(x: FloatArray, buffer: FloatArray, cursor: FloatArray, median: bool) -> FloatArray:
    """Sliding mean or median over the last W samples (fewer at start-up) of x (N, k).

    buffer (W, k) and cursor [count, position] (int64) carry the state and are updated in place.
    """
    n, k = x.shape
    window = buffer.shape[0]
    y = np.empty_like(x)
    count, pos = cursor[0], cursor[1]
    for i in range(n):
        buffer[pos] = x[i]
        pos = (pos + 1) % window
        count = min(count + 1, window)  # while filling, rows 0 .. count-1 hold the samples
        for ch in range(k):
            if median:
                y[i, ch] = np.median(buffer[:count, ch])
            else:
                y[i, ch] = buffer[:count, ch].sum() / count
    cursor[0], cursor[1] = count, pos
    return y


@njit(cache=True)
def _notch_sections(center: float, rate: float, q: float, harmonics: int) -> FloatArray:
    """Notch sections (harmonics, 6) at center * h, h = 1..harmonics, each of quality factor q.

    The second-order notch of ``scipy.signal.iirnotch``: w0 = 2 pi f / rate, beta = tan(w0 / (2 q)),
    gain = 1 / (1 + beta), b = gain [1, -2 cos w0, 1], a = [1, -2 gain cos w0, 2 gain - 1]. Harmonics at
    or above Nyquist become pass-through sections, so the section count never changes on retuning.
    """
    out = np.zeros((harmonics, 6))
    for h in range(harmonics):
        f = center * (h + 1)
        if f >= 0.5 * rate:
            out[h, 0] = 1.0
            out[h, 3] = 1.0
            continue
        w0 = 2.0 * np.pi * f / rate
        gain = 1.0 / (1.0 + np.tan(0.5 * w0 / q))
        cos_w0 = np.cos(w0)
        out[h, 0] = gain
        out[h, 1] = -2.0 * gain * cos_w0
        out[h, 2] = gain
        out[h, 3] = 1.0
        out[h, 4] = -2.0 * gain * cos_w0
        out[h, 5] = 2.0 * gain - 1.0
    return out


@njit(cache=True)
def _notch_sections_rows(centers: FloatArray, rate: float, q: float, harmonics: int) -> FloatArray:
    """Notch sections (N, harmonics, 6), one set per centre frequency in centers (N,)."""
    out = np.empty((centers.shape[0], harmonics, 6))
    for i in range(centers.shape[0]):
        out[i] = _notch_sections(centers[i], rate, q, harmonics)
    return out


# --------------------------------------------------------------------------- input checks
def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0.0):
        raise FilterInputError(f"{name} must be finite and > 0, got {value}")
    return value


def _chunk(x: FloatArray, channels: int | None) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] == 0:
        raise FilterInputError(f"expected samples of shape (N, k), got {arr.shape}")
    if channels is not None and arr.shape[1] != channels:
        raise FilterInputError(f"filter has {channels} channels, got samples of width {arr.shape[1]}")
    if not np.all(np.isfinite(arr)):
        raise FilterInputError("samples contain non-finite values")
    return np.ascontiguousarray(arr)


def _batch(run: Callable[[FloatArray], FloatArray], x: FloatArray) -> FloatArray:
    """Apply a chunk filter ``run`` ((N, k) -> (N, k)) to x (N, k), or to x (N,) as one channel."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 1:
        return run(arr[:, None])[:, 0]
    return run(arr)


def _vector(x: FloatArray) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 1:
        raise FilterInputError(f"expected one sample of shape (k,), got {arr.shape}")
    return arr[None, :]


# --------------------------------------------------------------------------- sliding window
@dataclass(frozen=True)
class SlidingWindowSettings:
    """window: samples averaged (5 = 50 ms of a 100 Hz magnetometer; an odd count centres the median).
    statistic: "mean" (the paper's moving average) or "median" (rejects isolated pulses entirely)."""

    window: int = 5
    statistic: Literal["mean", "median"] = "mean"


class SlidingWindowFilter:
    """Streaming sliding mean/median over the last ``window`` samples of a (k,) vector.

    Output delay: (window - 1) / 2 samples. At start-up it averages the samples seen so far.
    """

    def __init__(self, settings: SlidingWindowSettings = SlidingWindowSettings()) -> None:
        if int(settings.window) != settings.window or settings.window < 1:
            raise FilterInputError(f"window must be a positive integer, got {settings.window}")
        if settings.statistic not in ("mean", "median"):
            raise FilterInputError(f"statistic must be 'mean' or 'median', got {settings.statistic!r}")
        self.settings = settings
        self._buffer: FloatArray | None = None
        self._cursor = np.zeros(2, dtype=np.int64)

    def reset(self) -> None:
        """Forget all samples."""
        self._buffer = None
        self._cursor[:] = 0

    def run(self, x: FloatArray) -> FloatArray:
        """Filter a chunk (N, k), continuing the state; returns (N, k)."""
        chunk = _chunk(x, None if self._buffer is None else self._buffer.shape[1])
        if self._buffer is None:
            self._buffer = np.zeros((self.settings.window, chunk.shape[1]))
        return _sliding_run(chunk, self._buffer, self._cursor, self.settings.statistic == "median")

    def update(self, x: FloatArray) -> FloatArray:
        """Filter one sample (k,); returns (k,)."""
        return self.run(_vector(x))[0]


def sliding_window(x: FloatArray, settings: SlidingWindowSettings = SlidingWindowSettings()) -> FloatArray:
    """Sliding mean/median of a whole record x (N, k) or (N,), same shape out."""
    return _batch(SlidingWindowFilter(settings).run, x)


# --------------------------------------------------------------------------- IIR filters
class _SosFilter:
    """Shared streaming machinery of the IIR filters: coefficients (1, S, 6) and state (S, 2, k)."""

    def __init__(self, sections: FloatArray, start_at_first_sample: bool) -> None:
        self._coeffs = np.ascontiguousarray(sections[None, :, :])
        self._start_at_first_sample = start_at_first_sample
        self._state: FloatArray | None = None

    def reset(self) -> None:
        """Forget the state; the next sample starts the filter again."""
        self._state = None

    def _initial_state(self, first: FloatArray, sections: FloatArray) -> FloatArray:
        if not self._start_at_first_sample:
            return np.zeros((sections.shape[0], 2, first.size))
        from scipy.signal import sosfilt_zi  # (imported here: scipy.signal is ~0.6 s and ~70 MB to import)

        zi = sosfilt_zi(sections)  # (S, 2) steady state for a unit step
        return np.ascontiguousarray(zi[:, :, None] * first[None, None, :])

    def _run(self, chunk: FloatArray, coeffs: FloatArray) -> FloatArray:
        if self._state is None:
            self._state = self._initial_state(chunk[0], coeffs[0])
        return _sos_run(coeffs, chunk, self._state)

    def run(self, x: FloatArray) -> FloatArray:
        """Filter a chunk (N, k), continuing the state; returns (N, k)."""
        chunk = _chunk(x, None if self._state is None else self._state.shape[2])
        return self._run(chunk, self._coeffs)

    def update(self, x: FloatArray) -> FloatArray:
        """Filter one sample (k,); returns (k,)."""
        return self.run(_vector(x))[0]


@dataclass(frozen=True)
class LowPassSettings:
    """Butterworth low-pass. cutoff: Hz, -3 dB frequency; order: poles (2 = 12 dB/octave).

    Defaults: 20 Hz, order 2, ArduPilot's default gyro/accel filter (INS_GYRO_FILTER,
    INS_ACCEL_FILTER): above the 3-5 Hz wingbeat and its first harmonics, which are real body motion
    the attitude filter must integrate, and below motor/gear vibration. start_at_first_sample: state
    starts at the steady state of the first sample (else at zero).
    """

    cutoff: float = 20.0
    order: int = 2
    start_at_first_sample: bool = True


class LowPassFilter(_SosFilter):
    """Streaming Butterworth low-pass of a (k,) vector at a nominal sample rate (Hz); unity at DC."""

    def __init__(self, sample_rate: float, settings: LowPassSettings = LowPassSettings()) -> None:
        rate = _positive("sample_rate", sample_rate)
        cutoff = _positive("cutoff", settings.cutoff)
        if cutoff >= 0.5 * rate:
            raise FilterInputError(f"cutoff {cutoff} Hz must be below Nyquist {0.5 * rate} Hz")
        if int(settings.order) != settings.order or settings.order < 1:
            raise FilterInputError(f"order must be a positive integer, got {settings.order}")
        self.settings = settings
        self.sample_rate = rate
        from scipy.signal import butter  # (imported here: see _SosFilter._initial_state)

        self.sections = butter(int(settings.order), cutoff, btype="low", fs=rate, output="sos")
        super().__init__(self.sections, settings.start_at_first_sample)


def low_pass(x: FloatArray, sample_rate: float, settings: LowPassSettings = LowPassSettings()) -> FloatArray:
    """Butterworth low-pass of a whole record x (N, k) or (N,) sampled at sample_rate Hz."""
    return _batch(LowPassFilter(sample_rate, settings).run, x)


@dataclass(frozen=True)
class NotchSettings:
    """Notch at the wingbeat frequency (and its harmonics). center: Hz, initial centre frequency
    (4 Hz, mid of the 3-5 Hz wingbeat). q: quality factor = centre / -3 dB bandwidth (2, the ratio of
    ArduPilot's default harmonic notch, 40 Hz bandwidth at 80 Hz). harmonics: notches at
    center * 1..harmonics (those at or above Nyquist pass through). start_at_first_sample: as for the
    low-pass."""

    center: float = 4.0
    q: float = 2.0
    harmonics: int = 1
    start_at_first_sample: bool = True


class NotchFilter(_SosFilter):
    """Streaming notch of a (k,) vector; ``set_frequency`` retunes it to follow the wingbeat.

    Unity gain at DC, zero gain at each notch frequency. Retuning keeps the state, so a slowly
    changing frequency is followed without a restart transient (a jump rings briefly, ~q / (pi f) s).
    """

    def __init__(self, sample_rate: float, settings: NotchSettings = NotchSettings()) -> None:
        self.sample_rate = _positive("sample_rate", sample_rate)
        self._q = _positive("q", settings.q)
        if int(settings.harmonics) != settings.harmonics or settings.harmonics < 1:
            raise FilterInputError(f"harmonics must be a positive integer, got {settings.harmonics}")
        self._harmonics = int(settings.harmonics)
        self.settings = settings
        super().__init__(self._sections(settings.center), settings.start_at_first_sample)
        self.center = float(settings.center)

    def _sections(self, center: float) -> FloatArray:
        center = _positive("center", center)
        return _notch_sections(center, self.sample_rate, self._q, self._harmonics)

    @property
    def sections(self) -> FloatArray:
        """Current second-order sections (harmonics, 6)."""
        return self._coeffs[0]

    def set_frequency(self, center: float) -> None:
        """Retune the notch to ``center`` Hz (harmonics follow); the state is kept."""
        self._coeffs = np.ascontiguousarray(self._sections(center)[None, :, :])
        self.center = float(center)

    def run(self, x: FloatArray, centers: FloatArray | None = None) -> FloatArray:
        """Filter a chunk (N, k); centers (N,) Hz retunes before each sample (None keeps the tuning)."""
        if centers is None:
            return super().run(x)
        chunk = _chunk(x, None if self._state is None else self._state.shape[2])
        centers = np.ascontiguousarray(centers, dtype=np.float64)
        if centers.shape != (chunk.shape[0],):
            raise FilterInputError(f"centers must have shape ({chunk.shape[0]},), got {centers.shape}")
        if not np.all(np.isfinite(centers) & (centers > 0.0)):
            raise FilterInputError("centers must be finite and > 0")
        coeffs = _notch_sections_rows(centers, self.sample_rate, self._q, self._harmonics)
        y = self._run(chunk, coeffs)
        self._coeffs = np.ascontiguousarray(coeffs[-1:])
        self.center = float(centers[-1])
        return y


def notch(x: FloatArray, sample_rate: float, settings: NotchSettings = NotchSettings(),
          centers: FloatArray | None = None) -> FloatArray:
    """Notch of a whole record x (N, k) or (N,) at sample_rate Hz; centers (N,) Hz tracks a changing
    wingbeat sample by sample (None: fixed at ``settings.center``)."""
    flt = NotchFilter(sample_rate, settings)
    return _batch(lambda chunk: flt.run(chunk, centers), x)
