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
from numba import njit

from estimators.quaternion import conjugate, euler_into, multiply, to_euler, wrap_angle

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


@njit(cache=True, nogil=True)
def _attitude_sums(a: FloatArray, b: FloatArray, keep: FloatArray, ea: FloatArray, eb: FloatArray,
                   broad: bool) -> FloatArray:
    """One pass of :func:`attitude_rmse` (when ``broad``) and :func:`euler_rmse` over the rows kept (``keep``
    true, both quaternions finite): [rows, sum total^2, heading^2, inclination^2, roll^2, pitch^2, yaw^2
    (rad^2)]. ``ea``, ``eb``: the Euler angles of ``a`` and ``b`` per row, or (0, 3) to compute them here."""
    out = np.zeros(7)
    two_pi = 2.0 * np.pi
    own_a, own_b = ea.shape[0] == 0, eb.shape[0] == 0
    wa, wb = np.empty(3), np.empty(3)
    for i in range(a.shape[0]):
        if not keep[i]:
            continue
        finite = True
        for k in range(4):
            if not (np.isfinite(a[i, k]) and np.isfinite(b[i, k])):
                finite = False
        if not finite:
            continue
        out[0] += 1.0
        if broad:
            na = np.sqrt(a[i, 0] * a[i, 0] + a[i, 1] * a[i, 1] + a[i, 2] * a[i, 2] + a[i, 3] * a[i, 3])
            nb = np.sqrt(b[i, 0] * b[i, 0] + b[i, 1] * b[i, 1] + b[i, 2] * b[i, 2] + b[i, 3] * b[i, 3])
            a0, a1, a2, a3 = a[i, 0] / na, a[i, 1] / na, a[i, 2] / na, a[i, 3] / na
            b0, b1, b2, b3 = b[i, 0] / nb, -(b[i, 1] / nb), -(b[i, 2] / nb), -(b[i, 3] / nb)  # conj(b)
            dw = abs(a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3)
            dz = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
            total = 2.0 * np.arccos(min(max(dw, 0.0), 1.0))
            if dw != 0.0:
                heading = 2.0 * np.arctan(abs(dz) / dw)
            else:
                heading = np.pi if dz != 0.0 else np.nan  # (atan(inf) = pi/2; 0/0 is NaN)
            inclination = 2.0 * np.arccos(min(max(np.sqrt(dw * dw + dz * dz), 0.0), 1.0))
            out[1] += total * total
            out[2] += heading * heading
            out[3] += inclination * inclination
        if own_a:
            euler_into(a[i], wa)
        else:
            wa[0], wa[1], wa[2] = ea[i, 0], ea[i, 1], ea[i, 2]
        if own_b:
            euler_into(b[i], wb)
        else:
            wb[0], wb[1], wb[2] = eb[i, 0], eb[i, 1], eb[i, 2]
        for k in range(3):
            d = (wa[k] - wb[k]) + np.pi
            if not 0.0 <= d < two_pi:  # (d % two_pi is d itself in [0, two_pi): the modulo only outside)
                d = d % two_pi
            d -= np.pi
            out[4 + k] += d * d
    return out


def attitude_metrics(q_est: FloatArray, q_ref: FloatArray, mask: FloatArray | None = None,
                     euler_est: FloatArray | None = None, euler_ref: FloatArray | None = None,
                     broad: bool = True) -> tuple[dict[str, float] | None, dict[str, float], int]:
    """:func:`attitude_rmse` (None unless ``broad``) and :func:`euler_rmse` of the same rows in one pass without
    temporaries - the same values to rounding (the sums are taken in another order) - and how many rows were
    scored. ``euler_est``, ``euler_ref``: ``to_euler`` of ``q_est`` / ``q_ref`` when the caller has them (N, 3)."""
    a = np.ascontiguousarray(_quats(q_est, "q_est"))
    b = np.ascontiguousarray(_quats(q_ref, "q_ref"))
    if a.shape != b.shape:
        raise ValueError(f"q_est and q_ref shapes differ: {a.shape} vs {b.shape}")
    keep = np.ones(a.shape[0], dtype=np.bool_) if mask is None else np.asarray(mask, dtype=np.bool_).reshape(-1)
    if keep.shape[0] != a.shape[0]:
        raise ValueError(f"mask length {keep.shape[0]} does not match {a.shape[0]} samples")
    angles = []
    for name, e in (("euler_est", euler_est), ("euler_ref", euler_ref)):
        e = np.empty((0, 3)) if e is None else np.ascontiguousarray(e, dtype=np.float64)
        if e.shape[0] and e.shape != (a.shape[0], 3):
            raise ValueError(f"{name} must have shape ({a.shape[0]}, 3), got {e.shape}")
        angles.append(e)
    sums = _attitude_sums(a, b, keep, angles[0], angles[1], broad)
    n = int(sums[0])
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.degrees(np.sqrt(sums[1:] / n)) if n else np.full(6, np.nan)
    attitude = {"total": float(rms[0]), "heading": float(rms[1]), "inclination": float(rms[2])} if broad else None
    return attitude, {"roll": float(rms[3]), "pitch": float(rms[4]), "yaw": float(rms[5])}, n


@njit(cache=True, nogil=True)
def _track_error_sums(pe: FloatArray, pr: FloatArray, ve: FloatArray, vr: FloatArray
                      ) -> tuple[FloatArray, FloatArray]:
    """[horizontal rows, sum horizontal^2, velocity rows, sum |dv|^2] and the finite vertical errors in order."""
    sums = np.zeros(4)
    vertical = np.empty(pe.shape[0])
    nv = 0
    for i in range(pe.shape[0]):
        dn, de, dd = pe[i, 0] - pr[i, 0], pe[i, 1] - pr[i, 1], pe[i, 2] - pr[i, 2]
        h2 = dn * dn + de * de
        if np.isfinite(h2):
            sums[0] += 1.0
            sums[1] += h2
        if np.isfinite(dd):
            vertical[nv] = dd
            nv += 1
        v0, v1, v2 = ve[i, 0] - vr[i, 0], ve[i, 1] - vr[i, 1], ve[i, 2] - vr[i, 2]
        w2 = v0 * v0 + v1 * v1 + v2 * v2
        if np.isfinite(w2):
            sums[2] += 1.0
            sums[3] += w2
    return sums, vertical[:nv]


def track_errors(pos_est: FloatArray, pos_ref: FloatArray, vel_est: FloatArray, vel_ref: FloatArray
                 ) -> tuple[dict[str, float | None], float | None]:
    """Position and velocity errors of an (N, 3) NED track against a reference, rows with a non-finite
    component skipped per quantity: ({"horizontal_rms", "vertical_rms", "vertical_median_offset",
    "vertical_rms_offset_removed"} m, the RMS of |velocity difference| m/s); None where no row is left."""
    pe, pr, ve, vr = (np.ascontiguousarray(np.asarray(x, dtype=np.float64).reshape(-1, 3))
                      for x in (pos_est, pos_ref, vel_est, vel_ref))
    if not pe.shape == pr.shape == ve.shape == vr.shape:
        raise ValueError(f"the tracks' shapes differ: {pe.shape}, {pr.shape}, {ve.shape}, {vr.shape}")
    sums, vertical = _track_error_sums(pe, pr, ve, vr)

    def rms(total: float, n: float) -> float | None:
        return float(np.sqrt(total / n)) if n else None

    offset = float(np.median(vertical)) if vertical.size else None
    removed = None if offset is None else vertical - offset
    return ({"horizontal_rms": rms(sums[1], sums[0]),
             "vertical_rms": rms(float(np.dot(vertical, vertical)), vertical.size),
             "vertical_median_offset": offset,
             "vertical_rms_offset_removed": None if removed is None else rms(float(np.dot(removed, removed)),
                                                                               removed.size)},
            rms(sums[3], sums[2]))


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
