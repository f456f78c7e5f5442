"""``report.png`` of ``wingbeat analyze``: the flight at a glance, ours beside the onboard estimate (and the
truth where the log has it), drawn with matplotlib (Agg: no display needed).

Panels: roll, pitch and yaw (deg) against time (s, the log's boot time base); the attitude error
(total angle, deg) of ours against each reference; height above our origin (m, up); the horizontal
track (east, north, m about our origin) with the raw GPS fixes.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from estimators import quaternion  # noqa: E402

FloatArray = np.ndarray
STYLES = {"ours": ("#1f77b4", "-"), "onboard": ("#ff7f0e", "--"), "truth": ("#2ca02c", ":")}
DPI = 110
BUCKETS = 2000  # a time series drawn as the lowest and highest sample of each of at most this many stretches
TRACK_POINTS = 20_000  # a horizontal track (or the GPS fixes) drawn with at most about this many points


def _euler_deg(q: FloatArray, euler: FloatArray | None = None) -> FloatArray:
    """ZYX Euler angles of ``q`` (N, 4) in deg, NaN rows where q is not finite, with a gap (NaN) where yaw wraps
    past +-180 (no vertical line across). euler: ``quaternion.to_euler(q)`` (N, 3) rad when the caller has it
    (then q is not converted again)."""
    ok = np.all(np.isfinite(q), axis=1)
    if euler is not None:
        out = np.degrees(euler)
        out[~ok] = np.nan
    else:
        out = np.full((q.shape[0], 3), np.nan)
        if ok.any():
            out[ok] = np.degrees(quaternion.to_euler(q[ok]))
    wraps = np.abs(np.diff(out[:, 2])) > 180.0
    out[1:, 2][wraps] = np.nan
    return out


def _error_deg(q: FloatArray, ref: FloatArray) -> FloatArray:
    """The total angle (deg) between unit quaternions ``q`` and ``ref`` (N, 4) per row, NaN where either is not
    finite: ``quaternion.angle_between``, from the scalar part of ``q (x) conj(ref)`` - their dot product - without
    forming the whole product (an hour at 200 Hz: a fifth of the time)."""
    dot = np.einsum("ij,ij->i", q, ref)
    return np.degrees(2.0 * np.arccos(np.clip(np.abs(dot), 0.0, 1.0)))


def _envelope(t: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(t, y) thinned for a line of a panel a few hundred pixels wide: per stretch of consecutive samples (at
    most ``BUCKETS`` of them), its lowest sample and its highest, and where it has NaN, its first and last NaN
    and one between the two picks if there is one, in time order: no line is drawn across a gap (no data, a
    yaw wrap). A series that short is drawn whole. One hour at 200 Hz: 720,000 samples drawn as 10,000
    points, the same picture (peaks kept) in a fraction of the time."""
    n = y.size
    size = -(-n // BUCKETS)
    if size <= 5:
        return t, y
    k = -(-n // size)
    padded = np.full(k * size, np.nan)
    padded[:n] = y
    rows = padded.reshape(k, size)
    missing = np.isnan(rows)
    low = np.where(missing, np.inf, rows).argmin(axis=1)
    high = np.where(missing, -np.inf, rows).argmax(axis=1)
    first, last = np.minimum(low, high), np.maximum(low, high)
    gaps = missing.any(axis=1)
    between = missing & (np.arange(size) > first[:, None])
    picked = np.sort(np.column_stack([  # (a repeat of ``last`` where there is no such NaN)
        low, high, np.where(gaps, missing.argmax(axis=1), last),  # the first NaN,
        np.where(between.any(axis=1), between.argmax(axis=1), last),  # the first after the lower pick,
        np.where(gaps, size - 1 - missing[:, ::-1].argmax(axis=1), last)]), axis=1)  # the last: in time order
    values = np.take_along_axis(rows, picked, axis=1)
    index = np.minimum(picked + (np.arange(k) * size)[:, None], n - 1)
    return t[index].ravel(), values.ravel()


def _every(x: FloatArray, points: int = TRACK_POINTS) -> FloatArray:
    """Every k-th row of ``x`` so that about ``points`` are left (the track panel: a path, not a series)."""
    return x[::max(1, -(-x.shape[0] // points))]


def write_report(path: Path, title: str, t: FloatArray, estimates: dict[str, tuple[FloatArray, FloatArray]],
                 gps_ned: FloatArray, eulers: dict[str, FloatArray] | None = None) -> None:
    """Draw ``estimates`` - name ("ours", "onboard", "truth") -> (q (N, 4) body -> NED, pos (N, 3) NED m
    about our origin), NaN where absent, sampled at ``t`` (N,) s - and the GPS fixes ``gps_ned`` (K, 3)
    into the PNG ``path``. eulers: name -> ``quaternion.to_euler(q)`` (N, 3) rad of those estimates the caller
    has already converted (an hour at 200 Hz: 0.1-0.2 s each, not spent twice)."""
    fig, axes = plt.subplots(3, 2, figsize=(13, 10), constrained_layout=True)
    fig.suptitle(title)
    given = eulers or {}
    for name, (q, _) in estimates.items():  # (one estimate's angles at a time: each is (N, 3) float64)
        color, line = STYLES[name]
        e = _euler_deg(q, given.get(name))
        for axis in range(3):
            axes[axis, 0].plot(*_envelope(t, e[:, axis]), line, color=color, lw=0.9, label=name)
        del e
    for row, label in enumerate(("roll", "pitch", "yaw")):
        axes[row, 0].set_ylabel(f"{label} (deg)")
        axes[row, 0].grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right")
    axes[2, 0].set_xlabel("t (s)")

    ours_q = estimates["ours"][0]
    ax = axes[0, 1]
    for name, (q, _) in estimates.items():
        if name != "ours":
            color, line = STYLES[name]
            ax.plot(*_envelope(t, _error_deg(ours_q, q)), line, color=color, lw=0.9, label=f"ours vs {name}")
    ax.set_ylabel("attitude error (deg)")
    ax.grid(alpha=0.3)
    if len(estimates) > 1:
        ax.legend(loc="upper right")

    ax = axes[1, 1]
    for name, (_, pos) in estimates.items():
        color, line = STYLES[name]
        ax.plot(*_envelope(t, -pos[:, 2]), line, color=color, lw=0.9, label=name)
    ax.set_ylabel("height above our origin (m)")
    ax.set_xlabel("t (s)")
    ax.grid(alpha=0.3)

    ax = axes[2, 1]
    if gps_ned.size:
        fixes = _every(gps_ned)
        ax.plot(fixes[:, 1], fixes[:, 0], ".", color="#999999", ms=2, label="GPS fixes")
    for name, (_, pos) in estimates.items():
        color, line = STYLES[name]
        track = _every(pos)
        ax.plot(track[:, 1], track[:, 0], line, color=color, lw=0.9, label=name)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right")
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
