"""A station-side accelerometer calibration: the live specific force of one vehicle held still in poses, which of
the six faces are collected and which is asked for next, and the 6- or 9-parameter fit with its residual and
verdict (issue 12 section 1; the counterpart of :mod:`backend.calibration.mag_session`).

    session = AccelSession(vehicle_params=params_in_force, parameters=6)  # its INS_ACC* (None: it applies none)
    session.add(t, accel)                                                 # each specific force it reports
    session.snapshot()                                                    # poses, faces, asked, fit, verdict

The vehicle reports its specific force already corrected by its own calibration (ArduPilot:
``corrected = diag(INS_ACCSCAL) @ (raw - INS_ACCOFFS)``); the session undoes it with the parameters in force
(:func:`backend.calibration.ardupilot_params.accel_raw`), so the fit is of the raw sensor and its parameters
replace the old ones. Poses are found by :func:`estimators.calibration.still_orientations` (the rule of
``wingbeat calibrate``: every ``still_window`` window about a sample within ``still_max_std`` on each axis, for
at least ``min_still_duration``; one sample per pose, the mean; poses within ``min_separation`` are one) over
the raw samples kept (at most ``max_samples``), again every ``update_interval`` s of vehicle time.

Faces (ArduPilot's six positions, in the order it asks for them; body FRD, the specific force points up):
LEVEL ``-z``, LEFT (left side down) ``+y``, RIGHT ``-y``, NOSEDOWN ``-x``, NOSEUP ``+x``, BACK ``+z``. A pose within
``face_tolerance`` of a face's axis is that face. Asked for next: the first face not collected, then (for the
9-parameter fit) "TILTED": any pose ``min_separation`` from those held, until nine are. The fit runs as soon as
the six faces (``parameters`` 6: the six face poses, diagonal fit) or nine distinct poses including the six faces
(``parameters`` 9: every pose, symmetric fit; the estimator falls back to six parameters when nine are
ill-conditioned) are held, and again at each new pose until the operator accepts one; accepted: RMS of
``|calibrated| - g`` within ``max_rms_residual`` and scales within limits
(:func:`estimators.calibration.calibrate_accel`). A fit of exactly as many poses as parameters passes through
them (its residual is 0 by construction): ``residual_all_mps2``, the RMS over every pose held, checks the
6-parameter fit on the tilted poses, and each pose beyond nine over-determines the 9-parameter fit.
States and the rest: :mod:`backend.calibration.session`. Thread-safe: ``add`` runs on the link's thread.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.calibration.ardupilot_params import (
    NotRepresentable,
    accel_model,
    accel_names,
    accel_parameters,
    accel_raw,
)
from backend.calibration.session import CalibrationSession
from estimators.calibration import (
    STANDARD_GRAVITY,
    AccelCalibrationSettings,
    CalibrationResult,
    calibrate_accel,
    still_orientations,
)

FloatArray = np.ndarray
FACES: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("LEVEL", (0.0, 0.0, -1.0)), ("LEFT", (0.0, 1.0, 0.0)), ("RIGHT", (0.0, -1.0, 0.0)),
    ("NOSEDOWN", (-1.0, 0.0, 0.0)), ("NOSEUP", (1.0, 0.0, 0.0)), ("BACK", (0.0, 0.0, 1.0)))
"""ArduPilot's accelerometer positions in its order (ACCELCAL_VEHICLE_POS 1-6) -> the direction of the specific
force of a still vehicle in that pose (body FRD unit vector)."""
TILTED = "TILTED"  # asked for after the six faces while the 9-parameter fit needs more poses
NINE_POSES = 9  # distinct poses of a 9-parameter fit


@dataclass(frozen=True)
class AccelSessionSettings:
    """parameters: 6 (offsets and scales, what ArduPilot holds) or 9 (and cross-axis terms); face_tolerance: rad,
    largest angle between a pose and a face's axis for it to be that face; max_samples: most raw samples kept
    (further ones are counted, not kept); update_interval: s of vehicle time between two pose searches; fit:
    the stillness rule and acceptance limits (:class:`estimators.calibration.AccelCalibrationSettings`)."""

    parameters: int = 6
    face_tolerance: float = math.radians(20.0)
    max_samples: int = 200_000
    update_interval: float = 0.5
    fit: AccelCalibrationSettings = field(default_factory=AccelCalibrationSettings)

    def __post_init__(self) -> None:
        if self.parameters not in (6, 9):
            raise ValueError(f"parameters must be 6 or 9, got {self.parameters}")
        if not 0.0 < self.face_tolerance < math.radians(45.0):
            raise ValueError(f"face_tolerance must be in (0, 45) deg, got {math.degrees(self.face_tolerance)}")
        if self.max_samples < 100 or not self.update_interval > 0.0:
            raise ValueError("max_samples must be >= 100 and update_interval > 0 s")


def face_of(pose: FloatArray, tolerance: float) -> str | None:
    """The face (:data:`FACES`) whose axis ``pose`` (m/s^2, body FRD) is within ``tolerance`` rad of, or None."""
    u = np.asarray(pose, dtype=float) / np.linalg.norm(pose)
    for name, axis in FACES:
        if float(u @ np.array(axis)) >= math.cos(tolerance):
            return name
    return None


class AccelSession(CalibrationSession):
    """One accelerometer calibration of one vehicle (module docstring)."""

    sensor = "accel"
    reported_units = "m/s^2"
    reported_per_fit_unit = 1.0

    def __init__(self, vehicle_params: Mapping[str, float] | None = None,
                 settings: AccelSessionSettings = AccelSessionSettings()) -> None:
        """vehicle_params: the vehicle's INS_ACC* parameters in force (None: it reports the raw force)."""
        super().__init__(accel_names(), vehicle_params)
        self.settings = settings
        self._t = np.empty(0)  # s, the kept samples' times (the first ``_n`` of a buffer grown by doubling)
        self._raw = np.empty((0, 3))  # m/s^2, body
        self._n = 0
        self._seen = 0
        self._dropped = 0  # out of time order or over max_samples
        self._poses = np.empty((0, 3))
        self._next_search_t = -math.inf
        self._fitted_poses = 0  # poses held at the last fit
        self._fitted_poses_used = 0  # of which the fit used

    def add(self, t: float, accel: FloatArray) -> None:
        """A specific force the vehicle reported at ``t`` s (m/s^2, body FRD, corrected by ``vehicle_params``)."""
        corrected = np.asarray(accel, dtype=float)
        if corrected.shape != (3,) or not np.all(np.isfinite(corrected)) or not math.isfinite(t):
            return
        raw = accel_raw(corrected, self.previous) if self.previous is not None else corrected
        with self._lock:
            self._seen += 1
            if self._state == "accepted":  # collection goes on after a fit (each new pose refits) until accepted
                return
            if (self._n and t <= self._t[self._n - 1]) or self._n >= self.settings.max_samples:
                self._dropped += 1
                return
            if self._n == self._t.size:
                size = min(max(1024, 2 * self._n), self.settings.max_samples)
                self._t = np.concatenate([self._t, np.empty(size - self._n)])
                self._raw = np.concatenate([self._raw, np.empty((size - self._n, 3))])
            self._t[self._n], self._raw[self._n] = t, raw
            self._n += 1
            if t < self._next_search_t:
                return
            self._next_search_t = t + self.settings.update_interval
            self._poses = self._find_poses()
            fitting = self._ready() and self._poses.shape[0] > self._fitted_poses
            if fitting:
                self._fit_poses()
        if fitting:
            self._fitted()

    # ------------------------------------------------------------------ (lock held)
    def _find_poses(self) -> FloatArray:
        if self._n < 2:
            return np.empty((0, 3))
        return still_orientations(self._raw[:self._n], self._t[:self._n], self.settings.fit)

    def _faces(self) -> dict[str, int]:
        """Face name -> the index of its pose (the one nearest the face's axis)."""
        best: dict[str, tuple[float, int]] = {}
        for i, pose in enumerate(self._poses):
            name = face_of(pose, self.settings.face_tolerance)
            if name is not None:
                closeness = float(pose @ np.array(dict(FACES)[name])) / float(np.linalg.norm(pose))
                if name not in best or closeness > best[name][0]:
                    best[name] = (closeness, i)
        return {name: i for name, (_, i) in best.items()}

    def _ready(self) -> bool:
        enough = self._poses.shape[0] >= NINE_POSES if self.settings.parameters == 9 else True
        return len(self._faces()) == len(FACES) and enough

    def _asked(self) -> str | None:
        faces = self._faces()
        missing = [name for name, _ in FACES if name not in faces]
        if missing:
            return missing[0]
        return TILTED if self.settings.parameters == 9 and self._poses.shape[0] < NINE_POSES else None

    def _run_fit(self) -> None:
        """(lock held) The poses searched again (the operator's "fit now" comes between two searches), fitted."""
        self._poses = self._find_poses()
        self._fit_poses()

    def _fit_poses(self) -> None:
        """(lock held) The 6-parameter fit of the six face poses, or the 9-parameter fit of every pose."""
        if self.settings.parameters == 9:
            means = self._poses
        else:
            faces = self._faces()
            means = self._poses[sorted(faces.values())]
        fit = calibrate_accel(means, self.settings.fit, orientation_means=True)
        self._fit = fit
        self._fitted_poses_used = means.shape[0]
        self._fitted_poses = self._poses.shape[0]
        self._state = "fitted" if fit.accepted else "refused"

    def _parameters(self, fit: CalibrationResult) -> dict[str, float]:
        return accel_parameters(fit.offset, fit.matrix)

    def _model(self, params: Mapping[str, float]) -> tuple[FloatArray, FloatArray]:
        return accel_model(params)

    def _still_now(self) -> bool:
        """The last ``still_window`` s of samples are within ``still_max_std`` on every axis."""
        if self._n < 2:
            return False
        start = int(np.searchsorted(self._t[:self._n], self._t[self._n - 1] - self.settings.fit.still_window))
        recent = self._raw[start:self._n]
        return recent.shape[0] >= 2 and float(recent.std(axis=0).max()) <= self.settings.fit.still_max_std

    # ------------------------------------------------------------------ readers
    def snapshot(self) -> dict[str, Any]:
        """JSON-ready: state, parameters (6 | 9), samples seen / kept / dropped, still (the last window is
        still), the poses (raw mean m/s^2 and face), the faces collected, the pose asked for next (a face,
        "TILTED" or None), the fit (offset m/s^2, matrix, parameters it has, poses it used, residual m/s^2 and
        mg and its limit, the RMS over every pose held, accepted, reason, its INS_ACC* parameters or why
        ArduPilot cannot hold them) and the
        parameters it replaces."""
        with self._lock:
            faces = self._faces()
            names = {i: name for name, i in faces.items()}
            poses = [{"mean_mps2": p.tolist(), "face": names.get(i)} for i, p in enumerate(self._poses)]
            return {"state": self._state, "parameters": self.settings.parameters,
                    "samples_seen": self._seen, "samples_kept": self._n, "samples_dropped": self._dropped,
                    "still": self._still_now(), "poses": poses,
                    "faces": [name for name, _ in FACES if name in faces], "asked": self._asked(),
                    "fit": None if self._fit is None else self._fit_dict(self._fit), "previous_params": self.previous,
                    "applied": self.applied, "uploaded": self.uploaded}

    def _fit_dict(self, fit: CalibrationResult) -> dict[str, Any]:
        off_diagonal = fit.matrix - np.diag(np.diag(fit.matrix))
        try:
            params, params_reason = self._parameters(fit), None
        except NotRepresentable as exc:
            params, params_reason = None, str(exc)
        every = np.linalg.norm(fit.apply(self._poses), axis=1) - STANDARD_GRAVITY if self._poses.size else None
        return {"offset_mps2": fit.offset.tolist(), "matrix": fit.matrix.tolist(),
                "parameters": 9 if np.any(off_diagonal) else 6, "poses_used": self._fitted_poses_used,
                "residual_mps2": fit.fitness, "residual_mg": 1000.0 * fit.fitness / STANDARD_GRAVITY,
                "residual_all_mps2": None if every is None else float(np.sqrt(np.mean(every**2))),
                "max_residual_mps2": self.settings.fit.max_rms_residual, "accepted": fit.accepted,
                "reason": fit.reason, "params": params, "params_reason": params_reason}


__all__ = ["FACES", "TILTED", "AccelSession", "AccelSessionSettings", "face_of"]
