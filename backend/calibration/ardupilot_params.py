"""Sensor calibrations as ArduPilot parameters, and back: the explicit conversion between our model and the
vehicle's.

Our model (``estimators.calibration``, every fit): ``calibrated = matrix @ (raw - offset)``.

ArduPilot's (checked against its sources, the same in Plane, Copter and the others):

* compass (``AP_Compass_Backend::correct_field``): ``corrected = mat @ (raw + ofs)`` with
  ``ofs = [COMPASS_OFS_X, _Y, _Z]`` in milligauss and the symmetric ``mat`` = ``[[DIA_X, ODI_X, ODI_Y],
  [ODI_X, DIA_Y, ODI_Z], [ODI_Y, ODI_Z, DIA_Z]]`` of ``COMPASS_DIA_*`` / ``COMPASS_ODI_*`` (``COMPASS_SCALE``,
  motor compensation and orientation are left at their defaults: 1, off, none). So ``ofs = -offset`` (mG) and
  ``mat = matrix``; a matrix that is not symmetric cannot be represented.
* accelerometer (``AP_InertialSensor_Backend::_rotate_and_correct_accel``): ``corrected = diag(scal) @ (raw -
  offs)`` with ``INS_ACCOFFS_*`` (m/s^2) and ``INS_ACCSCAL_*``. So ``offs = offset`` and ``scal = diag(matrix)``;
  ArduPilot has no cross-axis terms: a 9-parameter fit whose off-diagonal terms exceed ``tolerance`` cannot be
  represented (upload the 6-parameter fit instead).

Instances: compass 1 is ``COMPASS_OFS_X``, 2 ``COMPASS_OFS2_X``, 3 ``COMPASS_OFS3_X`` (likewise DIA, ODI);
accelerometer 1 ``INS_ACCOFFS_X``, 2 ``INS_ACC2OFFS_X``, 3 ``INS_ACC3OFFS_X`` (likewise SCAL).

    params = compass_parameters(offset_mgauss, matrix)        # {"COMPASS_OFS_X": ..., "COMPASS_DIA_X": ..., ...}
    offset_mgauss, matrix = compass_model(params)             # back, from the vehicle's parameters
    raw = compass_raw(corrected, params)                      # undo what the vehicle applies to its field
    raw = accel_raw(corrected, params)                        # likewise its specific force
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

FloatArray = np.ndarray
AXES = "XYZ"
SYMMETRY_TOLERANCE = 1e-6  # relative: |M - M^T| / |M| above this is not a symmetric matrix


class NotRepresentable(ValueError):
    """A calibration that the vehicle's parameters cannot hold (the reason says which part and why)."""


def _suffix(instance: int) -> str:
    if instance not in (1, 2, 3):
        raise ValueError(f"instance must be 1, 2 or 3, got {instance}")
    return "" if instance == 1 else str(instance)


def compass_names(instance: int = 1) -> tuple[str, ...]:
    """The nine parameter names of compass ``instance``: OFS x/y/z, DIA x/y/z, ODI x/y/z."""
    n = _suffix(instance)
    return tuple(f"COMPASS_{kind}{n}_{a}" for kind in ("OFS", "DIA", "ODI") for a in AXES)


def accel_names(instance: int = 1) -> tuple[str, ...]:
    """The six parameter names of accelerometer ``instance``: OFFS x/y/z, SCAL x/y/z."""
    n = _suffix(instance)
    return tuple(f"INS_ACC{n}{kind}_{a}" for kind in ("OFFS", "SCAL") for a in AXES)


def _vector(x: object, name: str) -> FloatArray:
    v = np.asarray(x, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be 3 finite numbers, got {v.tolist()}")
    return v


def _matrix(x: object) -> FloatArray:
    m = np.asarray(x, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError(f"matrix must be 3x3 finite numbers, got {m.tolist()}")
    return m


def compass_parameters(offset_mgauss: object, matrix: object, instance: int = 1) -> dict[str, float]:
    """Our compass model (``offset`` in mG, the soft-iron ``matrix``) as ArduPilot's parameters of ``instance``.
    Raises NotRepresentable for a matrix that is not symmetric."""
    offset, m = _vector(offset_mgauss, "offset"), _matrix(matrix)
    if np.abs(m - m.T).max() > SYMMETRY_TOLERANCE * max(np.abs(m).max(), 1e-12):
        raise NotRepresentable(f"the soft-iron matrix is not symmetric (ArduPilot's COMPASS_DIA/ODI are): {m.tolist()}")
    values = [*(-offset), *np.diag(m), m[0, 1], m[0, 2], m[1, 2]]
    return {name: float(v) for name, v in zip(compass_names(instance), values, strict=True)}


def compass_model(params: Mapping[str, float], instance: int = 1) -> tuple[FloatArray, FloatArray]:
    """ArduPilot's compass parameters of ``instance`` as our model: (offset mG, matrix). A missing parameter is a
    KeyError naming it; DIA all zero is taken as 1 (ArduPilot does the same)."""
    names = compass_names(instance)
    v = np.array([float(params[name]) for name in names])
    ofs, dia, odi = v[0:3], v[3:6], v[6:9]
    if not np.any(dia):
        dia = np.ones(3)
    m = np.array([[dia[0], odi[0], odi[1]], [odi[0], dia[1], odi[2]], [odi[1], odi[2], dia[2]]])
    return -ofs, m


def compass_raw(corrected_mgauss: object, params: Mapping[str, float], instance: int = 1) -> FloatArray:
    """The raw field (mG, (N, 3) or (3,)) of fields the vehicle corrected with ``params``: the inverse of
    ``corrected = mat @ (raw + ofs)``."""
    offset, m = compass_model(params, instance)
    corrected = np.asarray(corrected_mgauss, dtype=float)
    return np.linalg.solve(m, corrected.reshape(-1, 3).T).T.reshape(corrected.shape) + offset


def compass_corrected(raw_mgauss: object, params: Mapping[str, float], instance: int = 1) -> FloatArray:
    """The field (mG) a vehicle with ``params`` reports for the ``raw`` field: ``mat @ (raw + ofs)``."""
    offset, m = compass_model(params, instance)
    raw = np.asarray(raw_mgauss, dtype=float)
    return ((raw.reshape(-1, 3) - offset) @ m.T).reshape(raw.shape)


def accel_parameters(offset: object, matrix: object, instance: int = 1,
                     tolerance: float = 1e-3) -> dict[str, float]:
    """Our accelerometer model (``offset`` m/s^2, ``matrix``) as ArduPilot's parameters of ``instance``. Raises
    NotRepresentable when an off-diagonal term exceeds ``tolerance`` (ArduPilot has no cross-axis terms)."""
    o, m = _vector(offset, "offset"), _matrix(matrix)
    off_diagonal = np.abs(m - np.diag(np.diag(m))).max()
    if off_diagonal > tolerance:
        raise NotRepresentable(f"the fit has cross-axis terms up to {off_diagonal:.4g} (ArduPilot's INS_ACCSCAL "
                               f"holds scales only; tolerance {tolerance:g}): upload a 6-parameter fit")
    values = [*o, *np.diag(m)]
    return {name: float(v) for name, v in zip(accel_names(instance), values, strict=True)}


def accel_model(params: Mapping[str, float], instance: int = 1) -> tuple[FloatArray, FloatArray]:
    """ArduPilot's accelerometer parameters of ``instance`` as our model: (offset m/s^2, diagonal matrix)."""
    v = np.array([float(params[name]) for name in accel_names(instance)])
    return v[0:3], np.diag(v[3:6])


def accel_raw(corrected: object, params: Mapping[str, float], instance: int = 1) -> FloatArray:
    """The raw specific force (m/s^2, (N, 3) or (3,)) of forces the vehicle corrected with ``params``: the
    inverse of ``corrected = diag(scal) @ (raw - offs)``. ValueError when a scale is zero (no inverse)."""
    offset, m = accel_model(params, instance)
    scales = np.diag(m)
    if not np.all(scales != 0.0):
        raise ValueError(f"INS_ACCSCAL of accelerometer {instance} has a zero scale: {scales.tolist()}")
    x = np.asarray(corrected, dtype=float)
    return (x.reshape(-1, 3) / scales + offset).reshape(x.shape)


def accel_corrected(raw: object, params: Mapping[str, float], instance: int = 1) -> FloatArray:
    """The specific force (m/s^2) a vehicle with ``params`` reports for ``raw``: ``diag(scal) @ (raw - offs)``."""
    offset, m = accel_model(params, instance)
    x = np.asarray(raw, dtype=float)
    return ((x.reshape(-1, 3) - offset) @ m.T).reshape(x.shape)


__all__ = ["NotRepresentable", "accel_corrected", "accel_model", "accel_names", "accel_parameters", "accel_raw",
           "compass_corrected", "compass_model", "compass_names", "compass_parameters", "compass_raw"]
