"""What every station-side calibration session shares (:class:`~backend.calibration.mag_session.MagSession`,
:class:`~backend.calibration.accel_session.AccelSession`): the vehicle's parameters in force at the start, the
state, the fit with its verdict, accepting it as the vehicle's parameters, and the fit as a calibration of what
the vehicle REPORTS for the station's own estimators.

States: "collecting" -> "fitted" (accepted) or "refused" (the last fit failed; collecting goes on) ->
"accepted" by the operator. A subclass collects (``add``) and fits (``_run_fit``, lock held) and says how its
fit maps to the vehicle's parameters (``_parameters``, ``_model``). ``on_fit`` (None, or a callable of the
session) is told after every fit, outside the lock (the service writes the calibration history with it).
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from typing import ClassVar

import numpy as np

from estimators.calibration import CalibrationResult

FloatArray = np.ndarray


class CalibrationSession(ABC):
    """One station-side calibration of one vehicle's sensor (module docstring)."""

    sensor: ClassVar[str]  # "mag" | "accel" (CalibrationResult.sensor)
    reported_units: ClassVar[str]  # the unit of what the vehicle reports (MagSample: gauss; ImuSample: m/s^2)
    reported_per_fit_unit: ClassVar[float]  # reported units in one unit of the fit (mG -> G: 1e-3)

    def __init__(self, names: tuple[str, ...], vehicle_params: Mapping[str, float] | None) -> None:
        """names: the vehicle's parameters of this sensor; vehicle_params: their values in force (None: the
        vehicle applies none, it reports the raw sensor)."""
        self.previous = ({name: float(vehicle_params[name]) for name in names}
                         if vehicle_params is not None else None)
        self._lock = threading.Lock()
        self._fit: CalibrationResult | None = None
        self._state = "collecting"
        self.applied = False  # the fit is applied to the station's estimators (StationCalibrations.apply)
        self.uploaded = False  # its parameters were uploaded to the vehicle
        self.on_fit: Callable[[CalibrationSession], None] | None = None
        self.record_id: int | None = None  # its record in the calibration history (None: not kept)

    # ------------------------------------------------------------------ a subclass's
    @abstractmethod
    def _run_fit(self) -> None:
        """(lock held) Fit what is collected; set ``_fit`` and ``_state``."""

    @abstractmethod
    def _parameters(self, fit: CalibrationResult) -> dict[str, float]:
        """The vehicle's parameters of ``fit`` (NotRepresentable when they cannot hold it)."""

    @abstractmethod
    def _model(self, params: Mapping[str, float]) -> tuple[FloatArray, FloatArray]:
        """The vehicle's parameters as our model: (offset in the fit's units, matrix)."""

    # ------------------------------------------------------------------ shared
    def _fitted(self) -> None:
        """Tell ``on_fit`` (call without the lock)."""
        if self.on_fit is not None:
            self.on_fit(self)

    def fit_now(self) -> CalibrationResult:
        """Fit what is collected so far, whatever the progress (the operator's "fit now")."""
        with self._lock:
            self._run_fit()
            fit = self._fit
        assert fit is not None
        self._fitted()
        return fit

    @property
    def fit(self) -> CalibrationResult | None:
        with self._lock:
            return self._fit

    @property
    def state(self) -> str:
        with self._lock:
            return self._state

    def accept(self) -> dict[str, float]:
        """The accepted fit's parameters (state "accepted"); ValueError when no accepted fit is there or the
        vehicle's parameters cannot hold it (NotRepresentable, a ValueError, naming why)."""
        with self._lock:
            if self._fit is None or not self._fit.accepted:
                reason = "no fit yet" if self._fit is None else f"the fit was refused: {self._fit.reason}"
                raise ValueError(f"nothing to accept: {reason}")
            params = self._parameters(self._fit)
            self._state = "accepted"
            return params

    def station_calibration(self) -> CalibrationResult:
        """The accepted fit as a calibration of what the vehicle REPORTS (``reported_units``, corrected by the
        parameters in force at the start), for the station's own estimators: with the vehicle's
        ``reported = A0 (raw - o0)`` and the fit's ``M (raw - c)``, that is ``M A0^-1 (reported - A0 (c - o0))``.
        ValueError without an accepted fit."""
        with self._lock:
            fit = self._fit
        if fit is None or not fit.accepted:
            raise ValueError("no accepted fit to apply" + ("" if fit is None else f": {fit.reason}"))
        o0, a0 = self._model(self.previous) if self.previous is not None else (np.zeros(3), np.eye(3))
        k = self.reported_per_fit_unit
        return CalibrationResult(self.sensor, k * (a0 @ (fit.offset - o0)), fit.matrix @ np.linalg.inv(a0),
                                 k * fit.fitness, self.reported_units, True, None)


__all__ = ["CalibrationSession"]
