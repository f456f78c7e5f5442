"""From our frames (positions NED m, attitude body FRD -> NED, scalar-first) to the scene's world frame.

The scene world is ENU, z up (viser's default up direction): x east, y north, z up. The vehicle model
is drawn in body FRD coordinates (x forward, y right, z down) under a node whose ``wxyz`` is
``R_enu_frd = R_enu_ned @ R_ned_frd``. ``R_enu_ned`` swaps x/y and flips z: a proper rotation of pi
about (1, 1, 0)/sqrt(2), the quaternion ``Q_ENU_NED``.
"""

from __future__ import annotations

import numpy as np

from estimators import quaternion

FloatArray = np.ndarray

Q_ENU_NED = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])
"""Rotation NED -> ENU, scalar first."""


def ned_to_enu(ned: FloatArray) -> FloatArray:
    """Points (..., 3) NED m -> ENU m."""
    ned = np.asarray(ned, dtype=np.float64)
    if ned.shape[-1:] != (3,):
        raise ValueError(f"expected (..., 3) NED points, got shape {ned.shape}")
    return np.stack([ned[..., 1], ned[..., 0], -ned[..., 2]], axis=-1)


def attitude_to_enu(q_ned_frd: FloatArray) -> FloatArray:
    """Attitude body FRD -> NED (4,) -> body FRD -> ENU (4,), scalar first, as viser's ``wxyz``."""
    q = np.asarray(q_ned_frd, dtype=np.float64)
    if q.shape != (4,) or not np.isfinite(q).all():
        raise ValueError(f"expected a finite (4,) quaternion, got {q!r}")
    return quaternion.normalize(quaternion.multiply(Q_ENU_NED, q))
