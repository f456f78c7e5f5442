"""A flight log replayed as a telemetry source: the records a live link would give, paced by log time.

    replay = LogReplay("flight.tlog", on_record=store.add, speed=10.0, on_seek=pipeline_reset)
    replay.start()          # reads the log here (a bad file raises LogError here), then plays on a thread
                            # (start(background=True): reads it on the thread; a bad file -> state "failed")
    replay.pause(); replay.seek(120.0); replay.set_speed(math.inf); replay.resume()
    replay.status           # ReplayStatus(state="playing", t=120.4, t_start=..., t_end=..., ...)
    replay.stop()           # joins the thread

:meth:`LogReplay.start` reads the log with its ``reader`` (default
:func:`~backend.link.log_process.read_log_isolated`: :func:`~backend.link.logs.read_log` in a child process
under a memory limit, killed at once by :meth:`LogReplay.stop` while it reads) and builds one record list,
ordered by ``t`` (s, the log's boot clock). At equal ``t`` the order is fixed (a stable sort):

1. a synthetic :class:`~backend.link.decode.Heartbeat` (one per second of log time from the first record,
   from the log's :class:`~backend.link.logs.VehicleInfo`, so a dashboard sees the vehicle); after the
   first one, the log's declination (``FlightLog.declination``) once, as a
   :class:`~backend.link.decode.Declination` with source ``DECLINATION_SOURCE``, when the log has one, then
   its UTC (``FlightLog.utc_offset``) once, as a :class:`~backend.link.decode.UtcTime` of its ``utc_source``,
   when the log carries one (the ingest dates the magnetic model by it);
2. the sensor samples, in :meth:`SensorLog.samples` order (ties: IMU, mag, GPS, baro, throttle);
3. the onboard estimate rebuilt from its :class:`~backend.link.logs.StateColumns`: OnboardAttitude,
   OnboardPosition, OnboardLocal;
4. truth (TruthState), one record per distinct time of its columns (fields absent at that time are None).

The thread ``log-replay`` hands the records to ``on_record`` in that order, record ``i`` due at wall time
``w0 + (t_i - t0) / speed`` (``time.monotonic`` s), where (w0, t0) is re-anchored at every resume, seek
and speed change, so pacing does not drift; a consumer slower than the pace makes the replay fall behind
and catch up as fast as it can. ``speed = math.inf`` emits without waiting. The sequence of records does
not depend on the speed. An exception raised by ``on_record`` (or ``on_seek``) is counted in
``status.callback_errors`` and logged; the replay goes on. ``on_seek(t)`` is called on the replay thread,
after the last record before the jump and before the first after it, so a consumer can reset its
estimator state in order. At the end of the records the state is "finished" and the thread waits: a
seek plays again from there.

A log that cannot be read leaves the replay in state "failed" with ``status.error`` (the LogError text,
naming the file and how far it was read): raised by ``start()``, or only recorded when the log is read on
the thread (``start(background=True)``, state "loading" until then; controls given while loading - pause,
resume, speed - apply once it is read, a seek is refused).

Not replayed: status texts and parameters (they are in the FlightLog, not in the list).
"""

from __future__ import annotations

import bisect
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from backend.link.decode import (
    Declination,
    Heartbeat,
    OnboardAttitude,
    OnboardLocal,
    OnboardPosition,
    Record,
    TruthState,
    UtcTime,
)
from backend.link.log_process import LogReader, LogReadStopped, read_log_isolated
from backend.link.logs import FlightLog, LogError, Progress, StateColumns, VehicleInfo

log = logging.getLogger(__name__)

MIN_SPEED = 0.1  # x log time
MAX_SPEED = 100.0
HEARTBEAT_PERIOD = 1.0  # s of log time between synthetic heartbeats
DEFAULT_SYSID = 1  # a ULog names no MAVLink system: the usual autopilot ids
DEFAULT_COMPID = 1
MAV_TYPE_GENERIC = 0
MAV_AUTOPILOT_GENERIC = 0
MAX_WAIT = 0.1  # s, longest single wait of the thread (it re-checks its state after each)
RANK_HEARTBEAT, RANK_SENSOR, RANK_ONBOARD, RANK_TRUTH = range(4)
DECLINATION_SOURCE = "log"  # the source of the replayed declination: the vehicle's own, as its log kept it

ReplayState = Literal["loading", "playing", "paused", "finished", "failed"]


class ReplayError(RuntimeError):
    """The replay was used wrongly (started twice, controlled before start or seeked before the log is read,
    its thread would not stop)."""


@dataclass(frozen=True, slots=True)
class ReplayStatus:
    """A snapshot of a replay. t: log time (s) of the last record emitted (or of the last seek target,
    or t_start before any); t_start, t_end: s, first and last record times (0 while loading); speed: x log
    time (inf = as fast as possible); emitted: records handed to on_record since start (a seek back
    emits some again); total: records in the list; callback_errors: exceptions of on_record / on_seek;
    error: why the log could not be read (state "failed"), else None."""

    state: ReplayState
    t: float
    t_start: float
    t_end: float
    speed: float
    emitted: int
    total: int
    callback_errors: int
    error: str | None = None


def validate_speed(speed: float) -> float:
    """``speed`` as a float when it is in [MIN_SPEED, MAX_SPEED] or math.inf, else ValueError."""
    if isinstance(speed, bool) or not isinstance(speed, (int, float)):
        raise ValueError(f"replay speed must be a number, got {speed!r}")
    speed = float(speed)
    if not (speed == math.inf or MIN_SPEED <= speed <= MAX_SPEED):
        raise ValueError(f"replay speed must be in [{MIN_SPEED}, {MAX_SPEED}] or math.inf, got {speed!r}")
    return speed


# --------------------------------------------------------------------------- the record list
def _onboard_records(cols: StateColumns) -> list[Record]:
    """OnboardAttitude, OnboardPosition, OnboardLocal records of the columns, each group in time order."""
    out: list[Record] = []
    out += [OnboardAttitude(float(t), cols.q[i].copy(), cols.att_source) for i, t in enumerate(cols.att_t)]
    out += [OnboardPosition(float(t), float(lat), float(lon), float(alt), cols.global_vel[i].copy(),
                            cols.global_source)
            for i, (t, (lat, lon, alt)) in enumerate(zip(cols.global_t, cols.lla, strict=True))]
    out += [OnboardLocal(float(t), cols.pos_ned[i].copy(), cols.vel_ned[i].copy(), cols.local_source)
            for i, t in enumerate(cols.local_t)]
    return out


def _optional_vec(v: np.ndarray) -> np.ndarray | None:
    return None if np.isnan(v).any() else v.copy()


def _truth_records(cols: StateColumns) -> list[Record]:
    """One TruthState per distinct time of the columns' groups (NaN altitude / velocity -> None)."""
    merged: dict[float, dict[str, Any]] = {}
    for i, t in enumerate(cols.att_t):
        merged.setdefault(float(t), {"source": cols.att_source})["q"] = cols.q[i].copy()
    for i, t in enumerate(cols.global_t):
        lat, lon, alt = (float(x) for x in cols.lla[i])
        entry = merged.setdefault(float(t), {"source": cols.global_source})
        entry.update(lat=lat, lon=lon, alt=None if math.isnan(alt) else alt)
        entry.setdefault("vel_ned", _optional_vec(cols.global_vel[i]))
    for i, t in enumerate(cols.local_t):
        entry = merged.setdefault(float(t), {"source": cols.local_source})
        entry["pos_ned"], entry["vel_ned"] = cols.pos_ned[i].copy(), cols.vel_ned[i].copy()
    return [TruthState(t, e.get("q"), e.get("lat"), e.get("lon"), e.get("alt"), e.get("pos_ned"), e.get("vel_ned"),
                       e["source"])
            for t, e in sorted(merged.items())]


def _heartbeats(vehicle: VehicleInfo, t_start: float, t_end: float) -> list[Record]:
    """Synthetic Heartbeats every HEARTBEAT_PERIOD s of [t_start, t_end] (disarmed, mode 0: the log's
    HEARTBEATs are not kept in the FlightLog)."""
    sysid = DEFAULT_SYSID if vehicle.sysid is None else vehicle.sysid
    compid = DEFAULT_COMPID if vehicle.compid is None else vehicle.compid
    mav_type = MAV_TYPE_GENERIC if vehicle.mav_type is None else vehicle.mav_type
    autopilot = MAV_AUTOPILOT_GENERIC if vehicle.autopilot is None else vehicle.autopilot
    n = int(math.floor((t_end - t_start) / HEARTBEAT_PERIOD)) + 1
    return [Heartbeat(t_start + k * HEARTBEAT_PERIOD, sysid, compid, mav_type, autopilot, 0, 0, False)
            for k in range(n)]


def replay_records(flight: FlightLog) -> list[Record]:
    """The records of a FlightLog in replay order (see the module docstring); the same log gives the
    same list."""
    ranked: list[tuple[int, Record]] = [(RANK_SENSOR, r) for r in flight.sensors.samples()]
    ranked += [(RANK_ONBOARD, r) for r in _onboard_records(flight.onboard)]
    if flight.truth is not None:
        ranked += [(RANK_TRUTH, r) for r in _truth_records(flight.truth)]
    if ranked:
        times = [r.t for _, r in ranked]
        ranked += [(RANK_HEARTBEAT, r) for r in _heartbeats(flight.vehicle, min(times), max(times))]
        if flight.declination is not None:  # after the first heartbeat (stable sort), before the sensors
            ranked.append((RANK_HEARTBEAT, Declination(min(times), flight.declination, DECLINATION_SOURCE)))
        if flight.utc_offset is not None:  # likewise: the log's date before the first fix
            ranked.append((RANK_HEARTBEAT, UtcTime(min(times), min(times) + flight.utc_offset,
                                                   flight.utc_source or "log")))
    ranked.sort(key=lambda item: (item[1].t, item[0]))  # stable: each group keeps its own order
    return [r for _, r in ranked]


# --------------------------------------------------------------------------- the replay
class LogReplay:
    """Replays one flight log to ``on_record`` on a thread (see the module docstring).

    path: a .tlog / .bin / .ulg or .gz of one; speed: x log time, MIN_SPEED..MAX_SPEED or math.inf;
    progress: read_log's progress callback (fraction 0..1, called in the thread that reads); on_seek(t):
    called on the replay thread at each seek, t in s, before the first record after the jump; reader:
    (path, progress, stop) -> FlightLog, asked to stop when the replay is.
    """

    def __init__(self, path: str | Path, on_record: Callable[[Record], None], speed: float = 1.0,
                 progress: Progress | None = None, on_seek: Callable[[float], None] | None = None,
                 reader: LogReader = read_log_isolated) -> None:
        self.path = Path(path)
        self.reader = reader
        self.on_record = on_record
        self.on_seek = on_seek
        self.progress = progress
        self.flight: FlightLog | None = None  # set by start()
        self._records: list[Record] = []
        self._times: list[float] = []
        self._thread: threading.Thread | None = None
        # Concurrency: every field below is guarded by _cond; the thread waits on it, controls notify it.
        self._cond = threading.Condition()
        self._speed = validate_speed(speed)
        self._state: ReplayState = "loading"
        self._stopping = False
        self._index = 0  # next record to emit
        self._t = 0.0  # s, log time of the last record emitted / the seek target
        self._anchor = (0.0, 0.0)  # (wall s, log s): record at log time t is due at wall + (t - log) / speed
        self._seek_to: float | None = None  # a seek the thread has not yet told on_seek about
        self._emitted = 0
        self._callback_errors = 0
        self._error: str | None = None
        self._hold = False  # start paused once read (start(paused=True), or pause() while loading)

    # ------------------------------------------------------------------ lifecycle
    def start(self, paused: bool = False, background: bool = False) -> None:
        """Read the log here (LogError for a bad file, state "failed"), then play it on the thread (or wait
        paused). ``background``: return at once and read the log on the thread (state "loading" until it is
        read; a bad file only sets state "failed" and ``status.error``)."""
        if self._thread is not None:
            raise ReplayError("the replay is already started")
        self._hold = paused
        if background:
            self._thread = threading.Thread(target=self._load_and_run, name="log-replay", daemon=True)
        else:
            self._load()
            self._thread = threading.Thread(target=self._run, name="log-replay", daemon=True)
        self._thread.start()

    def _load(self) -> None:
        """Read the log and build the record list; on failure record it (state "failed") and raise."""
        try:
            flight = self.reader(self.path, self.progress, self._stopped)
            records = replay_records(flight)
        except LogReadStopped:
            raise
        except Exception as exc:  # LogError, or a reader's unexpected error on a damaged file
            error = str(exc) if isinstance(exc, LogError) else f"{self.path}: {type(exc).__name__}: {exc}"
            with self._cond:
                self._state, self._error = "failed", error
                self._cond.notify_all()
            raise
        with self._cond:
            self.flight, self._records = flight, records
            self._times = [r.t for r in records]
            self._t = self._times[0] if records else 0.0
            self._anchor = (time.monotonic(), self._t)
            self._state = "paused" if self._hold else ("playing" if records else "finished")
            self._cond.notify_all()

    def _stopped(self) -> bool:
        return self._stopping  # a momentary read of a bool: the reader asks it every few tenths of a s

    def _load_and_run(self) -> None:
        try:
            self._load()
        except LogReadStopped:
            return
        except Exception:
            log.warning("replay of %s failed: %s", self.path, self._error)
            return
        self._run()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread and join it (it stops between two records; while it reads the log, the reader is
        stopped - its child process killed). Idempotent."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise ReplayError(f"replay thread did not stop within {timeout} s (on_record blocked?)")

    def __enter__(self) -> LogReplay:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ controls (any thread)
    def pause(self) -> None:
        """Stop emitting (after the record in hand, if any) until resume(). No effect once finished."""
        with self._control():
            if self._state == "playing":
                self._state = "paused"
            elif self._state == "loading":
                self._hold = True

    def resume(self) -> None:
        """Play on from where the replay paused, keeping the log-time gap to the next record."""
        with self._control():
            if self._state == "paused":
                self._state = "playing" if self._index < len(self._records) else "finished"
                self._anchor = (time.monotonic(), self._t)
            elif self._state == "loading":
                self._hold = False

    def seek(self, t: float) -> None:
        """Jump: the next record emitted is the first with record.t >= t (s); on_seek(t) is called on the
        replay thread first. A paused replay stays paused; a finished one plays again. ReplayError while
        the log is not read (loading, failed)."""
        if not (isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t)):
            raise ValueError(f"seek time must be a finite number of s, got {t!r}")
        with self._control():
            if self._state in ("loading", "failed"):
                raise ReplayError(f"cannot seek a replay that is {self._state}")
            self._index = bisect.bisect_left(self._times, float(t))
            self._t = float(t)
            self._seek_to = float(t)
            self._anchor = (time.monotonic(), self._t)
            if self._state == "finished":
                self._state = "playing"

    def set_speed(self, speed: float) -> None:
        """Change the pace (MIN_SPEED..MAX_SPEED x log time, or math.inf) from the current log time on."""
        speed = validate_speed(speed)
        with self._cond:
            self._speed = speed
            self._anchor = (time.monotonic(), self._t)
            self._cond.notify_all()

    def wait_finished(self, timeout: float | None = None) -> bool:
        """Block until the replay has emitted its last record (True) or ``timeout`` s passed (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._state == "finished" and self._seek_to is None, timeout)

    def wait_loaded(self, timeout: float | None = None) -> bool:
        """Block until the log is read or failed or the replay stopped (True; see ``status.state``: "loading"
        when it was stopped while reading) or ``timeout`` s passed (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._state != "loading" or self._stopping, timeout)

    @property
    def status(self) -> ReplayStatus:
        """A consistent snapshot (any thread)."""
        with self._cond:
            total = len(self._records)
            t_start, t_end = (self._times[0], self._times[-1]) if total else (0.0, 0.0)
            return ReplayStatus(self._state, self._t, t_start, t_end, self._speed, self._emitted, total,
                                self._callback_errors, self._error)

    def _control(self) -> _Notifying:
        """The lock for a control call (which needs a started replay); the thread is woken on release."""
        if self._thread is None:
            raise ReplayError("the replay is not started: call start() first")
        return _Notifying(self._cond)

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        while True:
            with self._cond:
                record, seek_to = self._next()
                if record is None and seek_to is None:
                    return  # stopping
            if seek_to is not None and self.on_seek is not None:
                self._call(self.on_seek, seek_to)
            if record is not None:
                self._call(self.on_record, record)

    def _next(self) -> tuple[Record | None, float | None]:
        """(under _cond) Wait until a seek is to be told or a record is due: (record or None, seek t or None);
        (None, None) when stopping."""
        while not self._stopping:
            if self._seek_to is not None:
                seek_to, self._seek_to = self._seek_to, None
                return None, seek_to
            if self._state != "playing":
                self._cond.wait(MAX_WAIT)
                continue
            if self._index >= len(self._records):
                self._state = "finished"
                self._cond.notify_all()
                continue
            record = self._records[self._index]
            wall, t0 = self._anchor
            delay = 0.0 if self._speed == math.inf else wall + (record.t - t0) / self._speed - time.monotonic()
            if delay > 0.0:
                self._cond.wait(min(delay, MAX_WAIT))
                continue
            self._index += 1
            self._emitted += 1
            self._t = record.t
            return record, None
        return None, None

    def _call(self, callback: Callable[..., None], arg: object) -> None:
        try:
            callback(arg)
        except Exception:  # the consumer's bug must not end the replay
            with self._cond:
                self._callback_errors += 1
                count = self._callback_errors
            if count == 1 or count % 1000 == 0:
                log.exception("replay callback raised (%d times so far)", count)


class _Notifying:
    """``with _Notifying(cond):`` holds the condition's lock and wakes its waiters on leaving."""

    def __init__(self, cond: threading.Condition) -> None:
        self.cond = cond

    def __enter__(self) -> None:
        self.cond.acquire()

    def __exit__(self, *exc: object) -> None:
        self.cond.notify_all()
        self.cond.release()


__all__ = ["LogReplay", "MAX_SPEED", "MIN_SPEED", "ReplayError", "ReplayState", "ReplayStatus", "replay_records",
           "validate_speed"]
