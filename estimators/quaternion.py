"""Scalar-first Hamilton quaternions, ZYX Euler angles and rotation matrices.

Conventions (ESTIMATORS.md, binding for the whole project):

* ``q = [q0, q1, q2, q3] = [w, x, y, z]``, scalar first, Hamilton product, unit norm.
* ``q`` rotates body (FRD) vectors into the navigation frame (NED): ``v_ned = R(q) @ v_body``.
* Euler angles are ZYX (yaw psi, pitch theta, roll phi) in radians:
  ``R = Rz(psi) @ Ry(theta) @ Rx(phi)``.

Two layers share one implementation:

* ``*_one`` functions are numba-compiled kernels on a single quaternion (shape ``(4,)``); the
  estimator inner loops call them directly.
* the public array functions accept one quaternion ``(4,)`` or a stack ``(N, 4)`` and loop the same
  kernels, so Python code never re-derives a formula.
"""

from __future__ import annotations

import numpy as np
from numba import njit

FloatArray = np.ndarray


# --------------------------------------------------------------------------- single-quaternion kernels
@njit(cache=True)
def multiply_one(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product ``a (x) b`` of two quaternions (4,)."""
    out = np.empty(4)
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]
    return out


@njit(cache=True)
def matrix_one(q: FloatArray) -> FloatArray:
    """Rotation matrix R(q) (3, 3), body -> NED, of a unit quaternion (ESTIMATORS.md eq. 1)."""
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    r = np.empty((3, 3))
    r[0, 0] = 2.0 * (q0 * q0 + q1 * q1) - 1.0
    r[0, 1] = 2.0 * (q1 * q2 - q0 * q3)
    r[0, 2] = 2.0 * (q1 * q3 + q0 * q2)
    r[1, 0] = 2.0 * (q1 * q2 + q0 * q3)
    r[1, 1] = 2.0 * (q0 * q0 + q2 * q2) - 1.0
    r[1, 2] = 2.0 * (q2 * q3 - q0 * q1)
    r[2, 0] = 2.0 * (q1 * q3 - q0 * q2)
    r[2, 1] = 2.0 * (q2 * q3 + q0 * q1)
    r[2, 2] = 2.0 * (q0 * q0 + q3 * q3) - 1.0
    return r


@njit(cache=True)
def _rotate_into(q: FloatArray, v: FloatArray, sign: float, out: FloatArray) -> None:
    """out = R(q) v (sign +1) or R(q)^T v (sign -1), by v' = v + 2 w (u x v) + 2 u x (u x v) with
    u = sign * [x y z]: no matrix, no allocation (the per-sample hot path)."""
    w, x, y, z = q[0], sign * q[1], sign * q[2], sign * q[3]
    tx = 2.0 * (y * v[2] - z * v[1])  # t = 2 u x v
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    out[0] = v[0] + w * tx + (y * tz - z * ty)
    out[1] = v[1] + w * ty + (z * tx - x * tz)
    out[2] = v[2] + w * tz + (x * ty - y * tx)


@njit(cache=True)
def rotate_one(q: FloatArray, v: FloatArray) -> FloatArray:
    """``R(q) @ v``: a body vector (3,) expressed in NED (q of unit norm)."""
    out = np.empty(3)
    _rotate_into(q, v, 1.0, out)
    return out


@njit(cache=True)
def rotate_inverse_one(q: FloatArray, v: FloatArray) -> FloatArray:
    """``R(q)^T @ v``: a NED vector (3,) expressed in body axes (q of unit norm)."""
    out = np.empty(3)
    _rotate_into(q, v, -1.0, out)
    return out


@njit(cache=True)
def normalize_one(q: FloatArray) -> FloatArray:
    """Unit quaternion with a non-negative scalar part (the same rotation)."""
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    out = q / n
    if out[0] < 0.0:
        out = -out
    return out


@njit(cache=True)
def from_euler_one(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Quaternion of ZYX Euler angles in rad (ESTIMATORS.md eq. 25)."""
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    q = np.empty(4)
    q[0] = cr * cp * cy + sr * sp * sy
    q[1] = sr * cp * cy - cr * sp * sy
    q[2] = cr * sp * cy + sr * cp * sy
    q[3] = cr * cp * sy - sr * sp * cy
    return normalize_one(q)


@njit(cache=True, nogil=True)
def euler_into(q: FloatArray, out: FloatArray) -> None:
    """ZYX Euler angles ``[roll, pitch, yaw]`` in rad of a unit quaternion, written into ``out`` (3,)."""
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    out[0] = np.arctan2(2.0 * (q0 * q1 + q2 * q3), 1.0 - 2.0 * (q1 * q1 + q2 * q2))
    s = 2.0 * (q0 * q2 - q1 * q3)
    out[1] = np.arcsin(min(1.0, max(-1.0, s)))
    out[2] = np.arctan2(2.0 * (q0 * q3 + q1 * q2), 1.0 - 2.0 * (q2 * q2 + q3 * q3))


@njit(cache=True)
def to_euler_one(q: FloatArray) -> FloatArray:
    """ZYX Euler angles ``[roll, pitch, yaw]`` in rad of a unit quaternion."""
    out = np.empty(3)
    euler_into(q, out)
    return out


@njit(cache=True)
def from_rotation_vector_one(rv: FloatArray) -> FloatArray:
    """Quaternion of a rotation vector (axis * angle, rad)."""
    angle = np.sqrt(rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2])
    q = np.empty(4)
    if angle < 1e-12:
        q[0] = 1.0
        q[1:] = 0.5 * rv
        return normalize_one(q)
    s = np.sin(0.5 * angle) / angle
    q[0] = np.cos(0.5 * angle)
    q[1:] = rv * s
    return q


# --------------------------------------------------------------------------- array wrappers
@njit(cache=True)
def _multiply_rows(a: FloatArray, b: FloatArray) -> FloatArray:
    out = np.empty((a.shape[0], 4))
    for i in range(a.shape[0]):
        out[i] = multiply_one(a[i], b[i])
    return out


@njit(cache=True, nogil=True)
def _rotate_rows(q: FloatArray, v: FloatArray, inverse: bool) -> FloatArray:
    out = np.empty((q.shape[0], 3))
    sign = -1.0 if inverse else 1.0
    for i in range(q.shape[0]):
        _rotate_into(q[i], v[i], sign, out[i])
    return out


@njit(cache=True)
def _from_euler_rows(e: FloatArray) -> FloatArray:
    out = np.empty((e.shape[0], 4))
    for i in range(e.shape[0]):
        out[i] = from_euler_one(e[i, 0], e[i, 1], e[i, 2])
    return out


@njit(cache=True, nogil=True)
def _to_euler_rows(q: FloatArray) -> FloatArray:
    out = np.empty((q.shape[0], 3))
    for i in range(q.shape[0]):
        euler_into(q[i], out[i])
    return out


def _stack(x: FloatArray, width: int, n: int | None = None) -> tuple[FloatArray, bool]:
    arr = np.asarray(x, dtype=np.float64)
    single = arr.ndim == 1
    arr = np.atleast_2d(arr)
    if arr.shape[1] != width:
        raise ValueError(f"expected rows of {width} values, got shape {arr.shape}")
    if n is not None and arr.shape[0] == 1 and n > 1:
        arr = np.broadcast_to(arr, (n, width))
    return np.ascontiguousarray(arr), single


def multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product ``a (x) b`` of quaternions (4,) or (N, 4); a single one broadcasts."""
    a2, sa = _stack(a, 4)
    b2, sb = _stack(b, 4)
    n = max(a2.shape[0], b2.shape[0])
    a2, _ = _stack(a2, 4, n)
    b2, _ = _stack(b2, 4, n)
    out = _multiply_rows(a2, b2)
    return out[0] if sa and sb else out


def conjugate(q: FloatArray) -> FloatArray:
    """Conjugate (the inverse rotation for unit quaternions): [w, -x, -y, -z]."""
    return np.asarray(q, dtype=np.float64) * np.array([1.0, -1.0, -1.0, -1.0])


def normalize(q: FloatArray) -> FloatArray:
    """Unit quaternions with non-negative scalar part, (4,) or (N, 4)."""
    q = np.asarray(q, dtype=np.float64)
    out = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(out[..., :1] < 0.0, -out, out)


def rotate(q: FloatArray, v: FloatArray, inverse: bool = False) -> FloatArray:
    """Body -> NED ``R(q) v`` (or NED -> body with ``inverse=True``) for (3,) or (N, 3) vectors."""
    q2, sq = _stack(q, 4)
    v2, sv = _stack(v, 3)
    n = max(q2.shape[0], v2.shape[0])
    q2, _ = _stack(q2, 4, n)
    v2, _ = _stack(v2, 3, n)
    out = _rotate_rows(q2, v2, inverse)
    return out[0] if sq and sv else out


def to_matrix(q: FloatArray) -> FloatArray:
    """Rotation matrices (3, 3) or (N, 3, 3), body -> NED."""
    q2, single = _stack(q, 4)
    out = np.stack([matrix_one(row) for row in q2])
    return out[0] if single else out


def from_euler(roll: FloatArray, pitch: FloatArray, yaw: FloatArray) -> FloatArray:
    """Quaternions of ZYX Euler angles in rad (scalars give (4,), arrays give (N, 4))."""
    e = np.stack(np.broadcast_arrays(np.asarray(roll, float), np.asarray(pitch, float),
                                     np.asarray(yaw, float)), axis=-1)
    e2, single = _stack(e, 3)
    out = _from_euler_rows(e2)
    return out[0] if single else out


def to_euler(q: FloatArray) -> FloatArray:
    """ZYX Euler ``[roll, pitch, yaw]`` in rad, (3,) or (N, 3), yaw in (-pi, pi]."""
    q2, single = _stack(q, 4)
    out = _to_euler_rows(q2)
    return out[0] if single else out


def angle_between(a: FloatArray, b: FloatArray) -> FloatArray:
    """Rotation angle in rad of ``a (x) conj(b)``: the total attitude difference."""
    d = multiply(a, conjugate(b))
    return 2.0 * np.arccos(np.clip(np.abs(d[..., 0]), 0.0, 1.0))


def wrap_angle(angle: FloatArray) -> FloatArray:
    """Angles wrapped to [-pi, pi) rad."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi
