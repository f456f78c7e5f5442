"""Smooth time signals with their derivatives, the building blocks of the simulated truth.

A :data:`Deriv` is ``(x, dx/dt, d2x/dt2)`` sampled on one uniform time grid. Every motion the
simulator produces is assembled from these pieces so that velocity and acceleration are derived
analytically (or, for slow signals only, by a 4th-order central difference), never by
differentiating noisy data:

* :func:`ramp_schedule` - piecewise-constant set-points joined by septic smoothstep ramps (C3);
* :func:`random_sines` / :func:`sines` - seeded sums of sinusoids with a Dryden-like spectrum
  (gusts), exact derivatives of any order;
* :func:`oscillation` - a harmonic of a variable-frequency phase with a variable amplitude
  (the wingbeat), by the product and chain rules;
* :func:`derivative` and :func:`cumulative_integral` - the numerical pair for slow signals.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit
from scipy.signal import lfilter

FloatArray = np.ndarray
Deriv = tuple[FloatArray, FloatArray, FloatArray]


def smoothstep(x: FloatArray) -> Deriv:
    """Septic smoothstep ``35x^4 - 84x^5 + 70x^6 - 20x^7`` of ``x`` clipped to [0, 1], and its first
    two derivatives in x.

    C3: value, slope, curvature and jerk are continuous at both ends (all derivatives zero there),
    so a coordinated roll computed from an acceleration built of these ramps has a continuous rate.
    Peak slope :data:`SMOOTHSTEP_PEAK_SLOPE` at x = 1/2.
    """
    u = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    v = 1.0 - u
    s = u**4 * (35.0 + u * (-84.0 + u * (70.0 - 20.0 * u)))
    ds = 140.0 * u**3 * v**3
    dds = 420.0 * u**2 * v**2 * (1.0 - 2.0 * u)
    return s, ds, dds


SMOOTHSTEP_PEAK_SLOPE = 140.0 / 64.0
"""Largest slope of :func:`smoothstep`: a ramp by ``d`` over ``T`` s peaks at ``2.1875 d / T``."""


def ramp_schedule(t: FloatArray, initial: float, ramps: Sequence[tuple[float, float, float]]) -> Deriv:
    """A set-point schedule: starts at ``initial``; each ramp ``(t_start s, duration s, new value)``
    moves it to ``new value`` along a smoothstep. Ramps may overlap (their changes add)."""
    x = np.full_like(t, initial, dtype=np.float64)
    dx = np.zeros_like(x)
    ddx = np.zeros_like(x)
    previous = initial
    for start, duration, value in ramps:
        if duration <= 0.0:
            raise ValueError(f"ramp duration must be > 0 s, got {duration}")
        s, ds, dds = smoothstep((t - start) / duration)
        step = value - previous
        x += step * s
        dx += step * ds / duration
        ddx += step * dds / duration**2
        previous = value
    return x, dx, ddx


def product(a: Deriv, b: Deriv) -> Deriv:
    """``a * b`` with its derivatives by the product rule (broadcasting like numpy)."""
    return a[0] * b[0], a[1] * b[0] + a[0] * b[1], a[2] * b[0] + 2.0 * a[1] * b[1] + a[0] * b[2]


def scale(a: Deriv, factor: FloatArray | float) -> Deriv:
    """``a`` times a constant (or per-column constant) factor."""
    return a[0] * factor, a[1] * factor, a[2] * factor


def add(*terms: Deriv) -> Deriv:
    """Sum of several signals with their derivatives."""
    return (sum(term[0] for term in terms), sum(term[1] for term in terms), sum(term[2] for term in terms))


@njit(cache=True)
def _sines_kernel(t0: float, dt: float, n: int, amplitude: FloatArray, omega: FloatArray,
                  phase: FloatArray) -> FloatArray:
    """(3, n) value, first and second derivative of a sum of sinusoids on the grid t0 + k dt, by a
    complex rotation recurrence re-anchored on the exact value every 512 samples."""
    out = np.zeros((3, n))
    for i in range(amplitude.size):
        a, w, p = amplitude[i], omega[i], phase[i]
        step_c, step_s = np.cos(w * dt), np.sin(w * dt)
        c = s = 0.0
        for k in range(n):
            if k % 512 == 0:
                arg = w * (t0 + k * dt) + p
                c, s = np.cos(arg), np.sin(arg)
            out[0, k] += a * s
            out[1, k] += a * w * c
            out[2, k] -= a * w * w * s
            c, s = c * step_c - s * step_s, s * step_c + c * step_s
    return out


def sines(t: FloatArray, amplitude: FloatArray, omega: FloatArray, phase: FloatArray) -> Deriv:
    """``sum_i A_i sin(w_i t + p_i)`` (A in the signal's unit, w in rad/s, p in rad) and its first and
    second derivatives, on the uniform grid ``t``."""
    dt = (t[-1] - t[0]) / (t.size - 1) if t.size > 1 else 1.0
    out = _sines_kernel(float(t[0]), float(dt), t.size, np.asarray(amplitude, dtype=np.float64),
                        np.asarray(omega, dtype=np.float64), np.asarray(phase, dtype=np.float64))
    return out[0], out[1], out[2]


def random_sines(rng: np.random.Generator, rms: float, corner: float, band: tuple[float, float],
                 count: int, highpass: float = 0.0) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Seeded sum-of-sinusoids components ``(amplitude, omega rad/s, phase rad)`` with a Dryden-like
    power spectrum ``1 / (1 + (w / corner)^2)`` (times ``w^2 / (w^2 + highpass^2)`` when a high-pass
    corner in rad/s is given) over ``band`` (rad/s, log-spaced, jittered), scaled to ``rms``."""
    if count < 1 or not 0.0 < band[0] < band[1]:
        raise ValueError(f"need count >= 1 and 0 < band[0] < band[1], got {count}, {band}")
    edges = np.geomspace(band[0], band[1], count + 1)
    omega = edges[:-1] * (edges[1:] / edges[:-1]) ** rng.uniform(0.0, 1.0, count)
    psd = 1.0 / (1.0 + (omega / corner) ** 2)
    if highpass > 0.0:
        psd *= omega**2 / (omega**2 + highpass**2)
    amplitude = np.sqrt(psd * np.diff(edges))
    amplitude *= rms / np.sqrt(0.5 * np.sum(amplitude**2))
    phase = rng.uniform(0.0, 2.0 * np.pi, count)
    return amplitude, omega, phase


def oscillation(amplitude: Deriv, phase: Deriv, harmonic: int, offset: float) -> Deriv:
    """``A(t) sin(k phi(t) + offset)`` and its derivatives, for amplitude A and phase phi (rad) given
    with their derivatives, harmonic number k."""
    arg = harmonic * phase[0] + offset
    s, c = np.sin(arg), np.cos(arg)
    w, dw = harmonic * phase[1], harmonic * phase[2]
    wave = (s, w * c, dw * c - w * w * s)
    return product(amplitude, wave)


def derivative(x: FloatArray, dt: float) -> FloatArray:
    """Time derivative of a smooth signal sampled every ``dt`` s along axis 0: 4th-order central
    differences inside, 2nd-order one-sided at the two samples of each end."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape[0] < 5:
        raise ValueError(f"need at least 5 samples to differentiate, got {x.shape[0]}")
    out = np.gradient(x, dt, axis=0, edge_order=2)
    out[2:-2] = (x[:-4] - 8.0 * x[1:-3] + 8.0 * x[3:-1] - x[4:]) / (12.0 * dt)
    return out


def cumulative_integral(y: FloatArray, dt: float) -> FloatArray:
    """Running trapezoidal integral of ``y`` (axis 0) from 0 at the first sample."""
    y = np.asarray(y, dtype=np.float64)
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * dt, axis=0)
    return out


def gauss_markov(rng: np.random.Generator, n: int, dt: float, tau: float, sigma: float,
                 width: int = 1) -> FloatArray:
    """First-order Gauss-Markov process (n, width): stationary std ``sigma``, correlation time ``tau`` s,
    started from its stationary distribution."""
    a = np.exp(-dt / tau)
    drive = rng.standard_normal((n, width)) * sigma * np.sqrt(1.0 - a * a)
    drive[0] = rng.standard_normal(width) * sigma
    return lfilter([1.0], [1.0, -a], drive, axis=0)
