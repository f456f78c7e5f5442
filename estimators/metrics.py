"""Attitude and position error metrics: BROAD total / heading / inclination errors, RMSE, NEES, NIS.

Attitude errors follow the definition of the BROAD benchmark (Laidig et al., Data 6(7):72, 2021):
with unit quaternions ``q_est`` and ``q_ref`` (scalar first, both body -> the same earth frame), the
error expressed in the earth frame is ``d = q_est (x) conj(q_ref)`` and

* total error       ``2 acos(|d_w|)``,
* heading error     ``2 atan(|d_z / d_w|)``        (rotation about the earth vertical),
* inclination error ``2 acos(sqrt(d_w^2 + d_z^2))`` (what is left: tilt),

all in rad. The earth frame's vertical axis must be its z axis (true for NED and ENU alike), so the
metric does not care whether both quaternions are in NED or both in ENU - only that they agree.

BROAD frames. BROAD's truth ``opt_quat`` maps the IMU's own body axes to ENU. An estimate from our
filters maps the same body axes to NED; :func:`ned_to_enu` converts it with
``q_enu = q_c (x) q_ned``, ``q_c = [0, sqrt(1/2), sqrt(1/2), 0]`` (x_enu = y_ned, y_enu = x_ned,
z_enu = -z_ned). BROAD's accelerometer reads +9.81 m/s^2 along whichever body axis points up at rest:
that is the same physical quantity as our "specific force" f = a - g (which points up at rest; in FRD,
whose z points down, a level vehicle reads z = -9.81). So BROAD's ``imu_acc``, ``imu_gyr`` and
``imu_mag`` are given to the attitude filter unchanged - no negation - and the estimate is then
body(IMU axes) -> NED. Only the earth frame of the result needs :func:`ned_to_enu`.
"""

from __future__ import annotations

import numpy as np

from estimators.quaternion import conjugate, multiply, to_euler, wrap_angle

FloatArray = np.ndarray

#: body -> NED to body -> ENU: ``q_enu = NED_TO_ENU (x) q_ned`` (a 180 deg turn about (1, 1, 0)/sqrt 2).
NED_TO_ENU = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])


def _quats(q: FloatArray, name: str) -> FloatArray:
    arr = np.atleast_2d(np.asarray(q, dtype=np.float64))
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"{name} must have shape (N, 4) or (4,), got {np.shape(q)}")
    return arr


def ned_to_enu(q_ned: FloatArray) -> FloatArray:
    """Body -> NED quaternions (4,) or (N, 4) as body -> ENU: ``q_c (x) q_ned``."""
    return multiply(NED_TO_ENU, np.asarray(q_ned, dtype=np.float64))


def attitude_errors(q_est: FloatArray, q_ref: FloatArray) -> dict[str, FloatArray]:
    """Per-sample BROAD errors in rad: keys ``total``, ``heading``, ``inclination`` (each (N,)).

    ``q_est`` and ``q_ref``: (N, 4) or (4,) scalar-first quaternions, body -> the same earth frame
    (vertical = z axis). They are normalised here. Rows where either is NaN give NaN errors.
    """
    a = _quats(q_est, "q_est")
    b = _quats(q_ref, "q_ref")
    if a.shape[0] != b.shape[0] and 1 not in (a.shape[0], b.shape[0]):
        raise ValueError(f"q_est and q_ref lengths differ: {a.shape[0]} vs {b.shape[0]}")
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    n = max(a.shape[0], b.shape[0])
    a = np.broadcast_to(a, (n, 4))
    b = np.broadcast_to(b, (n, 4))
    d = multiply(a, conjugate(b)).reshape(n, 4)
    dw = np.abs(d[:, 0])
    dz = d[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        total = 2.0 * np.arccos(np.clip(dw, 0.0, 1.0))
        heading = 2.0 * np.arctan(np.abs(dz) / dw)  # dw = 0 -> pi, as atan(inf) = pi/2
        inclination = 2.0 * np.arccos(np.clip(np.sqrt(dw * dw + dz * dz), 0.0, 1.0))
    return {"total": total, "heading": heading, "inclination": inclination}


def _mask(n: int, mask: FloatArray | None, *finite: FloatArray) -> FloatArray:
    keep = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool).reshape(-1)
    if keep.shape[0] != n:
        raise ValueError(f"mask length {keep.shape[0]} does not match {n} samples")
    for arr in finite:
        keep = keep & np.all(np.isfinite(arr.reshape(n, -1)), axis=1)
    return keep


def _paired(q_est: FloatArray, q_ref: FloatArray, mask: FloatArray | None
            ) -> tuple[FloatArray, FloatArray] | None:
    """The rows of both quaternion stacks to score (masked in, both finite); None when none is left."""
    a = _quats(q_est, "q_est")
    b = _quats(q_ref, "q_ref")
    if a.shape != b.shape:
        raise ValueError(f"q_est and q_ref shapes differ: {a.shape} vs {b.shape}")
    keep = _mask(a.shape[0], mask, a, b)
    return (a[keep], b[keep]) if keep.any() else None


def attitude_rmse(q_est: FloatArray, q_ref: FloatArray, mask: FloatArray | None = None
                  ) -> dict[str, float]:
    """RMS of the BROAD errors in degrees: keys ``total``, ``heading``, ``inclination``.

    Samples are used where ``mask`` is true (e.g. BROAD's ``movement``; all when None) and both
    quaternions are finite (NaN truth rows = lost markers are skipped). NaN when nothing is left.
    """
    pair = _paired(q_est, q_ref, mask)
    if pair is None:
        return {"total": float("nan"), "heading": float("nan"), "inclination": float("nan")}
    err = attitude_errors(*pair)
    return {k: float(np.degrees(np.sqrt(np.mean(v * v)))) for k, v in err.items()}


def euler_rmse(q_est: FloatArray, q_ref: FloatArray, mask: FloatArray | None = None
               ) -> dict[str, float]:
    """RMS of ZYX Euler angle differences in degrees: keys ``roll``, ``pitch``, ``yaw``.

    Differences are wrapped to [-180, 180) deg; rows masked out or non-finite are skipped.
    """
    pair = _paired(q_est, q_ref, mask)
    if pair is None:
        return {"roll": float("nan"), "pitch": float("nan"), "yaw": float("nan")}
    diff = wrap_angle(to_euler(pair[0]).reshape(-1, 3) - to_euler(pair[1]).reshape(-1, 3))
    rms = np.degrees(np.sqrt(np.mean(diff * diff, axis=0)))
    return {"roll": float(rms[0]), "pitch": float(rms[1]), "yaw": float(rms[2])}


def position_rmse(p_est: FloatArray, p_ref: FloatArray) -> dict[str, float]:
    """Position RMSE in the inputs' unit (m): keys ``north``, ``east``, ``down``, ``horizontal``, ``total``.

    ``p_est``, ``p_ref``: (N, 3) NED positions; rows with a non-finite value in either are skipped.
    """
    a = np.asarray(p_est, dtype=np.float64)
    b = np.asarray(p_ref, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
        raise ValueError(f"p_est and p_ref must both be (N, 3), got {a.shape} and {b.shape}")
    keep = _mask(a.shape[0], None, a, b)
    e = a[keep] - b[keep]
    if e.shape[0] == 0:
        nan = float("nan")
        return {"north": nan, "east": nan, "down": nan, "horizontal": nan, "total": nan}
    ms = np.mean(e * e, axis=0)
    return {"north": float(np.sqrt(ms[0])), "east": float(np.sqrt(ms[1])), "down": float(np.sqrt(ms[2])),
            "horizontal": float(np.sqrt(ms[0] + ms[1])), "total": float(np.sqrt(ms.sum()))}


def _quadratic_form(x: FloatArray, m: FloatArray, xname: str, mname: str) -> FloatArray:
    """``x_k^T m_k^-1 x_k`` for (N, n) x and (N, n, n) m, or (n,) and (n, n)."""
    v = np.asarray(x, dtype=np.float64)
    c = np.asarray(m, dtype=np.float64)
    single = v.ndim == 1
    v2 = np.atleast_2d(v)
    c2 = np.broadcast_to(c, (v2.shape[0], *c.shape)) if c.ndim == 2 else c
    if c2.ndim != 3 or c2.shape[0] != v2.shape[0] or c2.shape[1:] != (v2.shape[1], v2.shape[1]):
        raise ValueError(f"{mname} shape {c.shape} does not match {xname} shape {v.shape}")
    if not (np.all(np.isfinite(v2)) and np.all(np.isfinite(c2))):
        raise ValueError(f"{xname} and {mname} must be finite")
    out = np.einsum("ni,ni->n", v2, np.linalg.solve(c2, v2[..., None])[..., 0])
    return out[0] if single else out


def nees(err: FloatArray, P: FloatArray) -> FloatArray:
    """Normalised estimation error squared ``e^T P^-1 e`` per sample.

    ``err``: (N, n) state errors (estimate - truth) or (n,); ``P``: matching (N, n, n) covariances,
    or one (n, n) for all. For a consistent filter its mean is n (chi-square with n degrees of freedom).
    """
    return _quadratic_form(err, P, "err", "P")


def nis(innov: FloatArray, S: FloatArray) -> FloatArray:
    """Normalised innovation squared ``y^T S^-1 y`` per sample (chi-square with dim(y) dof if consistent).

    ``innov``: (N, m) innovations or (m,); ``S``: matching (N, m, m) innovation covariances, or one
    (m, m) for all.
    """
    return _quadratic_form(innov, S, "innov", "S")
