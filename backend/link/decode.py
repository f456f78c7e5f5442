"""Messages -> typed SI records: the one place where MAVLink, DataFlash and ULog units are converted.

Three decoders, one record vocabulary (``Record``): the sensor samples of :mod:`estimators.samples`
(``ImuSample`` rad/s and m/s^2 specific force, body FRD; ``MagSample`` gauss; ``BaroSample`` Pa, degC;
``GpsSample`` deg, m AMSL, NED m/s, 1-sigma m and m/s; ``ThrottleSample`` 0..1) plus the records below
for the vehicle's own estimate (``OnboardAttitude``, ``OnboardPosition``, ``OnboardLocal``), simulator
truth (``TruthState``), housekeeping (``Heartbeat``, ``StatusText``, ``Parameter``, ``Declination``,
``VehicleTag``, ``ModeChange``, ``ArmingChange``, ``UtcTime``: the vehicle's clock against UTC) and the
vehicle's answers to commands (``CommandAck``, ``MagCalProgress``, ``MagCalReport``).

* :class:`MavlinkDecoder` - pymavlink message objects, one at a time (a live link and a .tlog take the
  same path). Stateful per vehicle: which system is the vehicle, its boot clock across reboots, which
  IMU message is the IMU stream.
* :class:`MavlinkRouter` - several vehicles on one link: one ``MavlinkDecoder`` per system id, and a
  ``VehicleTag`` record before the records of each change of vehicle.
* :class:`DataflashDecoder` - pymavlink ``DFReader`` messages of an ArduPilot .bin (pymavlink has
  already applied the FMT multipliers: IMU rad/s and m/s^2, MAG mGauss, BARO Pa and degC, GPS deg/m).
* :class:`UlogDecoder` - a whole ``pyulog.ULog`` (PX4 topics are already SI).

Every record leaves through one gate: a record with a non-finite number, or whose time does not
increase on its stream, is dropped and counted in ``decoder.rejected`` under ``"stream:reason"``
(e.g. ``"imu:non_finite"``, ``"gps:no_fix"``, ``"gps:repeat"`` for a fix streamed twice at the same
time); nothing non-finite is passed on.

Units, per source
-----------------
MAVLink (ArduPilot's RAW_IMU is *already scaled*, like SCALED_IMU): acc mG -> x 9.80665e-3 m/s^2,
gyro mrad/s -> x 1e-3 rad/s, mag mGauss -> x 1e-3 gauss; HIGHRES_IMU is SI (m/s^2, rad/s, gauss);
SCALED_PRESSURE press_abs hPa -> x 100 Pa, temperature cdegC -> / 100 degC; GPS_RAW_INT lat/lon degE7,
alt mm AMSL, vel cm/s over ground with cog cdeg (north-east velocity = vel (cos cog, sin cog)),
h_acc/v_acc mm and vel_acc mm/s (MAVLink 2 extensions, 0 = absent); ATTITUDE and AHRS2 rad;
ATTITUDE_QUATERNION [w x y z]; GLOBAL_POSITION_INT degE7, mm, cm/s NED; LOCAL_POSITION_NED m, m/s;
SIMSTATE rad and degE7; VFR_HUD throttle percent.

The magnetometer field (RAW_IMU/SCALED_IMU xmag.., DataFlash MAG MagX..) is what ArduPilot's
``Compass::get_field`` returns: the *corrected* field, with the vehicle's own COMPASS_OFS offsets,
COMPASS_DIA/ODI scale and motor compensation already applied. The offsets logged alongside (MAG
OfsX/Y/Z, SENSOR_OFFSETS mag_ofs) are what was added, so they are not applied again: on the SITL
flight the logged field rotated into NED by the true attitude holds a 2 mG spread, against 10 mG with
the offsets taken off again (and on dronekit log171 the field norm varies 14 mG against 104 mG).

Approximations (documented where they are made)
-----------------------------------------------
* GPS accuracies: when a receiver gives no 1-sigma accuracy (GPS_RAW_INT without h_acc/v_acc, old
  DataFlash GPS with HDop only), ``h_acc = uere * HDOP`` and ``v_acc = uere * VDOP`` with a user
  equivalent range error ``uere`` (1 m by default: GPS_RAW_INT eph/epv are HDOP/VDOP x 100, once
  documented as cm). Unknown accuracies are 0, which the position filter reads as "use your default".
* GPS_RAW_INT carries no climb rate: its NED down velocity is the backward difference of fix altitudes
  over ``climb_baseline`` s (the newest fix at least that old, else the oldest of the last ``climb_gap``
  s; 0 for the first fix or after a gap). Successive 5 Hz fixes would turn 0.2 m of altitude noise into
  +-1.4 m/s; over 1 s the simulated demo flight's vertical error fell from 0.55 to 0.34 m RMS (a
  receiver-grade climb rate gave 0.39, a 2 s baseline 0.51: lag).
* Records of messages without a timestamp of their own (HEARTBEAT, SIMSTATE, AHRS2, VFR_HUD, ...) take
  the vehicle's latest clock reading; they lag their true time by up to one message period.

Time (MAVLink)
--------------
``t`` is the vehicle's boot clock in s: ``time_boot_ms / 1e3`` or, for RAW_IMU and HIGHRES_IMU,
``time_usec / 1e6``. When that clock steps back by more than ``reboot_backstep`` s the vehicle has
rebooted: the decoder keeps one monotonic base by offsetting the new boot clock so that it continues
from the last time seen plus the receive-time gap (pymavlink's ``_timestamp``, the GCS clock) between
the last message before and the first after the reboot; ``decoder.reboots`` lists the times. GPS_RAW_INT
time_usec is the fix time; it is used when it is a boot time within ``gps_max_lag`` s behind (or 1 s
ahead of) the clock, else the clock reading is (0 before a fix, or Unix time on some autopilots: then it
gives a ``UtcTime``). SYSTEM_TIME gives a ``UtcTime`` (time_unix_usec at its time_boot_ms) once the vehicle's
clock is set; each HEARTBEAT of the streaming vehicle one of source ``GCS_CLOCK``, its arrival time (the
GCS's clock: a live link's now, a .tlog's recorded arrival).
"""

from __future__ import annotations

import functools
import math
import numbers
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from pymavlink import mavutil

from estimators import quaternion
from estimators.samples import BaroSample, GpsSample, ImuSample, MagSample, Sample, ThrottleSample

FloatArray = np.ndarray
mavlink = mavutil.mavlink  # the pymavlink dialect module in use (ardupilotmega, MAVLink 2)

G_PER_MILLI_G = 9.80665e-3  # m/s^2 per mG
MAX_BOOT_S = 1e8  # s; a "boot time" beyond ~3 years is a Unix time (or garbage), not a boot clock
AUTOPILOT_INVALID = mavlink.MAV_AUTOPILOT_INVALID  # 8: a GCS, radio or other non-autopilot
AUTOPILOT_ARDUPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
AUTOPILOT_PX4 = mavlink.MAV_AUTOPILOT_PX4  # 12
ARMED_FLAG = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128

# MAVLink IMU messages in order of preference: HIGHRES_IMU is float SI (no int16 quantisation),
# SCALED_IMU and RAW_IMU (ArduPilot only: elsewhere RAW_IMU is ADC counts) are the first IMU,
# SCALED_IMU2/3 the second and third (used only when nothing of the first IMU is streamed).
IMU_PREFERENCE = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU", "SCALED_IMU2", "SCALED_IMU3")
HIGHRES_MAG_UPDATED = 0b111 << 6  # HIGHRES_IMU fields_updated bits of xmag, ymag, zmag
_IMU_WITH_INSTANCE = frozenset(name for name in IMU_PREFERENCE
                               if "id" in getattr(mavlink, f"MAVLink_{name.lower()}_message").fieldnames)


def imu_instance(msg: Any, mtype: str) -> int:
    """Which IMU of the board an IMU message is of (its ``id`` field, MAVLink 2; 0 = the first). Not a
    plain ``msg.id``: on a message without that field it is pymavlink's message id (SCALED_IMU: 26)."""
    return int(getattr(msg, "id", 0)) if mtype in _IMU_WITH_INSTANCE else 0
NULL_ISLAND_DEGE7 = 100_000  # |lat| and |lon| below 0.01 deg: a position an EKF reports before it has an origin


# --------------------------------------------------------------------------- records

@dataclass(frozen=True, slots=True)
class OnboardAttitude:
    """The vehicle's own attitude estimate: q (4,) body FRD -> NED, scalar first.

    source: the message it came from (ATTITUDE_QUATERNION, ATTITUDE, AHRS2 = ArduPilot's DCM backup,
    ATT, AHR2, vehicle_attitude).
    """

    t: float
    q: FloatArray
    source: str


@dataclass(frozen=True, slots=True)
class OnboardPosition:
    """The vehicle's own global position estimate: lat, lon deg (WGS84), alt m AMSL, vel_ned (3,) m/s."""

    t: float
    lat: float
    lon: float
    alt: float
    vel_ned: FloatArray
    source: str


@dataclass(frozen=True, slots=True)
class OnboardLocal:
    """The vehicle's own local estimate: pos_ned (3,) m about its EKF origin, vel_ned (3,) m/s."""

    t: float
    pos_ned: FloatArray
    vel_ned: FloatArray
    source: str


@dataclass(frozen=True, slots=True)
class TruthState:
    """Simulator ground truth (SITL SIMSTATE, DataFlash SIM / SIM2); fields a message lacks are None.

    q (4,) body FRD -> NED; lat, lon deg; alt m AMSL; pos_ned (3,) m about the simulator's home;
    vel_ned (3,) m/s.
    """

    t: float
    q: FloatArray | None
    lat: float | None
    lon: float | None
    alt: float | None
    pos_ned: FloatArray | None
    vel_ned: FloatArray | None
    source: str


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """A HEARTBEAT of the vehicle: MAV_TYPE, MAV_AUTOPILOT, base_mode flags, the autopilot's mode number,
    MAV_STATE system_status."""

    t: float
    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    armed: bool
    system_status: int = mavlink.MAV_STATE_ACTIVE
    streaming: bool = True  # False: decoded before the vehicle sent any message with its clock

    @property
    def initialising(self) -> bool:
        """The vehicle says it is still booting (:func:`is_initialising`). ``streaming`` False tells more: it
        has sent nothing with its clock yet (ArduPilot sends only HEARTBEAT and SYS_STATUS until its boot is
        done - but so does a vehicle whose streams are all off until a GCS asks for them)."""
        return is_initialising(self.autopilot, self.mav_type, self.custom_mode, self.system_status)


@dataclass(frozen=True, slots=True)
class Reboot:
    """The vehicle ``sysid`` rebooted: its boot clock went back (t: the first time after it, s on the
    decoder's monotonic base). Its streams must be asked for again and its estimator restarted."""

    t: float
    sysid: int


@dataclass(frozen=True, slots=True)
class StatusText:
    """A text message of the vehicle; severity is MAV_SEVERITY (0 emergency .. 7 debug), None if unknown."""

    t: float
    severity: int | None
    text: str


@dataclass(frozen=True, slots=True)
class Parameter:
    """A parameter value the vehicle reported (PARAM_VALUE, DataFlash PARM, ULog parameters); a PARAM_VALUE
    also gives its MAV_PARAM_TYPE, index (65535: an answer to PARAM_SET or a read by name) and the count of
    the vehicle's parameters (logs: 0, -1, 0)."""

    t: float
    name: str
    value: float
    param_type: int = 0
    index: int = -1
    count: int = 0


@dataclass(frozen=True, slots=True)
class Declination:
    """Magnetic declination in rad, east positive (COMPASS_DEC, SENSOR_OFFSETS, EKF2_MAG_DECL)."""

    t: float
    declination: float
    source: str


@dataclass(frozen=True, slots=True)
class CommandAck:
    """A COMMAND_ACK of the vehicle (sysid, compid): the MAV_CMD answered, its MAV_RESULT, progress
    (percent with IN_PROGRESS, else 0 or 255 = unknown), result_param2 and the (system, component) it is
    addressed to (0 = broadcast)."""

    t: float
    sysid: int
    compid: int
    command: int
    result: int
    progress: int
    result_param2: int
    target_system: int
    target_component: int


@dataclass(frozen=True, slots=True)
class AvailableMode:
    """One AVAILABLE_MODES entry of vehicle ``sysid``: ``mode_index`` (1..``number_modes``) of its list, the
    MAV_STANDARD_MODE it stands for (0: none), its custom_mode number, MAV_MODE_PROPERTY flags and name."""

    t: float
    sysid: int
    number_modes: int
    mode_index: int
    standard_mode: int
    custom_mode: int
    properties: int
    name: str

    @property
    def selectable(self) -> bool:
        """A GCS may offer it (not MAV_MODE_PROPERTY_NOT_USER_SELECTABLE)."""
        return not self.properties & mavlink.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE


@dataclass(frozen=True, slots=True)
class CurrentMode:
    """A CURRENT_MODE of vehicle ``sysid``: MAV_STANDARD_MODE (0: none), the custom_mode it is in and the
    one it intends (differs while it cannot enter the asked one; 0: not known)."""

    t: float
    sysid: int
    standard_mode: int
    custom_mode: int
    intended_custom_mode: int


@dataclass(frozen=True, slots=True)
class MagCalProgress:
    """A MAG_CAL_PROGRESS of the vehicle's compass ``compass_id``: MAG_CAL_STATUS, attempt, completion
    in percent."""

    t: float
    compass_id: int
    cal_status: int
    attempt: int
    completion_pct: int


@dataclass(frozen=True, slots=True)
class MagCalReport:
    """A MAG_CAL_REPORT (the end of a compass calibration) of compass ``compass_id``: MAG_CAL_STATUS,
    autosaved (the vehicle saved the result itself), fitness mGauss (RMS residual), offsets (3,) mGauss
    (ArduPilot adds them to the raw field), diag (3,) and offdiag (3,) of the soft-iron matrix, scale_factor."""

    t: float
    compass_id: int
    cal_status: int
    autosaved: bool
    fitness: float
    offsets: FloatArray
    diag: FloatArray
    offdiag: FloatArray
    scale_factor: float


ACCELCAL_SUCCESS, ACCELCAL_FAILED = 16777215, 16777216  # ACCELCAL_VEHICLE_POS_SUCCESS / _FAILED


@dataclass(frozen=True, slots=True)
class AccelCalPose:
    """The vehicle asks for a pose in its accelerometer 6-position calibration (its COMMAND_LONG
    MAV_CMD_ACCELCAL_VEHICLE_POS to the GCS, ArduPilot's dialogue): ``position`` 1 LEVEL, 2 LEFT, 3 RIGHT,
    4 NOSEDOWN, 5 NOSEUP, 6 BACK, or its result ``ACCELCAL_SUCCESS`` / ``ACCELCAL_FAILED``."""

    t: float
    sysid: int
    position: int


@dataclass(frozen=True, slots=True)
class ModeChange:
    """The vehicle entered its autopilot's mode number ``custom_mode`` at ``t`` s (DataFlash MODE; a MAVLink
    log's modes come from its HEARTBEATs; a ULog's is the vehicle_status nav_state)."""

    t: float
    custom_mode: int


@dataclass(frozen=True, slots=True)
class ArmingChange:
    """The vehicle armed (``armed`` True) or disarmed at ``t`` s (DataFlash EV 10 / 11 or ARM, ULog
    vehicle_status arming_state)."""

    t: float
    armed: bool


@dataclass(frozen=True, slots=True)
class UtcTime:
    """At log time ``t`` s the vehicle's clock read ``unix`` s, UTC (Unix time, leap seconds applied): one
    reading of the log's time base against UTC. source: the message it came from (SYSTEM_TIME, GPS_RAW_INT
    with a Unix time_usec, a DataFlash GPS record's week and ms of week, ULog vehicle_gps_position
    time_utc_usec). Readings lag the vehicle's clock by up to its reporting delay (~0.1-0.3 s)."""

    t: float
    unix: float
    source: str


@dataclass(frozen=True, slots=True)
class VehicleTag:
    """The records after this one, up to the next tag, are of the vehicle with system id ``sysid``.

    Emitted by :class:`MavlinkRouter` before the first record of each change of vehicle (t: that
    record's time, s on the vehicle's clock), so records stay unwrapped and in arrival order.
    """

    t: float
    sysid: int


Record = (Sample | OnboardAttitude | OnboardPosition | OnboardLocal | TruthState | Heartbeat | StatusText
          | Parameter | Declination | CommandAck | MagCalProgress | MagCalReport | AvailableMode | CurrentMode
          | AccelCalPose | VehicleTag | Reboot | ModeChange
          | ArmingChange | UtcTime)


# --------------------------------------------------------------------------- UTC
UNIX_TIME_RANGE_S = (946_684_800.0, 4_102_444_800.0)  # 2000-01-01 .. 2100-01-01 UTC: a clock that was set
GPS_EPOCH_UNIX_S = 315_964_800  # 1980-01-06T00:00:00Z, the start of GPS week 0
GPS_WEEK_S = 604_800
# GPS - UTC, s (leap seconds since the GPS epoch), from the Unix time it holds (IERS Bulletin C): none has
# been announced since 2017-01-01. Times before 1999 are no time these autopilots log (refused as implausible).
GPS_LEAP_SECONDS = ((915_148_800, 13), (1_136_073_600, 14), (1_230_768_000, 15), (1_341_100_800, 16),
                    (1_435_708_800, 17), (1_483_228_800, 18))


GCS_CLOCK = "GCS"  # the UtcTime source of a message's arrival time (pymavlink's _timestamp; a .tlog's record)


def gps_leap_seconds(unix_s: float) -> int:
    """GPS - UTC in s at Unix time ``unix_s`` (``GPS_LEAP_SECONDS``; 13 before 2006, the table's first)."""
    leap = GPS_LEAP_SECONDS[0][1]
    for since, value in GPS_LEAP_SECONDS:
        if unix_s >= since:
            leap = value
    return leap


def gps_week_to_unix(week: float, ms_of_week: float) -> float | None:
    """Unix time s (UTC) of a GPS week and ms of week, None when they are no time (week 0: the receiver
    has no time yet; ms out of the week)."""
    if not (week > 0 and 0 <= ms_of_week < GPS_WEEK_S * 1000):
        return None
    gps = GPS_EPOCH_UNIX_S + float(week) * GPS_WEEK_S + float(ms_of_week) * 1e-3  # on the GPS scale
    leap = GPS_LEAP_SECONDS[0][1]
    for since, value in GPS_LEAP_SECONDS:  # a leap at Unix time T is at T + its new value on the GPS scale
        if gps >= since + value:
            leap = value
    return gps - leap


def is_unix_time(s: float) -> bool:
    """A plausible Unix time in s (``UNIX_TIME_RANGE_S``), not a boot clock or an unset 0."""
    return UNIX_TIME_RANGE_S[0] <= s < UNIX_TIME_RANGE_S[1]


# --------------------------------------------------------------------------- modes
MAV_TYPE_FLAPPING_WING = 16  # the simulator's type (MAVLink's MAV_TYPE_FLAPPING_WING): ArduPlane's mode numbers
INITIALISING_MODE = "INITIALISING"


_FIRMWARE_OF_TABLE = {id(table): name for table, name in (
    (mavutil.mode_mapping_apm, "ArduPlane"), (mavutil.mode_mapping_acm, "ArduCopter"),
    (mavutil.mode_mapping_rover, "Rover"), (mavutil.mode_mapping_sub, "ArduSub"),
    (mavutil.mode_mapping_tracker, "AntennaTracker"), (mavutil.mode_mapping_blimp, "Blimp"))}


def _ardupilot_table(autopilot: int | None, mav_type: int | None) -> dict[int, str] | None:
    if autopilot != AUTOPILOT_ARDUPILOT:
        return None
    return mavutil.mode_mapping_bynumber(mavlink.MAV_TYPE_FIXED_WING if mav_type == MAV_TYPE_FLAPPING_WING
                                         else mav_type)


def mode_table(autopilot: int | None, mav_type: int | None) -> dict[int, str]:
    """custom_mode -> name for an ArduPilot vehicle of ``mav_type``, from pymavlink's tables (every
    ArduPilot firmware: Plane incl. the QuadPlane Q modes, Copter, Rover, Sub, Tracker, Blimp); a flapping
    wing uses Plane's; empty when unknown (not ArduPilot, or a type pymavlink has no table for)."""
    return dict(_ardupilot_table(autopilot, mav_type) or {})


def firmware_family(autopilot: int | None, mav_type: int | None) -> str | None:
    """The ArduPilot firmware whose modes a vehicle has ("ArduPlane", "ArduCopter", "Rover", "ArduSub",
    "AntennaTracker", "Blimp"), None when unknown."""
    table = _ardupilot_table(autopilot, mav_type)
    return None if table is None else _FIRMWARE_OF_TABLE.get(id(table))


# PX4 vehicle_status.nav_state (msg/vehicle_status.msg NAVIGATION_STATE_*, PX4 v1.15; the slots it marks FREE
# by the names they had in older releases, the only logs that carry them)
PX4_NAVIGATION_STATES = {
    0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO_MISSION", 4: "AUTO_LOITER", 5: "AUTO_RTL", 6: "POSITION_SLOW",
    7: "AUTO_RTGS", 8: "AUTO_LANDENGFAIL", 9: "AUTO_LANDGPSFAIL", 10: "ACRO", 12: "DESCEND", 13: "TERMINATION",
    14: "OFFBOARD", 15: "STAB", 16: "RATTITUDE", 17: "AUTO_TAKEOFF", 18: "AUTO_LAND", 19: "AUTO_FOLLOW_TARGET",
    20: "AUTO_PRECLAND", 21: "ORBIT", 22: "AUTO_VTOL_TAKEOFF",
    **{22 + k: f"EXTERNAL{k}" for k in range(1, 9)}}
PX4_ARMING_STATE_ARMED = 2  # vehicle_status.arming_state ARMING_STATE_ARMED


def mode_name(autopilot: int | None, mav_type: int | None, number: int, nav_state: bool = False) -> str:
    """The name of a vehicle's mode number: a PX4 ULog's nav_state (``nav_state`` True) by
    ``PX4_NAVIGATION_STATES``; a PX4 HEARTBEAT custom_mode (main mode << 16 | sub mode << 24) by pymavlink's
    ``interpret_px4_mode``; an ArduPilot custom_mode by :func:`mode_table`; else "mode N"."""
    if nav_state:
        name = PX4_NAVIGATION_STATES.get(number)
    elif autopilot == AUTOPILOT_PX4:
        name = mavutil.interpret_px4_mode(0, number)
        name = None if name == "UNKNOWN" else name
    else:
        name = mode_table(autopilot, mav_type).get(number)
    return name or f"mode {number}"


BOOT_SETTLE_S = 3.0  # s after INITIALISING a vehicle that streams nothing yet is taken as still booting


def still_booting(hb: Heartbeat, since_initialised: float | None, settle: float = BOOT_SETTLE_S) -> bool:
    """Whether a request sent now would be lost in the vehicle's boot: it is INITIALISING, or it was seen
    INITIALISING and left that ``since_initialised`` s ago (None: never seen so) and has streamed nothing
    since (ArduPilot ignores requests and applies its RC mode switch then). A vehicle that streams nothing
    until asked is taken as booted after ``settle`` s."""
    if hb.initialising:
        return True
    return since_initialised is not None and not hb.streaming and since_initialised < settle


def is_initialising(autopilot: int | None, mav_type: int | None, custom_mode: int, system_status: int) -> bool:
    """A HEARTBEAT of a vehicle that is still booting: MAV_STATE_BOOT, or ArduPlane's INITIALISING mode
    (16, the first second or so; it sends only HEARTBEAT and SYS_STATUS then and ignores mode changes)."""
    return (system_status == mavlink.MAV_STATE_BOOT
            or mode_table(autopilot, mav_type).get(custom_mode) == INITIALISING_MODE)


# --------------------------------------------------------------------------- shared helpers
@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    """The field names of a record class (``dataclasses.fields`` once per class: it is slow per record)."""
    return tuple(f.name for f in fields(cls))


def is_finite_record(record: Record) -> bool:
    """True when every number (scalar or array field) of the record is finite."""
    for name in _field_names(type(record)):
        v = getattr(record, name)
        if isinstance(v, float):
            if not math.isfinite(v):
                return False
        elif isinstance(v, np.ndarray) and not np.isfinite(v).all():
            return False
    return True


class _Gate:
    """The exit of a decoder: rejects (and counts) non-finite records and time going back on a stream.

    A measurement arriving after a later one is dropped ("time_not_increasing"), not put back in its place:
    the live estimator cannot take a measurement from its past, and a log reads as its link gave it (the
    replay is the live path). Among the shared logs only the UAVLogViewer VTOL tlog has one: a GPS_RAW_INT
    whose fix (boot 610.46 s) arrived 0.3 s after the next fix's, 1 of its 799 fixes; the "gps:repeat"
    drops (SITL tlogs) are the same fix streamed again, identical in every field."""

    def __init__(self) -> None:
        self.rejected: Counter[str] = Counter()
        self._last_t: dict[str, float] = {}

    def reject(self, stream: str, reason: str) -> None:
        self.rejected[f"{stream}:{reason}"] += 1

    def admit(self, out: list[Record], stream: str, record: Record, ordered: bool = True) -> None:
        """Append ``record`` to ``out`` unless it is non-finite or (``ordered``) not later than the stream's last."""
        if not is_finite_record(record):
            self.reject(stream, "non_finite")
            return
        if ordered:
            last = self._last_t.get(stream)
            if last is not None and record.t <= last:  # equal: the same measurement sent again
                self.reject(stream, "repeat" if record.t == last else "time_not_increasing")
                return
            self._last_t[stream] = record.t
        out.append(record)


def _admit_utc(gate: _Gate, out: list[Record], t: float, unix: float | None, source: str) -> None:
    """A :class:`UtcTime` reading (unordered: it only dates the log); an unset clock (0, None) is no reading,
    one outside ``UNIX_TIME_RANGE_S`` is rejected ("utc:implausible")."""
    if unix is None or unix == 0:
        return
    if not is_unix_time(unix):
        gate.reject("utc", "implausible")
        return
    gate.admit(out, "utc", UtcTime(t, float(unix), source), ordered=False)


def _vec(x: float, y: float, z: float, scale: float = 1.0) -> FloatArray:
    return np.array([x * scale, y * scale, z * scale], dtype=np.float64)


def _euler_q(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Quaternion body -> NED of ZYX Euler angles in rad (NaN quaternion for non-finite angles)."""
    if not (math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(yaw)):
        return np.full(4, np.nan)
    return quaternion.from_euler_one(float(roll), float(pitch), float(yaw))


def _unit_q(w: float, x: float, y: float, z: float) -> FloatArray:
    """A logged quaternion [w x y z] normalised (NaN when it is zero or not finite)."""
    q = np.array([w, x, y, z], dtype=np.float64)
    n = float(np.linalg.norm(q))
    if not (math.isfinite(n) and n > 0.5):  # a unit quaternion in float32 is never this short
        return np.full(4, np.nan)
    return q / n


def _ground_velocity(speed: float, course_deg: float, down: float) -> FloatArray:
    """NED velocity m/s from ground speed m/s, course over ground deg (from north, clockwise), down m/s."""
    c = math.radians(course_deg)
    return np.array([speed * math.cos(c), speed * math.sin(c), down])


# --------------------------------------------------------------------------- MAVLink
@dataclass(frozen=True, slots=True)
class MavlinkDecoderSettings:
    """How a :class:`MavlinkDecoder` picks its vehicle, clock and sources.

    sysid: the vehicle's system id; None = the first system whose HEARTBEAT names an autopilot
    (autopilot != MAV_AUTOPILOT_INVALID; a GCS (255) and radios (51) send INVALID).
    imu_source: one of ``IMU_PREFERENCE``; None = the best one arriving (:class:`_ImuChooser`).
    imu_rate_window: s of vehicle time over which the IMU messages' rates are compared.
    reboot_backstep: s the boot clock must step back to count as a reboot.
    gps_max_lag: s a GPS fix time may lag the clock and still be used as the measurement time.
    climb_gap: s between fixes beyond which no climb rate is differenced from GPS_RAW_INT altitudes.
    climb_baseline: s of fixes the GPS_RAW_INT climb rate is differenced over (module docstring).
    uere: m of 1-sigma position error per unit DOP, for receivers that report DOP only.
    max_pending: messages held before the vehicle and its clock are known (older ones are dropped).
    max_systems: system ids a :class:`MavlinkRouter` decodes at once (others are ignored and counted);
    max_unidentified: of them, systems still holding messages unidentified (a new one drops the oldest's):
    the bound on what a link of many system ids can make the station keep (~ max_unidentified x
    max_pending messages held, max_systems vehicles' states).
    """

    sysid: int | None = None
    imu_source: str | None = None
    imu_rate_window: float = 2.0
    reboot_backstep: float = 2.0
    gps_max_lag: float = 10.0
    climb_gap: float = 2.0
    climb_baseline: float = 1.0
    uere: float = 1.0
    max_pending: int = 20_000
    max_systems: int = 8
    max_unidentified: int = 4  # a log's vehicle, GCS and radio (RADIO_STATUS, no HEARTBEAT) fit

    def __post_init__(self) -> None:
        if self.imu_source is not None and self.imu_source not in IMU_PREFERENCE:
            raise ValueError(f"imu_source must be one of {IMU_PREFERENCE} or None, got {self.imu_source!r}")
        for name in ("imu_rate_window", "reboot_backstep", "gps_max_lag", "climb_gap", "climb_baseline", "uere"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("max_pending", "max_systems", "max_unidentified"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {getattr(self, name)!r}")


class _BootClock:
    """The vehicle's boot clock (s) on one monotonic base across reboots."""

    def __init__(self, backstep: float) -> None:
        self.backstep = backstep
        self.offset = 0.0  # s added to the boot clock since the last reboot
        self.boot: float | None = None  # s, latest boot-clock reading since the last reboot
        self.now: float | None = None  # s, latest time on the monotonic base
        self._wall: float | None = None  # receive time (s, GCS clock) of the message that set ``now``
        self.reboots: list[float] = []

    def observe(self, boot_s: float, wall: float | None) -> float:
        """A boot-clock reading (s) received at ``wall`` (s, or None): its time on the monotonic base."""
        if self.boot is not None and self.now is not None and boot_s < self.boot - self.backstep:
            gap = wall - self._wall if wall is not None and self._wall is not None else 0.0
            self.offset = self.now + max(gap, 1e-3) - boot_s
            self.reboots.append(self.now)
            self.boot = boot_s
        elif self.boot is None or boot_s > self.boot:
            self.boot = boot_s
        t = boot_s + self.offset
        if self.now is None or t > self.now:
            self.now, self._wall = t, wall
        return t


def _clock_reading(msg: Any, mtype: str) -> float | None:
    """The boot time in s a MAVLink message carries (None when it carries none usable)."""
    ms = getattr(msg, "time_boot_ms", None)
    if ms is not None:
        return ms * 1e-3
    if mtype in ("RAW_IMU", "HIGHRES_IMU"):
        s = msg.time_usec * 1e-6
        return s if 0.0 < s < MAX_BOOT_S else None
    return None


class _ImuChooser:
    """Which IMU message is the vehicle's IMU stream: the one arriving fastest over the last ``window`` s
    of vehicle time, the more preferred (``IMU_PREFERENCE``) at a like rate. Another message takes over
    when it arrives 1.5 times as fast as the chosen one, or at 0.9 times its rate and preferred (HIGHRES_IMU
    over RAW_IMU once a GCS asked for it), or when the chosen one stopped; SCALED_IMU2/3 (other IMUs) only
    while nothing of the first IMU arrives. A vehicle streams RAW_IMU at 1-4 Hz until asked: the first
    message seen is rarely the best one."""

    FASTER = 1.5
    LIKE = 0.9

    def __init__(self, window: float) -> None:
        self.window = window
        self._times: dict[str, deque[float]] = {}

    def observe(self, mtype: str, t: float) -> None:
        times = self._times.setdefault(mtype, deque())
        times.append(t)
        while times and times[0] < t - self.window:
            times.popleft()

    def rate(self, mtype: str, now: float) -> float:
        """Messages per s of vehicle time over the last window (at vehicle time ``now``)."""
        times = self._times.get(mtype)
        if times is None:
            return 0.0
        while times and times[0] <= now - self.window:
            times.popleft()
        return len(times) / self.window

    def best(self, current: str | None, now: float) -> str | None:
        """The IMU message to use from now on, given the one in use."""
        rates = {m: self.rate(m, now) for m in self._times}
        first = [m for m in IMU_PREFERENCE[:3] if rates.get(m, 0.0) > 0.0]
        pool = first or [m for m in IMU_PREFERENCE[3:] if rates.get(m, 0.0) > 0.0]
        if not pool:
            return current
        held = rates.get(current, 0.0) if current in pool else 0.0
        for m in pool:  # in order of preference
            if m == current:
                continue
            r = rates[m]
            preferred = current is None or IMU_PREFERENCE.index(m) < IMU_PREFERENCE.index(current)
            if held == 0.0 or r > self.FASTER * held or (preferred and r >= self.LIKE * held):
                current, held = m, r
        return current


class MavlinkDecoder:
    """pymavlink MAVLink messages of one vehicle -> records (see the module docstring for units and time).

    ``decode(msg)`` returns the records of that message (possibly none). Until the vehicle has been
    identified by its HEARTBEAT and has sent a message with a clock, messages are held (up to
    ``max_pending``) and decoded when both are known, so a log loses nothing of its first second.
    Messages of other systems or components are ignored (counted in ``ignored`` by system id).

    A vehicle's HEARTBEAT is decoded at once, held or not (t: the latest clock reading, 0 before any),
    so that a booting vehicle - ArduPilot sends only HEARTBEAT and SYS_STATUS while INITIALISING - is
    seen from its first one. When the boot clock goes back (a reboot) a :class:`Reboot` record comes
    first.

    One IMU stream per vehicle: ``imu_source`` is the setting, else the message :class:`_ImuChooser`
    picks as they arrive (switches are listed in ``imu_switches``: (t, message)); the magnetometer
    stream is that message's mag fields (the compass of the same board).
    """

    def __init__(self, settings: MavlinkDecoderSettings = MavlinkDecoderSettings()) -> None:
        self.settings = settings
        self.ignored: Counter[int] = Counter()
        self.vehicle: tuple[int, int] | None = None  # (sysid, compid)
        self.autopilot: int | None = None
        self.mav_type: int | None = None
        self.imu_source: str | None = settings.imu_source
        self.imu_switches: list[tuple[float, str]] = []
        self._imu_chooser = None if settings.imu_source else _ImuChooser(settings.imu_rate_window)
        self._gate = _Gate()
        self.rejected = self._gate.rejected
        self._clock = _BootClock(settings.reboot_backstep)
        self._pending: deque[Any] = deque()
        self._clocked: set[tuple[int, int]] = set()  # systems that sent a clock while pending
        self._ready = False
        self._fixes: deque[tuple[float, float]] = deque()  # (t s, alt m) of the fixes of the last climb_gap s
        self._handlers: dict[str, Callable[[Any, str, list[Record], float], None]] = {
            **{name: self._imu for name in IMU_PREFERENCE},
            "SCALED_PRESSURE": self._baro,
            "GPS_RAW_INT": self._gps,
            "ATTITUDE": self._attitude,
            "AHRS2": self._attitude,
            "ATTITUDE_QUATERNION": self._attitude_quaternion,
            "GLOBAL_POSITION_INT": self._global_position,
            "LOCAL_POSITION_NED": self._local_position,
            "SIMSTATE": self._simstate,
            "HEARTBEAT": self._heartbeat,
            "STATUSTEXT": self._statustext,
            "PARAM_VALUE": self._param_value,
            "SENSOR_OFFSETS": self._sensor_offsets,
            "VFR_HUD": self._vfr_hud,
            "COMMAND_ACK": self._command_ack,
            "MAG_CAL_PROGRESS": self._mag_cal_progress,
            "AVAILABLE_MODES": self._available_modes,
            "CURRENT_MODE": self._current_mode,
            "MAG_CAL_REPORT": self._mag_cal_report,
            "COMMAND_LONG": self._command_long,
            "SYSTEM_TIME": self._system_time,
        }

    @property
    def reboots(self) -> list[float]:
        """Times (s, monotonic base) of the last message before each detected reboot."""
        return self._clock.reboots

    @property
    def now(self) -> float | None:
        """The vehicle's latest clock reading, s on the monotonic base (None before any)."""
        return self._clock.now

    @property
    def pending(self) -> int:
        """Messages held until the vehicle and its clock are known."""
        return len(self._pending)

    def decode(self, msg: Any) -> list[Record]:
        """Records of one pymavlink message (empty when it holds none, or while held)."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self._gate.reject("link", "bad_data")
            return []
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if self._ready:
            if source != self.vehicle:
                self.ignored[source[0]] += 1
                return []
            return self._decode(msg, mtype)
        return self._hold(msg, mtype, source)

    def _hold(self, msg: Any, mtype: str, source: tuple[int, int]) -> list[Record]:
        """Hold a message until the vehicle and its clock are known; then decode everything held."""
        if self.vehicle is None and mtype == "HEARTBEAT" and msg.autopilot != AUTOPILOT_INVALID and (
                self.settings.sysid is None or source[0] == self.settings.sysid):
            self.vehicle, self.autopilot, self.mav_type = source, msg.autopilot, msg.type
            for other in (m for m in self._pending if (m.get_srcSystem(), m.get_srcComponent()) != source):
                self.ignored[other.get_srcSystem()] += 1
            self._pending = deque(m for m in self._pending
                                  if (m.get_srcSystem(), m.get_srcComponent()) == source)
        if self.vehicle is not None and source != self.vehicle:
            self.ignored[source[0]] += 1
            return []
        out: list[Record] = []
        if self.vehicle is not None and mtype == "HEARTBEAT" and self.vehicle not in self._clocked:
            self._heartbeat(msg, mtype, out, 0.0, streaming=False)  # at once: a booting vehicle is seen
        else:
            self._pending.append(msg)
        if len(self._pending) > self.settings.max_pending:
            self._pending.popleft()
            self._gate.reject("link", "unidentified_vehicle")
        if _clock_reading(msg, mtype) is not None:
            self._clocked.add(source)
        if self.vehicle is None or self.vehicle not in self._clocked:
            return out
        self._ready = True
        held, self._pending = list(self._pending), deque()
        first = next(m for m in held if _clock_reading(m, m.get_type()) is not None)
        self._clock.observe(_clock_reading(first, first.get_type()), getattr(first, "_timestamp", None))
        if self._imu_chooser is not None:  # what the first seconds held decides the first choice
            for m in held:
                name, boot = m.get_type(), _clock_reading(m, m.get_type())
                if name in IMU_PREFERENCE and boot is not None and self._imu_allowed(name):
                    self._imu_chooser.observe(name, boot + self._clock.offset)
            self._choose_imu(self._clock.now or 0.0)
        for m in held:
            out.extend(self._decode(m, m.get_type()))
        return out

    def _decode(self, msg: Any, mtype: str) -> list[Record]:
        boot = _clock_reading(msg, mtype)
        reboots = len(self._clock.reboots)
        t = self._clock.observe(boot, getattr(msg, "_timestamp", None)) if boot is not None else self._clock.now
        out: list[Record] = []
        if len(self._clock.reboots) > reboots and self.vehicle is not None:
            out.append(Reboot(t, self.vehicle[0]))
        handler = self._handlers.get(mtype)
        if handler is not None:
            handler(msg, mtype, out, t)
        return out

    # ----------------------------------------------------------------- sensors
    def _imu_allowed(self, mtype: str) -> bool:
        """RAW_IMU is scaled (mG, mrad/s, mGauss) only on ArduPilot; elsewhere it is ADC counts."""
        return mtype != "RAW_IMU" or self.autopilot == AUTOPILOT_ARDUPILOT

    def _choose_imu(self, t: float) -> None:
        best = self._imu_chooser.best(self.imu_source, t)
        if best != self.imu_source:
            self.imu_source = best
            self.imu_switches.append((t, best))

    def _is_imu_stream(self, msg: Any, mtype: str, t: float) -> bool:
        """Whether this IMU message (in arrival order) is a sample of the vehicle's IMU stream: its first IMU,
        the source chosen so far (the choice is updated here), and scaled (RAW_IMU only on ArduPilot)."""
        return imu_instance(msg, mtype) == 0 and self._takes_imu(mtype, t)

    def _takes_imu(self, mtype: str, t: float) -> bool:
        """Whether a message of the vehicle's first IMU (instance 0) of type ``mtype`` at ``t`` s, in arrival
        order, is a sample of its IMU stream (the source choice is updated here)."""
        if self._imu_chooser is not None and self._imu_allowed(mtype):
            self._imu_chooser.observe(mtype, t)
            if mtype != self.imu_source:
                self._choose_imu(t)
        if mtype != self.imu_source:
            return False
        if not self._imu_allowed(mtype):  # imu_source="RAW_IMU" set for a non-ArduPilot vehicle
            self._gate.reject("imu", "raw_imu_unscaled")
            return False
        return True

    def _imu(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        if not self._is_imu_stream(msg, mtype, t):
            return
        if mtype == "HIGHRES_IMU":
            gyro = _vec(msg.xgyro, msg.ygyro, msg.zgyro)
            accel = _vec(msg.xacc, msg.yacc, msg.zacc)
            updated = msg.fields_updated
            mag = (_vec(msg.xmag, msg.ymag, msg.zmag)
                   if updated == 0 or updated & HIGHRES_MAG_UPDATED == HIGHRES_MAG_UPDATED else None)
        else:
            gyro = _vec(msg.xgyro, msg.ygyro, msg.zgyro, 1e-3)
            accel = _vec(msg.xacc, msg.yacc, msg.zacc, G_PER_MILLI_G)
            mag = _vec(msg.xmag, msg.ymag, msg.zmag, 1e-3)
        if not accel.any():
            self._gate.reject("imu", "zero")  # an absent sensor reports zeros
        else:
            self._gate.admit(out, "imu", ImuSample(t, gyro, accel))
        if mag is not None:
            if not mag.any():
                self._gate.reject("mag", "zero")  # no compass, or not yet initialised
            else:
                self._gate.admit(out, "mag", MagSample(t, mag))

    def _baro(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        if msg.press_abs <= 0.0:  # (NaN goes on to the gate)
            self._gate.reject("baro", "zero")
            return
        self._gate.admit(out, "baro", BaroSample(t, float(msg.press_abs) * 100.0, msg.temperature * 0.01))

    def _gps(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        if msg.fix_type < 2:
            self._gate.reject("gps", "no_fix")
            return
        if msg.vel == 65535:
            self._gate.reject("gps", "no_velocity")
            return
        fix_boot = msg.time_usec * 1e-6
        if fix_boot >= MAX_BOOT_S:  # a Unix time (some autopilots; ArduPilot and PX4 send a boot time)
            _admit_utc(self._gate, out, t, fix_boot, mtype)
        if 0.0 < fix_boot < MAX_BOOT_S and self.now is not None:
            fix_t = fix_boot + self._clock.offset
            if self.now - self.settings.gps_max_lag <= fix_t <= self.now + 1.0:
                t = fix_t
        alt = msg.alt * 1e-3
        while self._fixes and not 0.0 < t - self._fixes[0][0] <= self.settings.climb_gap:
            self._fixes.popleft()  # too old, or a time step back (a reboot)
        climb = 0.0
        if self._fixes:
            old = [f for f in self._fixes if t - f[0] >= self.settings.climb_baseline]
            t0, alt0 = old[-1] if old else self._fixes[0]
            climb = (alt - alt0) / (t - t0)
        course = 0.0 if msg.cog == 65535 else msg.cog * 0.01
        uere = self.settings.uere
        h_acc = getattr(msg, "h_acc", 0) * 1e-3 or (0.0 if msg.eph == 65535 else msg.eph * 0.01 * uere)
        v_acc = getattr(msg, "v_acc", 0) * 1e-3 or (0.0 if msg.epv == 65535 else msg.epv * 0.01 * uere)
        speed_acc = getattr(msg, "vel_acc", 0) * 1e-3
        sample = GpsSample(t, msg.lat * 1e-7, msg.lon * 1e-7, alt, _ground_velocity(msg.vel * 0.01, course, -climb),
                           h_acc, v_acc, speed_acc, int(msg.fix_type), int(msg.satellites_visible))
        before = len(out)
        self._gate.admit(out, "gps", sample)
        if len(out) > before:
            self._fixes.append((t, alt))

    # ----------------------------------------------------------------- onboard estimate, truth
    def _attitude(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        self._gate.admit(out, f"attitude:{mtype}", OnboardAttitude(t, _euler_q(msg.roll, msg.pitch, msg.yaw), mtype))

    def _attitude_quaternion(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        self._gate.admit(out, f"attitude:{mtype}", OnboardAttitude(t, _unit_q(msg.q1, msg.q2, msg.q3, msg.q4), mtype))

    def _global_position(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        if abs(msg.lat) < NULL_ISLAND_DEGE7 and abs(msg.lon) < NULL_ISLAND_DEGE7:
            self._gate.reject("position", "unset")  # no origin yet: ArduPilot reports about (0, 0)
            return
        self._gate.admit(out, "position", OnboardPosition(t, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                                                          _vec(msg.vx, msg.vy, msg.vz, 0.01), mtype))

    def _local_position(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        self._gate.admit(out, "local", OnboardLocal(t, _vec(msg.x, msg.y, msg.z), _vec(msg.vx, msg.vy, msg.vz), mtype))

    def _simstate(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        self._gate.admit(out, "truth", TruthState(t, _euler_q(msg.roll, msg.pitch, msg.yaw), msg.lat * 1e-7,
                                                  msg.lng * 1e-7, None, None, None, mtype))

    # ----------------------------------------------------------------- housekeeping
    def _heartbeat(self, msg: Any, mtype: str, out: list[Record], t: float, streaming: bool = True) -> None:
        sysid, compid = self.vehicle or (msg.get_srcSystem(), msg.get_srcComponent())
        self._gate.admit(out, "heartbeat", Heartbeat(t, sysid, compid, msg.type, msg.autopilot, msg.base_mode,
                                                     msg.custom_mode, bool(msg.base_mode & ARMED_FLAG),
                                                     msg.system_status, streaming), ordered=False)
        wall = getattr(msg, "_timestamp", None)  # its arrival (a .tlog's recorded one): the GCS's clock
        if streaming and wall is not None and is_unix_time(wall):
            self._gate.admit(out, "utc", UtcTime(t, float(wall), GCS_CLOCK), ordered=False)

    def _statustext(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
        self._gate.admit(out, "text", StatusText(t, int(msg.severity), text.rstrip("\x00")), ordered=False)

    def _param_value(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else bytes(msg.param_id).decode("ascii", "replace")
        name = name.rstrip("\x00")
        self._gate.admit(out, "param", Parameter(t, name, float(msg.param_value), int(msg.param_type),
                                                 int(msg.param_index), int(msg.param_count)), ordered=False)
        if name == "COMPASS_DEC":
            self._gate.admit(out, "declination", Declination(t, float(msg.param_value), name), ordered=False)

    def _sensor_offsets(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        self._gate.admit(out, "declination", Declination(t, float(msg.mag_declination), mtype), ordered=False)

    def _vfr_hud(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        self._gate.admit(out, "throttle", ThrottleSample(t, msg.throttle * 0.01))

    def _system_time(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        """The vehicle's UTC (time_unix_usec; 0 until its clock is set, from GPS or a GCS) at its time_boot_ms."""
        _admit_utc(self._gate, out, t, msg.time_unix_usec * 1e-6, mtype)

    # ----------------------------------------------------------------- command answers (events: unordered)
    def _command_ack(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        sysid, compid = self.vehicle or (msg.get_srcSystem(), msg.get_srcComponent())
        self._gate.admit(out, "command_ack", CommandAck(
            t, sysid, compid, int(msg.command), int(msg.result), int(getattr(msg, "progress", 0)),
            int(getattr(msg, "result_param2", 0)), int(getattr(msg, "target_system", 0)),
            int(getattr(msg, "target_component", 0))), ordered=False)

    def _available_modes(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        sysid = self.vehicle[0] if self.vehicle else msg.get_srcSystem()
        name = msg.mode_name if isinstance(msg.mode_name, str) else bytes(msg.mode_name).decode("utf-8", "replace")
        self._gate.admit(out, "modes", AvailableMode(t, sysid, int(msg.number_modes), int(msg.mode_index),
                                                     int(msg.standard_mode), int(msg.custom_mode),
                                                     int(msg.properties), name.rstrip("\x00")), ordered=False)

    def _current_mode(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        sysid = self.vehicle[0] if self.vehicle else msg.get_srcSystem()
        self._gate.admit(out, "modes", CurrentMode(t, sysid, int(msg.standard_mode), int(msg.custom_mode),
                                                   int(msg.intended_custom_mode)), ordered=False)

    def _mag_cal_progress(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        self._gate.admit(out, "mag_cal", MagCalProgress(t, int(msg.compass_id), int(msg.cal_status), int(msg.attempt),
                                                        int(msg.completion_pct)), ordered=False)

    def _command_long(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        """A vehicle's own COMMAND_LONG to the GCS: only its accelerometer calibration's pose requests are read."""
        if int(msg.command) == mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS:
            sysid = self.vehicle[0] if self.vehicle else msg.get_srcSystem()
            self._gate.admit(out, "accel_cal", AccelCalPose(t, sysid, int(msg.param1)), ordered=False)

    def _mag_cal_report(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        self._gate.admit(out, "mag_cal", MagCalReport(
            t, int(msg.compass_id), int(msg.cal_status), bool(msg.autosaved), float(msg.fitness),
            _vec(msg.ofs_x, msg.ofs_y, msg.ofs_z), _vec(msg.diag_x, msg.diag_y, msg.diag_z),
            _vec(msg.offdiag_x, msg.offdiag_y, msg.offdiag_z), float(getattr(msg, "scale_factor", 0.0))),
            ordered=False)


class MavlinkRouter:
    """pymavlink MAVLink messages of any number of vehicles on one link -> records, kept apart by system id.

    Each system id gets its own :class:`MavlinkDecoder` (its own clock and reboots, IMU source and
    gate) on its first message; that decoder holds the system's messages (up to ``max_pending``) until
    its HEARTBEAT names an autopilot, then picks that component as the vehicle, as for a log. A source
    (sysid, compid) whose latest HEARTBEAT says MAV_AUTOPILOT_INVALID (a GCS (255), a radio (51), a
    companion computer) is a bystander: its messages are ignored, not held, so it never becomes a
    vehicle (what it sent before its first HEARTBEAT stays held, bounded, like any unidentified
    system's). With ``settings.sysid`` set only that system is decoded. At most ``settings.max_systems``
    systems are decoded, at most ``max_unidentified`` of them still unidentified (the oldest of those is
    forgotten for a new one): a link that names every system id keeps a bounded amount.

    ``decode(msg)`` returns the records of that message, preceded by a :class:`VehicleTag` when they
    are of another vehicle than the records it returned last (records are not wrapped, order is kept).

    Counters: ``ignored`` (messages not decoded, by system id: bystanders, systems other than
    ``settings.sysid``, other components of a vehicle's system) and ``rejected`` (``"stream:reason"``)
    are the router's own plus every decoder's; ``decoders[sysid]`` holds one system's. They and
    ``vehicles`` are new copies on each read, safe to take from another thread than the decoding one.
    """

    def __init__(self, settings: MavlinkDecoderSettings = MavlinkDecoderSettings()) -> None:
        self.settings = settings
        self.decoders: dict[int, MavlinkDecoder] = {}  # sysid -> its decoder, in the order first heard
        self._ignored: Counter[int] = Counter()
        self._rejected: Counter[str] = Counter()
        self._bystanders: set[tuple[int, int]] = set()
        self._current: int | None = None  # sysid of the records returned last

    @property
    def vehicles(self) -> dict[int, tuple[int, int]]:
        """Identified vehicles: sysid -> (sysid, compid) of the autopilot, systems in the order first heard."""
        return {sysid: d.vehicle for sysid, d in list(self.decoders.items()) if d.vehicle is not None}

    @property
    def ignored(self) -> Counter[int]:
        """Messages not decoded, by system id (a new Counter: the sum over the router and its decoders)."""
        total = Counter(self._ignored)
        for decoder in list(self.decoders.values()):  # copies first: the link thread may be adding
            total.update(dict(decoder.ignored))
        return total

    @property
    def rejected(self) -> Counter[str]:
        """Rejected records and messages by ``"stream:reason"``, summed over every vehicle (a new Counter)."""
        total = Counter(self._rejected)
        for decoder in list(self.decoders.values()):
            total.update(dict(decoder.rejected))
        return total

    def decode(self, msg: Any) -> list[Record]:
        """Records of one pymavlink message (empty when it holds none, is ignored or held), a
        ``VehicleTag`` first when its vehicle differs from the last records' one."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self._rejected["link:bad_data"] += 1
            return []
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype == "HEARTBEAT":
            if msg.autopilot == AUTOPILOT_INVALID:
                self._bystanders.add(source)
            else:
                self._bystanders.discard(source)
        sysid = source[0]
        if source in self._bystanders or self.settings.sysid not in (None, sysid):
            self._ignored[sysid] += 1
            return []
        decoder = self.decoders.get(sysid)
        if decoder is None:
            if not self._room_for_a_system():
                self._ignored[sysid] += 1
                return []
            decoder = self.decoders[sysid] = MavlinkDecoder(replace(self.settings, sysid=sysid))
        out = decoder.decode(msg)
        if out and sysid != self._current:
            self._current = sysid
            out.insert(0, VehicleTag(out[0].t, sysid))
        return out

    def _room_for_a_system(self) -> bool:
        """Whether a new system id gets a decoder (``max_systems``); beyond ``max_unidentified`` systems not
        identified yet, the oldest of them is forgotten (a "link:unidentified_forgotten" rejection; its held
        messages counted as ignored)."""
        if len(self.decoders) >= self.settings.max_systems:
            return False
        unidentified = [sysid for sysid, d in self.decoders.items() if d.vehicle is None]
        if len(unidentified) >= self.settings.max_unidentified:
            oldest = self.decoders.pop(unidentified[0])
            self._rejected["link:unidentified_forgotten"] += 1
            self._ignored.update(dict(oldest.ignored))
            self._ignored[unidentified[0]] += oldest.pending
        return True


# --------------------------------------------------------------------------- DataFlash
@dataclass(frozen=True, slots=True)
class DataflashDecoderSettings:
    """uere: m of 1-sigma position error per unit DOP, for GPS records without a GPA accuracy record."""

    uere: float = 1.0

    def __post_init__(self) -> None:
        if not self.uere > 0.0:
            raise ValueError(f"uere must be > 0 m, got {self.uere}")


EKF_SOURCES = ("XKF1", "NKF1", "EKF1")  # EKF3, EKF2, the old EKF: position/velocity record names
EKF_OF_AHRS_TYPE = {2: "NKF1", 3: "XKF1"}  # AHRS_EKF_TYPE -> the EKF the vehicle flies on


DATAFLASH_ARMING_EVENTS = {10: True, 11: False}  # ArduPilot LogEvent ARMED, DISARMED


class DataflashDecoder:
    """ArduPilot DataFlash (.bin) messages from pymavlink's DFReader -> records.

    Instance 0 of every sensor (IMU / MAG / BARO / GPS with field I = 0, or the unnumbered names of old
    logs: IMU, not IMU2); core 0 of the EKF (C = 0). Time: ``TimeUS / 1e6`` or ``TimeMS / 1e3`` (boot
    clock); the GPS of old logs carries the GPS time of week in TimeMS and its boot time in ``T`` (ms),
    which is used. Records without a time field (old PARM, MSG) take the latest time seen (0 before any).
    The onboard local estimate is the EKF named by AHRS_EKF_TYPE when that parameter precedes it, else
    the first of EKF_SOURCES seen. A GPS record waits for its GPA record (same TimeUS, HAcc/VAcc/SAcc in
    m, m, m/s) once the log has shown it writes them; call :meth:`finish` at the end of the log. MODE gives
    :class:`ModeChange` (its ModeNum, else Mode), EV 10 / 11 and ARM give :class:`ArmingChange`. A GPS record
    with a fix gives a :class:`UtcTime` from its GPS week and ms of week (GWk / GMS; an old log's Week and
    TimeMS), less the leap seconds of that date (``GPS_LEAP_SECONDS``).
    MagX/Y/Z are the corrected field (module docstring): the logged OfsX/Y/Z are not applied again.
    """

    MESSAGE_TYPES = ("IMU", "MAG", "BARO", "GPS", "GPA", "ATT", "AHR2", *EKF_SOURCES, "SIM", "SIM2", "PARM", "MSG",
                     "MODE", "EV", "ARM")

    def __init__(self, settings: DataflashDecoderSettings = DataflashDecoderSettings()) -> None:
        self.settings = settings
        self._gate = _Gate()
        self.rejected = self._gate.rejected
        self.ekf_source: str | None = None
        self._t = 0.0
        self._held_gps: tuple[Any, float] | None = None
        self._writes_gpa = False
        self._handlers: dict[str, Callable[[Any, str, list[Record], float], None]] = {
            "IMU": self._imu, "MAG": self._mag, "BARO": self._baro, "GPS": self._gps, "GPA": self._gpa,
            "ATT": self._attitude, "AHR2": self._attitude, **{name: self._ekf for name in EKF_SOURCES},
            "SIM": self._sim, "SIM2": self._sim2, "PARM": self._parm, "MSG": self._msg,
            "MODE": self._mode, "EV": self._event, "ARM": self._arm,
        }

    def decode(self, msg: Any) -> list[Record]:
        """Records of one DFReader message (empty when it holds none)."""
        mtype = msg.get_type()
        handler = self._handlers.get(mtype)
        if handler is None:
            return []
        if getattr(msg, "I", 0) != 0 or getattr(msg, "C", 0) != 0:
            return []  # other sensor instances and EKF cores
        t = self._time(msg, mtype)
        out: list[Record] = []
        handler(msg, mtype, out, t)
        return out

    def finish(self) -> list[Record]:
        """Records still held at the end of the log (a GPS record whose GPA never came)."""
        out: list[Record] = []
        if self._held_gps is not None:
            self._emit_gps(out, *self._held_gps, None)
            self._held_gps = None
        return out

    def _time(self, msg: Any, mtype: str) -> float:
        if mtype == "GPS" and hasattr(msg, "T"):
            t = msg.T * 1e-3
        elif hasattr(msg, "TimeUS"):
            t = msg.TimeUS * 1e-6
        elif hasattr(msg, "TimeMS"):
            t = msg.TimeMS * 1e-3
        else:
            return self._t
        self._t = max(self._t, t)
        return t

    def _imu(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        gyro, accel = _vec(msg.GyrX, msg.GyrY, msg.GyrZ), _vec(msg.AccX, msg.AccY, msg.AccZ)
        self._gate.admit(out, "imu", ImuSample(t, gyro, accel))

    def _mag(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        field_ = _vec(msg.MagX, msg.MagY, msg.MagZ, 1e-3)
        if not field_.any():
            self._gate.reject("mag", "zero")
            return
        self._gate.admit(out, "mag", MagSample(t, field_))

    def _baro(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        if msg.Press <= 0.0:
            self._gate.reject("baro", "zero")
            return
        self._gate.admit(out, "baro", BaroSample(t, float(msg.Press), float(msg.Temp)))

    def _gps(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        if msg.Status >= 2:  # a fix: its GPS time is solved
            if hasattr(msg, "GWk"):
                _admit_utc(self._gate, out, t, gps_week_to_unix(msg.GWk, msg.GMS), mtype)
            elif hasattr(msg, "Week"):  # an old log: its GPS TimeMS is the time of week
                _admit_utc(self._gate, out, t, gps_week_to_unix(msg.Week, msg.TimeMS), mtype)
        if self._held_gps is not None:
            self._emit_gps(out, *self._held_gps, None)
            self._held_gps = None
        if self._writes_gpa:
            self._held_gps = (msg, t)
        else:
            self._emit_gps(out, msg, t, None)

    def _gpa(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        self._writes_gpa = True
        if self._held_gps is not None and getattr(self._held_gps[0], "TimeUS", None) == msg.TimeUS:
            self._emit_gps(out, *self._held_gps, msg)
            self._held_gps = None

    def _emit_gps(self, out: list[Record], msg: Any, t: float, gpa: Any | None) -> None:
        if msg.Status < 2:
            self._gate.reject("gps", "no_fix")
            return
        uere = self.settings.uere
        if gpa is not None:
            h_acc, v_acc, speed_acc = float(gpa.HAcc), float(gpa.VAcc), float(gpa.SAcc)
        else:
            h_acc, v_acc, speed_acc = float(msg.HDop) * uere, 0.0, 0.0
        sats = getattr(msg, "NSats", 0)
        self._gate.admit(out, "gps", GpsSample(t, float(msg.Lat), float(msg.Lng), float(msg.Alt),
                                               _ground_velocity(msg.Spd, msg.GCrs, msg.VZ), h_acc, v_acc,
                                               speed_acc, int(msg.Status), int(sats)))

    def _attitude(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        q = _euler_q(math.radians(msg.Roll), math.radians(msg.Pitch), math.radians(msg.Yaw))
        self._gate.admit(out, f"attitude:{mtype}", OnboardAttitude(t, q, mtype))

    def _ekf(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        if self.ekf_source is None:
            self.ekf_source = mtype
        if mtype != self.ekf_source:
            return
        self._gate.admit(out, "local", OnboardLocal(t, _vec(msg.PN, msg.PE, msg.PD), _vec(msg.VN, msg.VE, msg.VD),
                                                    mtype))

    def _sim(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        if hasattr(msg, "Q1"):
            q = _unit_q(msg.Q1, msg.Q2, msg.Q3, msg.Q4)
        else:
            q = _euler_q(math.radians(msg.Roll), math.radians(msg.Pitch), math.radians(msg.Yaw))
        self._gate.admit(out, "truth", TruthState(t, q, float(msg.Lat), float(msg.Lng), float(msg.Alt), None, None,
                                                  mtype))

    def _sim2(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        self._gate.admit(out, "truth_local", TruthState(t, None, None, None, None, _vec(msg.PN, msg.PE, msg.PD),
                                                        _vec(msg.VN, msg.VE, msg.VD), mtype))

    def _parm(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        name, value = str(msg.Name), float(msg.Value)
        self._gate.admit(out, "param", Parameter(t, name, value), ordered=False)
        if name == "COMPASS_DEC":
            self._gate.admit(out, "declination", Declination(t, value, name), ordered=False)
        elif name == "AHRS_EKF_TYPE" and self.ekf_source is None:
            self.ekf_source = EKF_OF_AHRS_TYPE.get(int(value))

    def _msg(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        self._gate.admit(out, "text", StatusText(t, None, str(msg.Message)), ordered=False)

    def _mode(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        number = getattr(msg, "ModeNum", getattr(msg, "Mode", None))
        if isinstance(number, numbers.Real) and math.isfinite(number):  # (numpy's too: the columnar reader's)
            self._gate.admit(out, "mode", ModeChange(t, int(number)), ordered=False)
        else:
            self._gate.reject("mode", "no_mode_number")

    def _event(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        armed = DATAFLASH_ARMING_EVENTS.get(int(getattr(msg, "Id", -1)))
        if armed is not None:
            self._gate.admit(out, "arming", ArmingChange(t, armed), ordered=False)

    def _arm(self, msg: Any, mtype: str, out: list[Record], t: float) -> None:
        self._gate.admit(out, "arming", ArmingChange(t, bool(msg.ArmState)), ordered=False)


# --------------------------------------------------------------------------- ULog
ULOG_SEVERITY_BASE = ord("0")  # ULog log levels are the ASCII digits '0' (emergency) .. '7' (debug)


def _ulog_time(data: dict[str, FloatArray]) -> FloatArray:
    """Sample times in s: ``timestamp_sample`` (the measurement) where logged and non-zero, else
    ``timestamp`` (the publication), both on the boot clock in us."""
    t = data["timestamp"].astype(np.float64)
    sample = data.get("timestamp_sample")
    if sample is not None:
        t = np.where(sample > 0, sample.astype(np.float64), t)
    return t * 1e-6


def _ulog_columns(data: dict[str, FloatArray], names: list[str], scale: float = 1.0) -> FloatArray:
    return np.column_stack([data[n].astype(np.float64) * scale for n in names])


class UlogDecoder:
    """A PX4 ULog (``pyulog.ULog``) -> time-ordered records (PX4 topics are SI already).

    Topics (instance 0): sensor_combined (gyro_rad rad/s, accelerometer_m_s2 m/s^2, body FRD),
    vehicle_magnetometer (magnetometer_ga), vehicle_air_data (baro_pressure_pa, baro_temp_celcius),
    vehicle_gps_position (latitude_deg/longitude_deg/altitude_msl_m, or the older lat/lon degE7 and alt
    mm; vel_n/e/d_m_s; eph/epv m and s_variance_m_s m/s, PX4's 1-sigma accuracies; fix_type),
    vehicle_attitude (q [w x y z] body FRD -> NED), vehicle_local_position (x y z m, vx vy vz m/s NED).
    Parameters become ``Parameter`` records (EKF2_MAG_DECL deg -> a ``Declination`` in rad), logged
    messages ``StatusText``. The accelerometer of a sensor_combined row is taken at the row's gyro time
    (its relative timestamp is a fraction of a sample period). vehicle_status gives the changes of nav_state
    (:class:`ModeChange`, ``custom_mode`` = the nav_state: ``PX4_NAVIGATION_STATES`` names them) and of
    arming (:class:`ArmingChange`, armed = arming_state ARMING_STATE_ARMED) at the row's timestamp, the first
    row's mode included; vehicle_gps_position time_utc_usec (UTC, 0 until the receiver has the time) gives
    :class:`UtcTime` readings.
    """

    TOPICS = ("sensor_combined", "vehicle_magnetometer", "vehicle_air_data", "vehicle_gps_position",
              "vehicle_attitude", "vehicle_local_position", "vehicle_status")
    ACCEL_INVALID = 2147483647  # sensor_combined accelerometer_timestamp_relative: no accelerometer data

    def __init__(self) -> None:
        self._gate = _Gate()
        self.rejected = self._gate.rejected

    def decode(self, ulog: Any) -> list[Record]:
        """All records of the log, sorted by time (stable: within a time, in topic order)."""
        out: list[Record] = []
        for dataset in ulog.data_list:
            if dataset.multi_id == 0 and dataset.name in self.TOPICS:
                getattr(self, "_" + dataset.name)(dataset.data, out)
        start = ulog.start_timestamp * 1e-6
        for name, value in ulog.initial_parameters.items():
            self._gate.admit(out, "param", Parameter(start, name, float(value)), ordered=False)
            if name == "EKF2_MAG_DECL":
                self._gate.admit(out, "declination", Declination(start, math.radians(value), name), ordered=False)
        for m in ulog.logged_messages:
            level = m.log_level - ULOG_SEVERITY_BASE if m.log_level >= ULOG_SEVERITY_BASE else m.log_level
            self._gate.admit(out, "text", StatusText(m.timestamp * 1e-6, int(level), m.message), ordered=False)
        out.sort(key=lambda r: r.t)
        return out

    def _sensor_combined(self, d: dict[str, FloatArray], out: list[Record]) -> None:
        t = d["timestamp"] * 1e-6
        gyro = _ulog_columns(d, [f"gyro_rad[{i}]" for i in range(3)])
        accel = _ulog_columns(d, [f"accelerometer_m_s2[{i}]" for i in range(3)])
        valid = d["accelerometer_timestamp_relative"] != self.ACCEL_INVALID
        for i in range(t.shape[0]):
            if valid[i]:
                self._gate.admit(out, "imu", ImuSample(float(t[i]), gyro[i], accel[i]))
            else:
                self._gate.reject("imu", "no_accel")

    def _vehicle_magnetometer(self, d: dict[str, FloatArray], out: list[Record]) -> None:
        field_ = _ulog_columns(d, [f"magnetometer_ga[{i}]" for i in range(3)])
        for t, f in zip(_ulog_time(d), field_, strict=True):
            self._gate.admit(out, "mag", MagSample(float(t), f))

    def _vehicle_air_data(self, d: dict[str, FloatArray], out: list[Record]) -> None:
        for t, p, temp in zip(_ulog_time(d), d["baro_pressure_pa"], d["baro_temp_celcius"], strict=True):
            self._gate.admit(out, "baro", BaroSample(float(t), float(p), float(temp)))

    def _vehicle_gps_position(self, d: dict[str, FloatArray], out: list[Record]) -> None:
        if "latitude_deg" in d:
            lla = _ulog_columns(d, ["latitude_deg", "longitude_deg", "altitude_msl_m"])
        else:
            lla = np.column_stack([_ulog_columns(d, ["lat", "lon"], 1e-7), _ulog_columns(d, ["alt"], 1e-3)])
        vel = _ulog_columns(d, ["vel_n_m_s", "vel_e_m_s", "vel_d_m_s"])
        acc = _ulog_columns(d, ["eph", "epv", "s_variance_m_s"])
        sats = d.get("satellites_used", np.zeros_like(d["fix_type"]))
        utc = d.get("time_utc_usec")
        for i, t in enumerate(_ulog_time(d)):
            if utc is not None:
                _admit_utc(self._gate, out, float(t), int(utc[i]) * 1e-6, "vehicle_gps_position")
            if d["fix_type"][i] < 2:
                self._gate.reject("gps", "no_fix")
                continue
            self._gate.admit(out, "gps", GpsSample(float(t), float(lla[i, 0]), float(lla[i, 1]), float(lla[i, 2]),
                                                   vel[i], float(acc[i, 0]), float(acc[i, 1]), float(acc[i, 2]),
                                                   int(d["fix_type"][i]), int(sats[i])))

    def _vehicle_attitude(self, d: dict[str, FloatArray], out: list[Record]) -> None:
        q = _ulog_columns(d, [f"q[{i}]" for i in range(4)])
        for t, row in zip(_ulog_time(d), q, strict=True):
            self._gate.admit(out, "attitude:vehicle_attitude",
                             OnboardAttitude(float(t), _unit_q(*row), "vehicle_attitude"))

    def _vehicle_local_position(self, d: dict[str, FloatArray], out: list[Record]) -> None:
        pos = _ulog_columns(d, ["x", "y", "z"])
        vel = _ulog_columns(d, ["vx", "vy", "vz"])
        for i, t in enumerate(_ulog_time(d)):
            self._gate.admit(out, "local", OnboardLocal(float(t), pos[i], vel[i], "vehicle_local_position"))


    def _vehicle_status(self, d: dict[str, FloatArray], out: list[Record]) -> None:
        t = d["timestamp"] * 1e-6
        nav, arming = d.get("nav_state"), d.get("arming_state")
        for i in range(t.shape[0]):
            if nav is not None and (i == 0 or nav[i] != nav[i - 1]):
                self._gate.admit(out, "mode", ModeChange(float(t[i]), int(nav[i])), ordered=False)
            if arming is not None and (i == 0 or arming[i] != arming[i - 1]):
                self._gate.admit(out, "arming", ArmingChange(float(t[i]), int(arming[i]) == PX4_ARMING_STATE_ARMED),
                                 ordered=False)


def ulog_firmware(ulog: Any) -> str:
    """A firmware description of a ULog: system name, release (from ver_sw_release 0xAABBCCTT) and board."""
    info = ulog.msg_info_dict
    text = str(info.get("sys_name", "PX4"))
    release = info.get("ver_sw_release")
    if release:
        kind = {255: "", 192: " rc", 128: " beta", 64: " alpha"}.get(release & 0xFF, " dev")
        text += f" v{release >> 24 & 0xFF}.{release >> 16 & 0xFF}.{release >> 8 & 0xFF}{kind}"
    if "ver_hw" in info:
        text += f" ({info['ver_hw']})"
    return text


__all__ = ["ACCELCAL_FAILED", "ACCELCAL_SUCCESS", "AccelCalPose",
           "AUTOPILOT_ARDUPILOT", "AUTOPILOT_INVALID", "AUTOPILOT_PX4", "ArmingChange", "CommandAck",
           "DataflashDecoder", "DataflashDecoderSettings", "Declination", "GCS_CLOCK", "Heartbeat", "IMU_PREFERENCE",
           "MagCalProgress", "MagCalReport", "AvailableMode", "CurrentMode", "MavlinkDecoder", "MavlinkDecoderSettings",
           "MavlinkRouter", "ModeChange",
           "OnboardAttitude", "OnboardLocal", "OnboardPosition", "PX4_NAVIGATION_STATES", "Parameter", "Reboot",
           "Record", "StatusText", "TruthState", "UlogDecoder", "UtcTime", "VehicleTag", "firmware_family",
           "gps_week_to_unix", "imu_instance", "is_initialising", "is_unix_time", "mavlink", "mode_name", "mode_table",
           "ulog_firmware"]
