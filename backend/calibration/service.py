"""The station-side calibrations of the vehicles on a live link: a magnetometer and an accelerometer session per
vehicle, fed by the ingest, the fit uploaded as parameters (each set confirmed) and the previous values
restorable, every calibration kept in the calibration history (the flight library's ``calibrations`` table).

    calibrations = StationCalibrations(params, history=library)  # the link's ParamService; a FlightLibrary
    ingest.calibrations = calibrations                   # the ingest feeds MagSample, ImuSample, MAG_CAL_REPORT
    sysid, session = calibrations.start("mag", who=Requester("127.0.0.1", "Firefox", "Ada"))
    ... the operator turns the vehicle; session.snapshot() shows coverage and, once fitted, the verdict
    records = calibrations.upload("mag")                 # the accepted fit's COMPASS_* (ParamService batch)
    records = calibrations.restore("mag")                # the values in force when the session started
    calibrations.apply("mag")                            # or: the fit used by the station's estimators only
    calibrations.start("accel", parameters=9)            # the accelerometer: INS_ACC*, likewise

A session needs the vehicle's
parameters of that sensor in force (the parameter list read, or at least its COMPASS_* / INS_ACC* known): the
vehicle reports its field and force corrected by them, and the fit must be of the raw sensor. Starting again
replaces a vehicle's session of that sensor.

History (``history``: a :class:`CalibrationHistory`, None: none kept): a record at the start (who: the client's
address, User-Agent and the operator's name if given; the parameters in force), the fit and verdict after each
fit, the upload (when, each set as queued, then each set's outcome once all are final: watched on the link's
tick), the apply / unapply, the restore (likewise), the end (cancelled or replaced). A history that fails to
write is logged; the calibration goes on.
"""

from __future__ import annotations

import datetime as dt
import logging
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any, Literal, Protocol

from backend.calibration.accel_session import AccelSession, AccelSessionSettings
from backend.calibration.ardupilot_params import accel_names, compass_names
from backend.calibration.mag_session import MagSession, MagSessionSettings
from backend.calibration.session import CalibrationSession
from backend.link.commands import CommandRefused
from backend.link.decode import MagCalReport
from backend.link.params import SET_FINAL, ParamService, ParamSetRecord
from estimators.calibration import CalibrationResult
from estimators.samples import ImuSample, MagSample

log = logging.getLogger(__name__)
Sensor = Literal["mag", "accel"]
SENSORS: dict[str, tuple[str, tuple[str, ...]]] = {"mag": ("COMPASS_", compass_names()),
                                                   "accel": ("INS_ACC", accel_names())}
"""sensor -> (the search of its parameters, the names a session needs)."""
ApplyHook = Callable[[int, str, CalibrationResult | None], None]
"""(sysid, sensor, calibration or None) -> the station's estimators of that vehicle use it on what it reports."""


class CalibrationRefused(CommandRefused):
    """Not now: no session, its fit is not accepted, or the vehicle's parameters are not known (409)."""


@dataclass(frozen=True, slots=True)
class Requester:
    """Who started a calibration: the client's address, its User-Agent and the operator's name (each optional:
    the API token's holder cannot be named)."""

    client: str | None = None
    user_agent: str | None = None
    operator: str | None = None


class CalibrationHistory(Protocol):
    """Where calibrations are kept (:class:`backend.flights.library.FlightLibrary`)."""

    def add_calibration(self, sysid: int, sensor: str, who: Requester,
                        previous: Mapping[str, float] | None) -> int: ...

    def update_calibration(self, calibration_id: int, **fields: Any) -> None: ...


def utc_now() -> str:
    """Now as UTC ISO 8601."""
    return dt.datetime.now(dt.UTC).isoformat()


def _sets(records: list[ParamSetRecord]) -> list[dict[str, Any]]:
    """The history's view of parameter sets: id, name, value asked, stored, state, text."""
    return [{"id": r.id, "name": r.name, "value": r.value, "stored": r.stored, "state": r.state, "text": r.text}
            for r in records]


class StationCalibrations:
    """The station-side calibration sessions of the vehicles of one live link (module docstring)."""

    def __init__(self, params: ParamService, settings: MagSessionSettings | None = None,
                 expected_strength: Callable[[int], float | None] = lambda sysid: None,
                 apply: ApplyHook | None = None, accel_settings: AccelSessionSettings | None = None,
                 history: CalibrationHistory | None = None) -> None:
        """expected_strength: sysid -> the local field strength in mG (World Magnetic Model at the vehicle's
        position), None when unknown (the fit takes its own radius); apply: the station's estimators
        (:meth:`backend.ingest.Ingest.apply_calibration`; None: the station cannot apply fits); history: where
        calibrations are kept (None: nowhere)."""
        self.params = params
        self._apply = apply
        self.settings = settings or MagSessionSettings()
        self.accel_settings = accel_settings or AccelSessionSettings()
        self.expected_strength = expected_strength
        self.history = history
        self._lock = threading.Lock()
        self._sessions: dict[str, dict[int, CalibrationSession]] = {sensor: {} for sensor in SENSORS}
        self._watched: list[tuple[int, str, list[int]]] = []  # (record id, column, set ids) until all are final
        if history is not None:
            params.link.add_tick_hook(self._tick)

    # ------------------------------------------------------------------ the ingest's feeds (link thread)
    def on_mag(self, sysid: int, sample: MagSample) -> None:
        """A field vehicle ``sysid`` reported."""
        session = self._sessions["mag"].get(sysid)
        if session is not None:
            session.add(sample.t, sample.field)

    def on_imu(self, sysid: int, sample: ImuSample) -> None:
        """A specific force vehicle ``sysid`` reported."""
        session = self._sessions["accel"].get(sysid)
        if session is not None:
            session.add(sample.t, sample.accel)

    def on_mag_report(self, sysid: int, report: MagCalReport) -> None:
        """The vehicle's own compass fit (its DO_START_MAG_CAL calibration): beside the station's, when one runs."""
        session = self._sessions["mag"].get(sysid)
        if isinstance(session, MagSession):
            session.vehicle_report(report)

    # ------------------------------------------------------------------ the operator's (request threads)
    def start(self, sensor: Sensor, sysid: int | None = None, who: Requester = Requester(),
              parameters: int | None = None) -> tuple[int, CalibrationSession]:
        """A new session of ``sensor`` ("mag" | "accel") of vehicle ``sysid`` (None: the only one heard); its sysid
        and session. parameters: the accelerometer's fit, 6 or 9 (None: the settings'). CalibrationRefused when
        the vehicle's parameters of that sensor are not known yet."""
        search, names = SENSORS[sensor]
        target = self.params.status(sysid).sysid
        known = {e.name: e.value for e in self.params.params(target, search=search)}
        missing = [name for name in names if name not in known]
        if missing:
            raise CalibrationRefused(f"the vehicle's {search}* parameters are not known yet ({', '.join(missing)}): "
                                     "read its parameter list first - what it reports is corrected by them")
        session: CalibrationSession
        if sensor == "mag":
            session = MagSession(known, self.settings, self.expected_strength(target))
        else:
            settings = self.accel_settings if parameters is None else replace(self.accel_settings,
                                                                              parameters=parameters)
            session = AccelSession(known, settings)
        session.record_id = self._record(lambda h: h.add_calibration(target, sensor, who, session.previous))
        session.on_fit = self._on_fit
        with self._lock:
            replaced = self._sessions[sensor].get(target)
            self._sessions[sensor][target] = session
        if replaced is not None:
            self._update(replaced, ended=utc_now(), state="replaced")
        return target, session

    def session(self, sensor: Sensor, sysid: int | None = None) -> tuple[int, CalibrationSession]:
        """The session of ``sensor`` of vehicle ``sysid`` (None: the only one with a session)."""
        what = {"mag": "magnetometer", "accel": "accelerometer"}[sensor]
        with self._lock:
            sessions = self._sessions[sensor]
            if sysid is None:
                if len(sessions) != 1:
                    raise CalibrationRefused(f"no {what} calibration is running" if not sessions else
                                             f"{what} calibrations of vehicles {sorted(sessions)} run: name one "
                                             "(sysid)")
                return next(iter(sessions.items()))
            session = sessions.get(sysid)
        if session is None:
            raise CalibrationRefused(f"no {what} calibration of vehicle {sysid}")
        return sysid, session

    def cancel(self, sensor: Sensor, sysid: int | None = None) -> int:
        """End vehicle ``sysid``'s session (nothing is uploaded); its sysid."""
        target, session = self.session(sensor, sysid)
        with self._lock:
            self._sessions[sensor].pop(target, None)
        self._update(session, ended=utc_now(), state="cancelled")
        return target

    def upload(self, sensor: Sensor, sysid: int | None = None) -> list[ParamSetRecord]:
        """Accept the session's fit and set its parameters on the vehicle, each confirmed (the param records)."""
        target, session = self.session(sensor, sysid)
        try:
            params = session.accept()
        except ValueError as exc:
            raise CalibrationRefused(str(exc)) from exc
        records = self.params.submit_batch(params, target)
        session.uploaded = True
        self._update(session, state="accepted", uploaded=utc_now(), upload_sets=_sets(records))
        self._watch(session, "upload_sets", records)
        if session.applied and self._apply is not None:  # the vehicle corrects it itself from now on
            self._apply(target, sensor, None)
            session.applied = False
            self._update(session, unapplied=utc_now())
        return records

    def apply(self, sensor: Sensor, sysid: int | None = None, applied: bool = True) -> tuple[int, CalibrationSession]:
        """Estimate the vehicle with the accepted fit on the station (``applied`` False: without it again); its
        estimator starts again. The vehicle's parameters are not changed."""
        target, session = self.session(sensor, sysid)
        if self._apply is None:
            raise CalibrationRefused("this station cannot apply a calibration to its estimators")
        try:
            calibration = session.station_calibration() if applied else None
        except ValueError as exc:
            raise CalibrationRefused(str(exc)) from exc
        self._apply(target, sensor, calibration)
        session.applied = applied
        self._update(session, **({"applied": utc_now()} if applied else {"unapplied": utc_now()}))
        return target, session

    def restore(self, sensor: Sensor, sysid: int | None = None) -> list[ParamSetRecord]:
        """Set back the parameters in force when the session started (the param records)."""
        target, session = self.session(sensor, sysid)
        if session.previous is None:
            raise CalibrationRefused("the session knows no previous parameters")
        records = self.params.submit_batch(session.previous, target)
        self._update(session, restored=utc_now(), restore_sets=_sets(records))
        self._watch(session, "restore_sets", records)
        return records

    def close(self) -> None:
        """The link closes: every session ends (state "closed" in the history)."""
        with self._lock:
            sessions = [session for by_vehicle in self._sessions.values() for session in by_vehicle.values()]
            for by_vehicle in self._sessions.values():
                by_vehicle.clear()
        for session in sessions:
            self._update(session, ended=utc_now(), state="closed")

    # ------------------------------------------------------------------ history
    def _record(self, write: Callable[[CalibrationHistory], Any]) -> Any:
        """``write(history)``, its result; None without a history or when it fails (logged)."""
        if self.history is None:
            return None
        try:
            return write(self.history)
        except Exception:  # (sqlite3, OSError): the calibration goes on without its history
            log.exception("the calibration history could not be written")
            return None

    def _update(self, session: CalibrationSession, **fields: Any) -> None:
        record_id = session.record_id
        if record_id is not None:
            self._record(lambda h: h.update_calibration(record_id, **fields))

    def _on_fit(self, session: CalibrationSession) -> None:
        """After each fit (any thread): the fit, its verdict and its parameters in the history."""
        snapshot = session.snapshot()
        fit = snapshot["fit"]
        summary = {k: v for k, v in snapshot.items() if k in ("coverage", "samples_kept", "outliers", "faces")}
        if "poses" in snapshot:
            summary["poses"] = len(snapshot["poses"])
        self._update(session, state=snapshot["state"], fit={**{k: v for k, v in fit.items() if k != "params"},
                                                            **summary},
                     verdict="accepted" if fit["accepted"] else "refused", reason=fit["reason"],
                     params=fit["params"])

    def _watch(self, session: CalibrationSession, column: str, records: list[ParamSetRecord]) -> None:
        if session.record_id is not None:
            with self._lock:
                self._watched.append((session.record_id, column, [r.id for r in records]))

    def _tick(self, now: float) -> None:
        """(the link's thread) Each watched upload or restore whose sets are all final: their outcomes kept."""
        with self._lock:
            watched = list(self._watched)
        for entry in watched:
            record_id, column, ids = entry
            records = [self.params.get(i) for i in ids]
            if all(r is None or r.state in SET_FINAL for r in records):
                with self._lock:
                    self._watched.remove(entry)
                done = [r for r in records if r is not None]
                self._record(lambda h, i=record_id, c=column, d=done: h.update_calibration(i, **{c: _sets(d)}))


__all__ = ["SENSORS", "ApplyHook", "CalibrationHistory", "CalibrationRefused", "Requester", "Sensor",
           "StationCalibrations", "utc_now"]
