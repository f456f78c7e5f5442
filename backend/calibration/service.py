"""The station-side calibrations of the vehicles on a live link: one magnetometer session per vehicle, fed by the
ingest, its fit uploaded as parameters (each set confirmed) and the previous values restorable.

    calibrations = StationCalibrations(params)           # the link's ParamService
    ingest.calibrations = calibrations                   # the ingest feeds every MagSample to it
    session = calibrations.start_mag(sysid=None)         # the only vehicle; its COMPASS_* must be known
    ... the operator turns the vehicle; session.snapshot() shows coverage and, once fitted, the verdict
    records = calibrations.upload_mag()                  # the accepted fit's COMPASS_* (ParamService batch)
    records = calibrations.restore_mag()                 # the values in force when the session started
    calibrations.apply_mag()                             # or: the fit used by the station's estimators only

A session needs the vehicle's compass parameters in force (the parameter list read, or at least its COMPASS_*
known): the vehicle reports its field corrected by them, and the fit must be of the raw sensor
(:mod:`backend.calibration.mag_session`). Starting again replaces a vehicle's session.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from backend.calibration.ardupilot_params import compass_names
from backend.calibration.mag_session import MagSession, MagSessionSettings
from backend.link.commands import CommandRefused
from backend.link.params import ParamService, ParamSetRecord
from estimators.calibration import CalibrationResult
from estimators.samples import MagSample


class CalibrationRefused(CommandRefused):
    """Not now: no session, its fit is not accepted, or the vehicle's compass parameters are not known (409)."""


class StationCalibrations:
    """The station-side calibration sessions of the vehicles of one live link (module docstring)."""

    def __init__(self, params: ParamService, settings: MagSessionSettings | None = None,
                 expected_strength: Callable[[int], float | None] = lambda sysid: None,
                 apply: Callable[[int, CalibrationResult | None], None] | None = None) -> None:
        """expected_strength: sysid -> the local field strength in mG (World Magnetic Model at the vehicle's
        position), None when unknown (the fit takes its own radius); apply: (sysid, calibration or None) -> the
        station's estimators of that vehicle use it on the field the vehicle reports
        (:meth:`backend.ingest.Ingest.apply_mag_calibration`; None: the station cannot apply fits)."""
        self.params = params
        self.apply = apply
        self.settings = settings or MagSessionSettings()
        self.expected_strength = expected_strength
        self._lock = threading.Lock()
        self._mag: dict[int, MagSession] = {}

    def on_mag(self, sysid: int, sample: MagSample) -> None:
        """A field vehicle ``sysid`` reported (the ingest's thread)."""
        session = self._mag.get(sysid)
        if session is not None:
            session.add(sample.t, sample.field)

    def start_mag(self, sysid: int | None = None) -> tuple[int, MagSession]:
        """A new magnetometer session of vehicle ``sysid`` (None: the only one heard); its sysid and session.
        CalibrationRefused when the vehicle's COMPASS_* parameters are not known yet."""
        target = self.params.status(sysid).sysid
        known = {e.name: e.value for e in self.params.params(target, search="COMPASS_")}
        missing = [name for name in compass_names() if name not in known]
        if missing:
            raise CalibrationRefused(f"the vehicle's compass parameters are not known yet ({', '.join(missing)}): "
                                     "read its parameter list first - its reported field is corrected by them")
        session = MagSession(known, self.settings, self.expected_strength(target))
        with self._lock:
            self._mag[target] = session
        return target, session

    def mag(self, sysid: int | None = None) -> tuple[int, MagSession]:
        """The magnetometer session of vehicle ``sysid`` (None: the only one with a session)."""
        with self._lock:
            if sysid is None:
                if len(self._mag) != 1:
                    raise CalibrationRefused("no magnetometer calibration is running" if not self._mag else
                                             f"calibrations of vehicles {sorted(self._mag)} run: name one (sysid)")
                return next(iter(self._mag.items()))
            session = self._mag.get(sysid)
        if session is None:
            raise CalibrationRefused(f"no magnetometer calibration of vehicle {sysid}")
        return sysid, session

    def cancel_mag(self, sysid: int | None = None) -> int:
        """End vehicle ``sysid``'s session (nothing is uploaded); its sysid."""
        target, _ = self.mag(sysid)
        with self._lock:
            self._mag.pop(target, None)
        return target

    def upload_mag(self, sysid: int | None = None) -> list[ParamSetRecord]:
        """Accept the session's fit and set its COMPASS_* on the vehicle, each confirmed (the param records)."""
        target, session = self.mag(sysid)
        try:
            params = session.accept()
        except ValueError as exc:
            raise CalibrationRefused(str(exc)) from exc
        records = self.params.submit_batch(params, target)
        session.uploaded = True
        if session.applied and self.apply is not None:  # the vehicle corrects its field itself from now on
            self.apply(target, None)
            session.applied = False
        return records

    def apply_mag(self, sysid: int | None = None, applied: bool = True) -> tuple[int, MagSession]:
        """Estimate the vehicle with the accepted fit on the station (``applied`` False: without it again); its
        estimator starts again. The vehicle's parameters are not changed."""
        target, session = self.mag(sysid)
        if self.apply is None:
            raise CalibrationRefused("this station cannot apply a calibration to its estimators")
        try:
            calibration = session.station_calibration() if applied else None
        except ValueError as exc:
            raise CalibrationRefused(str(exc)) from exc
        self.apply(target, calibration)
        session.applied = applied
        return target, session

    def restore_mag(self, sysid: int | None = None) -> list[ParamSetRecord]:
        """Set back the COMPASS_* values in force when the session started (the param records)."""
        target, session = self.mag(sysid)
        if session.previous is None:
            raise CalibrationRefused("the session knows no previous compass parameters")
        return self.params.submit_batch(session.previous, target)


__all__ = ["CalibrationRefused", "StationCalibrations"]
