"""StateStore: what the server knows about each vehicle, written by one ingest thread, read by many.

Per system id (``sysid``): the pipeline's latest :class:`~estimators.pipeline.VehicleState`, the
vehicle's own latest attitude and position, simulator truth, the last HEARTBEAT (mode, armed, type),
recent STATUSTEXTs, a decimated history in fixed-capacity numpy ring buffers (``HISTORY_COLUMNS``) and
an append-only trajectory (``TRAJECTORY_KINDS`` points in chunks, read with a cursor so a client fetches
only the points it has not seen). Plus one link-health snapshot and the commands of the link's
:class:`~backend.link.commands.CommandService` (JSON-ready records, newest first) for the whole store.

Units: s (vehicle time), rad inside, deg only where a name says so (``crosscheck_deg``), m, m/s, NED
about the pipeline's origin (its first GPS fix); altitudes m up (AMSL for ours/onboard/GPS, ISA pressure
altitude for the baro).

Concurrency: one lock guards everything; writers hold it for O(1) work (a row copy), readers hold it
only while copying what they return, so a reader never makes a writer wait longer than a copy and a
writer never waits for a reader's I/O. Read methods return plain JSON-ready values (NaN -> None).
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.link.commands import mode_label, mode_names
from backend.link.decode import Heartbeat, OnboardAttitude, OnboardPosition, StatusText, TruthState
from estimators import quaternion
from estimators.pipeline import HEIGHT_SOURCES, VehicleState

FloatArray = np.ndarray

HISTORY_COLUMNS: tuple[str, ...] = (
    "t", "roll", "pitch", "yaw", "onboard_roll", "onboard_pitch", "onboard_yaw",
    "alt", "onboard_alt", "gps_alt", "baro_alt", "vel_n", "vel_e", "vel_d", "height_source", "wingbeat_freq")
"""History columns: t s; Euler rad (ours, onboard); altitudes m up by source; our NED velocity m/s;
height_source index into ``HEIGHT_SOURCES``; wingbeat frequency Hz (NaN when not estimated)."""

TRAJECTORY_KINDS: tuple[str, ...] = ("ours", "onboard", "gps")
"""Trajectory point kinds: our position, the vehicle's own position, raw GPS fixes."""

TRAJECTORY_CHUNK = 4096  # rows per trajectory chunk
TRAJECTORY_MAX_ROWS = 1_000_000  # per vehicle, 48 MB: 11 h at the default 25 points/s before thinning
STATUS_KEEP = 50  # STATUSTEXT messages kept per vehicle


def _num(x: Any) -> float | None:
    """A finite float, or None (JSON has no NaN)."""
    v = float(x)
    return v if math.isfinite(v) else None


def _vec(a: FloatArray | None) -> list[float | None] | None:
    return None if a is None else [_num(v) for v in a]


class RingBuffer:
    """A fixed-capacity ring of float rows (capacity, width); the oldest rows are overwritten. Not
    thread-safe by itself (the store's lock guards it)."""

    def __init__(self, capacity: int, width: int) -> None:
        if capacity < 1 or width < 1:
            raise ValueError(f"capacity and width must be >= 1, got {capacity}, {width}")
        self._data = np.full((capacity, width), np.nan)
        self._next = 0
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def append(self, row: FloatArray) -> None:
        self._data[self._next] = row
        self._next = (self._next + 1) % self._data.shape[0]
        self._count = min(self._count + 1, self._data.shape[0])

    def ordered(self) -> FloatArray:
        """A copy of the rows, oldest first."""
        n, cap = self._count, self._data.shape[0]
        if n < cap:
            return self._data[:n].copy()
        return np.concatenate([self._data[self._next:], self._data[:self._next]])


class Trajectory:
    """Rows (kind index, t, n, e, d) in fixed-size chunks, each numbered in the order appended: a cursor is
    the number of rows a reader has seen. Bounded: when ``max_rows`` are stored, every other row of the
    older half is dropped (numbers are kept, so a cursor stays valid; a reader that keeps up misses none,
    one starting afresh gets the old track at half the density, a day's flight at a quarter, ...)."""

    def __init__(self, max_rows: int = TRAJECTORY_MAX_ROWS) -> None:
        if max_rows < 2 * TRAJECTORY_CHUNK:
            raise ValueError(f"max_rows must be >= {2 * TRAJECTORY_CHUNK}, got {max_rows}")
        self.max_rows = max_rows
        self._chunks: list[FloatArray] = []  # (TRAJECTORY_CHUNK, 6): the row and its number
        self._stored = 0
        self._appended = 0

    def __len__(self) -> int:
        """Rows appended so far (the cursor of a reader that has seen them all)."""
        return self._appended

    @property
    def stored(self) -> int:
        """Rows kept now (at most ``max_rows``)."""
        return self._stored

    def append(self, kind: int, t: float, ned: FloatArray) -> None:
        i = self._stored % TRAJECTORY_CHUNK
        if i == 0:
            self._chunks.append(np.empty((TRAJECTORY_CHUNK, 6)))
        self._chunks[-1][i] = (kind, t, ned[0], ned[1], ned[2], self._appended)
        self._stored += 1
        self._appended += 1
        if self._stored >= self.max_rows:
            self._thin()

    def _thin(self) -> None:
        rows = np.concatenate(self._chunks)[:self._stored]
        half = self._stored // 2
        kept = np.concatenate([rows[:half:2], rows[half:]])
        self._chunks = []
        for start in range(0, kept.shape[0], TRAJECTORY_CHUNK):
            chunk = np.empty((TRAJECTORY_CHUNK, 6))
            part = kept[start:start + TRAJECTORY_CHUNK]
            chunk[:part.shape[0]] = part
            self._chunks.append(chunk)
        self._stored = kept.shape[0]

    def since(self, cursor: int, limit: int) -> tuple[FloatArray, int]:
        """A copy of at most ``limit`` rows numbered ``cursor`` or later, (k, 5), and the cursor after them."""
        if cursor >= self._appended:
            return np.empty((0, 5)), self._appended
        firsts = [int(chunk[0, 5]) for chunk in self._chunks]
        first = max(0, bisect.bisect_right(firsts, cursor) - 1)
        out, need = [], limit
        for c in range(first, len(self._chunks)):
            filled = min(TRAJECTORY_CHUNK, self._stored - c * TRAJECTORY_CHUNK)
            rows = self._chunks[c][:filled]
            rows = rows[np.searchsorted(rows[:, 5], cursor):] if c == first else rows
            out.append(rows[:need])
            need -= out[-1].shape[0]
            if need == 0:
                break
        picked = np.concatenate(out)
        return picked[:, :5].copy(), int(picked[-1, 5]) + 1 if picked.shape[0] else cursor


@dataclass
class _Vehicle:
    """Everything kept about one system id (guarded by the store's lock)."""

    history: RingBuffer
    trajectory: Trajectory = field(default_factory=Trajectory)
    state: VehicleState | None = None
    onboard_attitude: OnboardAttitude | None = None
    onboard_position: OnboardPosition | None = None
    truth: TruthState | None = None
    heartbeat: Heartbeat | None = None
    declination: tuple[float, str] | None = None  # (rad east positive, source) the pipeline uses
    test_ratios: dict[str, float] = field(default_factory=dict)  # latest per measurement component
    gps_alt: float = math.nan  # m AMSL, the latest GPS fix's
    baro_alt: float = math.nan  # m, the latest barometer's pressure altitude (ISA)
    status: deque[StatusText] = field(default_factory=lambda: deque(maxlen=STATUS_KEEP))
    input_warnings: list[str] = field(default_factory=list)  # what limits the estimate now (backend.input_check)


class StateStore:
    """Thread-safe latest state, history ring buffers and trajectories per vehicle (module docstring).

    ``history_s`` x ``history_rate_hz`` rows of history are kept per vehicle (the writer decimates).
    """

    def __init__(self, history_s: float = 600.0, history_rate_hz: float = 50.0) -> None:
        if not (history_s > 0.0 and history_rate_hz > 0.0):
            raise ValueError(f"history_s and history_rate_hz must be > 0, got {history_s}, {history_rate_hz}")
        self._capacity = max(1, math.ceil(history_s * history_rate_hz))
        self._lock = threading.Lock()
        self._vehicles: dict[int, _Vehicle] = {}
        self._primary: int | None = None  # the sysid first written: the default vehicle of readers (stable)
        self._link: dict[str, Any] | None = None
        self._commands: list[dict[str, Any]] = []  # newest first, as the command service published them

    # ------------------------------------------------------------------ writing (the ingest thread)
    def _vehicle(self, sysid: int) -> _Vehicle:  # call with the lock held
        v = self._vehicles.get(sysid)
        if v is None:
            v = self._vehicles[sysid] = _Vehicle(RingBuffer(self._capacity, len(HISTORY_COLUMNS)))
            if self._primary is None:  # a second vehicle never takes the default over (commands follow it)
                self._primary = sysid
        return v

    def set_state(self, sysid: int, state: VehicleState) -> None:
        """The pipeline's state after a sample."""
        with self._lock:
            self._vehicle(sysid).state = state

    def set_onboard_attitude(self, sysid: int, rec: OnboardAttitude) -> None:
        with self._lock:
            self._vehicle(sysid).onboard_attitude = rec

    def set_onboard_position(self, sysid: int, rec: OnboardPosition) -> None:
        with self._lock:
            self._vehicle(sysid).onboard_position = rec

    def set_truth(self, sysid: int, rec: TruthState) -> None:
        with self._lock:
            self._vehicle(sysid).truth = rec

    def set_measurements(self, sysid: int, test_ratios: Mapping[str, float], gps_alt: float,
                         baro_alt: float) -> None:
        """After a GPS or barometer sample: the latest test ratio of each fused component and the
        altitude each sensor gives alone (GPS m AMSL, baro pressure altitude m)."""
        with self._lock:
            v = self._vehicle(sysid)
            v.test_ratios, v.gps_alt, v.baro_alt = dict(test_ratios), gps_alt, baro_alt

    def set_heartbeat(self, sysid: int, rec: Heartbeat) -> None:
        with self._lock:
            self._vehicle(sysid).heartbeat = rec

    def set_declination(self, sysid: int, rad: float, source: str) -> None:
        """The magnetic declination the vehicle's pipeline uses (rad, east positive) and where it came
        from ("WMM", or the vehicle's own: "COMPASS_DEC", "SENSOR_OFFSETS", "EKF2_MAG_DECL", "log")."""
        with self._lock:
            self._vehicle(sysid).declination = (float(rad), source)

    def set_input_warnings(self, sysid: int, warnings: list[str]) -> None:
        """What in the estimators' inputs limits the vehicle's estimate now (empty: nothing)."""
        with self._lock:
            self._vehicle(sysid).input_warnings = list(warnings)

    def add_status(self, sysid: int, rec: StatusText) -> None:
        with self._lock:
            self._vehicle(sysid).status.append(rec)

    def append_history(self, sysid: int, values: Mapping[str, float]) -> None:
        """One history row: ``values`` maps ``HISTORY_COLUMNS`` names to floats (missing ones NaN)."""
        unknown = set(values) - set(HISTORY_COLUMNS)
        if unknown:
            raise ValueError(f"unknown history columns {sorted(unknown)}; expected {HISTORY_COLUMNS}")
        row = np.array([values.get(name, math.nan) for name in HISTORY_COLUMNS], dtype=np.float64)
        with self._lock:
            self._vehicle(sysid).history.append(row)

    def append_trajectory(self, sysid: int, kind: str, t: float, ned: FloatArray) -> None:
        """One trajectory point of ``kind`` (``TRAJECTORY_KINDS``): t s, NED m about our origin."""
        if kind not in TRAJECTORY_KINDS:
            raise ValueError(f"unknown trajectory kind {kind!r}; expected one of {TRAJECTORY_KINDS}")
        with self._lock:
            self._vehicle(sysid).trajectory.append(TRAJECTORY_KINDS.index(kind), t, ned)

    def set_link(self, health: Mapping[str, Any] | None) -> None:
        """The source's health snapshot (JSON-ready), or None when there is no source."""
        with self._lock:
            self._link = None if health is None else dict(health)

    def set_commands(self, records: list[dict[str, Any]]) -> None:
        """The command service's records (JSON-ready ``CommandRecord.as_dict``), newest first; kept as given."""
        with self._lock:
            self._commands = records

    def clear(self) -> None:
        """Forget every vehicle and command (a new source starts from nothing)."""
        with self._lock:
            self._vehicles.clear()
            self._primary = None
            self._commands = []

    # ------------------------------------------------------------------ reading (any thread)
    @property
    def link(self) -> dict[str, Any] | None:
        with self._lock:
            return None if self._link is None else dict(self._link)

    def commands(self, limit: int | None = None) -> list[dict[str, Any]]:
        """The latest commands, newest first (at most ``limit``); the records are shared: do not modify them."""
        with self._lock:
            return self._commands[:limit]

    def sysids(self) -> list[int]:
        """Known system ids, the default (first written) first."""
        with self._lock:
            rest = sorted(s for s in self._vehicles if s != self._primary)
            return rest if self._primary is None else [self._primary, *rest]

    def _pick(self, sysid: int | None) -> tuple[int, _Vehicle] | None:  # call with the lock held
        key = self._primary if sysid is None else sysid
        v = None if key is None else self._vehicles.get(key)
        return None if v is None else (key, v)

    def vehicles(self) -> list[dict[str, Any]]:
        """One summary per vehicle: sysid, mav_type, mode (custom_mode), armed, last time s."""
        out = []
        with self._lock:
            for sysid, v in sorted(self._vehicles.items()):
                hb = v.heartbeat
                out.append({"sysid": sysid, "mav_type": None if hb is None else hb.mav_type,
                            "custom_mode": None if hb is None else hb.custom_mode,
                            "armed": None if hb is None else hb.armed,
                            "t": None if v.state is None else _num(v.state.t)})
        return out

    def snapshot(self, sysid: int | None = None) -> dict[str, Any] | None:
        """The latest of one vehicle (default: the first written), ours and onboard side by side, or None.

        ``crosscheck_deg``: total angle between our attitude and the onboard one (deg), None until both.
        ``declination``: {"rad", "source"} the pipeline uses (``set_declination``), None until one is chosen
        (the pipeline's configured default applies then). ``innovations``: the latest test ratio (NIS /
        gate^2, accepted when <= 1; None = a check only, not fused) of each measurement component;
        ``measured``: the altitude of the latest GPS fix (m AMSL) and of the barometer (pressure altitude, m).
        ``warnings``: what in the estimators' inputs limits our estimate now (IMU too slow, gaps, no
        magnetometer or GPS; :func:`backend.input_check.input_warnings`). ``heartbeat.initialising``: the
        vehicle is still booting (ArduPlane's INITIALISING).
        """
        with self._lock:
            picked = self._pick(sysid)
            if picked is None:
                return None
            key, v = picked
            state, att, pos, truth, hb = v.state, v.onboard_attitude, v.onboard_position, v.truth, v.heartbeat
            declination = v.declination
            ratios, gps_alt, baro_alt = v.test_ratios, v.gps_alt, v.baro_alt
            status = [(s.t, s.severity, s.text) for s in v.status]
            points = len(v.trajectory)
            warnings = list(v.input_warnings)
        ours = None
        crosscheck = None
        if state is not None:
            ours = {"t": _num(state.t), "aligned": state.aligned, "q": _vec(state.q), "euler": _vec(state.euler),
                    "gyro_bias": _vec(state.gyro_bias), "gyro_bias_sigma": _vec(state.gyro_bias_sigma),
                    "bias_converged": state.bias_converged, "pos_ned": _vec(state.pos_ned),
                    "vel_ned": _vec(state.vel_ned), "height_source": state.height_source,
                    "origin_lla": _vec(state.origin_lla), "wingbeat_freq": _num(state.wingbeat_freq)}
            if state.aligned and att is not None:
                crosscheck = _num(np.degrees(quaternion.angle_between(state.q, att.q)))
        onboard = {"attitude": None if att is None else {"t": att.t, "q": _vec(att.q),
                                                          "euler": _vec(quaternion.to_euler(att.q)),
                                                          "source": att.source},
                   "position": None if pos is None else {"t": pos.t, "lat": pos.lat, "lon": pos.lon,
                                                         "alt": pos.alt, "vel_ned": _vec(pos.vel_ned),
                                                         "source": pos.source}}
        return {"sysid": key, "ours": ours, "onboard": onboard, "crosscheck_deg": crosscheck,
                "height_source": None if state is None else state.height_source,
                "innovations": {name: _num(r) for name, r in ratios.items()},
                "measured": {"gps_alt": _num(gps_alt), "baro_alt": _num(baro_alt)},
                "declination": None if declination is None else {"rad": _num(declination[0]),
                                                                  "source": declination[1]},
                "truth": None if truth is None else {"t": truth.t, "q": _vec(truth.q), "pos_ned": _vec(truth.pos_ned),
                                                     "lat": truth.lat, "lon": truth.lon, "alt": truth.alt},
                "heartbeat": None if hb is None else {"t": hb.t, "mav_type": hb.mav_type, "autopilot": hb.autopilot,
                                                      "base_mode": hb.base_mode, "custom_mode": hb.custom_mode,
                                                      "mode": mode_label(hb.custom_mode,
                                                                         mode_names(hb.autopilot, hb.mav_type)),
                                                      "armed": hb.armed, "initialising": hb.initialising,
                                                      "streaming": hb.streaming},
                "warnings": warnings,
                "status": [{"t": t, "severity": sev, "text": text} for t, sev, text in status],
                "trajectory_points": points}

    def history(self, seconds: float, sysid: int | None = None) -> dict[str, Any] | None:
        """The last ``seconds`` s (vehicle time, before the newest row) of history as columns, or None."""
        with self._lock:
            picked = self._pick(sysid)
            if picked is None:
                return None
            key, v = picked
            rows = v.history.ordered()
        if rows.shape[0]:
            rows = rows[rows[:, 0] >= rows[-1, 0] - seconds]
        columns = {name: [_num(x) for x in rows[:, i]] for i, name in enumerate(HISTORY_COLUMNS)}
        return {"sysid": key, "columns": columns, "height_sources": list(HEIGHT_SOURCES)}

    def trajectory(self, cursor: int = 0, limit: int = 10_000, sysid: int | None = None) -> dict[str, Any] | None:
        """Trajectory points from row ``cursor`` on, grouped by kind ({"t": [...], "ned": [[n, e, d]...]}),
        and ``next_cursor`` to pass next time; None when the vehicle is unknown."""
        if cursor < 0 or limit < 1:
            raise ValueError(f"cursor must be >= 0 and limit >= 1, got {cursor}, {limit}")
        with self._lock:
            picked = self._pick(sysid)
            if picked is None:
                return None
            key, v = picked
            rows, next_cursor = v.trajectory.since(cursor, limit)
            total = len(v.trajectory)
        points = {}
        for i, kind in enumerate(TRAJECTORY_KINDS):
            sel = rows[rows[:, 0] == i]
            points[kind] = {"t": sel[:, 1].tolist(), "ned": sel[:, 2:].tolist()}
        return {"sysid": key, "cursor": cursor, "next_cursor": next_cursor,
                "total": total, "points": points}
