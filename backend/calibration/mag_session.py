"""A station-side magnetometer calibration: the live field of one vehicle collected while the operator turns it,
the sphere coverage so far, and the paper's ellipsoid fit with its verdict (issue 12 section 1).

    session = MagSession(vehicle_params=params_in_force)        # the vehicle's COMPASS_* (None: it applies none)
    session.add(t, field_gauss)                                  # each field the vehicle reports (MagSample)
    session.snapshot()                                           # state, coverage, points, fit, parameters

The vehicle reports its field already corrected by its own calibration (ArduPilot:
``corrected = mat @ (raw + COMPASS_OFS)``); the session undoes that correction with the parameters in force
(:func:`backend.calibration.ardupilot_params.compass_raw`), so the fit is of the raw sensor, and the fit's
parameters replace the old ones rather than stacking on them. Samples are kept only when the field moved
``separation_mgauss`` from the last kept one (a still vehicle's noise would otherwise fill the bins), at most
``max_samples``. Coverage: the fraction of the fit's 80 equal-area direction bins
(:func:`estimators.calibration.sphere_coverage`) holding samples about the samples' mean. Once coverage
reaches ``target_coverage`` the fit runs (:func:`estimators.calibration.calibrate_mag`, ArduPilot-like
acceptance: fitness <= 16 mG and the other limits it names), refitted without the pulses (outliers of the first
fit's radial residual: the paper's magnetometer carries pulse noise); a refused fit says why and collection goes on
(the next fit is tried after ``refit_samples`` more samples).

States: "collecting" -> "fitted" (accepted) or "refused" (the last fit failed; collecting goes on) ->
"accepted" by the operator. Thread-safe: ``add`` runs on the link's thread, the rest on request threads.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.calibration.ardupilot_params import compass_model, compass_names, compass_parameters, compass_raw
from backend.calibration.session import CalibrationSession
from backend.link.commands import _MAG_CAL_STATUS as MAG_CAL_STATUS_NAMES  # (the command service's names)
from backend.link.decode import MagCalReport
from estimators.calibration import (
    CalibrationResult,
    MagCalibrationSettings,
    calibrate_mag,
    sphere_bins,
    sphere_coverage,
)

FloatArray = np.ndarray
MIN_COVERAGE_SAMPLES = 10  # fewer kept samples have no coverage


@dataclass(frozen=True)
class MagSessionSettings:
    """target_coverage: fraction of the 80 bins at which a fit is tried; separation_mgauss: mG a field must move
    from the last kept sample to be kept; max_samples: most samples kept (further ones are counted, not kept);
    refit_samples: kept samples between two tries after a refused fit; outlier_sigmas: a sample whose radial
    residual after the first fit is beyond this many robust (MAD) sigmas is left out of the final fit;
    point_cloud: most points a snapshot gives for the scene; fit: the acceptance limits."""

    target_coverage: float = 0.7
    separation_mgauss: float = 30.0
    max_samples: int = 5000
    refit_samples: int = 50
    outlier_sigmas: float = 5.0
    point_cloud: int = 2000
    fit: MagCalibrationSettings = field(default_factory=MagCalibrationSettings)

    def __post_init__(self) -> None:
        if not 0.0 < self.target_coverage <= 1.0:
            raise ValueError(f"target_coverage must be in (0, 1], got {self.target_coverage}")
        if self.separation_mgauss < 0.0 or self.max_samples < 100 or self.refit_samples < 1:
            raise ValueError("separation_mgauss must be >= 0, max_samples >= 100, refit_samples >= 1")


class MagSession(CalibrationSession):
    """One magnetometer calibration of one vehicle (module docstring)."""

    sensor = "mag"
    reported_units = "gauss"
    reported_per_fit_unit = 1e-3  # the fit is in mG

    def __init__(self, vehicle_params: Mapping[str, float] | None = None,
                 settings: MagSessionSettings = MagSessionSettings(),
                 expected_strength_mgauss: float | None = None) -> None:
        """vehicle_params: the vehicle's COMPASS_* parameters in force (None: it reports the raw field);
        expected_strength_mgauss: the local field strength (World Magnetic Model), None to fit the radius."""
        super().__init__(compass_names(), vehicle_params)
        self.settings = settings
        self.expected_strength_mgauss = expected_strength_mgauss
        self._kept: list[FloatArray] = []  # raw field, mG
        self._seen = 0
        self._dropped = 0  # moved enough but over max_samples
        self._outliers = 0  # left out of the last fit
        self._coverage = 0.0
        self._next_fit_at = 0
        self._vehicle_fits: dict[int, dict[str, Any]] = {}  # the vehicle's own compass fits, by compass id

    def add(self, t: float, field_gauss: FloatArray) -> None:
        """A field the vehicle reported at ``t`` s (gauss, body, corrected by ``vehicle_params``)."""
        corrected = 1000.0 * np.asarray(field_gauss, dtype=float)
        if corrected.shape != (3,) or not np.all(np.isfinite(corrected)):
            return
        raw = compass_raw(corrected, self.previous) if self.previous is not None else corrected
        with self._lock:
            self._seen += 1
            if self._state in ("fitted", "accepted"):  # (as ArduPilot, collection ends with a good fit)
                return
            if self._kept and np.linalg.norm(raw - self._kept[-1]) < self.settings.separation_mgauss:
                return
            if len(self._kept) >= self.settings.max_samples:
                self._dropped += 1
                return
            self._kept.append(raw)
            if len(self._kept) >= MIN_COVERAGE_SAMPLES:
                x = np.asarray(self._kept)
                self._coverage = sphere_coverage(x - x.mean(axis=0), self.settings.fit.min_samples_per_bin)
            fitting = self._coverage >= self.settings.target_coverage and len(self._kept) >= self._next_fit_at
            if fitting:
                self._run_fit()
        if fitting:
            self._fitted()

    def vehicle_report(self, report: MagCalReport) -> None:
        """The vehicle's own compass fit (a MAG_CAL_REPORT of its DO_START_MAG_CAL calibration), kept beside the
        station's: as it reports it (offsets mG that it adds, diagonal, off-diagonal, fitness mG, status) and
        as our model (offset mG, matrix)."""
        values = [*report.offsets, *report.diag, *report.offdiag]
        offset, matrix = compass_model(dict(zip(compass_names(), values, strict=True)))
        fit = {"compass_id": report.compass_id, "status": MAG_CAL_STATUS_NAMES.get(report.cal_status,
                                                                                  str(report.cal_status)),
               "autosaved": report.autosaved, "fitness_mgauss": report.fitness,
               "offsets_mgauss": report.offsets.tolist(), "diag": report.diag.tolist(),
               "offdiag": report.offdiag.tolist(), "scale_factor": report.scale_factor,
               "offset_mgauss": offset.tolist(), "matrix": matrix.tolist()}
        with self._lock:
            self._vehicle_fits[report.compass_id] = fit

    def _parameters(self, fit: CalibrationResult) -> dict[str, float]:
        return compass_parameters(fit.offset, fit.matrix)

    def _model(self, params: Mapping[str, float]) -> tuple[FloatArray, FloatArray]:
        return compass_model(params)

    def snapshot(self) -> dict[str, Any]:
        """JSON-ready: state, samples seen/kept/dropped, the outliers left out of the fit, coverage (0-1) and
        target, the kept samples in each of the coverage's 80 bins ((8, 10), :func:`estimators.calibration.
        sphere_bins` about their mean; a bin counts from ``bin_min_samples``), the kept raw points (mG, at most
        ``point_cloud``, evenly thinned), the fit (offset mG, matrix, fitness mG and its limit, accepted,
        reason) with its COMPASS_* parameters, the parameters it replaces and the vehicle's own fits
        (:meth:`vehicle_report`, by compass)."""
        with self._lock:
            points = np.asarray(self._kept).reshape(-1, 3)
            centred = points - points.mean(axis=0) if points.shape[0] >= MIN_COVERAGE_SAMPLES else np.empty((0, 3))
            bins = sphere_bins(centred)
            step = max(1, -(-points.shape[0] // self.settings.point_cloud))
            fit = None
            if self._fit is not None:
                fit = {"offset_mgauss": self._fit.offset.tolist(), "matrix": self._fit.matrix.tolist(),
                       "fitness_mgauss": self._fit.fitness,
                       "max_fitness_mgauss": self.settings.fit.max_fitness_mgauss,
                       "accepted": self._fit.accepted, "reason": self._fit.reason,
                       "params": compass_parameters(self._fit.offset, self._fit.matrix)}
            return {"state": self._state, "samples_seen": self._seen, "samples_kept": len(self._kept),
                    "samples_dropped": self._dropped, "outliers": self._outliers, "coverage": self._coverage,
                    "target_coverage": self.settings.target_coverage, "bins": bins.tolist(),
                    "bin_min_samples": self.settings.fit.min_samples_per_bin, "points_mgauss": points[::step].tolist(),
                    "fit": fit, "previous_params": self.previous, "applied": self.applied,
                    "uploaded": self.uploaded, "vehicle_fits": [v for _, v in sorted(self._vehicle_fits.items())]}

    def _run_fit(self) -> None:
        """(lock held) Fit what is kept, once more without the outliers of the first fit (pulses: samples whose
        radial residual is beyond ``outlier_sigmas`` robust sigmas); the state follows the verdict."""
        x = np.asarray(self._kept).reshape(-1, 3)
        fit = calibrate_mag(x, self.settings.fit, self.expected_strength_mgauss, units="mgauss")
        if x.shape[0] >= self.settings.fit.min_samples:
            norms = np.linalg.norm(fit.apply(x), axis=1)
            residual = norms - np.median(norms)
            sigma = 1.4826 * float(np.median(np.abs(residual)))
            inliers = np.abs(residual) <= self.settings.outlier_sigmas * max(sigma, 1e-9)
            self._outliers = int(x.shape[0] - inliers.sum())
            if self._outliers:
                fit = calibrate_mag(x[inliers], self.settings.fit, self.expected_strength_mgauss, units="mgauss")
        self._fit = fit
        self._state = "fitted" if fit.accepted else "refused"
        self._next_fit_at = len(self._kept) + self.settings.refit_samples


__all__ = ["MagSession", "MagSessionSettings"]
