"""Periodic-equivalent strategy: track the wingbeat and remove it from height and vertical acceleration.

The sensors sit on the fuselage, which oscillates about the system centroid (ESTIMATORS.md section 3)::

    h(t) = H(t) + dh sin(psi(t)),      psi' = 2 pi f  (f = 3-5 Hz, slowly varying)

so the sensed downward acceleration carries ``+ (2 pi f)^2 dh sin(psi)`` (``a_down = -h''``). The
estimator is a second-order generalised integrator with a frequency-locked loop (SOGI-FLL, Rodriguez
et al. 2012), i.e. a resonant observer locked to f, run on ``a_down`` (NED down, m/s^2), with one
resonator per modelled harmonic n = 1..N at n w sharing one residual (a harmonic canceller)::

    x1_n, x2_n <- rotate(x1_n, x2_n, n w dt)  # free oscillation: x1_n = A_n sin psi_n, x2_n = -A_n cos psi_n
    e    = a_down - sum_n x1_n - d            # residual after the harmonics and a slow offset
    x1_n += k w dt e                          # resonant injection (band-pass of width ~ k w each)
    d    += k_dc w dt e                       # offset (non-periodic acceleration), keeps x2 unbiased
    w    += -gamma k w^2 dt e x2_1 / A_1^2    # normalised FLL on the fundamental: e x2 < 0 if w too low

Outputs per sample: ``freq_hz = w / 2 pi``; ``amplitude_m = A_1 / w^2`` (dh, height amplitude of the
fundamental, m); ``phase_rad = psi_1`` (instantaneous wingbeat phase, ``atan2(x1, -x2)``, in
[-pi, pi)); and ``accel_correction = sum_n x1_n`` (m/s^2, the periodic part of ``a_down``: centroid
acceleration = ``a_down - accel_correction``). The periodic height at a time t near the last sample
t_k is ``height_correction(t) = sum_n A_n / (n w)^2 sin(psi_n + n w (t - t_k))`` (m, up): subtract
it from sensed (baro) heights.

Lock: while the fundamental's acceleration amplitude ``A`` is below ``lock_accel_mps2`` (with hysteresis
``unlock_ratio``) the estimator reports no wingbeat (zero amplitude and corrections) and its frequency
is held, or set to the frequency hint when one is given (e.g. from the motor command). Only the
``harmonics`` resonators are modelled (default 2: a second harmonic would otherwise leak into the
frequency loop); higher ones pass attenuated by the band-pass.

Time: each sample's own dt; ``dt <= 0`` is skipped, a gap > ``max_gap_s`` restarts the observer (the
frequency is kept). One njit step kernel serves ``WingbeatEstimator`` (streaming) and
``estimate_wingbeat`` (batch).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from estimators.resample import index_at_or_before

FloatArray = np.ndarray

# state st[...]: then x1_n at W_X + 2 (n - 1), x2_n at W_X + 2 (n - 1) + 1
W_T, W_HAVE_T, W_DC, W_OMEGA, W_LOCKED, W_X = range(6)
# parameters prm[...]
(Q_K, Q_KDC, Q_GAMMA, Q_WMIN, Q_WMAX, Q_W0, Q_LOCK, Q_UNLOCK, Q_GAP, Q_NH) = range(10)
# outputs out[...]: then height amplitude (m) and phase (rad) of harmonic n at O_H + 2 (n - 1), + 1
O_FREQ, O_AMP, O_PHASE, O_ACC, O_LOCKED, O_H = range(6)


@dataclass(frozen=True, slots=True)
class WingbeatSettings:
    """SOGI-FLL settings; defaults tuned on 3-5 Hz synthetic wingbeats at 100-200 Hz sampling."""

    gain: float = 0.5  # k, band-pass relative width (settling ~ 2 / (k w) s)
    dc_gain: float = 0.05  # k_dc, offset tracking relative to w
    fll_gain: float = 0.5  # gamma, frequency loop gain (normalised)
    min_freq_hz: float = 2.0
    max_freq_hz: float = 7.0
    initial_freq_hz: float = 4.0
    lock_accel_mps2: float = 2.0  # fundamental acceleration amplitude needed to report a wingbeat
    unlock_ratio: float = 0.5  # unlock below lock_accel_mps2 * unlock_ratio
    max_gap_s: float = 0.5  # s
    harmonics: int = 2  # resonators at w, 2 w, ...

    def __post_init__(self) -> None:
        for name in ("gain", "dc_gain", "fll_gain", "min_freq_hz", "max_freq_hz", "initial_freq_hz",
                     "lock_accel_mps2", "unlock_ratio", "max_gap_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not self.min_freq_hz < self.max_freq_hz:
            raise ValueError("min_freq_hz must be below max_freq_hz")
        if not self.min_freq_hz <= self.initial_freq_hz <= self.max_freq_hz:
            raise ValueError("initial_freq_hz must lie within [min_freq_hz, max_freq_hz]")
        if self.unlock_ratio > 1.0:
            raise ValueError("unlock_ratio must be <= 1")
        if not 1 <= self.harmonics <= 8:
            raise ValueError(f"harmonics must be 1..8, got {self.harmonics}")

    def as_array(self) -> FloatArray:
        two_pi = 2.0 * np.pi
        return np.array([self.gain, self.dc_gain, self.fll_gain, two_pi * self.min_freq_hz,
                         two_pi * self.max_freq_hz, two_pi * self.initial_freq_hz, self.lock_accel_mps2,
                         self.unlock_ratio, self.max_gap_s, self.harmonics])


@dataclass(frozen=True, slots=True)
class WingbeatState:
    """freq_hz (Hz), amplitude_m (dh, m), phase_rad (instantaneous psi, rad), accel_correction (m/s^2,
    periodic part of the downward acceleration); all zero amplitude/correction when not locked."""

    freq_hz: float
    amplitude_m: float
    phase_rad: float
    accel_correction: float
    locked: bool = False


@njit(cache=True)
def init_state(prm: FloatArray) -> FloatArray:
    st = np.zeros(W_X + 2 * int(prm[Q_NH]))
    st[W_OMEGA] = prm[Q_W0]
    return st


def output_width(settings: WingbeatSettings) -> int:
    return O_H + 2 * settings.harmonics


@njit(cache=True)
def wingbeat_step(st: FloatArray, prm: FloatArray, t: float, accel_down: float, hint_omega: float,
                  out: FloatArray) -> None:
    """One SOGI-FLL step with the downward acceleration (m/s^2) at ``t``; ``hint_omega`` (rad/s, <= 0
    for none) seeds the frequency while unlocked. Writes ``out`` (O_* indices)."""
    nh = int(prm[Q_NH])
    if st[W_HAVE_T] == 0.0:
        st[W_HAVE_T], st[W_T] = 1.0, t
    dt = t - st[W_T]
    # A gap, or a step too long to resolve the highest modelled harmonic (4 samples a period: a slow
    # telemetry-rate IMU), restarts the observer from this sample: no wingbeat is reported.
    if dt > min(prm[Q_GAP], 0.5 * np.pi / (nh * prm[Q_WMAX])):  # keep the frequency
        st[W_X:] = 0.0
        st[W_T], st[W_DC], st[W_LOCKED] = t, 0.0, 0.0
        dt = 0.0
    if dt > 0.0:
        st[W_T] = t
        w = st[W_OMEGA]
        e = accel_down - st[W_DC]
        for n in range(nh):  # free rotation: psi_n += n w dt
            i = W_X + 2 * n
            c, s = np.cos((n + 1) * w * dt), np.sin((n + 1) * w * dt)
            x1 = st[i] * c - st[i + 1] * s
            st[i + 1] = st[i + 1] * c + st[i] * s
            st[i] = x1
            e -= x1
        for n in range(nh):  # resonant injection
            st[W_X + 2 * n] += prm[Q_K] * w * dt * e
        st[W_DC] += prm[Q_KDC] * w * dt * e
        x1, x2 = st[W_X], st[W_X + 1]
        amp2 = x1 * x1 + x2 * x2
        if st[W_LOCKED] != 0.0 and amp2 > 0.0:  # normalised FLL on the fundamental
            w += -prm[Q_GAMMA] * prm[Q_K] * w * w * dt * e * x2 / amp2
        elif hint_omega > 0.0:
            w = hint_omega
        st[W_OMEGA] = min(max(w, prm[Q_WMIN]), prm[Q_WMAX])
        amp = np.sqrt(amp2)
        if amp > prm[Q_LOCK]:
            st[W_LOCKED] = 1.0
        elif amp < prm[Q_LOCK] * prm[Q_UNLOCK]:
            st[W_LOCKED] = 0.0
    w = st[W_OMEGA]
    locked = st[W_LOCKED] != 0.0
    acc = 0.0
    for n in range(nh):
        i = W_X + 2 * n
        wn = (n + 1) * w
        out[O_H + 2 * n] = np.sqrt(st[i] * st[i] + st[i + 1] * st[i + 1]) / (wn * wn) if locked else 0.0
        out[O_H + 2 * n + 1] = np.arctan2(st[i], -st[i + 1])
        acc += st[i]
    out[O_FREQ] = w / (2.0 * np.pi)
    out[O_AMP], out[O_PHASE] = out[O_H], out[O_H + 1]
    out[O_ACC] = acc if locked else 0.0
    out[O_LOCKED] = 1.0 if locked else 0.0


@njit(cache=True)
def periodic_height(out: FloatArray, dt: float) -> float:
    """``sum_n dh_n sin(psi_n + n w dt)``: the periodic height (m, up) dt seconds after the output row."""
    w = 2.0 * np.pi * out[O_FREQ]
    h = 0.0
    for n in range((out.shape[0] - O_H) // 2):
        h += out[O_H + 2 * n] * np.sin(out[O_H + 2 * n + 1] + (n + 1) * w * dt)
    return h


@njit(cache=True)
def periodic_velocity(out: FloatArray, dt: float) -> float:
    """Time derivative of :func:`periodic_height`: the periodic vertical velocity (m/s, up) dt seconds
    after the output row."""
    w = 2.0 * np.pi * out[O_FREQ]
    v = 0.0
    for n in range((out.shape[0] - O_H) // 2):
        v += out[O_H + 2 * n] * (n + 1) * w * np.cos(out[O_H + 2 * n + 1] + (n + 1) * w * dt)
    return v


class WingbeatEstimator:
    """Streaming wingbeat tracker: ``update`` per IMU sample, ``height_correction`` per baro sample."""

    def __init__(self, settings: WingbeatSettings | None = None) -> None:
        self.settings = settings or WingbeatSettings()
        self._prm = self.settings.as_array()
        self._st = init_state(self._prm)
        self._out = np.zeros(output_width(self.settings))
        self._hint = 0.0

    def set_frequency_hint(self, freq_hz: float | None) -> None:
        """A wingbeat frequency (Hz) from the motor command, used while unlocked; None clears it."""
        if freq_hz is not None and not (np.isfinite(freq_hz) and freq_hz > 0):
            raise ValueError(f"freq_hz must be finite and > 0, got {freq_hz}")
        self._hint = 0.0 if freq_hz is None else 2.0 * np.pi * float(freq_hz)

    def update(self, t: float, accel_down: float) -> WingbeatState:
        """Feed the downward (NED z) acceleration, m/s^2, at time t (s)."""
        t, a = float(t), float(accel_down)
        if not (np.isfinite(t) and np.isfinite(a)):
            raise ValueError(f"t and accel_down must be finite, got {t}, {a}")
        wingbeat_step(self._st, self._prm, t, a, self._hint, self._out)
        o = self._out
        return WingbeatState(float(o[O_FREQ]), float(o[O_AMP]), float(o[O_PHASE]), float(o[O_ACC]),
                             bool(o[O_LOCKED]))

    def height_correction(self, t: float) -> float:
        """Periodic height component (m, up) at time t, to subtract from sensed heights."""
        if not np.isfinite(t):
            raise ValueError(f"t must be finite, got {t}")
        return float(periodic_height(self._out, float(t) - self._st[W_T]))

    def velocity_correction(self, t: float) -> float:
        """Periodic vertical velocity (m/s, up) at time t, to subtract from sensed climb rates."""
        if not np.isfinite(t):
            raise ValueError(f"t must be finite, got {t}")
        return float(periodic_velocity(self._out, float(t) - self._st[W_T]))


@dataclass(frozen=True, slots=True)
class WingbeatTrack:
    """Batch output per input sample: freq_hz, amplitude_m, phase_rad, accel_correction, locked (N,);
    outputs (N, W): the raw kernel rows (O_* layout, with every harmonic's amplitude and phase)."""

    t: FloatArray
    freq_hz: FloatArray
    amplitude_m: FloatArray
    phase_rad: FloatArray
    accel_correction: FloatArray
    locked: FloatArray
    outputs: FloatArray

    def height_correction(self, t_query: FloatArray) -> FloatArray:
        """Periodic height (m, up) at each query time from the latest sample at or before it (zero before
        the first sample)."""
        tq = np.asarray(t_query, dtype=np.float64)
        if not np.all(np.isfinite(tq)):
            raise ValueError("t_query contains non-finite values")
        return _periodic_at(self.t, self.outputs, np.atleast_1d(tq), False)

    def velocity_correction(self, t_query: FloatArray) -> FloatArray:
        """Periodic vertical velocity (m/s, up) at each query time, as :meth:`height_correction`."""
        tq = np.asarray(t_query, dtype=np.float64)
        if not np.all(np.isfinite(tq)):
            raise ValueError("t_query contains non-finite values")
        return _periodic_at(self.t, self.outputs, np.atleast_1d(tq), True)


@njit(cache=True, nogil=True)
def _run_kernel(st, prm, t, accel, hint, out):
    for i in range(t.shape[0]):
        wingbeat_step(st, prm, t[i], accel[i], hint[i], out[i])


@njit(cache=True, nogil=True)
def _periodic_at(t, outputs, tq, velocity):
    res = np.zeros(tq.shape[0])
    idx = index_at_or_before(t, tq)
    for j in range(tq.shape[0]):
        i = idx[j]
        if i >= 0:
            dt = tq[j] - t[i]
            res[j] = periodic_velocity(outputs[i], dt) if velocity else periodic_height(outputs[i], dt)
    return res


def estimate_wingbeat(t: FloatArray, accel_down: FloatArray, settings: WingbeatSettings | None = None,
                      hint_hz: FloatArray | None = None) -> WingbeatTrack:
    """Batch form of ``WingbeatEstimator`` over t (N,) s, accel_down (N,) m/s^2 and an optional
    frequency hint (N,) Hz (<= 0 where none)."""
    settings = settings or WingbeatSettings()
    t = np.ascontiguousarray(t, dtype=np.float64)
    a = np.ascontiguousarray(accel_down, dtype=np.float64)
    if t.ndim != 1 or a.shape != t.shape:
        raise ValueError(f"t and accel_down must be equal-length vectors, got {t.shape} and {a.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(a))):
        raise ValueError("t and accel_down must be finite")
    if hint_hz is None:
        hint = np.zeros_like(t)
    else:
        hint = np.ascontiguousarray(hint_hz, dtype=np.float64)
        if hint.shape != t.shape or not np.all(np.isfinite(hint)):
            raise ValueError("hint_hz must be finite and shaped like t")
        hint = np.where(hint > 0, 2.0 * np.pi * hint, 0.0)
    prm = settings.as_array()
    st = init_state(prm)
    out = np.zeros((t.shape[0], output_width(settings)))
    _run_kernel(st, prm, t, a, hint, out)
    return WingbeatTrack(t, out[:, O_FREQ].copy(), out[:, O_AMP].copy(), out[:, O_PHASE].copy(),
                         out[:, O_ACC].copy(), out[:, O_LOCKED] != 0.0, out)
