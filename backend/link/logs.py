"""Whole flight logs -> :class:`FlightLog`: the sensor streams as columns, the vehicle's own estimate, truth.

``read_log(path, progress)`` reads a MAVLink telemetry log (.tlog), an ArduPilot DataFlash log (.bin),
a PX4 ULog (.ulg), or a gzip of any of them (decompressed to a temporary file, since the readers map or
read files; in ``ReadLimits.temp_dir``, named by :mod:`backend.link.scratch` so that a later start removes
it if this process dies first). The format is chosen by content (gzip 1f 8b, ULog "ULog" magic, DataFlash A3 95,
a tlog's MAVLink start byte FE/FD after its 8-byte timestamp), then by extension.

.tlog and .bin are read by the columnar readers (:mod:`backend.link.tlog_columns`,
:mod:`backend.link.dataflash_columns`: the whole file framed or indexed at once, one structured array
per message type) and decoded by :mod:`backend.link.columnar` - the decoders of
:mod:`backend.link.decode` (units are converted there), with the high-rate streams converted in bulk.
``read_log(path, reference=True)`` reads them with pymavlink one message at a time instead (the
reference the columnar path is tested equal to; also the fallback for a dialect the columnar reader
cannot lay out). ULog is read by pyulog. The records are gathered into columns:

* ``sensors`` - :class:`~estimators.samples.SensorLog`, time-ordered per stream, ``t`` in s on the log's
  own boot clock (DataFlash TimeUS/1e6 or TimeMS/1e3, MAVLink time_boot_ms/1e3 kept monotonic across a
  reboot by an offset - see :class:`~backend.link.decode.MavlinkDecoder` - ULog timestamp/1e6). Only
  3D fixes (fix_type >= 3) are in its GPS columns (the columns carry no fix type).
* ``onboard`` - the vehicle's estimate (:class:`StateColumns`): attitude from the first present of
  ``ATTITUDE_PREFERENCE``; global position from GLOBAL_POSITION_INT; local NED position from
  LOCAL_POSITION_NED / the EKF's XKF1, NKF1 or EKF1 / vehicle_local_position.
* ``truth`` - SITL SIMSTATE, or DataFlash SIM + SIM2; None for a real flight.

Bad files raise :class:`LogError` (a ValueError) naming the file and how far it was read: empty, not a
log (for a .tlog: no MAVLink message in its first ``TLOG_PROBE_BYTES``), no vehicle (a tlog without an
autopilot's HEARTBEAT), no IMU data. Hostile files get bounded work (:class:`ReadLimits`): a .gz is
refused, while it is inflated, once its output passes ``max_unpacked`` bytes, ``max_ratio`` times its own
size (no flight log is that compressible: a gzip bomb is) or the free disk space less ``disk_margin``.
Memory and time are bounded by reading in a child process (:mod:`backend.link.log_process`).

A cut file keeps what was read before the cut: the log comes back with ``truncated_at`` (byte offset; of
the decompressed stream for a .gz) and a ``note``, unless nothing usable was read.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import io
import re
import shutil
import zlib
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import DFReader, mavutil

from backend.link import dataflash_columns, tlog_columns
from backend.link.columnar import PROGRESS_EVERY, Block, ColumnarDataflashDecoder, ColumnarMavlinkDecoder
from backend.link.decode import (
    AUTOPILOT_ARDUPILOT,
    AUTOPILOT_PX4,
    GCS_CLOCK,
    ArmingChange,
    AvailableMode,
    CommandAck,
    CurrentMode,
    DataflashDecoder,
    Declination,
    Heartbeat,
    MagCalProgress,
    MagCalReport,
    MavlinkDecoder,
    ModeChange,
    OnboardAttitude,
    OnboardLocal,
    OnboardPosition,
    Parameter,
    Reboot,
    Record,
    StatusText,
    TruthState,
    UlogDecoder,
    UtcTime,
    mavlink,
    ulog_firmware,
)
from backend.link.scratch import default_temp_dir, scratch_path
from estimators.samples import BaroSample, GpsSample, ImuSample, MagSample, SensorLog, ThrottleSample

FloatArray = np.ndarray
Progress = Callable[[float], None]

GZIP_MAGIC = b"\x1f\x8b"
ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95"
MAVLINK_START = (0xFE, 0xFD)  # MAVLink 1 / 2 start bytes
FORMAT_OF_SUFFIX = {".tlog": "tlog", ".bin": "dataflash", ".ulg": "ulog"}
ATTITUDE_PREFERENCE = ("ATTITUDE_QUATERNION", "ATTITUDE", "ATT", "vehicle_attitude", "AHRS2", "AHR2")
FIRMWARE_PATTERN = re.compile(r"^(APM:\w+|Ardu\w+|PX4\w*)\s+V?\d")  # "ArduPlane V4.7.0-dev (2598e9d4)"
# A DataFlash log has no HEARTBEAT: its vehicle type from the firmware name ("ArduPlane", "APM:Copter")
ARDUPILOT_MAV_TYPES = {"plane": 1, "copter": 2, "heli": 4, "rover": 10, "sub": 12, "blimp": 7}


def ardupilot_mav_type(firmware: str | None) -> int | None:
    """The MAV_TYPE of an ArduPilot firmware name (fixed wing for ArduPlane, quadrotor for ArduCopter...),
    None when unknown."""
    if firmware is None:
        return None
    name = firmware.split()[0].lower().removeprefix("apm:").removeprefix("ardu")
    return ARDUPILOT_MAV_TYPES.get(name)
MIN_FIX_TYPE = 3  # 3D fixes in the SensorLog GPS columns
GZIP_CHUNK = 1 << 20  # bytes: read, and inflated at most at once
GZIP_WBITS = zlib.MAX_WBITS | 16  # zlib: expect a gzip header and trailer
DISK_CHECK_EVERY = 64 << 20  # bytes written between free-space checks while inflating
TLOG_PROBE_BYTES = 1 << 20  # a .tlog without one valid MAVLink message in these first bytes is not one
MIB = 1 << 20
GIB = 1 << 30
ULOG_READ_FACTOR = 4  # pyulog reads a ULog about once (twice with appended data): more is a loop on damage
# UtcTime sources in order of preference: the vehicle's system clock, its GPS receiver's time, then (a .tlog
# without either) the GCS's arrival times
UTC_PREFERENCE = ("SYSTEM_TIME", "GPS_RAW_INT", "GPS", "vehicle_gps_position", GCS_CLOCK)


class LogError(ValueError):
    """A file that gives no usable flight log; the message names the file and how far it was read."""


@dataclass(frozen=True, slots=True)
class ReadLimits:
    """Bounds on the work a log may ask for (see the module docstring).

    max_unpacked: bytes a .gz may decompress to; max_ratio: decompressed / compressed size beyond which a
    .gz is refused; disk_margin: bytes of free disk space a decompression must leave; temp_dir: where a .gz
    is decompressed (created when missing).
    """

    max_unpacked: int = 4 * GIB
    max_ratio: float = 100.0
    disk_margin: int = 1 * GIB
    temp_dir: Path = field(default_factory=default_temp_dir)


@dataclass(slots=True)
class StateColumns:
    """A state estimate (onboard or truth) as columns; each group has its own time vector (s).

    att_t (N,), q (N, 4) body FRD -> NED scalar first; global_t (M,), lla (M, 3) lat deg, lon deg,
    alt m AMSL (NaN altitude where the source carries none: SIMSTATE), global_vel (M, 3) NED m/s (NaN
    where the source carries none); local_t (K,), pos_ned (K, 3) m about the source's origin, vel_ned
    (K, 3) m/s. ``*_source`` names the message each group came from ("" when the group is empty).
    """

    att_t: FloatArray = field(default_factory=lambda: np.empty(0))
    q: FloatArray = field(default_factory=lambda: np.empty((0, 4)))
    att_source: str = ""
    global_t: FloatArray = field(default_factory=lambda: np.empty(0))
    lla: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    global_vel: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    global_source: str = ""
    local_t: FloatArray = field(default_factory=lambda: np.empty(0))
    pos_ned: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    vel_ned: FloatArray = field(default_factory=lambda: np.empty((0, 3)))
    local_source: str = ""


@dataclass(frozen=True, slots=True)
class VehicleInfo:
    """Who flew: MAVLink system/component id, MAV_TYPE, MAV_AUTOPILOT (None where the log does not say)
    and the firmware's own version string."""

    sysid: int | None = None
    compid: int | None = None
    mav_type: int | None = None
    autopilot: int | None = None
    firmware: str | None = None


@dataclass(slots=True)
class FlightLog:
    """One flight log, decoded (see the module docstring).

    declination: rad east positive, the vehicle's own (SENSOR_OFFSETS, else COMPASS_DEC / EKF2_MAG_DECL);
    None if absent or if COMPASS_AUTODEC computed it onboard without logging it (COMPASS_DEC 0);
    params: the last value of every parameter; sysids: every MAVLink system id seen; messages: count by
    message type (DataFlash: every type in the file; ULog: the topics read); rejected: records dropped by
    the decoders, by "stream:reason"; reboots: times (s) of the last message before each reboot;
    modes: the vehicle's mode changes in time order (the first is the mode it started in: a MAVLink log's from
    its HEARTBEATs' custom_mode, a DataFlash log's MODE records, a ULog's vehicle_status nav_state); arming: its
    arming changes (HEARTBEAT armed flag; DataFlash EV / ARM; ULog arming_state), a repeat of the same state
    left out.

    utc_offset: s, Unix time (UTC) minus the log's time base, so that log time t was UTC ``t + utc_offset``
    (:meth:`utc`); None when the log carries no UTC. It is the median over the :class:`UtcTime` readings of
    the first present source of ``UTC_PREFERENCE`` (``utc_source``): the vehicle's SYSTEM_TIME, a Unix
    GPS_RAW_INT time_usec, DataFlash GPS week and ms of week, ULog vehicle_gps_position time_utc_usec; for a
    .tlog without any of them, "GCS": its HEARTBEATs' arrival times (the recording GCS's clock). Good to the
    reporting delay, ~0.1-0.3 s, where the boot clock keeps time: one that runs at another rate is mapped
    to within its drift (the Erle PXF plane's runs 7.7 % slow: +-32 s over its 768 s), and readings before a
    reboot to within the reboot's unlogged time (the SITL flight tlog's: 1.8 s). A simulator's UTC is its
    simulated clock (ArduPilot SITL: the host's date at its start, then running at SIM_SPEEDUP).
    """

    source: Path
    format: str  # "tlog" | "dataflash" | "ulog"
    compressed: bool
    sensors: SensorLog
    onboard: StateColumns
    truth: StateColumns | None
    declination: float | None
    params: dict[str, float]
    sysids: list[int]
    vehicle: VehicleInfo
    messages: dict[str, int]
    rejected: dict[str, int]
    status: list[StatusText]
    reboots: list[float]
    truncated_at: int | None = None
    note: str | None = None
    modes: list[ModeChange] = field(default_factory=list)
    arming: list[ArmingChange] = field(default_factory=list)
    utc_offset: float | None = None
    utc_source: str | None = None

    @property
    def duration(self) -> float:
        """s spanned by the IMU stream."""
        t = self.sensors.imu_t
        return float(t[-1] - t[0]) if t.size else 0.0

    def utc(self, t: float) -> dt.datetime | None:
        """The UTC date and time (aware) of log time ``t`` s, None when the log carries no UTC."""
        if self.utc_offset is None:
            return None
        return dt.datetime.fromtimestamp(float(t) + self.utc_offset, dt.UTC)


class _Progress:
    """Maps a reader's own fraction onto [lo, hi] of the caller's progress bar, at most every 1 %."""

    def __init__(self, callback: Progress | None, lo: float, hi: float) -> None:
        self.callback, self.lo, self.hi = callback, lo, hi
        self._last = -1.0

    def __call__(self, fraction: float) -> None:
        value = self.lo + (self.hi - self.lo) * min(max(fraction, 0.0), 1.0)
        if self.callback is not None and (value - self._last >= 0.01 or fraction >= 1.0):
            self._last = value
            self.callback(value)


# --------------------------------------------------------------------------- records -> columns
def _times(records: list[Any]) -> FloatArray:
    return np.array([r.t for r in records], dtype=np.float64)


def _rows(records: list[Any], name: str, width: int) -> FloatArray:
    return np.array([getattr(r, name) for r in records], dtype=np.float64).reshape(-1, width)


class _Assembler:
    """Gathers decoder records into the FlightLog's columns."""

    def __init__(self) -> None:
        self.imu: list[ImuSample] = []
        self.mag: list[MagSample] = []
        self.baro: list[BaroSample] = []
        self.gps: list[GpsSample] = []
        self.throttle: list[ThrottleSample] = []
        self.attitude: dict[str, list[OnboardAttitude]] = {}
        self.position: list[OnboardPosition] = []
        self.local: list[OnboardLocal] = []
        self.truth: list[TruthState] = []
        self.params: dict[str, float] = {}
        self.declinations: dict[str, float] = {}  # rad, by the message or parameter that gave it
        self.status: list[StatusText] = []
        self.heartbeats: list[Heartbeat] = []
        self.modes: list[ModeChange] = []
        self.arming: list[ArmingChange] = []
        self.utc: list[UtcTime] = []
        self.blocks: dict[str, Block] = {}
        self._add: dict[type, Callable[[Any], None]] = {
            ImuSample: self.imu.append, MagSample: self.mag.append, BaroSample: self.baro.append,
            GpsSample: self.gps.append, ThrottleSample: self.throttle.append,
            OnboardAttitude: lambda r: self.attitude.setdefault(r.source, []).append(r),
            OnboardPosition: self.position.append, OnboardLocal: self.local.append, TruthState: self.truth.append,
            Parameter: self._parameter, Declination: self._declination, StatusText: self.status.append,
            Heartbeat: self.heartbeats.append,  # modes and arming (the vehicle's identity comes from the decoder)
            Reboot: lambda r: None,  # the decoder keeps one time base across it; the batch pipeline re-anchors
            # answers to a GCS's commands and requests (a tlog keeps them): not part of the flight's data (its
            # modes are the HEARTBEATs')
            CommandAck: lambda r: None, MagCalProgress: lambda r: None, MagCalReport: lambda r: None,
            AvailableMode: lambda r: None, CurrentMode: lambda r: None,
            ModeChange: self.modes.append, ArmingChange: self.arming.append, UtcTime: self.utc.append,
        }

    def add(self, records: Iterable[Record]) -> None:
        for r in records:
            self._add[type(r)](r)

    def _parameter(self, r: Parameter) -> None:
        self.params[r.name] = r.value

    def _declination(self, r: Declination) -> None:
        self.declinations[r.source] = r.declination

    def declination(self) -> float | None:
        """The declination the vehicle used: SENSOR_OFFSETS (reported in flight) over the parameters; a
        COMPASS_DEC of 0 with COMPASS_AUTODEC on is not a value (the vehicle computes its own, unlogged)."""
        d = self.declinations
        if "SENSOR_OFFSETS" in d:
            return d["SENSOR_OFFSETS"]
        if d.get("COMPASS_DEC") == 0.0 and self.params.get("COMPASS_AUTODEC", 0.0) != 0.0:
            return None
        return next(iter(d.values()), None)

    def add_blocks(self, blocks: dict[str, Block]) -> None:
        """Streams decoded in bulk (:mod:`backend.link.columnar`), by stream name; they replace the records
        of those streams (a stream comes either way, never both)."""
        self.blocks.update(blocks)

    def _block(self, stream: str) -> Block | None:
        """A stream as columns: the bulk-decoded one, else the one of the records gathered (None if empty)."""
        if stream in self.blocks:
            return self.blocks[stream]
        kind, _, source = stream.partition(":")
        if kind == "attitude":
            att = self.attitude.get(source, [])
            return Block(_times(att), {"q": _rows(att, "q", 4)}, source) if att else None
        records: list[Any] = {"imu": self.imu, "mag": self.mag, "baro": self.baro, "gps": self.gps,
                              "throttle": self.throttle, "position": self.position, "local": self.local,
                              "truth": [r for r in self.truth if r.pos_ned is None],
                              "truth_local": [r for r in self.truth if r.pos_ned is not None]}[stream]
        if stream == "gps":
            records = [g for g in records if g.fix_type >= MIN_FIX_TYPE]
        if not records:
            return None
        r0 = records[0]
        values: dict[str, FloatArray] = {}
        if isinstance(r0, ImuSample):
            values = {"gyro": _rows(records, "gyro", 3), "accel": _rows(records, "accel", 3)}
        elif isinstance(r0, MagSample):
            values = {"field": _rows(records, "field", 3)}
        elif isinstance(r0, BaroSample):
            values = {"pressure": _rows(records, "pressure", 1)[:, 0],
                      "temperature": _rows(records, "temperature", 1)[:, 0]}
        elif isinstance(r0, GpsSample):
            values = {"lla": np.array([[g.lat, g.lon, g.alt] for g in records]).reshape(-1, 3),
                      "vel": _rows(records, "vel_ned", 3),
                      "acc": np.array([[g.h_acc, g.v_acc, g.speed_acc] for g in records]).reshape(-1, 3)}
        elif isinstance(r0, ThrottleSample):
            values = {"throttle": _rows(records, "throttle", 1)[:, 0]}
        elif isinstance(r0, OnboardPosition):
            values = {"lla": np.array([[r.lat, r.lon, r.alt] for r in records]), "vel": _rows(records, "vel_ned", 3)}
        elif isinstance(r0, OnboardLocal) or stream == "truth_local":
            values = {"pos": _rows(records, "pos_ned", 3), "vel": _rows(records, "vel_ned", 3)}
        else:  # truth with an attitude and a position (SIMSTATE: no altitude)
            values = {"q": _rows(records, "q", 4), "lat": np.array([r.lat for r in records], dtype=np.float64),
                      "lon": np.array([r.lon for r in records], dtype=np.float64),
                      "alt": np.array([np.nan if r.alt is None else r.alt for r in records], dtype=np.float64)}
        return Block(_times(records), values, r0.source if hasattr(r0, "source") else "")

    def _empty(self, stream: str) -> Block:
        shapes = {"imu": {"gyro": 3, "accel": 3}, "mag": {"field": 3}, "baro": {"pressure": 0, "temperature": 0},
                  "gps": {"lla": 3, "vel": 3, "acc": 3}, "throttle": {"throttle": 0}}[stream]
        return Block(np.empty(0), {k: np.empty((0, w)) if w else np.empty(0) for k, w in shapes.items()}, "")

    def sensors(self) -> SensorLog:
        imu, mag, baro, gps, throttle = (self._block(s) or self._empty(s) for s in ("imu", "mag", "baro", "gps",
                                                                                      "throttle"))
        return SensorLog(
            imu_t=imu.t, gyro=imu.values["gyro"], accel=imu.values["accel"], mag_t=mag.t, mag=mag.values["field"],
            baro_t=baro.t, pressure=baro.values["pressure"], temperature=baro.values["temperature"],
            gps_t=gps.t, gps_lla=gps.values["lla"], gps_vel=gps.values["vel"], gps_acc=gps.values["acc"],
            throttle_t=throttle.t, throttle=throttle.values["throttle"])

    @property
    def imu_count(self) -> int:
        """IMU samples admitted."""
        block = self._block("imu")
        return 0 if block is None else int(block.t.size)

    def onboard(self) -> StateColumns:
        cols = StateColumns()
        sources = {*self.attitude, *(k.partition(":")[2] for k in self.blocks if k.startswith("attitude:"))}
        source = next((s for s in ATTITUDE_PREFERENCE if s in sources), None)
        if source is not None:
            att = self._block(f"attitude:{source}")
            cols.att_t, cols.q, cols.att_source = att.t, att.values["q"], source
        if (p := self._block("position")) is not None:
            cols.global_t, cols.global_source = p.t, p.source
            cols.lla, cols.global_vel = p.values["lla"], p.values["vel"]
        if (loc := self._block("local")) is not None:
            cols.local_t, cols.local_source = loc.t, loc.source
            cols.pos_ned, cols.vel_ned = loc.values["pos"], loc.values["vel"]
        return cols

    def truth_columns(self) -> StateColumns | None:
        truth, local = self._block("truth"), self._block("truth_local")
        if truth is None and local is None:
            return None
        cols = StateColumns()
        if truth is not None:
            v = truth.values
            cols.att_t, cols.q, cols.att_source = truth.t, v["q"], truth.source
            cols.global_t, cols.global_source = truth.t, truth.source
            cols.lla = np.column_stack([v["lat"], v["lon"], v.get("alt", np.full(truth.t.size, np.nan))])
            cols.global_vel = np.full((truth.t.size, 3), np.nan)
        if local is not None:
            cols.local_t, cols.local_source = local.t, local.source
            cols.pos_ned, cols.vel_ned = local.values["pos"], local.values["vel"]
        return cols

    def mode_history(self, sysid: int | None) -> tuple[list[ModeChange], list[ArmingChange]]:
        """The changes of mode and of arming (FlightLog ``modes``, ``arming``): the DataFlash records, or those
        the HEARTBEATs of vehicle ``sysid`` show, in time order; repeats of one state left out."""
        modes, arming = sorted(self.modes, key=lambda m: m.t), sorted(self.arming, key=lambda a: a.t)
        for hb in (h for h in self.heartbeats if h.sysid == sysid):
            modes.append(ModeChange(hb.t, hb.custom_mode))
            arming.append(ArmingChange(hb.t, hb.armed))
        kept_modes = [m for k, m in enumerate(modes) if k == 0 or m.custom_mode != modes[k - 1].custom_mode]
        kept_arming = [a for k, a in enumerate(arming) if a.armed != (arming[k - 1].armed if k else False)]
        return kept_modes, kept_arming

    def firmware(self) -> str | None:
        return next((s.text for s in self.status if FIRMWARE_PATTERN.match(s.text)), None)

    def utc_offset(self) -> tuple[float | None, str | None]:
        """FlightLog ``utc_offset`` and ``utc_source``: the median of ``unix - t`` over the readings of the
        preferred source present ((None, None) without a reading)."""
        sources = {r.source for r in self.utc}
        source = next((s for s in UTC_PREFERENCE if s in sources), None)
        if source is None:
            return None, None
        offsets = np.array([r.unix - r.t for r in self.utc if r.source == source], dtype=np.float64)
        return float(np.median(offsets)), source


@dataclass(slots=True)
class _Read:
    """What a format reader hands back to :func:`read_log`."""

    records: _Assembler
    messages: dict[str, int]
    rejected: dict[str, int]
    vehicle: VehicleInfo
    sysids: list[int] = field(default_factory=list)
    reboots: list[float] = field(default_factory=list)
    truncated_at: int | None = None
    note: str | None = None


# --------------------------------------------------------------------------- format readers
def _tlog_read(decoder: MavlinkDecoder, asm: _Assembler, counts: dict[str, int], end: int, size: int, name: str,
               note: str | None) -> _Read:
    """The end of a tlog reader: the vehicle (LogError if none) and a cut tail (``end``: bytes read)."""
    n = sum(counts.values())
    if decoder.vehicle is None:
        raise LogError(f"{name}: no MAVLink vehicle in {n} messages ({end} of {size} bytes read): no HEARTBEAT "
                       "from an autopilot (is this a telemetry log?)")
    truncated_at = None
    if note is None and end < size:
        truncated_at = end
        note = f"file ends inside a message: {size - end} bytes after byte {end} are incomplete"
    sysid, compid = decoder.vehicle
    vehicle = VehicleInfo(sysid, compid, decoder.mav_type, decoder.autopilot, asm.firmware())
    sysids = sorted({sysid, *decoder.ignored})
    return _Read(asm, counts, dict(decoder.rejected), vehicle, sysids, list(decoder.reboots), truncated_at, note)


def _tlog_fields(name: str) -> tuple[str, ...]:
    """The fields a view of ``name`` carries for the MAVLink decoder: every field of the types it decodes
    one by one, only the clock (and the IMU's instance id) of the others."""
    names = tlog_columns.dialect()[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")].dtype.names
    if name in ColumnarMavlinkDecoder.per_message_types():
        return tuple(k for k in names if not k.startswith("_"))
    return tuple(k for k in ("time_boot_ms", "time_usec", "id") if k in names)


def _read_tlog(path: Path, progress: _Progress, name: str) -> _Read:
    """A .tlog through the columnar reader (:mod:`backend.link.tlog_columns`, :mod:`backend.link.columnar`);
    through pymavlink when its dialect has a layout the columnar reader cannot express."""
    try:
        tlog_columns.dialect()
    except tlog_columns.TlogFormatError:
        return _read_tlog_pymavlink(path, progress, name)
    head = np.memmap(path, dtype=np.uint8, mode="r")[:TLOG_PROBE_BYTES]  # (the type read_tlog frames)
    if not np.any(tlog_columns.frame_tlog(head).kind == tlog_columns.KIND_MESSAGE):
        raise LogError(f"{name}: not a telemetry log: no valid MAVLink message in its first {head.size} bytes")
    frames = tlog_columns.read_tlog(path)
    progress(0.2)
    decoder, asm = ColumnarMavlinkDecoder(), _Assembler()
    asm.add(decoder.read(frames, _tlog_fields, lambda fraction: progress(0.2 + 0.7 * fraction)))
    asm.add_blocks(decoder.blocks(frames.columns))
    frames.release()
    good = np.flatnonzero(frames.kind != tlog_columns.KIND_BAD)  # (a cut message at the end is BAD_DATA)
    end = int(frames.end[good[-1]]) if good.size else 0
    return _tlog_read(decoder, asm, frames.counts(), end, frames.size, name, None)


def _read_tlog_pymavlink(path: Path, progress: _Progress, name: str) -> _Read:
    """A .tlog through pymavlink, one message object at a time (the reference; the fallback)."""
    size = path.stat().st_size
    conn = mavutil.mavlogfile(str(path), robust_parsing=True)
    decoder, asm, counts = MavlinkDecoder(), _Assembler(), Counter[str]()
    end, note = 0, None
    try:
        while True:
            try:
                msg = conn.recv_msg()
            except Exception as exc:  # pymavlink on arbitrary bytes: keep what was read before
                note = f"reading stopped at byte {end} of {size}: {type(exc).__name__}: {exc}"
                break
            if msg is None:
                break
            mtype = msg.get_type()
            counts[mtype] += 1
            if mtype != "BAD_DATA":  # (a cut message at the end comes back as BAD_DATA)
                end = conn.f.tell() - conn.mav.buf_len()
            asm.add(decoder.decode(msg))
            if counts.total() % PROGRESS_EVERY == 0:
                progress(end / size)
    finally:
        conn.close()
    return _tlog_read(decoder, asm, dict(counts), end, size, name, note)


def _dataflash_read(asm: _Assembler, decoder: DataflashDecoder, counts: dict[str, int], last: tuple[int, str, int]
                    | None, size: int, notes: list[str], name: str) -> _Read:
    """The end of a DataFlash reader: ``last`` is (offset, name, length) of the last record of a known
    format (a cut tail or trailing bytes are noted after ``notes``)."""
    truncated_at, tail = None, []
    if last is not None:
        offset, last_name, length = last
        if offset + length > size:
            truncated_at = offset
            tail.append(f"file ends inside a {last_name} message at byte {offset} of {size}")
        elif offset + length < size:
            tail.append(f"{size - offset - length} bytes after the last message are not a message")
    firmware = asm.firmware()
    vehicle = VehicleInfo(mav_type=ardupilot_mav_type(firmware), autopilot=AUTOPILOT_ARDUPILOT, firmware=firmware)
    if not counts:
        raise LogError(f"{name}: no DataFlash messages in {size} bytes (not a log?)")
    return _Read(asm, counts, dict(decoder.rejected), vehicle, truncated_at=truncated_at,
                 note="; ".join(tail + notes) or None)


def _read_dataflash(path: Path, progress: _Progress, name: str) -> _Read:
    """A .bin through the columnar reader (:mod:`backend.link.dataflash_columns`, :mod:`backend.link.columnar`)."""
    index = dataflash_columns.read_dataflash(path)
    progress(0.2)
    decoder, asm = ColumnarDataflashDecoder(), _Assembler()
    asm.add(decoder.read(index, lambda fraction: progress(0.2 + 0.7 * fraction)))
    asm.add(decoder.finish())
    asm.add_blocks(decoder.blocks(index.columns))
    index.release()
    last = index.last_record()
    notes = []
    if index.stopped_at < index.size:
        notes.append(f"reading stopped at byte {index.stopped_at} of {index.size}: a record of a type no FMT "
                     "defined (or a bad FMT)")
    if index.skipped:
        notes.append(f"{index.skipped} bytes of corrupt data skipped")
    notes.extend(f"format left out: {why}" for why in index.bad_formats.values())
    return _dataflash_read(asm, decoder, index.counts(), None if last is None else (last[0], last[1].name,
                                                                                    last[1].length),
                           index.size, notes, name)


def _read_dataflash_pymavlink(path: Path, progress: _Progress, name: str) -> _Read:
    """A .bin through pymavlink's DFReader, one message object at a time (the reference)."""
    complaints = io.StringIO()
    with contextlib.redirect_stderr(complaints):  # the indexer prints one line per bad byte
        reader = DFReader.DFReader_binary(str(path))
    decoder, asm = DataflashDecoder(), _Assembler()
    wanted = list(DataflashDecoder.MESSAGE_TYPES)
    n = 0
    try:
        while (msg := reader.recv_match(type=wanted)) is not None:
            asm.add(decoder.decode(msg))
            n += 1
            if n % PROGRESS_EVERY == 0:
                progress(reader.offset / reader.data_len)
        asm.add(decoder.finish())
    finally:
        reader.close()
    formats = reader.formats
    counts = {formats[i].name: c for i, c in enumerate(reader.counts) if c > 0 and i in formats}
    last = max(((offs[-1], i) for i, offs in enumerate(reader.offsets) if offs and i in formats), default=None)
    bad = complaints.getvalue().count("\n")
    notes = [f"pymavlink skipped corrupt data ({bad} reports)"] if bad else []
    return _dataflash_read(asm, decoder, counts, None if last is None else (last[0], formats[last[1]].name,
                                                                            formats[last[1]].len),
                           reader.data_len, notes, name)


class _UlogLooping(Exception):
    """pyulog read more than its read budget (not a ValueError: pyulog takes those for corruption and goes on)."""


class _ReadBudget(io.BufferedReader):
    """A file pyulog may read at most ``ULOG_READ_FACTOR`` times its size over: its corruption recovery seeks
    back by a message's declared size even when the file's end cut that message short, so on such a file it
    reads the same bytes again forever (pyulog 1.3)."""

    def __init__(self, path: Path) -> None:
        super().__init__(io.FileIO(path, "rb"))
        self._left = ULOG_READ_FACTOR * path.stat().st_size + MIB

    def read(self, size: int | None = -1) -> bytes:
        data = super().read(size)
        self._left -= len(data)
        if self._left < 0:
            raise _UlogLooping(f"pyulog read over {ULOG_READ_FACTOR} times the file's size: it loops on damage")
        return data


def _read_ulog(path: Path, progress: _Progress, name: str) -> _Read:
    from pyulog import ULog  # (imported here: only a .ulg needs it)

    try:
        with _ReadBudget(path) as f:
            ulog = ULog(f, message_name_filter_list=list(UlogDecoder.TOPICS))
    except Exception as exc:  # pyulog raises assorted errors on damaged input
        raise LogError(f"{name}: not a readable ULog ({type(exc).__name__}: {exc})") from exc
    progress(0.8)
    decoder, asm = UlogDecoder(), _Assembler()
    asm.add(decoder.decode(ulog))
    counts = {d.name: len(d.data["timestamp"]) for d in ulog.data_list if d.multi_id == 0}
    counts["logged_messages"] = len(ulog.logged_messages)
    mav_type = ulog.initial_parameters.get("MAV_TYPE")
    vehicle = VehicleInfo(mav_type=None if mav_type is None else int(mav_type), autopilot=AUTOPILOT_PX4,
                          firmware=ulog_firmware(ulog))
    note = "pyulog reports a corrupt file (data after the damage may be missing)" if ulog.file_corruption else None
    return _Read(asm, counts, dict(decoder.rejected), vehicle, note=note)


READERS: dict[str, Callable[[Path, _Progress, str], _Read]] = {
    "tlog": _read_tlog, "dataflash": _read_dataflash, "ulog": _read_ulog}
REFERENCE_READERS: dict[str, Callable[[Path, _Progress, str], _Read]] = {
    "tlog": _read_tlog_pymavlink, "dataflash": _read_dataflash_pymavlink, "ulog": _read_ulog}
"""pymavlink message by message: the reference the columnar readers are tested and measured against."""


# --------------------------------------------------------------------------- the entry point
def _sniff(head: bytes, suffix: str) -> str | None:
    """The log format of a file from its first bytes, else from its extension (None if neither says)."""
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    if len(head) > 8 and head[8] in MAVLINK_START:
        return "tlog"
    return FORMAT_OF_SUFFIX.get(suffix.lower())


def _unpack_cap(size: int, limits: ReadLimits) -> tuple[int, str]:
    """The bytes a .gz of ``size`` bytes may decompress to, and why no more (for the refusal)."""
    free = shutil.disk_usage(limits.temp_dir).free - limits.disk_margin
    caps = [(limits.max_unpacked, f"the limit of {limits.max_unpacked / MIB:g} MiB decompressed"),
            (int(limits.max_ratio * size), f"{limits.max_ratio:g} times its {size} bytes: no flight log is that "
                                            "compressible (a gzip bomb?)"),
            (free, f"what the disk of {limits.temp_dir} can hold leaving {limits.disk_margin / MIB:g} MiB free")]
    return min(caps)


def _gunzip(path: Path, out: Path, progress: _Progress, limits: ReadLimits) -> tuple[int, str | None]:
    """Decompress ``path`` (gzip, one or more members) into ``out``: the bytes written, and a note when the
    stream is cut or damaged part-way (None when it is whole). Streams with zlib so that the data before a
    cut is kept (GzipFile.read discards it), at most GZIP_CHUNK bytes at a time; LogError once the output
    passes :func:`_unpack_cap` or the free disk space falls under ``limits.disk_margin``."""
    size = path.stat().st_size
    cap, why = _unpack_cap(size, limits)
    written, damage, disk_check = 0, None, DISK_CHECK_EVERY
    inflate = zlib.decompressobj(GZIP_WBITS)

    def emit(data: bytes) -> None:
        nonlocal written, disk_check
        written += len(data)
        if written > cap:
            raise LogError(f"{path}: refused: it decompresses to more than {max(cap, 0)} bytes, {why}")
        if written > disk_check:
            disk_check += DISK_CHECK_EVERY
            if shutil.disk_usage(out.parent).free < limits.disk_margin:
                raise LogError(f"{path}: refused after {written} decompressed bytes: the disk of {out.parent} "
                               f"has less than {limits.disk_margin / MIB:g} MiB free")
        dst.write(data)

    with path.open("rb") as raw, out.open("wb") as dst:
        try:
            while block := raw.read(GZIP_CHUNK):
                while block:
                    emit(inflate.decompress(block, GZIP_CHUNK))
                    block = inflate.unconsumed_tail
                    if inflate.eof and inflate.unused_data:  # the next gzip member
                        block, inflate = inflate.unused_data, zlib.decompressobj(GZIP_WBITS)
                progress(raw.tell() / size)
            emit(inflate.flush())
        except zlib.error as exc:
            damage = str(exc)
    if written == 0:
        raise LogError(f"{path}: not a readable gzip file ({damage or 'no data'})")
    if damage is not None:
        return written, f"gzip stream damaged after {written} decompressed bytes ({damage})"
    if not inflate.eof:
        return written, f"gzip stream ends early after {written} decompressed bytes (a cut .gz)"
    return written, None


def _read_file(path: Path, name: str, progress: _Progress, reference: bool) -> tuple[str, _Read]:
    with path.open("rb") as f:
        head = f.read(16)
    kind = _sniff(head, path.suffix)
    if kind is None:
        raise LogError(f"{name}: not a flight log: its first bytes {head[:8]!r} are neither a .tlog, a "
                       "DataFlash .bin nor a .ulg")
    return kind, (REFERENCE_READERS if reference else READERS)[kind](path, progress, name)


def read_log(path: str | Path, progress: Progress | None = None, reference: bool = False,
             limits: ReadLimits | None = None) -> FlightLog:
    """Read a .tlog / .bin / .ulg flight log, or a gzip of one (see the module docstring), here in this
    process (:func:`backend.link.log_process.read_log_isolated` reads it in a child that can be killed).

    progress, if given, is called with the fraction read (0..1, by bytes or file offset) as it reads.
    reference: read .tlog and .bin with pymavlink message by message (``REFERENCE_READERS``) instead of
    the columnar readers; the same FlightLog comes out, slower. limits: :class:`ReadLimits` (default ones
    when None).
    Raises :class:`LogError` for an unreadable, empty or non-log file, a .gz over the limits, and for a log
    without IMU data.
    """
    limits = ReadLimits() if limits is None else limits
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise LogError(f"{path}: empty file (0 bytes)")
    with path.open("rb") as f:
        compressed = f.read(2) == GZIP_MAGIC
    gz_note, unpacked = None, 0
    if compressed:
        inner_name = path.stem if path.suffix.lower() == ".gz" else path.name
        inner = scratch_path(limits.temp_dir, Path(inner_name).suffix)
        try:
            unpacked, gz_note = _gunzip(path, inner, _Progress(progress, 0.0, 0.3), limits)
            if unpacked == 0:
                raise LogError(f"{path}: empty gzip file (0 bytes once decompressed)")
            kind, read = _read_file(inner, str(path), _Progress(progress, 0.3, 1.0), reference)
        finally:
            inner.unlink(missing_ok=True)
    else:
        kind, read = _read_file(path, str(path), _Progress(progress, 0.0, 1.0), reference)
    notes = [n for n in (gz_note, read.note) if n]
    asm = read.records
    if asm.imu_count == 0:
        where = f" ({'; '.join(notes)})" if notes else ""
        raise LogError(f"{path}: no IMU data in {sum(read.messages.values())} {kind} messages{where}; "
                       f"rejected: {read.rejected or 'none'}")
    truncated_at = read.truncated_at
    if truncated_at is None and gz_note is not None:
        truncated_at = unpacked  # the decompressed stream ends at a message boundary, by chance
    if progress is not None:
        progress(1.0)
    modes, arming = asm.mode_history(read.vehicle.sysid)
    utc_offset, utc_source = asm.utc_offset()
    return FlightLog(
        source=path, format=kind, compressed=compressed, sensors=asm.sensors(), onboard=asm.onboard(),
        truth=asm.truth_columns(), declination=asm.declination(), params=asm.params, sysids=read.sysids,
        vehicle=read.vehicle, messages=read.messages, rejected=read.rejected, status=asm.status,
        reboots=read.reboots, truncated_at=truncated_at, note="; ".join(notes) or None,
        modes=modes, arming=arming, utc_offset=utc_offset, utc_source=utc_source)


__all__ = ["ATTITUDE_PREFERENCE", "FlightLog", "LogError", "ReadLimits", "StateColumns", "VehicleInfo", "read_log"]
