"""One flight in a few numbers: the per-flight row of the flight library (:mod:`backend.flights.library`).

:func:`summarize` condenses a :class:`~backend.link.logs.FlightLog` and its :class:`~backend.analysis.Analysis`
into a :class:`FlightSummary`; it reads only what the log carries and invents nothing:

* duration_s - s spanned by the IMU stream (``FlightLog.duration``).
* distance_m - horizontal path length over the 3D GPS fixes (the log's ``sensors.gps_lla``: fix_type >= 3
  only), m: the sum of the north/east steps between consecutive fixes, each fix placed in the local NED
  frame about the first (:func:`estimators.geodesy.lla_to_ned`). None without a fix.
* max_alt_m - highest GPS altitude above the first 3D fix, m (max_alt_amsl_m: the same fix's altitude
  above mean sea level). None without a fix.
* start_utc - ISO 8601 UTC of the log's start: for a .tlog the arrival time of its first packet (the 8-byte
  big-endian microseconds of arrival that lead every .tlog packet) when that is a plausible clock; else the
  vehicle's own UTC at the first IMU sample (``FlightLog.utc``: SYSTEM_TIME, GPS week and ms, ULog
  time_utc_usec). None when neither is known (a log without GPS time, e.g. the ArduSub dive).
* modes - the modes flown (``FlightLog.modes``: a MAVLink log's HEARTBEATs, a DataFlash log's MODE records, a
  ULog's vehicle_status nav_state): one dict per stretch in one mode, ``{"mode": name, "custom_mode", "start",
  "end", "duration_s"}`` (s, the log's boot clock; a stretch ends where the next begins, the last at the log's
  last IMU sample; ``custom_mode`` is the log's number: a ULog's nav_state). Names
  (:func:`backend.link.decode.mode_name`): PX4's NAVIGATION_STATE_* names for a ULog, pymavlink's
  ``interpret_px4_mode`` for a PX4 HEARTBEAT's main / sub mode, pymavlink's ArduPilot tables, else "mode N".
  None when the log shows no mode.
* events - time-ordered dicts with ``t`` (s, the log's boot clock) and ``kind``: "text" (a STATUSTEXT /
  logged message of severity WARNING or worse: ``severity`` MAV_SEVERITY, ``text``), "reboot" (the last
  message before a reboot), "height_source" (our estimate switched its height source ``to``), "armed" /
  "disarmed" (``FlightLog.arming``: the first HEARTBEAT showing it, DataFlash EV / ARM).
* calibration - the sensor calibration parameters in force (the last value of each: ArduPilot
  COMPASS_OFS*/DIA*/ODI*/MOT*, INS_ACC*/GYR* offsets and scales; PX4 CAL_*), by name.
"""

from __future__ import annotations

import datetime as dt
import gzip
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from backend.analysis import Analysis
from backend.link.decode import mode_name
from backend.link.logs import FlightLog
from estimators.geodesy import lla_to_ned

FORMAT_NAMES = {"tlog": "tlog", "dataflash": "bin", "ulog": "ulg"}  # FlightLog.format -> the library's name
WARNING_SEVERITY = 4  # MAV_SEVERITY_WARNING: texts of this severity or worse are events
CALIBRATION_PARAMS = re.compile(r"^(COMPASS_(OFS|DIA|ODI|MOT)\d?_[XYZ]|INS_(ACC|GYR)\d?(OFFS|SCAL)_[XYZ]"
                                r"|CAL_(MAG|ACC|GYRO)\d_[XYZ](OFF|SCALE))$")
TLOG_TIME_RANGE_US = (946_684_800_000_000, 4_102_444_800_000_000)  # 2000-01-01 .. 2100-01-01: a real clock


@dataclass(frozen=True, slots=True)
class FlightSummary:
    """The library's numbers of one flight (units and frames: the module docstring)."""

    format: str  # "tlog" | "bin" | "ulg"
    compressed: bool
    sysid: int | None
    mav_type: int | None
    autopilot: int | None
    firmware: str | None
    start_utc: str | None
    duration_s: float
    distance_m: float | None
    max_alt_m: float | None
    max_alt_amsl_m: float | None
    gps_fixes: int
    modes: list[dict] | None
    events: list[dict] = field(default_factory=list)
    calibration: dict[str, float] = field(default_factory=dict)
    note: str | None = None


def path_length_m(lla: np.ndarray) -> float | None:
    """Horizontal path length (m) over fixes (N, 3) of lat deg, lon deg, alt m: the north/east steps between
    consecutive fixes in the NED frame about the first one, summed; None for no fix."""
    lla = np.asarray(lla, dtype=np.float64).reshape(-1, 3)
    if lla.shape[0] == 0:
        return None
    ned = lla_to_ned(lla, lla[0]).reshape(-1, 3)
    steps = np.diff(ned[:, :2], axis=0)
    return float(np.hypot(steps[:, 0], steps[:, 1]).sum())


def tlog_start_utc(path: Path, compressed: bool) -> str | None:
    """ISO 8601 UTC arrival time of a .tlog's first packet (its leading 8-byte big-endian microseconds), None
    when those bytes are no plausible clock (before 2000 or after 2100)."""
    with (gzip.open(path, "rb") if compressed else Path(path).open("rb")) as f:
        head = f.read(8)
    if len(head) < 8:
        return None
    (us,) = struct.unpack(">Q", head)
    if not TLOG_TIME_RANGE_US[0] <= us < TLOG_TIME_RANGE_US[1]:
        return None
    return dt.datetime.fromtimestamp(us / 1e6, dt.UTC).isoformat().replace("+00:00", "Z")


def start_utc(log: FlightLog) -> str | None:
    """The log's start as ISO 8601 UTC (module docstring): a .tlog's first arrival time, else the vehicle's UTC
    at the first IMU sample, else None."""
    if log.format == "tlog" and (arrival := tlog_start_utc(log.source, log.compressed)) is not None:
        return arrival
    if not log.sensors.imu_t.size or (when := log.utc(float(log.sensors.imu_t[0]))) is None:
        return None
    return when.isoformat().replace("+00:00", "Z")


def flight_modes(log: FlightLog) -> list[dict] | None:
    """The modes flown (module docstring), None when the log shows none."""
    if not log.modes:
        return None
    autopilot, mav_type, nav_state = log.vehicle.autopilot, log.vehicle.mav_type, log.format == "ulog"
    end = float(log.sensors.imu_t[-1]) if log.sensors.imu_t.size else log.modes[-1].t
    spans = []
    for k, change in enumerate(log.modes):
        stop = log.modes[k + 1].t if k + 1 < len(log.modes) else max(end, change.t)
        spans.append({"mode": mode_name(autopilot, mav_type, change.custom_mode, nav_state),
                      "custom_mode": change.custom_mode, "start": change.t, "end": stop,
                      "duration_s": stop - change.t})
    return spans


def arming_events(log: FlightLog) -> list[dict]:
    """"armed" / "disarmed" events, one per change of ``log.arming``."""
    return [{"t": a.t, "kind": "armed" if a.armed else "disarmed"} for a in log.arming]


def flight_events(log: FlightLog, analysis: Analysis) -> list[dict]:
    """The flight's events (module docstring), by time."""
    events = [{"t": s.t, "kind": "text", "severity": s.severity, "text": s.text} for s in log.status
              if s.severity is not None and s.severity <= WARNING_SEVERITY]
    events += [{"t": t, "kind": "reboot"} for t in log.reboots]
    events += [{"t": s["t"], "kind": "height_source", "to": s["to"]}
               for s in analysis.metrics["height_source_switches"]]
    events += arming_events(log)
    return sorted(events, key=lambda e: e["t"])


def summarize(log: FlightLog, analysis: Analysis) -> FlightSummary:
    """The :class:`FlightSummary` of a log read and analysed (``analysis`` = ``analyze_log(log)``)."""
    lla = log.sensors.gps_lla.reshape(-1, 3)
    has_fix = lla.shape[0] > 0
    return FlightSummary(
        format=FORMAT_NAMES[log.format], compressed=log.compressed, sysid=log.vehicle.sysid,
        mav_type=log.vehicle.mav_type, autopilot=log.vehicle.autopilot, firmware=log.vehicle.firmware,
        start_utc=start_utc(log), duration_s=log.duration, distance_m=path_length_m(lla),
        max_alt_m=float(lla[:, 2].max() - lla[0, 2]) if has_fix else None,
        max_alt_amsl_m=float(lla[:, 2].max()) if has_fix else None, gps_fixes=int(lla.shape[0]),
        modes=flight_modes(log),
        events=flight_events(log, analysis),
        calibration={k: v for k, v in sorted(log.params.items()) if CALIBRATION_PARAMS.match(k)},
        note=log.note)


__all__ = ["FlightSummary", "arming_events", "flight_events", "flight_modes", "path_length_m", "start_utc",
           "summarize", "tlog_start_utc"]
