"""The decoders of :mod:`backend.link.decode` over columnar logs: high-rate streams converted in bulk.

:class:`ColumnarMavlinkDecoder` and :class:`ColumnarDataflashDecoder` are the per-message decoders with
their high-rate messages (IMU, barometer, attitude, positions, truth) *gathered* instead of converted:
each such message still passes through ``decode()`` - so the vehicle, its boot clock across reboots, the
IMU source, sensor instances and the EKF core are chosen exactly as for a live link - and its handler
records only (row, time). :meth:`blocks` then converts every gathered stream at once with numpy, with the
units of decode.py (its constants) and the gate's rules: a record with a non-finite number is rejected
("non_finite"), then one whose time is not later than the last admitted on its stream ("repeat" when
equal, "time_not_increasing" when earlier) - for a stream fed in order this is ``t > running max of the
earlier finite times``. Counts go to the decoder's ``rejected`` under the same "stream:reason" keys.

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

from backend.link.decode import (
    EKF_SOURCES,
    G_PER_MILLI_G,
    HIGHRES_MAG_UPDATED,
    IMU_PREFERENCE,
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
        self._imu_types: list[str] = []  # the type of each gathered IMU message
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

    def _gather_imu(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        """The source choice of ``MavlinkDecoder._imu`` (it must happen in order), then gather."""
        if not self._is_imu_stream(msg, mtype, t):
            return
        self._imu_types.append(mtype)
        self._gather(msg, "imu", out, t)

    def blocks(self, columns: Columns) -> dict[str, Block]:
        """Every gathered stream converted and gated (module docstring), by stream name."""
        out: dict[str, Block] = {}
        for mtype, g in self.gathered.items():
            rows, t = np.asarray(g.rows, dtype=np.int64), np.asarray(g.times, dtype=np.float64)
            if mtype == "imu":
                self._bulk_imu(out, columns, np.asarray(self._imu_types), rows, t)
                continue
            getattr(self, "_bulk_" + mtype.lower())(out, mtype, _select(columns, mtype, rows), t)
        return out

    def _bulk_imu(self, out: dict[str, Block], columns: Columns, types: np.ndarray, rows: np.ndarray,
                  t: np.ndarray) -> None:
        n = t.size
        gyro, accel, mag = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        has_mag = np.ones(n, dtype=bool)
        for mtype in np.unique(types).tolist():
            mine = types == mtype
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
        source = str(types[0])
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
            if i % 4096 == 0:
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
