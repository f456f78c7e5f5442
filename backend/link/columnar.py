"""The decoders of :mod:`backend.link.decode` over columnar logs: high-rate streams converted in bulk.

:class:`ColumnarMavlinkDecoder` and :class:`ColumnarDataflashDecoder` are the per-message decoders with
their high-rate messages (IMU, barometer, attitude, positions, truth) *gathered* instead of converted: the
vehicle, its boot clock across reboots, the IMU source, sensor instances and the EKF core are chosen
exactly as for a live link, and a gathered message is recorded only as (row, time). A .tlog's messages pass
through ``decode()`` one by one until the vehicle and its clock are known, the rest in bulk
(:meth:`ColumnarMavlinkDecoder.read`: the clock as a compiled loop, views made only for the per-message
types); a DataFlash log's gathered types never go one by one. :meth:`blocks` then converts every gathered
stream at once with numpy, with the units of decode.py (its constants) and the gate's rules: a record with
a non-finite number is rejected ("non_finite"), then one whose time is not later than the last admitted on
its stream ("repeat" when equal, "time_not_increasing" when earlier) - for a stream fed in order this is
``t > running max of the earlier finite times``. Counts go to the decoder's ``rejected`` under the same
"stream:reason" keys.

Low-rate and stateful messages (GPS with its climb rate and GPA pairing, HEARTBEAT, text, parameters,
command answers) keep the per-message handlers. The result is the same records, as columns
(:class:`Block`), that the per-message path gives; tests hold the two equal on every shared log.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from backend.link import tlog_columns
from backend.link.decode import (
    _IMU_WITH_INSTANCE,
    EKF_SOURCES,
    G_PER_MILLI_G,
    HIGHRES_MAG_UPDATED,
    IMU_PREFERENCE,
    MAX_BOOT_S,
    NULL_ISLAND_DEGE7,
    DataflashDecoder,
    DataflashDecoderSettings,
    MavlinkDecoder,
    MavlinkDecoderSettings,
    Reboot,
    Record,
    _clock_reading,
    _unit_q,
)
from backend.link.record_views import iter_views, view_class
from estimators import quaternion

Columns = Callable[[str], np.ndarray]  # message type -> its structured array (rows with an ``_index`` field)
PROGRESS_EVERY = 4096  # messages between progress calls where messages are decoded one by one


@dataclass(slots=True)
class Block:
    """One stream's admitted records as columns: ``t`` (N,) s and named arrays of N rows; ``source``: the
    message type it came from."""

    t: np.ndarray
    values: dict[str, np.ndarray]
    source: str


@dataclass(slots=True)
class _Gathered:
    """Messages gathered for bulk conversion: their ``_index`` and their time (s), in arrival order."""

    rows: list[int] | np.ndarray = field(default_factory=list)
    times: list[float] | np.ndarray = field(default_factory=list)


def _select(columns: Columns, mtype: str, rows: np.ndarray) -> np.ndarray:
    """The rows of ``columns(mtype)`` whose ``_index`` is in ``rows`` (ascending): the array itself when
    that is all of them (no copy), else a copy of those rows."""
    all_rows = columns(mtype)
    if rows.size == all_rows.size:
        return all_rows
    return all_rows[np.searchsorted(all_rows["_index"], rows)]


def _field(columns: Columns, mtype: str, rows: np.ndarray, name: str) -> np.ndarray:
    """Field ``name`` of the rows of ``columns(mtype)`` whose ``_index`` is in ``rows`` (ascending): one
    field picked, not whole records (:func:`_select`)."""
    all_rows = columns(mtype)
    if rows.size == all_rows.size:
        return all_rows[name]
    return all_rows[name][np.searchsorted(all_rows["_index"], rows)]


def _xyz(cols: np.ndarray, names: tuple[str, str, str], scale: float = 1.0) -> np.ndarray:
    """(N, 3) float64 of three fields times ``scale`` (decode.py's ``_vec``, in bulk)."""
    return np.column_stack([cols[n].astype(np.float64) * scale for n in names]).reshape(-1, 3)


def _finite_rows(*arrays: np.ndarray) -> np.ndarray:
    """Rows where every value of every array is finite."""
    ok = np.ones(arrays[0].shape[0], dtype=bool)
    for a in arrays:
        ok &= np.isfinite(a).reshape(a.shape[0], -1).all(axis=1)
    return ok


def _euler_q(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions body -> NED of ZYX Euler angles in rad (NaN rows where an angle is not finite)."""
    q = quaternion.from_euler(roll, pitch, yaw).reshape(-1, 4)
    q[~_finite_rows(roll, pitch, yaw)] = np.nan
    return q


@njit(cache=True)
def _boot_clock(boot: np.ndarray, wall: np.ndarray, backstep: float, state: np.ndarray, t: np.ndarray,
                offset: np.ndarray, now: np.ndarray, reboot: np.ndarray) -> None:
    """``decode._BootClock.observe`` over a run of one vehicle's messages in arrival order.

    boot: s, each message's boot-clock reading (NaN: it carries none); wall: s, its receive time; state:
    the clock's (offset, boot, now, receive time of now), read and left updated (the clock has read one
    message). Fills per message: ``t`` (its time on the monotonic base: the clock's ``now`` for a message
    without a reading), the ``offset`` and ``now`` after it, and ``reboot`` (the clock's ``now`` before a
    reboot detected at that message, else NaN)."""
    off, last_boot, latest, latest_wall = state[0], state[1], state[2], state[3]
    for i in range(boot.shape[0]):
        b = boot[i]
        reboot[i] = np.nan
        if np.isnan(b):
            t[i] = latest
        else:
            if b < last_boot - backstep:
                gap = wall[i] - latest_wall
                step = 1e-3 if 1e-3 > gap else gap  # (Python's max(gap, 1e-3), NaN included)
                off = latest + step - b
                reboot[i] = latest
                last_boot = b
            elif b > last_boot:
                last_boot = b
            ti = b + off
            if ti > latest:
                latest, latest_wall = ti, wall[i]
            t[i] = ti
        offset[i], now[i] = off, latest
    state[0], state[1], state[2], state[3] = off, last_boot, latest, latest_wall


class _BlockBuilder:
    """Shared by both decoders: the gate's rules in bulk (module docstring)."""

    rejected: Any  # Counter[str] of the decoder

    def _reject(self, stream: str, reason: str, count: int) -> None:
        if count:
            self.rejected[f"{stream}:{reason}"] += count

    def _admit(self, blocks: dict[str, Block], stream: str, source: str, t: np.ndarray,
               values: dict[str, np.ndarray]) -> None:
        """Gate the candidate records (t, values) of ``stream`` and store the admitted ones."""
        finite = _finite_rows(t, *values.values())
        self._reject(stream, "non_finite", int((~finite).sum()))
        tf = t[finite]
        before = np.concatenate([[-np.inf], np.maximum.accumulate(tf)[:-1]]) if tf.size else tf
        later = tf > before
        self._reject(stream, "repeat", int((tf == before).sum()))
        self._reject(stream, "time_not_increasing", int((tf < before).sum()))
        keep = np.flatnonzero(finite)[later]
        blocks[stream] = Block(t[keep], {k: v[keep] for k, v in values.items()}, source)


class ColumnarMavlinkDecoder(MavlinkDecoder, _BlockBuilder):
    """A :class:`~backend.link.decode.MavlinkDecoder` fed pymavlink-like views that carry ``_index``
    (their row in ``columns(type)``); high-rate types are gathered and converted by :meth:`blocks`. The
    IMU messages form one gathering in arrival order: the IMU stream may switch message type."""

    GATHERED = (*IMU_PREFERENCE, "SCALED_PRESSURE", "ATTITUDE", "AHRS2", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
                "SIMSTATE", "VFR_HUD")

    def __init__(self, settings: MavlinkDecoderSettings | None = None) -> None:
        super().__init__(settings or MavlinkDecoderSettings())
        self._gathered_types = frozenset(self.GATHERED)
        self.gathered: dict[str, _Gathered] = {}
        self._imu_types: list[int] | np.ndarray = []  # the type of each gathered IMU message (IMU_PREFERENCE index)
        for name in self.GATHERED:
            self._handlers[name] = self._gather_imu if name in IMU_PREFERENCE else self._gather

    def decode(self, msg: Any) -> list[Record]:
        """``MavlinkDecoder.decode``, with a short way for a gathered message of the vehicle once it is known:
        the same checks and clock (``_decode``'s: reading, observe, a ``Reboot`` record when the clock went
        back), without the general dispatch - most of a log's messages take it."""
        mtype = msg.get_type()
        gather = self._handlers.get(mtype) if self._ready and mtype in self._gathered_types else None
        if gather is None:
            return super().decode(msg)
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self.vehicle:
            self.ignored[msg.get_srcSystem()] += 1
            return []
        boot = _clock_reading(msg, mtype)
        reboots = len(self._clock.reboots)
        t = self._clock.observe(boot, msg._timestamp) if boot is not None else self._clock.now
        out: list[Record] = [Reboot(t, self.vehicle[0])] if len(self._clock.reboots) > reboots else []
        gather(msg, mtype, out, t)
        return out

    @classmethod
    @functools.cache
    def per_message_types(cls) -> frozenset[str]:
        """The message types the decoder still converts one by one (the handled ones not gathered)."""
        return frozenset(cls()._handlers) - set(cls.GATHERED)

    def _gather(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        g = self.gathered.setdefault(mtype, _Gathered())
        g.rows.append(msg._index)
        g.times.append(t)

    def read(self, frames: tlog_columns.TlogColumns, fields_of: Callable[[str], tuple[str, ...]],
             progress: Callable[[float], None]) -> list[Record]:
        """The records of a whole framed .tlog, gathering the high-rate types for :meth:`blocks`.

        Messages are decoded one by one (views carrying ``fields_of(type)``) until the vehicle and its clock
        are known; the rest in bulk, with the same outcome as decoding each: BAD_DATA and other sources
        counted, the boot clock run over the vehicle's messages (:func:`_boot_clock`, a ``Reboot`` record
        where it went back), the IMU source chosen (per message only when another IMU type than the chosen
        one arrives), the gathered types' rows and times taken as they are, and only the per-message types'
        messages made into views for their handlers (with the clock as it stood at each). A decoder reads
        one log: after the bulk part its IMU chooser has not seen the messages taken in bulk.
        ``progress`` gets the fraction of the messages done."""
        out: list[Record] = []
        n = int(frames.kind.size)
        start = n
        for i, msg in enumerate(tlog_columns.iter_messages(frames, fields_of)):
            out.extend(self.decode(msg))
            if i % PROGRESS_EVERY == 0:
                progress(i / max(n, 1))
            if self._ready:
                start = i + 1
                break
        if start < n:
            self._read_in_bulk(frames, fields_of, start, out, progress)
        progress(1.0)
        return out

    def _read_in_bulk(self, frames: tlog_columns.TlogColumns, fields_of: Callable[[str], tuple[str, ...]],
                      start: int, out: list[Record], progress: Callable[[float], None]) -> None:
        """Messages ``start``.. of ``frames`` once the decoder is ready (:meth:`read`), records into ``out``;
        ``progress``: the fraction of the file's messages done, at each message decoded one by one."""
        kind, sysid = frames.kind[start:], frames.sysid[start:]
        bad = kind == tlog_columns.KIND_BAD
        if bad.any():
            self.rejected["link:bad_data"] += int(bad.sum())
        mine = ~bad & (sysid == self.vehicle[0]) & (frames.compid[start:] == self.vehicle[1])
        ids, counts = np.unique(sysid[~bad & ~mine], return_counts=True)
        for ident, count in zip(ids.tolist(), counts.tolist(), strict=True):
            self.ignored[ident] += count
        rows = start + np.flatnonzero(mine)  # the vehicle's messages (frame rows)
        known = frames.kind[rows] == tlog_columns.KIND_MESSAGE
        msgid = frames.msgid[rows]
        boot = np.full(rows.size, np.nan)  # s, each message's clock reading (_clock_reading's rule)
        at: dict[str, np.ndarray] = {}  # type -> its messages' positions in ``rows``
        layouts = tlog_columns.dialect()
        for ident in np.unique(msgid[known]).tolist():
            mtype = layouts[ident].name
            at[mtype] = np.flatnonzero(known & (msgid == ident))
            names = frames.columns(mtype).dtype.names
            if "time_boot_ms" in names:
                boot[at[mtype]] = _field(frames.columns, mtype, rows[at[mtype]], "time_boot_ms") * 1e-3
            elif mtype in ("RAW_IMU", "HIGHRES_IMU"):
                s = _field(frames.columns, mtype, rows[at[mtype]], "time_usec") * 1e-6
                boot[at[mtype]] = np.where((s > 0.0) & (s < MAX_BOOT_S), s, np.nan)
        clock = self._clock  # (set by the message that made the decoder ready: it holds a reading and a time)
        state = np.array([clock.offset, clock.boot, clock.now, clock._wall], dtype=np.float64)
        t, offset, now, reboot = (np.empty(rows.size) for _ in range(4))
        _boot_clock(boot, frames.timestamp[rows], clock.backstep, state, t, offset, now, reboot)
        reboots = np.flatnonzero(~np.isnan(reboot))
        clock.reboots.extend(reboot[reboots].tolist())
        self._gather_imu_in_bulk(frames, rows, at, t)
        for mtype in self._gathered_types.intersection(at).difference(IMU_PREFERENCE):
            g = self.gathered.setdefault(mtype, _Gathered())
            g.rows = np.concatenate([np.asarray(g.rows, dtype=np.int64), rows[at[mtype]]])
            g.times = np.concatenate([np.asarray(g.times, dtype=np.float64), t[at[mtype]]])
        # the per-message types: views for their handlers, in order, each after the Reboot records before it
        per_message = self.per_message_types().intersection(at)
        parts = {m: (_select(frames.columns, m, rows[at[m]]), tlog_columns.message_view_class(m, fields_of(m)))
                 for m in per_message}
        positions = np.sort(np.concatenate([at[m] for m in per_message])) if parts else np.empty(0, np.int64)
        pending = reboots.tolist()[::-1]  # (a stack: the next reboot last)
        total = max(int(frames.kind.size), 1)
        for msg, p in zip(iter_views(total, parts), positions.tolist(), strict=True):
            progress(int(rows[p]) / total)
            while pending and pending[-1] <= p:
                out.append(Reboot(float(t[pending.pop()]), self.vehicle[0]))
            clock.offset, clock.now = float(offset[p]), float(now[p])
            mtype = msg.get_type()
            self._handlers[mtype](msg, mtype, out, float(t[p]))
        out.extend(Reboot(float(t[r]), self.vehicle[0]) for r in reversed(pending))
        clock.offset, clock.boot, clock.now, clock._wall = state.tolist()

    def _gather_imu_in_bulk(self, frames: tlog_columns.TlogColumns, rows: np.ndarray, at: dict[str, np.ndarray],
                            t: np.ndarray) -> None:
        """``_gather_imu`` over the vehicle's IMU messages of :meth:`_read_in_bulk` (``rows``, positions ``at``
        by type, times ``t``): the first IMU's (instance 0) messages, the source chosen in arrival order."""
        types = [m for m in IMU_PREFERENCE if m in at]
        if not types:
            return
        first = []
        for mtype in types:
            if mtype in _IMU_WITH_INSTANCE:
                first.append(at[mtype][_field(frames.columns, mtype, rows[at[mtype]], "id") == 0])
            else:
                first.append(at[mtype])
        pos = np.concatenate(first)
        code = np.concatenate([np.full(p.size, k, dtype=np.int64) for k, p in enumerate(first)])
        order = np.argsort(pos, kind="stable")
        pos, code = pos[order], code[order]
        if self._imu_chooser is not None and any(m != self.imu_source and self._imu_allowed(m) for m in types):
            # another IMU type arrives: the choice, message by message
            take = np.array([self._takes_imu(types[c], x) for c, x in zip(code.tolist(), t[pos].tolist(),
                                                                           strict=True)], dtype=bool)
        else:  # only the chosen type (or a fixed source): no choice to make
            take = np.asarray(types)[code] == self.imu_source
            if take.any() and not self._imu_allowed(self.imu_source):
                self.rejected["imu:raw_imu_unscaled"] += int(take.sum())
                take[:] = False
        g = self.gathered.setdefault("imu", _Gathered())
        g.rows = np.concatenate([np.asarray(g.rows, dtype=np.int64), rows[pos[take]]])
        g.times = np.concatenate([np.asarray(g.times, dtype=np.float64), t[pos[take]]])
        codes = np.array([IMU_PREFERENCE.index(m) for m in types], dtype=np.int64)[code[take]]
        self._imu_types = np.concatenate([np.asarray(self._imu_types, dtype=np.int64), codes])

    def _gather_imu(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        """The source choice of ``MavlinkDecoder._imu`` (it must happen in order), then gather."""
        if not self._is_imu_stream(msg, mtype, t):
            return
        self._imu_types.append(IMU_PREFERENCE.index(mtype))
        self._gather(msg, "imu", out, t)

    def blocks(self, columns: Columns) -> dict[str, Block]:
        """Every gathered stream converted and gated (module docstring), by stream name."""
        out: dict[str, Block] = {}
        for mtype, g in self.gathered.items():
            rows, t = np.asarray(g.rows, dtype=np.int64), np.asarray(g.times, dtype=np.float64)
            if mtype == "imu":
                self._bulk_imu(out, columns, np.asarray(self._imu_types, dtype=np.int64), rows, t)
                continue
            getattr(self, "_bulk_" + mtype.lower())(out, mtype, _select(columns, mtype, rows), t)
        return out

    def _bulk_imu(self, out: dict[str, Block], columns: Columns, types: np.ndarray, rows: np.ndarray,
                  t: np.ndarray) -> None:
        n = t.size
        gyro, accel, mag = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        has_mag = np.ones(n, dtype=bool)
        for code in np.unique(types).tolist():
            mtype, mine = IMU_PREFERENCE[code], types == code
            c = _select(columns, mtype, rows[mine])
            if mtype == "HIGHRES_IMU":
                gyro[mine], accel[mine] = _xyz(c, ("xgyro", "ygyro", "zgyro")), _xyz(c, ("xacc", "yacc", "zacc"))
                mag[mine] = _xyz(c, ("xmag", "ymag", "zmag"))
                updated = c["fields_updated"]
                has_mag[mine] = (updated == 0) | (updated & HIGHRES_MAG_UPDATED == HIGHRES_MAG_UPDATED)
            else:
                gyro[mine] = _xyz(c, ("xgyro", "ygyro", "zgyro"), 1e-3)
                accel[mine] = _xyz(c, ("xacc", "yacc", "zacc"), G_PER_MILLI_G)
                mag[mine] = _xyz(c, ("xmag", "ymag", "zmag"), 1e-3)
        source = IMU_PREFERENCE[int(types[0])]
        moving = (accel != 0.0).any(axis=1)
        self._reject("imu", "zero", int((~moving).sum()))
        self._admit(out, "imu", source, t[moving], {"gyro": gyro[moving], "accel": accel[moving]})
        field_ = (mag != 0.0).any(axis=1)
        self._reject("mag", "zero", int((has_mag & ~field_).sum()))
        keep = has_mag & field_
        self._admit(out, "mag", source, t[keep], {"field": mag[keep]})

    def _bulk_scaled_pressure(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        press = c["press_abs"].astype(np.float64)
        zero = press <= 0.0  # (NaN goes on to the gate)
        self._reject("baro", "zero", int(zero.sum()))
        keep = ~zero
        self._admit(out, "baro", mtype, t[keep], {"pressure": press[keep] * 100.0,
                                                  "temperature": c["temperature"][keep] * 0.01})

    def _bulk_attitude(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        q = _euler_q(c["roll"].astype(np.float64), c["pitch"].astype(np.float64), c["yaw"].astype(np.float64))
        self._admit(out, f"attitude:{mtype}", mtype, t, {"q": q})

    _bulk_ahrs2 = _bulk_attitude

    def _bulk_global_position_int(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        unset = (np.abs(c["lat"]) < NULL_ISLAND_DEGE7) & (np.abs(c["lon"]) < NULL_ISLAND_DEGE7)
        self._reject("position", "unset", int(unset.sum()))
        c, t = c[~unset], t[~unset]
        lla = np.column_stack([c["lat"] * 1e-7, c["lon"] * 1e-7, c["alt"] * 1e-3]).reshape(-1, 3)
        self._admit(out, "position", mtype, t, {"lla": lla, "vel": _xyz(c, ("vx", "vy", "vz"), 0.01)})

    def _bulk_local_position_ned(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        self._admit(out, "local", mtype, t, {"pos": _xyz(c, ("x", "y", "z")), "vel": _xyz(c, ("vx", "vy", "vz"))})

    def _bulk_simstate(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        q = _euler_q(c["roll"].astype(np.float64), c["pitch"].astype(np.float64), c["yaw"].astype(np.float64))
        lat, lon = c["lat"] * 1e-7, c["lng"] * 1e-7
        self._admit(out, "truth", mtype, t, {"q": q, "lat": lat, "lon": lon})

    def _bulk_vfr_hud(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        self._admit(out, "throttle", mtype, t, {"throttle": c["throttle"] * 0.01})


class ColumnarDataflashDecoder(DataflashDecoder, _BlockBuilder):
    """A :class:`~backend.link.decode.DataflashDecoder` over a whole indexed log (:meth:`read`).

    The gathered (high-rate) types are never fed one by one: their instance filter (I = 0, C = 0) and time
    (TimeUS / 1e6, else TimeMS / 1e3) are taken in bulk, as ``decode`` and ``_time`` take them. The other
    types (GPS, GPA, PARM, MSG) go through the per-message handlers in file order, each after the
    decoder's running "latest time" (used by records without a time) has been brought to what the
    gathered records before it set, and after the EKF core choice the first EKF record would have made
    (an AHRS_EKF_TYPE parameter logged before it chooses instead, as in ``_parm``)."""

    GATHERED = ("IMU", "MAG", "BARO", "ATT", "AHR2", *EKF_SOURCES, "SIM", "SIM2")

    def __init__(self, settings: DataflashDecoderSettings | None = None) -> None:
        super().__init__(settings or DataflashDecoderSettings())
        self.gathered: dict[str, _Gathered] = {}

    def read(self, index: Any, progress: Callable[[float], None]) -> list[Record]:
        """The records of the per-message types of ``index`` (a
        :class:`~backend.link.dataflash_columns.DataflashColumns`), gathering the others for :meth:`blocks`;
        ``progress`` gets the fraction of the file's records done. Call ``finish()`` after."""
        timed: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # gathered type -> (kept rows' _index, t)
        per_message = [t for t in self.MESSAGE_TYPES if t not in self.GATHERED and index.rows_of(t).size]
        for mtype in self.GATHERED:
            cols = index.columns(mtype)
            names = cols.dtype.names
            if not cols.size:
                continue
            if "TimeUS" not in names and "TimeMS" not in names:  # (a time from the others: one by one)
                per_message.append(mtype)
                continue
            keep = np.ones(cols.size, dtype=bool)
            for instance in ("I", "C"):
                if instance in names:
                    keep &= cols[instance] == 0
            t = cols["TimeUS"] * 1e-6 if "TimeUS" in names else cols["TimeMS"] * 1e-3
            timed[mtype] = (cols["_index"][keep], np.asarray(t[keep], dtype=np.float64))
        at = np.concatenate([p for p, _ in timed.values()]) if timed else np.empty(0, dtype=np.int64)
        order = np.argsort(at, kind="stable")
        at = at[order]
        latest = np.maximum.accumulate(np.concatenate([t for _, t in timed.values()])[order]) if timed else at
        ekf = [(int(p[0]), m) for m, (p, _) in timed.items() if m in EKF_SOURCES and p.size]
        first_ekf = min(ekf) if ekf else None
        parts = {m: (index.columns(m), view_class(m, ("_index", *(k for k in index.columns(m).dtype.names
                                                                  if not k.startswith("_")))))
                 for m in per_message}
        # per message (iter_views gives them in file order): the latest time the gathered records before it set
        rows = np.sort(np.concatenate([cols["_index"] for cols, _ in parts.values()])) if parts else at
        latest_before = np.concatenate([[-np.inf], latest])[np.searchsorted(at, rows)]
        out: list[Record] = []
        total = max(int(index.types.size), 1)
        for i, (msg, t_before) in enumerate(zip(iter_views(int(index.types.size), parts), latest_before.tolist(),
                                                strict=True)):
            self._t = max(self._t, t_before)
            if first_ekf is not None and self.ekf_source is None and msg._index > first_ekf[0]:
                self.ekf_source = first_ekf[1]
            out.extend(self.decode(msg))
            if i % PROGRESS_EVERY == 0:
                progress(msg._index / total)
        if first_ekf is not None and self.ekf_source is None:
            self.ekf_source = first_ekf[1]
        for mtype, (rows, t) in timed.items():
            if mtype not in EKF_SOURCES or mtype == self.ekf_source:
                self.gathered[mtype] = _Gathered(rows, t)
        return out

    def blocks(self, columns: Columns) -> dict[str, Block]:
        """Every gathered stream converted and gated (module docstring), by stream name."""
        out: dict[str, Block] = {}
        for mtype, g in self.gathered.items():
            if not len(g.rows):
                continue
            cols = _select(columns, mtype, np.asarray(g.rows, dtype=np.int64))
            kind = "ekf" if mtype in EKF_SOURCES else "attitude" if mtype in ("ATT", "AHR2") else mtype.lower()
            getattr(self, "_bulk_" + kind)(out, mtype, cols, np.asarray(g.times, dtype=np.float64))
        return out

    def _bulk_imu(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        self._admit(out, "imu", mtype, t, {"gyro": _xyz(c, ("GyrX", "GyrY", "GyrZ")),
                                           "accel": _xyz(c, ("AccX", "AccY", "AccZ"))})

    def _bulk_mag(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        field_ = _xyz(c, ("MagX", "MagY", "MagZ"), 1e-3)
        nonzero = (field_ != 0.0).any(axis=1)
        self._reject("mag", "zero", int((~nonzero).sum()))
        self._admit(out, "mag", mtype, t[nonzero], {"field": field_[nonzero]})

    def _bulk_baro(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        press = c["Press"].astype(np.float64)
        zero = press <= 0.0
        self._reject("baro", "zero", int(zero.sum()))
        keep = ~zero
        self._admit(out, "baro", mtype, t[keep], {"pressure": press[keep],
                                                  "temperature": c["Temp"][keep].astype(np.float64)})

    def _bulk_attitude(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        q = _euler_q(np.radians(c["Roll"]), np.radians(c["Pitch"]), np.radians(c["Yaw"]))
        self._admit(out, f"attitude:{mtype}", mtype, t, {"q": q})

    def _bulk_ekf(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        self._admit(out, "local", mtype, t, {"pos": _xyz(c, ("PN", "PE", "PD")), "vel": _xyz(c, ("VN", "VE", "VD"))})

    def _bulk_sim(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        if "Q1" in c.dtype.names:  # (a quaternion per row, as decode.py normalises it: a few per second)
            q = np.array([_unit_q(*row) for row in zip(*(c[k].tolist() for k in ("Q1", "Q2", "Q3", "Q4")),
                                                        strict=True)]).reshape(-1, 4)
        else:
            q = _euler_q(np.radians(c["Roll"]), np.radians(c["Pitch"]), np.radians(c["Yaw"]))
        lla = np.column_stack([c[k].astype(np.float64) for k in ("Lat", "Lng", "Alt")]).reshape(-1, 3)
        self._admit(out, "truth", mtype, t, {"q": q, "lat": lla[:, 0], "lon": lla[:, 1], "alt": lla[:, 2]})

    def _bulk_sim2(self, out: dict[str, Block], mtype: str, c: np.ndarray, t: np.ndarray) -> None:
        self._admit(out, "truth_local", mtype, t, {"pos": _xyz(c, ("PN", "PE", "PD")),
                                                   "vel": _xyz(c, ("VN", "VE", "VD"))})


__all__ = ["Block", "ColumnarDataflashDecoder", "ColumnarMavlinkDecoder"]
