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


def _euler_deg(q: FloatArray) -> FloatArray:
    """ZYX Euler angles in deg, with a gap (NaN) where yaw wraps past +-180 (no vertical line across)."""
    out = np.full((q.shape[0], 3), np.nan)
    ok = np.all(np.isfinite(q), axis=1)
    if ok.any():
        out[ok] = np.degrees(quaternion.to_euler(q[ok]))
    wraps = np.abs(np.diff(out[:, 2])) > 180.0
    out[1:, 2][wraps] = np.nan
    return out


def _error_deg(q: FloatArray, ref: FloatArray) -> FloatArray:
    out = np.full(q.shape[0], np.nan)
    ok = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(ref), axis=1)
    if ok.any():
        out[ok] = np.degrees(quaternion.angle_between(q[ok], ref[ok]))
    return out


def write_report(path: Path, title: str, t: FloatArray, estimates: dict[str, tuple[FloatArray, FloatArray]],
                 gps_ned: FloatArray) -> None:
    """Draw ``estimates`` - name ("ours", "onboard", "truth") -> (q (N, 4) body -> NED, pos (N, 3) NED m
    about our origin), NaN where absent, sampled at ``t`` (N,) s - and the GPS fixes ``gps_ned`` (K, 3)
    into the PNG ``path``."""
    fig, axes = plt.subplots(3, 2, figsize=(13, 10), constrained_layout=True)
    fig.suptitle(title)
    eulers = {name: _euler_deg(q) for name, (q, _) in estimates.items()}
    for row, (axis, label) in enumerate(((0, "roll"), (1, "pitch"), (2, "yaw"))):
        ax = axes[row, 0]
        for name, e in eulers.items():
            color, line = STYLES[name]
            ax.plot(t, e[:, axis], line, color=color, lw=0.9, label=name)
        ax.set_ylabel(f"{label} (deg)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right")
    axes[2, 0].set_xlabel("t (s)")

    ours_q = estimates["ours"][0]
    ax = axes[0, 1]
    for name, (q, _) in estimates.items():
        if name != "ours":
            color, line = STYLES[name]
            ax.plot(t, _error_deg(ours_q, q), line, color=color, lw=0.9, label=f"ours vs {name}")
    ax.set_ylabel("attitude error (deg)")
    ax.grid(alpha=0.3)
    if len(estimates) > 1:
        ax.legend(loc="upper right")

    ax = axes[1, 1]
    for name, (_, pos) in estimates.items():
        color, line = STYLES[name]
        ax.plot(t, -pos[:, 2], line, color=color, lw=0.9, label=name)
    ax.set_ylabel("height above our origin (m)")
    ax.set_xlabel("t (s)")
    ax.grid(alpha=0.3)

    ax = axes[2, 1]
    if gps_ned.size:
        ax.plot(gps_ned[:, 1], gps_ned[:, 0], ".", color="#999999", ms=2, label="GPS fixes")
    for name, (_, pos) in estimates.items():
        color, line = STYLES[name]
        ax.plot(pos[:, 1], pos[:, 0], line, color=color, lw=0.9, label=name)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right")
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
