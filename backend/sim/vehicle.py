"""The simulated flapping-wing vehicle as a MAVLink autopilot: a recorded simulator flight streamed in
sim time, and commands answered the way ArduPilot answers them (see the ArduPlane SITL recordings in
``shared/data/sitl``).

    result = simulate("circuit", seed=0)
    with SimVehicle(result, "udpout:127.0.0.1:14550", VehicleSettings(speed=10.0)) as vehicle:
        vehicle.start()          # a thread paces the flight; or vehicle.run(stop_event) / step_until(t)
        ...
    # or, for the CLI:  run_vehicle("udpout:127.0.0.1:14550", 1.0, "circuit", 0, None)

Identity. System 1, component 1 (MAV_COMP_ID_AUTOPILOT1); HEARTBEAT ``type`` 16
(MAV_TYPE_FLAPPING_WING) and ``autopilot`` 3 (MAV_AUTOPILOT_ARDUPILOTMEGA): the vehicle speaks the
ardupilotmega dialect (SIMSTATE, MAG_CAL_PROGRESS/REPORT) and follows ArduPilot's command semantics,
so a GCS treats it as ArduPilot. ``time_boot_ms`` / ``time_usec`` are simulation time.

Messages and default rates (sim-time Hz; ``VehicleSettings.rates`` overrides, SET_MESSAGE_INTERVAL and
REQUEST_DATA_STREAM change them live; no stream goes faster than its source):

=================== ====== =====================================================================
message              Hz     content
=================== ====== =====================================================================
HEARTBEAT            1      custom_mode from :data:`MODES`; base_mode CUSTOM_MODE_ENABLED | MANUAL_INPUT
                            | SAFETY_ARMED when armed | STABILIZE (not MANUAL) | GUIDED+AUTO (AUTO,
                            RTL, LOITER); system_status STANDBY / ACTIVE (armed) / CALIBRATING
SYS_STATUS           1      gyro, accel, mag, baro, GPS, AHRS present/enabled; GPS unhealthy without fix
HIGHRES_IMU          200    sensors, float SI: specific force m/s^2 and rate rad/s body FRD (a
                            level vehicle at rest reads zacc = -9.8), field in gauss, abs_pressure hPa,
                            pressure_alt m (ISA), temperature degC; ``fields_updated`` bits 0-5 every
                            message, 6-8 only when a new magnetometer sample (100 Hz) came in, 9, 11,
                            12 only with a new barometer sample (50 Hz). As ArduPilot's, the field
                            and the specific force are corrected by the vehicle's calibration
                            parameters (COMPASS_OFS/DIA/ODI, INS_ACCOFFS/ACCSCAL:
                            backend.calibration.ardupilot_params; identity by default), so an uploaded
                            fit removes the simulated hard and soft iron
SCALED_PRESSURE      50     press_abs hPa, temperature cdegC (int16), press_diff 0
GPS_RAW_INT          5      one per fix as it ARRIVES (latency ~0.1 s); time_usec = the fix's
                            validity time; lat/lon degE7, alt mm MSL, vel cm/s ground speed, cog
                            cdeg; eph/epv = h_acc/v_acc in cm (an HDOP proxy for a 1 m UERE);
                            MAVLink2 extensions h_acc, v_acc mm, vel_acc mm/s (the receiver's 1-sigma);
                            fix_type 3 with 10 satellites; during a dropout fix_type 1 (NO_FIX) with
                            the last position, eph/epv UINT16_MAX, at the GPS rate
ATTITUDE             25     the vehicle's OWN estimate: truth rotated by a wandering error (below);
                            rates = gyro minus its true bias (a calibrated gyro), rad/s
GLOBAL_POSITION_INT  10     own estimate: truth + wandering error; alt mm MSL, relative_alt mm above
                            the origin (home), vx/vy/vz cm/s NED, hdg cdeg of the estimated yaw
SIMSTATE             25     truth (ArduPilot's SITL message): roll, pitch, yaw rad; xacc.. true body
                            specific force m/s^2; xgyro.. true body rate rad/s; lat/lng degE7
STATUSTEXT           event  arming, calibrations, GPS fix lost/regained, mode fallbacks
COMMAND_ACK          event  see the command table
MAG_CAL_PROGRESS     10     while a compass calibration runs; MAG_CAL_REPORT at its end, then every
                            ``mag_report_interval`` s while it awaits the GCS (a fit not saved, or a
                            failure: MAVLink's "sent until acknowledged", as ArduPilot streams it) until
                            DO_ACCEPT_MAG_CAL, DO_CANCEL_MAG_CAL or a new DO_START_MAG_CAL
CURRENT_MODE         1      standard_mode (:data:`STANDARD_MODES`), custom_mode = intended_custom_mode; also
                            at once on every mode change
AVAILABLE_MODES      asked  one per mode of :data:`MODES` for REQUEST_MESSAGE(435) (below)
=================== ====== =====================================================================

Onboard estimate. Deliberately imperfect and cheap: each attitude axis carries a first-order
Gauss-Markov error (``attitude_error`` rms, ``attitude_error_tau`` correlation time; applied as a
small NED-frame rotation of the true attitude), each position axis and velocity axis likewise
(``position_error``, ``velocity_error``). Seeded from the flight's seed, so one flight is one stream.
(A complementary filter on the raw IMU was tried: 3-8 deg in flight on uncalibrated sensors, far from
what an autopilot reports, and it would duplicate the ground station's own job.)

Modes (ArduPlane's numbers, so ArduPilot-aware tools name them), and what the vehicle flies in each
(:mod:`backend.sim.phases`, from its current truth state, continuously):

=========== ====== =================================================================================
mode         number flight
=========== ====== =================================================================================
MANUAL       0      wings level, holding heading and height (the sticks centred)
STABILIZE    2      the same
CRUISE       7      laps of the paper's circuit (158 m x 78 m) from where it is, along its track
AUTO         10     the circuit scenario's script (the mission); re-entered after leaving it: laps
RTL          11     back to home (the origin), then a loiter circle about it at the cruise height
LOITER       12     a circle of 25 m radius entered where it is, at the current height
TAKEOFF      13     armed on the ground: run-up and climb to the cruise height, then a loiter circle
                    (ArduPlane's TAKEOFF mode); in the air: the climb
AUTOLAND     26     straight ahead: descent, touchdown, ground roll, rest; disarmed
                    ``land_disarm_delay`` s after coming to rest (ArduPlane 4.6's AUTOLAND number)
=========== ====== =================================================================================

The circuit scenario starts in AUTO, the others in MANUAL. On the ground (not flying) a mode change is
bookkeeping: the circuit script's hand launch still comes, and once in the air the vehicle flies the mode
set; TAKEOFF takes off once armed. AUTO without a mission (every scenario but circuit) falls back to RTL at
once with "Mission complete, changing mode to RTL", as ArduPlane SITL does. The circuit script arms
itself when its throttle first rises ("Throttle armed") and disarms 2 s after the throttle is cut on the
ground, unless the GCS already did; it no longer acts once the vehicle has left it.

Splicing. A new flight is generated in a worker thread from the state ``splice_lead`` s ahead (more at
a finite ``speed``: ``splice_margin`` times the last measured generation time), while the stream goes
on; the loop takes it over at that tick (:attr:`SimVehicle.splices` records each one's generation time
and how long, if at all, the stream waited for it). The whole remaining flight is re-sensed with the
flight's own seed (:func:`~backend.sim.simulate.resimulate`): sensor biases, noise, pulses, dropouts and
the onboard estimate's errors carry on unchanged.

Turning itself (:meth:`SimVehicle.turn`, ``POST /api/sim/turn``): disarmed and on the ground, the vehicle
turns through :data:`TURNS` ("mag": a tumble covering the sphere; "accel": the six faces) as an operator
would in hand, from where it rests; while its 6-position accelerometer dialogue runs, "accel" turns it
into each pose the dialogue asks instead (the GCS still answers each one, as an operator would).

Commands (COMMAND_LONG and COMMAND_INT alike; answered with COMMAND_ACK to the sender):

============================== ===================================================================
command                         result
============================== ===================================================================
SET_MODE message, DO_SET_MODE   ACCEPTED (COMMAND_ACK for 176 in both cases, as ArduPilot); custom
(176)                           mode not in MODES -> FAILED (ArduPilot's answer); base_mode without
                                CUSTOM_MODE_ENABLED -> DENIED
COMPONENT_ARM_DISARM (400)      arm: ACCEPTED; FAILED after a STATUSTEXT per failed pre-arm check
                                ("PreArm: Compass calibration running", "PreArm: Gyro calibration
                                running", "PreArm: GPS 1: not healthy" without a fix) unless param2 =
                                2989 or 21196 (force); disarm: ACCEPTED, FAILED while flying unless
                                param2 = 21196
PREFLIGHT_CALIBRATION (241)     armed or another calibration running -> TEMPORARILY_REJECTED.
                                gyro (param1=1): collects ``gyro_cal_time`` s, then ACCEPTED, or
                                FAILED if the vehicle moved (estimators.calibration.calibrate_gyro);
                                baro (param3=1): IN_PROGRESS at once and every ``progress_interval``,
                                ACCEPTED after ``baro_cal_time``; accel (param5 = 2 or 4: the
                                one-orientation "simple" calibration: offsets from a still, level
                                hold): IN_PROGRESS ..., ACCEPTED, or FAILED if moving / not level.
                                Several at once run together, one final ack. param5 = 1 alone: the
                                6-position dialogue (backend.sim.accel_dialogue: ACCEPTED, then the
                                vehicle asks each pose with ACCELCAL_VEHICLE_POS and follows the GCS's
                                answers; the fit's INS_ACCOFFS/ACCSCAL written on success). Anything
                                else (mag param2, radio trim param4, ...) alone -> UNSUPPORTED
DO_START_MAG_CAL (42424)        ACCEPTED (restarts a running one); armed -> FAILED; a mask without
                                compass 0 -> FAILED. MAG_CAL_PROGRESS at 10 Hz (completion_pct =
                                sphere coverage of the samples about their mean / ``mag_cal_coverage``,
                                counting only samples ``mag_cal_separation`` from the last counted
                                one; the fit uses all), then the
                                estimators.calibration.calibrate_mag fit and MAG_CAL_REPORT:
                                SUCCESS, or a retry (up to 3 attempts when param2 = 1) and FAILED;
                                ofs = -hard iron in mG (ArduPilot adds offsets), diag/offdiag the
                                unit-determinant soft-iron shape, fitness mG. Stays at low % if the
                                vehicle is not turned, like SITL.
DO_ACCEPT_MAG_CAL (42425)       ACCEPTED when a successful report awaits saving (autosave 0), else FAILED
DO_CANCEL_MAG_CAL (42426)       ACCEPTED (always): the calibration and any report awaiting the GCS end
SET_MESSAGE_INTERVAL (511)      ACCEPTED (param2 us; -1 off, 0 default); a message not streamed -> FAILED;
                                faster than ``max_stream_rate`` -> DENIED with ArduPilot's STATUSTEXT
GET_MESSAGE_INTERVAL (510)      MESSAGE_INTERVAL then ACCEPTED; unknown message -> FAILED
REQUEST_MESSAGE (512)           the message once, ACCEPTED; unknown message -> FAILED. AVAILABLE_MODES
                                (435): param2 0 every mode (number_modes, mode_index 1.., standard_mode,
                                custom_mode, properties 0, mode_name), else that mode_index; out of
                                range -> FAILED
PARAM_REQUEST_LIST / _READ,     the parameters of backend.sim.vehicle_params (calibration ones and a few
PARAM_SET messages              others): the list streamed ``param_burst`` per loop pass, a read by index
                                or name, a set echoed (index 65535) as stored (float32, integers
                                truncated), "Param write denied" for the read-only SYSID_SW_TYPE; the
                                calibration ones take effect at once (HIGHRES_IMU above), and a saved
                                compass calibration (DO_START_MAG_CAL autosave, DO_ACCEPT_MAG_CAL) writes
                                its COMPASS_* parameters, as ArduPilot's does
REQUEST_DATA_STREAM message     no ack (as ArduPilot); RAW_SENSORS: HIGHRES_IMU, SCALED_PRESSURE;
                                EXTENDED_STATUS: SYS_STATUS, GPS_RAW_INT; POSITION: GLOBAL_POSITION_INT;
                                EXTRA1: ATTITUDE, SIMSTATE; ALL: every stream but HEARTBEAT
anything else                   UNSUPPORTED
============================== ===================================================================

A COMMAND_LONG with ``confirmation`` > 0 whose sender, command and parameters equal one handled in the
last ``retry_window`` s (wall) is a GCS retry: it is answered again (IN_PROGRESS if still running, else
the same result) and NOT executed again. Commands addressed to other systems/components are ignored.

Link faults (:class:`LinkFaults`, for tests) act on every outgoing packet, in order: loss (dropped),
corrupt (one byte after the header flipped, so the receiver's CRC check fails), duplicate (sent twice),
reorder (held back and sent after the next packet). Sequence numbers are assigned before the faults,
so a receiver can measure loss from gaps.

Signing: with ``VehicleSettings.signing_key`` every packet is signed and only signed packets are taken
(:mod:`backend.link.signing`, as the station does): unsigned commands are ignored, as ArduPilot does once
signing is set up.

Pacing: sim time advances at ``speed`` x wall time (``math.inf``: as fast as possible); the loop
catches up in bursts when the machine is slow. The stream ends with the flight: :meth:`run` returns.
"""

from __future__ import annotations

import math
import random
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from scipy.signal import lfilter

from backend.calibration.ardupilot_params import compass_parameters
from backend.link.signing import sign_link
from backend.link.spec import LinkSpec, bound_port, mavlink, open_link, parse_link
from backend.sim.accel_dialogue import SUCCESS as ACCEL_SUCCESS
from backend.sim.accel_dialogue import AccelDialogue
from backend.sim.motion import Hold, Motion, Turn
from backend.sim.phases import BLEND_S, FLYING_AIRSPEED, phase_motion, splice, turn_motion
from backend.sim.scenarios import ACCEL_FACES, MAG_TURNS
from backend.sim.simulate import SimResult, flight_settings, resimulate, simulate
from backend.sim.vehicle_params import VehicleParams
from backend.vehicle_types import MAV_TYPE_FLAPPING_WING
from estimators import quaternion as quat
from estimators.calibration import GyroCalibrationSettings, calibrate_gyro, calibrate_mag, sphere_coverage
from estimators.geodesy import ned_to_lla, pressure_altitude

SYSTEM_ID = 1
COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1

MODES: Mapping[int, str] = MappingProxyType({0: "MANUAL", 2: "STABILIZE", 7: "CRUISE", 10: "AUTO", 11: "RTL",
                                              12: "LOITER", 13: "TAKEOFF", 26: "AUTOLAND"})
"""custom_mode -> name (ArduPlane numbering; see the module docstring for what each flies)."""
MODE_NUMBERS: Mapping[str, int] = MappingProxyType({name: number for number, name in MODES.items()})
MODE_PHASES: Mapping[str, str] = MappingProxyType({
    "MANUAL": "LEVEL", "STABILIZE": "LEVEL", "CRUISE": "CRUISE", "AUTO": "CRUISE", "RTL": "RTL", "LOITER": "LOITER",
    "TAKEOFF": "TAKEOFF", "AUTOLAND": "LAND"})
"""Mode name -> the flight phase of :mod:`backend.sim.phases` it flies (AUTO: the circuit's script, laps
once the vehicle has left it)."""
STANDARD_MODES: Mapping[str, int] = MappingProxyType({
    "MANUAL": mavlink.MAV_STANDARD_MODE_NON_STANDARD, "STABILIZE": mavlink.MAV_STANDARD_MODE_NON_STANDARD,
    "CRUISE": mavlink.MAV_STANDARD_MODE_CRUISE, "AUTO": mavlink.MAV_STANDARD_MODE_MISSION,
    "RTL": mavlink.MAV_STANDARD_MODE_SAFE_RECOVERY, "LOITER": mavlink.MAV_STANDARD_MODE_ORBIT,
    "TAKEOFF": mavlink.MAV_STANDARD_MODE_TAKEOFF, "AUTOLAND": mavlink.MAV_STANDARD_MODE_LAND})
"""Mode name -> MAV_STANDARD_MODE it is announced as in AVAILABLE_MODES and CURRENT_MODE."""
_AUTO_MODES = (10, 11, 12, 13, 26)
TURNS: Mapping[str, tuple[Hold | Turn, ...]] = MappingProxyType({"mag": MAG_TURNS, "accel": ACCEL_FACES})
"""What :meth:`SimVehicle.turn` turns the vehicle through: a magnetometer tumble (the calibration scenario's and
six more axes, 96 s) and the calibration scenario's six accelerometer faces (38 s)."""
POSE_EULER: Mapping[int, tuple[float, float]] = MappingProxyType({
    1: (0.0, 0.0), 2: (-0.5 * math.pi, 0.0), 3: (0.5 * math.pi, 0.0), 4: (0.0, -0.5 * math.pi),
    5: (0.0, 0.5 * math.pi), 6: (math.pi, 0.0)})
"""6-position accelerometer calibration pose (ACCELCAL_VEHICLE_POS) -> (roll, pitch) rad it is held at."""
POSE_TURN_RATE = math.radians(45.0)  # rad/s mean rate of a turn into an asked pose

DEFAULT_RATES: Mapping[str, float] = MappingProxyType({
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "HIGHRES_IMU": 200.0, "SCALED_PRESSURE": 50.0, "GPS_RAW_INT": 5.0,
    "ATTITUDE": 25.0, "GLOBAL_POSITION_INT": 10.0, "SIMSTATE": 25.0, "CURRENT_MODE": 1.0})
"""Message name -> default rate, Hz of sim time (0 = off)."""

DATA_STREAMS: Mapping[int, tuple[str, ...]] = MappingProxyType({
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("HIGHRES_IMU", "SCALED_PRESSURE"),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT"),
    mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT",),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "SIMSTATE"),
    mavlink.MAV_DATA_STREAM_ALL: tuple(n for n in DEFAULT_RATES if n != "HEARTBEAT")})
"""REQUEST_DATA_STREAM stream id -> the messages it sets (ArduPilot's grouping)."""

FORCE_DISARM = 21196  # param2 of COMPONENT_ARM_DISARM that overrides the checks (ArduPilot)
FORCE_ARM = 2989  # param2 that arms without the pre-arm checks (ArduPilot's older magic number)
MAG_CAL_MAX_ATTEMPTS = 3
STEP_SPAN = 0.05  # s of flight processed per pass of the loop between looks at commands and stop
_MAG_CAL_RUNNING = (mavlink.MAG_CAL_RUNNING_STEP_ONE, mavlink.MAG_CAL_RUNNING_STEP_TWO)
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_AHRS)
_UINT16_MAX = 65535
_GRAVITY = 9.80665


@dataclass(frozen=True)
class LinkFaults:
    """Faults injected on outgoing packets, each a probability per packet in [0, 1]; ``seed`` makes
    the pattern repeatable."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder", "corrupt"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0.0 <= value <= 1.0):
                raise ValueError(f"LinkFaults.{name} must be a probability in [0, 1], got {value!r}")

    @property
    def active(self) -> bool:
        return any((self.loss, self.duplicate, self.reorder, self.corrupt))


@dataclass(frozen=True)
class VehicleSettings:
    """How the simulated autopilot streams and answers. Times in s (sim time unless noted), rates in Hz,
    angles in rad."""

    speed: float = 1.0  # sim seconds per wall second; math.inf = as fast as possible
    system_id: int = SYSTEM_ID
    component_id: int = COMPONENT_ID
    rates: Mapping[str, float] = field(default_factory=lambda: DEFAULT_RATES)  # name -> Hz; others: default
    max_stream_rate: float = math.inf  # Hz: faster SET_MESSAGE_INTERVAL requests are DENIED (ArduPilot's scheduler)
    signing_key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing (module docstring)
    attitude_error: float = math.radians(1.5)  # rms per axis of the onboard attitude error
    attitude_error_tau: float = 30.0  # correlation time of that error
    position_error: float = 1.5  # m rms per NED axis of the onboard position error
    position_error_tau: float = 20.0
    velocity_error: float = 0.1  # m/s rms per NED axis of the onboard velocity error
    velocity_error_tau: float = 5.0
    gyro_cal_time: float = 2.0  # still record collected by a gyro calibration
    baro_cal_time: float = 2.0  # record averaged by a barometer calibration
    accel_cal_time: float = 3.0  # still, level record of the simple accelerometer calibration
    progress_interval: float = 1.0  # between IN_PROGRESS acks of a running calibration
    accel_level_tolerance: float = math.radians(10.0)  # largest tilt for the simple accel calibration
    mag_cal_rate: float = 10.0  # MAG_CAL_PROGRESS rate
    mag_report_interval: float = 1.0  # s between MAG_CAL_REPORTs of a result awaiting the GCS
    mag_cal_coverage: float = 0.7  # sphere coverage (of 80 bins) at which the compass fit is attempted
    mag_cal_separation: float = 0.03  # G: a field sample is kept only this far from the last kept one
    retry_window: float = 5.0  # WALL seconds during which a confirmation > 0 repeat is a GCS retry
    param_burst: int = 20  # PARAM_VALUEs of a requested list sent per pass of the loop
    poll_interval: float = 0.005  # WALL seconds, longest sleep of the pacing loop
    splice_lead: float = 0.5  # least sim s between a mode change (or turn) and the new flight taking over
    splice_margin: float = 2.0  # the lead covers this many times the expected generation time (wall, x speed)
    land_disarm_delay: float = 20.0  # s at rest after an AUTOLAND touchdown before disarming (LAND_DISARMDELAY)

    def __post_init__(self) -> None:
        if not (isinstance(self.speed, int | float) and self.speed > 0.0 and not math.isnan(self.speed)):
            raise ValueError(f"speed must be > 0 (math.inf: as fast as possible), got {self.speed!r}")
        for name in ("system_id", "component_id"):
            if not 1 <= getattr(self, name) <= 255:
                raise ValueError(f"{name} must be in 1..255, got {getattr(self, name)}")
        unknown = set(self.rates) - set(DEFAULT_RATES)
        if unknown:
            raise ValueError(f"unknown messages in rates {sorted(unknown)}; streamed: {sorted(DEFAULT_RATES)}")
        for name, hz in self.rates.items():
            if not (math.isfinite(hz) and hz >= 0.0):
                raise ValueError(f"rate of {name} must be a finite number of Hz >= 0, got {hz}")
        for name in ("attitude_error", "position_error", "velocity_error"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("attitude_error_tau", "position_error_tau", "velocity_error_tau", "gyro_cal_time",
                     "baro_cal_time", "accel_cal_time", "progress_interval", "mag_cal_rate", "mag_report_interval",
                     "mag_cal_separation", "retry_window", "poll_interval", "splice_lead", "splice_margin",
                     "land_disarm_delay"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not (isinstance(self.param_burst, int) and self.param_burst >= 1):
            raise ValueError(f"param_burst must be an integer >= 1, got {self.param_burst!r}")
        if not 0.0 < self.mag_cal_coverage <= 1.0:
            raise ValueError(f"mag_cal_coverage must be in (0, 1], got {self.mag_cal_coverage}")


@dataclass(frozen=True, slots=True)
class CommandRecord:
    """A command the vehicle executed (retries excluded): sim time s, MAV_CMD id, final MAV_RESULT
    (None while still running when read)."""

    t: float
    command: int
    result: int | None


class VehicleError(RuntimeError):
    """The vehicle's loop failed; raised from :meth:`SimVehicle.stop` with the original as cause."""


class TurnRefused(RuntimeError):
    """:meth:`SimVehicle.turn` cannot turn the vehicle now: it is armed, flying or moving."""


@dataclass(frozen=True, slots=True)
class SpliceRecord:
    """A new flight segment that took over: its label, the sim time s it took over at, the wall s its
    generation took and the wall s the stream waited for it (0: generated ahead in time)."""

    label: str
    t: float
    generation: float
    stall: float


@dataclass(slots=True)
class _Splice:
    label: str
    index: int  # the IMU tick the new flight takes over at
    thread: threading.Thread
    started: float  # wall
    done: float = math.nan  # wall
    result: tuple[SimResult, dict[str, Any]] | None = None
    error: BaseException | None = None


# --------------------------------------------------------------------------- outgoing link faults
class _FaultyOutput:
    """Stands in for the connection as pymavlink's output file: every packed packet passes here."""

    def __init__(self, write: Any, faults: LinkFaults) -> None:
        self._write = write
        self._faults = faults
        self._rng = random.Random(faults.seed)
        self._held: list[bytes] = []

    def write(self, buf: bytes) -> None:
        f, rng = self._faults, self._rng
        lost, corrupt, duplicate, hold = (rng.random() for _ in range(4))  # fixed draws per packet
        if lost < f.loss:
            return
        if corrupt < f.corrupt:
            header = 10 if buf[0] == mavlink.PROTOCOL_MARKER_V2 else 6
            data = bytearray(buf)
            data[rng.randrange(header, len(data))] ^= rng.randrange(1, 256)
            buf = bytes(data)
        packets = [buf, buf] if duplicate < f.duplicate else [buf]
        if hold < f.reorder and not self._held:
            self._held = packets
            return
        for packet in packets + self._held:
            self._write(packet)
        self._held = []

    def flush(self) -> None:
        for packet in self._held:
            self._write(packet)
        self._held = []


# --------------------------------------------------------------------------- streams and jobs
@dataclass(slots=True)
class _Stream:
    name: str
    msg_id: int
    source_rate: float  # Hz of the data behind it: the fastest meaningful rate
    default_rate: float
    rate: float  # Hz, 0 = off
    last_sent: float = -math.inf

    def due(self, t: float) -> bool:
        """A fresh sample at t should go out (half a source period of slack against rounding)."""
        return self.rate > 0.0 and t - self.last_sent >= 1.0 / self.rate - 0.5 / self.source_rate

    def set_rate(self, hz: float) -> None:
        self.rate = min(max(hz, 0.0), self.source_rate)


@dataclass(slots=True)
class _Requester:
    command: int
    system: int
    component: int


@dataclass(slots=True)
class _PreflightJob:
    requester: _Requester
    record: int  # index into the executed-command records
    parts: tuple[str, ...]  # of "gyro", "baro", "accel"
    start: float
    end: float
    start_index: int
    next_progress: float


@dataclass(slots=True)
class _MagCal:
    requester: _Requester
    start: float  # collection starts (after param4 delay)
    retry: bool
    autosave: bool
    attempt: int = 1
    status: int = mavlink.MAG_CAL_RUNNING_STEP_ONE
    samples: list[np.ndarray] = field(default_factory=list)  # every field sample: the fit
    spread: list[np.ndarray] = field(default_factory=list)  # samples apart from each other: the coverage
    next_progress: float = 0.0


@dataclass(slots=True)
class _Handled:
    wall: float
    record: int


def _gauss_markov(rng: np.random.Generator, n: int, width: int, dt: float, sigma: float,
                  tau: float) -> np.ndarray:
    """(n, width) first-order Gauss-Markov sequences, stationary from the first sample, std sigma."""
    a = math.exp(-dt / tau)
    white = rng.standard_normal((n, width))
    start = (a * sigma * rng.standard_normal(width))[None, :]
    return lfilter([sigma * math.sqrt(1.0 - a * a)], [1.0, -a], white, axis=0, zi=start)[0]


def _last_index(times: np.ndarray, t: np.ndarray) -> np.ndarray:
    """For each t, the index of the latest sample with time <= t (-1 before the first)."""
    return np.searchsorted(times, t + 1e-9, side="right") - 1


def _prepared(flight: SimResult, s: VehicleSettings) -> dict[str, Any]:
    """The arrays a vehicle streams ``flight`` from (attribute name -> value): deterministic for the flight's
    seed and length, so a spliced flight keeps the onboard estimate's errors of the samples before it."""
    out: dict[str, Any] = {}
    log, truth = flight.sensors, flight.truth
    t = np.asarray(log.imu_t, dtype=np.float64)
    if t.size < 2:
        raise ValueError("the flight needs at least two IMU samples")
    out["_imu_t"] = t
    dt = float(np.median(np.diff(t)))
    out["_imu_rate"] = 1.0 / dt
    out["_baro_rate"] = 1.0 / float(np.median(np.diff(log.baro_t))) if log.baro_t.size > 1 else out["_imu_rate"]
    out["_gps_rate"] = 1.0 / float(np.median(np.diff(log.gps_t))) if log.gps_t.size > 1 else 5.0
    out["_mag_index"] = _last_index(log.mag_t, t)
    out["_baro_index"] = _last_index(log.baro_t, t)
    order = np.argsort(flight.gps_arrival_t, kind="stable")
    out["_gps_order"] = order
    out["_gps_index"] = _last_index(flight.gps_arrival_t[order], t)  # index into order
    out["_pressure_alt"] = pressure_altitude(log.pressure) if log.baro_t.size else np.empty(0)
    out["_gps_speed"] = np.hypot(log.gps_vel[:, 0], log.gps_vel[:, 1])
    out["_gps_cog"] = np.mod(np.degrees(np.arctan2(log.gps_vel[:, 1], log.gps_vel[:, 0])), 360.0)

    rng = np.random.default_rng(np.random.SeedSequence([flight.seed, 0x57494E47]))
    n = t.size
    att_err = _gauss_markov(rng, n, 3, dt, s.attitude_error, s.attitude_error_tau)
    pos_err = _gauss_markov(rng, n, 3, dt, s.position_error, s.position_error_tau)
    vel_err = _gauss_markov(rng, n, 3, dt, s.velocity_error, s.velocity_error_tau)
    q_err = quat.from_euler(att_err[:, 0], att_err[:, 1], att_err[:, 2])
    out["_onboard_euler"] = quat.to_euler(quat.multiply(q_err, truth.q))  # error rotation in NED
    out["_onboard_rates"] = log.gyro - truth.gyro_bias
    onboard_pos = truth.pos_ned + pos_err
    out["_onboard_lla"] = ned_to_lla(onboard_pos, truth.origin_lla)
    out["_onboard_height"] = -onboard_pos[:, 2]
    out["_onboard_vel"] = truth.vel_ned + vel_err
    out["_truth_lla"] = ned_to_lla(truth.pos_ned, truth.origin_lla)

    return out


# --------------------------------------------------------------------------- the vehicle
class SimVehicle:
    """A MAVLink autopilot around a simulated flight (see the module docstring).

    One thread owns the connection: the one running :meth:`run` (or :meth:`step_until`). Read-only
    properties may be read from any thread.
    """

    def __init__(self, flight: SimResult, link: str | LinkSpec = "udpout:127.0.0.1:14550",
                 settings: VehicleSettings = VehicleSettings(), faults: LinkFaults = LinkFaults()) -> None:
        if flight.motion is None:
            raise ValueError("the flight needs its truth motion (made by simulate())")
        self.flight = flight
        self.settings = settings
        self.spec = parse_link(link) if isinstance(link, str) else link
        vars(self).update(_prepared(flight, settings))
        self.conn = open_link(self.spec, settings.system_id, settings.component_id)
        if settings.signing_key is not None:
            sign_link(self.conn, settings.signing_key)
        self._output = _FaultyOutput(self.conn.write, faults) if faults.active else None
        if self._output is not None:
            self.conn.mav.file = self._output  # pymavlink's MAVLink.send writes packets to .file
        # Concurrency: the loop thread mutates everything below; other threads only read (properties,
        # ``calibrations``, ``sent``: whole-value replacements, atomic under the GIL). The lock guards
        # the command records, rewritten in place when a running command finishes.
        self._lock = threading.Lock()
        self._index = 0  # next IMU tick to process
        self._t = float(self._imu_t[0])
        self.custom_mode = MODE_NUMBERS["AUTO" if flight.scenario == "circuit" else "MANUAL"]
        self.armed = False
        self._records: list[CommandRecord] = []
        self._handled: dict[tuple, _Handled] = {}
        self._job: _PreflightJob | None = None
        self._mag_cal: _MagCal | None = None
        self._accel_cal: AccelDialogue | None = None
        self._mag_report_pending: dict | None = None  # the compass result awaiting the GCS (resent until then)
        self._next_mag_report = 0.0  # sim s
        self.params = VehicleParams(settings.system_id)
        self.calibrations: dict[str, dict] = {}
        self.sent: dict[str, int] = {}
        self._gps_fix = True
        self._reported_mag = self._reported_baro = -1  # last samples HIGHRES_IMU flagged as new
        self._auto_arm_done = False
        self._auto_disarm_done = False
        throttle_on = np.flatnonzero(flight.truth.throttle > 0.0)
        t = self._imu_t
        self._auto_arm_t = float(t[throttle_on[0]]) if throttle_on.size else math.inf
        last_on = float(t[throttle_on[-1]]) if throttle_on.size else math.inf
        self._auto_disarm_t = last_on + 2.0 if last_on + 2.0 <= t[-1] else math.inf
        self._on_script = flight.scenario == "circuit"  # flying the circuit's own script (AUTO's mission)
        self.activity = "script" if self._on_script else flight.scenario  # what the flight is doing now
        self._splice: _Splice | None = None
        self._turn_end: int | None = None  # the tick the turn being flown ends at
        self._queued: tuple | None = None  # the latest splice asked while one was being generated
        self._requests: list[tuple[str, Any]] = []  # from other threads, handled by the loop
        self.splices: list[SpliceRecord] = []
        self._generation_cost = 1.5e-5  # wall s per IMU sample of flight ahead, measured by each splice
        self._landed_since: float | None = None
        self._follow_dialogue = False  # turn into each pose the accelerometer dialogue asks
        self._posed = 0  # the pose last turned into
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._closed = False
        rates = {**DEFAULT_RATES, **settings.rates}
        sources = {"HEARTBEAT": self._imu_rate, "SYS_STATUS": self._imu_rate, "HIGHRES_IMU": self._imu_rate,
                   "SCALED_PRESSURE": self._baro_rate, "GPS_RAW_INT": self._gps_rate,
                   "ATTITUDE": self._imu_rate, "GLOBAL_POSITION_INT": self._imu_rate,
                   "SIMSTATE": self._imu_rate, "CURRENT_MODE": self._imu_rate}
        self._streams = {name: _Stream(name, getattr(mavlink, f"MAVLINK_MSG_ID_{name}"), sources[name],
                                       min(DEFAULT_RATES[name], sources[name]), 0.0) for name in DEFAULT_RATES}
        for name, stream in self._streams.items():
            stream.set_rate(rates[name])
        self._by_id = {stream.msg_id: stream for stream in self._streams.values()}
        self._senders = {"HEARTBEAT": self._send_heartbeat, "SYS_STATUS": self._send_sys_status,
                         "HIGHRES_IMU": self._send_highres_imu, "SCALED_PRESSURE": self._send_scaled_pressure,
                         "GPS_RAW_INT": self._send_gps, "ATTITUDE": self._send_attitude,
                         "GLOBAL_POSITION_INT": self._send_global_position, "SIMSTATE": self._send_simstate,
                         "CURRENT_MODE": self._send_current_mode}

    # ------------------------------------------------------------------ public surface
    @property
    def sim_time(self) -> float:
        """Sim time of the last processed IMU tick, s."""
        return self._t

    @property
    def finished(self) -> bool:
        """The whole flight has been streamed."""
        return self._index >= self._imu_t.size

    @property
    def mode(self) -> str:
        """Name of the current mode (see :data:`MODES`)."""
        return MODES[self.custom_mode]

    @property
    def flying(self) -> bool:
        """Moving through the air (true airspeed over :data:`~backend.sim.phases.FLYING_AIRSPEED`) now."""
        return bool(self.flight.truth.airspeed[max(self._index - 1, 0)] > FLYING_AIRSPEED)

    @property
    def at_rest(self) -> bool:
        """Not moving at all now (the truth's ``still``)."""
        return bool(self.flight.truth.still[max(self._index - 1, 0)])

    @property
    def truth_pose(self) -> tuple[float, float, float, float]:
        """True sensor position now, NED m about the origin, and heading, deg from north clockwise."""
        i = max(self._index - 1, 0)
        truth = self.flight.truth
        n, e, d = (float(x) for x in truth.pos_ned[i])
        return n, e, d, float(np.degrees(truth.euler[i, 2])) % 360.0

    @property
    def turning(self) -> str | None:
        """The calibration motion being turned through ("mag", "accel"), asked or under way, else None."""
        for kind, arg in self._requests:
            if kind == "turn":
                return arg
        label = self._splice.label if self._splice is not None else self.activity
        following = self._follow_dialogue and self._accel_cal is not None
        if label.startswith("turn ") and (following or not self._turn_done()):
            return label.split()[1]  # "turn accel pose 3": accel
        return None

    def _turn_done(self) -> bool:
        """The turn the flight is in has ended (the motion is still from here to the end)."""
        i = max(self._index - 1, 0)
        return bool(self._turn_end is not None and i >= self._turn_end)

    def turn(self, motion: str) -> None:
        """Turn the vehicle through a calibration motion by itself (:data:`TURNS`: "mag" the magnetometer
        tumble, "accel" the six accelerometer faces - or, while the vehicle's 6-position dialogue runs, into
        each pose it asks, in step with it), as if the operator turned it; from any thread. Raises
        :class:`TurnRefused` while armed, flying or moving, ValueError for an unknown motion."""
        if motion not in TURNS:
            raise ValueError(f"unknown motion {motion!r}; one of {sorted(TURNS)}")
        if self.armed or self.flying:
            raise TurnRefused("the vehicle is armed or flying: it turns itself only disarmed on the ground")
        if self.turning is not None:
            raise TurnRefused(f"the vehicle is already turning ({self.turning})")
        self._requests.append(("turn", motion))

    @property
    def executed(self) -> list[CommandRecord]:
        """Commands executed so far (a copy; retries answered from memory are not in it)."""
        with self._lock:
            return list(self._records)

    @property
    def local_port(self) -> int | None:
        """The bound port of a listening link (udpin/tcpin, e.g. after asking for port 0)."""
        return bound_port(self.conn)

    def start(self) -> None:
        """Run :meth:`run` in a daemon thread until the flight ends or :meth:`stop`."""
        if self._thread is not None:
            raise RuntimeError("the vehicle is already running")
        self._thread = threading.Thread(target=self._run_guarded, name="sim-vehicle", daemon=True)
        self._thread.start()

    def _run_guarded(self) -> None:
        try:
            self.run(self._stop)
        except BaseException as exc:  # surfaced by stop()
            self._error = exc

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread started by :meth:`start` and wait for it; re-raises its failure as
        :class:`VehicleError`."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise VehicleError(f"vehicle thread did not stop within {timeout} s")
        if self._error is not None:
            raise VehicleError(f"vehicle loop failed: {self._error!r}") from self._error

    def close(self) -> None:
        """Stop, flush held packets, close the link. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self.stop()
        finally:
            if self._output is not None:
                self._output.flush()
            self.conn.close()

    def __enter__(self) -> SimVehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run(self, stop: threading.Event | None = None) -> None:
        """Stream the flight paced at ``settings.speed`` until it ends or ``stop`` is set, answering
        commands as they come."""
        speed = self.settings.speed
        wall0, sim0 = time.monotonic(), self._t
        if self._index == 0:
            self._text(mavlink.MAV_SEVERITY_INFO, f"Wingbeat sim {self.flight.scenario} seed {self.flight.seed}")
        while not self.finished and not (stop is not None and stop.is_set()):
            target = self._t + STEP_SPAN  # at most this much per pass: a vehicle behind still sees stop soon
            if not math.isinf(speed):
                target = min(target, sim0 + (time.monotonic() - wall0) * speed)
            self._advance(target)
            self._poll()
            if not math.isinf(speed) and not self.finished:
                wait = wall0 + (self._imu_t[self._index] - sim0) / speed - time.monotonic()
                if wait > 0.0:
                    time.sleep(min(wait, self.settings.poll_interval))

    def step_until(self, t: float) -> None:
        """Process the flight up to sim time ``t`` s as fast as possible (no pacing), answering any
        commands that arrive on the way."""
        while not self.finished and self._imu_t[self._index] <= t:  # (a t between two ticks ends the loop)
            self._advance(min(t, self._t + STEP_SPAN))
            self._poll()

    # ------------------------------------------------------------------ the loop
    def _advance(self, target: float) -> None:
        """Process every IMU tick with time <= target."""
        while self._index < self._imu_t.size and self._imu_t[self._index] <= target:
            i = self._index
            if self._splice is not None and i >= self._splice.index:
                self._take_splice()
            self._t = t = float(self._imu_t[i])
            if self._on_script:
                self._script(i, t)
                if self.custom_mode != MODE_NUMBERS["AUTO"] and self._splice is None and self.flying:
                    self._fly_mode()  # launched by hand in another mode: it flies that one
            elif self.armed and self.custom_mode == MODE_NUMBERS["AUTOLAND"]:
                self._land_tick(i, t)
            if self._job is not None:
                self._preflight_tick(i, t)
            if self._mag_cal is not None:
                self._mag_cal_tick(i, t)
            elif self._mag_report_pending is not None and t >= self._next_mag_report:
                self._send_mag_report(self._mag_report_pending)
            if self._accel_cal is not None:
                self._accel_cal_tick(t)
            for stream in self._streams.values():
                if self._fresh(stream.name, i, t) and stream.due(t):
                    stream.last_sent = t
                    self._senders[stream.name](i, t)
                    self.sent[stream.name] = self.sent.get(stream.name, 0) + 1
            self._index = i + 1

    def _fresh(self, name: str, i: int, t: float) -> bool:
        if name == "SCALED_PRESSURE":
            return self._baro_index[i] >= 0 and (i == 0 or self._baro_index[i] != self._baro_index[i - 1])
        if name == "GPS_RAW_INT":
            k = self._gps_index[i]
            new = k >= 0 and (i == 0 or k != self._gps_index[i - 1])
            stale = k < 0 or t - self.flight.gps_arrival_t[self._gps_order[k]] > 2.5 / self._gps_rate
            if stale == self._gps_fix and k >= 0:  # the fix state changes
                self._gps_fix = not stale
                self._text(mavlink.MAV_SEVERITY_WARNING if stale else mavlink.MAV_SEVERITY_INFO,
                           "GPS 1: lost fix" if stale else "GPS 1: 3D fix")
            return new or stale
        return True

    def _script(self, i: int, t: float) -> None:
        """The circuit's own arming at throttle-up and disarming after landing."""
        if not self._auto_arm_done and t >= self._auto_arm_t:
            self._auto_arm_done = True
            if not self.armed:
                self._set_armed(True)
        if not self._auto_disarm_done and t >= self._auto_disarm_t:
            self._auto_disarm_done = True
            if self.armed:
                self._set_armed(False)

    def _poll(self) -> None:
        while self._requests:
            kind, arg = self._requests.pop(0)
            if kind == "turn":
                self._start_turn(arg)
        for _ in range(100):
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                break
            self._receive(msg)
        for value in self.params.due(self.settings.param_burst):
            self.conn.mav.send(value)

    # ------------------------------------------------------------------ flying the modes
    def _fly_mode(self) -> None:
        """The mode just set: leave the script and fly its phase (:data:`MODE_PHASES`) from the current state.
        On the ground a mode is bookkeeping (the script's hand launch flies it once in the air); TAKEOFF takes
        off once armed."""
        name = MODES[self.custom_mode]
        if name == "AUTO" and self._on_script:
            return
        if not self.flying and not (name == "TAKEOFF" and self.armed):
            return
        phase = MODE_PHASES[name]
        self._on_script = False
        flight_params, flapping = flight_settings(self.flight.options)
        seed = np.random.SeedSequence([self.flight.seed, 0x600D, self._index])

        def make(motion: Motion, i: int) -> Motion:
            return phase_motion(phase, motion, i, flight_params, flapping, np.random.default_rng(seed))

        self._request_splice(name, make, BLEND_S, at_rest=False)

    def _start_turn(self, kind: str) -> None:
        """A turn asked by :meth:`turn`, checked again in the loop."""
        if self.armed or self.flying:
            self._text(mavlink.MAV_SEVERITY_WARNING, "Sim turn refused: armed or flying")
            return
        self._on_script = False
        if kind == "accel" and self._accel_cal is not None:
            self._follow_dialogue, self._posed = True, 0  # each asked pose from now on
            self.activity = "turn accel"
            return
        segments = TURNS[kind]

        def make(motion: Motion, i: int) -> Motion:
            return turn_motion(segments, motion, i)

        self._request_splice(f"turn {kind}", make, 0.0, at_rest=True, length=sum(x.duration for x in segments))

    def _turn_to_pose(self, position: int) -> None:
        """Turn into the 6-position calibration's ``position`` from wherever the vehicle rests."""
        roll, pitch = POSE_EULER[position]

        def make(motion: Motion, i: int) -> Motion:
            q0 = motion.q[i]
            yaw = float(quat.to_euler(q0[None, :])[0, 2]) if abs(quat.to_euler(q0[None, :])[0, 1]) < 1.0 else 0.0
            target = quat.from_euler(np.array([roll]), np.array([pitch]), np.array([yaw]))[0]
            rotation = quat.multiply(quat.conjugate(q0[None, :]), target[None, :])[0]  # in body axes
            rotation = rotation if rotation[0] >= 0.0 else -rotation
            half = math.atan2(float(np.linalg.norm(rotation[1:])), float(rotation[0]))
            if half < 1e-6:
                return turn_motion((), motion, i)
            axis = tuple(float(x) for x in rotation[1:] / np.linalg.norm(rotation[1:]))
            duration = max(2.0 * half / POSE_TURN_RATE, 1.0)
            return turn_motion((Turn(axis, 2.0 * half, duration),), motion, i)  # type: ignore[arg-type]

        self._request_splice(f"turn accel pose {position}", make, 0.0, at_rest=True, length=4.0)

    def _request_splice(self, label: str, make: Callable[[Motion, int], Motion], blend: float, *,
                        at_rest: bool, length: float = 0.0) -> None:
        """Generate ``make``'s flight in a worker thread, to take over ``splice_lead`` s (or the expected
        generation time, at ``speed``) ahead - at rest there when ``at_rest`` - while the stream goes on;
        ``length`` s: how long the new motion moves (a turn's end). A request while one is generated waits
        for it (the latest wins)."""
        if self._splice is not None:
            self._queued = (label, make, blend, at_rest, length)
            return
        n = self._imu_t.size
        s = self.settings
        lead = s.splice_lead
        if not math.isinf(s.speed):
            lead = max(lead, s.splice_margin * self._generation_cost * (n - self._index) * s.speed)
        index = int(np.searchsorted(self._imu_t, self._t + lead))
        flight = self.flight
        if at_rest:
            still = np.flatnonzero(flight.truth.still[index:])
            index = index + int(still[0]) if still.size else n
        if index >= n - 1:
            self._text(mavlink.MAV_SEVERITY_WARNING, f"Sim: no time left to fly {label}")
            return
        job = _Splice(label, index, threading.Thread(), time.monotonic())
        job.thread = threading.Thread(target=self._generate, args=(job, flight, make, blend, length),
                                      name="sim-splice", daemon=True)
        self._splice = job
        job.thread.start()

    def _generate(self, job: _Splice, flight: SimResult, make: Callable[[Motion, int], Motion], blend: float,
                  length: float) -> None:
        """(worker thread) the spliced flight and its arrays."""
        try:
            assert flight.motion is not None
            motion = splice(flight.motion, make(flight.motion, job.index), job.index, blend)
            spliced = resimulate(flight, motion)
            arrays = _prepared(spliced, self.settings)
            arrays["_turn_end"] = (int(np.searchsorted(spliced.truth.t, spliced.truth.t[job.index] + length))
                                   if length > 0.0 else None)
            job.result = (spliced, arrays)
        except BaseException as exc:  # re-raised by the loop
            job.error = exc
        job.done = time.monotonic()

    def _take_splice(self) -> None:
        """The loop reached a splice: wait for its generation if needed, then stream the new flight."""
        job = self._splice
        assert job is not None
        waited = time.monotonic()
        job.thread.join()
        stall = time.monotonic() - waited
        self._splice = None
        if job.error is not None:
            raise VehicleError(f"generating {job.label} failed: {job.error!r}") from job.error
        assert job.result is not None
        self.flight, arrays = job.result
        vars(self).update(arrays)
        self.activity = job.label
        generation = job.done - job.started
        self._generation_cost = max(generation / max(self._imu_t.size - job.index, 1), 1e-7)
        self.splices = [*self.splices, SpliceRecord(job.label, float(self._imu_t[job.index]), generation, stall)]
        if self._queued is not None:
            queued, self._queued = self._queued, None
            label, make, blend, at_rest, length = queued
            self._request_splice(label, make, blend, at_rest=at_rest, length=length)

    def _land_tick(self, i: int, t: float) -> None:
        """AUTOLAND: disarm ``land_disarm_delay`` s after coming to rest, as ArduPlane does."""
        if not self.flight.truth.still[i]:
            self._landed_since = None
        elif self._landed_since is None:
            self._landed_since = t
        elif t - self._landed_since >= self.settings.land_disarm_delay:
            self._landed_since = None
            self._set_armed(False)

    # ------------------------------------------------------------------ senders
    def _send_heartbeat(self, i: int, t: float) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.custom_mode != MODE_NUMBERS["MANUAL"]:
            base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.custom_mode in _AUTO_MODES:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if self._job is not None or self._mag_cal is not None:
            state = mavlink.MAV_STATE_CALIBRATING
        else:
            state = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        self.conn.mav.heartbeat_send(MAV_TYPE_FLAPPING_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                     self.custom_mode, state)

    def _send_sys_status(self, i: int, t: float) -> None:
        health = _SENSORS if self._gps_fix else _SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        errors = min(self.conn.mav.total_receive_errors, _UINT16_MAX)
        self.conn.mav.sys_status_send(_SENSORS, _SENSORS, health, 0, 7400, -1, -1, 0, errors, 0, 0, 0, 0)

    def _send_highres_imu(self, i: int, t: float) -> None:
        log = self.flight.sensors
        g, a = log.gyro[i], log.accel[i]
        updated = 0b111111
        m, b = self._mag_index[i], self._baro_index[i]
        mag = log.mag[m] if m >= 0 else (0.0, 0.0, 0.0)
        if m >= 0 and m != self._reported_mag:  # a magnetometer sample not reported yet
            updated |= 0b111 << 6
        pressure = temperature = altitude = 0.0
        if b >= 0:
            pressure, temperature, altitude = log.pressure[b] / 100.0, log.temperature[b], self._pressure_alt[b]
            if b != self._reported_baro:
                updated |= (1 << 9) | (1 << 11) | (1 << 12)
        self._reported_mag, self._reported_baro = m, b
        a, mag = self.params.corrected_accel(a), self.params.corrected_field(mag)
        self.conn.mav.highres_imu_send(int(round(t * 1e6)), a[0], a[1], a[2], g[0], g[1], g[2],
                                       mag[0], mag[1], mag[2], pressure, 0.0, altitude, temperature, updated)

    def _send_scaled_pressure(self, i: int, t: float) -> None:
        b = self._baro_index[i]
        if b < 0:
            return
        log = self.flight.sensors
        self.conn.mav.scaled_pressure_send(int(round(t * 1e3)), log.pressure[b] / 100.0, 0.0,
                                           int(np.clip(round(log.temperature[b] * 100.0), -32768, 32767)))

    def _send_gps(self, i: int, t: float) -> None:
        k = self._gps_index[i]
        if k < 0:
            self.conn.mav.gps_raw_int_send(int(round(t * 1e6)), mavlink.GPS_FIX_TYPE_NO_FIX, 0, 0, 0,
                                           _UINT16_MAX, _UINT16_MAX, 0, _UINT16_MAX, 0)
            return
        j = self._gps_order[k]
        log = self.flight.sensors
        lat, lon, alt = log.gps_lla[j]
        h_acc, v_acc, s_acc = log.gps_acc[j]
        lat_e7, lon_e7, alt_mm = int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3))
        if not self._gps_fix:
            self.conn.mav.gps_raw_int_send(int(round(t * 1e6)), mavlink.GPS_FIX_TYPE_NO_FIX, lat_e7, lon_e7,
                                           alt_mm, _UINT16_MAX, _UINT16_MAX, 0, _UINT16_MAX, 3)
            return
        self.conn.mav.gps_raw_int_send(
            int(round(log.gps_t[j] * 1e6)), mavlink.GPS_FIX_TYPE_3D_FIX, lat_e7, lon_e7, alt_mm,
            min(int(round(h_acc * 100.0)), _UINT16_MAX - 1), min(int(round(v_acc * 100.0)), _UINT16_MAX - 1),
            min(int(round(self._gps_speed[j] * 100.0)), _UINT16_MAX - 1),
            int(round(self._gps_cog[j] * 100.0)) % 36000, 10, 0,
            int(round(h_acc * 1e3)), int(round(v_acc * 1e3)), int(round(s_acc * 1e3)))

    def _send_attitude(self, i: int, t: float) -> None:
        e, w = self._onboard_euler[i], self._onboard_rates[i]
        self.conn.mav.attitude_send(int(round(t * 1e3)), e[0], e[1], e[2], w[0], w[1], w[2])

    def _send_global_position(self, i: int, t: float) -> None:
        lat, lon, alt = self._onboard_lla[i]
        v = np.clip(np.round(self._onboard_vel[i] * 100.0), -32768, 32767).astype(int)
        heading = int(round(math.degrees(self._onboard_euler[i, 2]) * 100.0)) % 36000
        self.conn.mav.global_position_int_send(int(round(t * 1e3)), int(round(lat * 1e7)), int(round(lon * 1e7)),
                                               int(round(alt * 1e3)), int(round(self._onboard_height[i] * 1e3)),
                                               int(v[0]), int(v[1]), int(v[2]), heading)

    def _send_current_mode(self, i: int, t: float) -> None:
        name = MODES[self.custom_mode]
        self.conn.mav.current_mode_send(STANDARD_MODES[name], self.custom_mode, self.custom_mode)

    def _send_simstate(self, i: int, t: float) -> None:
        truth = self.flight.truth
        e, f, w = truth.euler[i], truth.specific_force[i], truth.omega[i]
        lat, lon, _ = self._truth_lla[i]
        self.conn.mav.simstate_send(e[0], e[1], e[2], f[0], f[1], f[2], w[0], w[1], w[2],
                                    int(round(lat * 1e7)), int(round(lon * 1e7)))

    def _text(self, severity: int, text: str) -> None:
        self.conn.mav.statustext_send(severity, text.encode("ascii", "replace")[:50])

    def _ack(self, requester: _Requester, result: int, progress: int = 0) -> None:
        self.conn.mav.command_ack_send(requester.command, result, progress, 0, requester.system,
                                       requester.component)

    # ------------------------------------------------------------------ incoming
    def _for_us(self, msg: Any) -> bool:
        return (msg.target_system in (0, self.settings.system_id)
                and getattr(msg, "target_component", 0) in (0, self.settings.component_id))

    def _receive(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_LONG" and self._for_us(msg):
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            self._command(msg, msg.command, params, msg.confirmation)
        elif kind == "COMMAND_INT" and self._for_us(msg):
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            self._command(msg, msg.command, params, 0)
        elif kind == "SET_MODE" and msg.target_system in (0, self.settings.system_id):
            requester = _Requester(mavlink.MAV_CMD_DO_SET_MODE, msg.get_srcSystem(), msg.get_srcComponent())
            result = self._set_mode(msg.base_mode, msg.custom_mode)
            self._record(mavlink.MAV_CMD_DO_SET_MODE, result)
            self._ack(requester, result)
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET") and self._for_us(msg):
            self._param_message(kind, msg)
        elif kind == "REQUEST_DATA_STREAM" and self._for_us(msg):
            names = DATA_STREAMS.get(msg.req_stream_id, ())
            for name in names:
                self._streams[name].set_rate(msg.req_message_rate if msg.start_stop else 0.0)

    def _param_message(self, kind: str, msg: Any) -> None:
        if kind == "PARAM_REQUEST_LIST":
            self.params.request_list()
            return
        name = msg.param_id if isinstance(msg.param_id, str) else bytes(msg.param_id).decode("ascii", "replace")
        name = name.rstrip("\x00")
        if kind == "PARAM_REQUEST_READ":
            answer, text = self.params.read(msg.param_index, name), None
        else:
            answer, text = self.params.set(name, float(msg.param_value))
        if text is not None:
            self._text(mavlink.MAV_SEVERITY_WARNING, text)
        if answer is not None:
            self.conn.mav.send(answer)

    def _record(self, command: int, result: int | None) -> int:
        with self._lock:
            self._records.append(CommandRecord(self._t, command, result))
            return len(self._records) - 1

    def _finish(self, record: int, result: int) -> None:
        with self._lock:
            self._records[record] = CommandRecord(self._records[record].t, self._records[record].command, result)

    def _command(self, msg: Any, command: int, params: tuple, confirmation: int) -> None:
        requester = _Requester(command, msg.get_srcSystem(), msg.get_srcComponent())
        key = (requester.system, requester.component, command, params)
        now = time.monotonic()
        handled = self._handled.get(key)
        if confirmation > 0 and handled is not None and now - handled.wall <= self.settings.retry_window:
            result = self._records[handled.record].result  # a GCS retry: answer, do not execute
            self._ack(requester, mavlink.MAV_RESULT_IN_PROGRESS if result is None else result)
            return
        self._handled = {k: h for k, h in self._handled.items() if now - h.wall <= self.settings.retry_window}
        record = self._record(command, None)
        self._handled[key] = _Handled(now, record)
        result = self._execute(requester, record, params)
        if result is not None:
            self._finish(record, result)
            self._ack(requester, result)

    def _execute(self, requester: _Requester, record: int, p: tuple) -> int | None:
        """Run a command; return its final MAV_RESULT, or None when a job will answer later."""
        cmd = requester.command
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            return self._set_mode(int(p[0]), int(p[1]))
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_command(p[0] == 1.0, int(p[1]))
        if cmd == mavlink.MAV_CMD_PREFLIGHT_CALIBRATION:
            return self._start_preflight(requester, record, p)
        if cmd == mavlink.MAV_CMD_DO_START_MAG_CAL:
            return self._start_mag_cal(requester, p)
        if cmd == mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS:  # the GCS placed the vehicle as asked
            placed = self._accel_cal is not None and self._accel_cal.answer(int(p[0]), self._t)
            return mavlink.MAV_RESULT_ACCEPTED if placed else mavlink.MAV_RESULT_FAILED
        if cmd == mavlink.MAV_CMD_DO_ACCEPT_MAG_CAL:
            if self._mag_report_pending is None or not self._mag_report_pending["accepted"]:
                return mavlink.MAV_RESULT_FAILED
            self._save_mag_calibration({**self._mag_report_pending, "saved": True})
            self._mag_report_pending = None
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_DO_CANCEL_MAG_CAL:
            self._mag_cal = self._mag_report_pending = None
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            stream = self._by_id.get(int(p[0]))
            if stream is None:
                return mavlink.MAV_RESULT_FAILED
            interval = p[1]
            if interval > 0 and 1e6 / interval > self.settings.max_stream_rate:
                self._text(mavlink.MAV_SEVERITY_WARNING,
                           f"Requested rate for message ID {stream.msg_id} too fast. Increase SCHED_LOOP_RATE")
                return mavlink.MAV_RESULT_DENIED
            stream.set_rate(0.0 if interval < 0 else stream.default_rate if interval == 0 else 1e6 / interval)
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            stream = self._by_id.get(int(p[0]))
            if stream is None:
                return mavlink.MAV_RESULT_FAILED
            self.conn.mav.message_interval_send(stream.msg_id, int(round(1e6 / stream.rate)) if stream.rate else -1)
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE and int(p[0]) == mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES:
            return self._send_available_modes(int(p[1]))
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            stream = self._by_id.get(int(p[0]))
            if stream is None:
                return mavlink.MAV_RESULT_FAILED
            self._senders[stream.name](max(self._index - 1, 0), self._t)
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    # ------------------------------------------------------------------ modes and arming
    def _set_mode(self, base_mode: int, custom_mode: int) -> int:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED
        if custom_mode not in MODES:
            return mavlink.MAV_RESULT_FAILED
        if custom_mode == MODE_NUMBERS["AUTO"] and self.flight.scenario != "circuit":
            self._text(mavlink.MAV_SEVERITY_INFO, "Mission complete, changing mode to RTL")
            custom_mode = MODE_NUMBERS["RTL"]
        changed = custom_mode != self.custom_mode
        with self._lock:
            self.custom_mode = custom_mode
        if changed:
            self._send_current_mode(self._index, self._t)
            self._fly_mode()
        return mavlink.MAV_RESULT_ACCEPTED

    def _send_available_modes(self, index: int) -> int:
        """REQUEST_MESSAGE(AVAILABLE_MODES): param2 0 every mode (one message each), else the one of that index."""
        modes = list(MODES.items())
        if not 0 <= index <= len(modes):
            return mavlink.MAV_RESULT_FAILED
        for k, (number, name) in enumerate(modes, start=1):
            if index in (0, k):
                self.conn.mav.available_modes_send(len(modes), k, STANDARD_MODES[name], number, 0, name.encode())
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_armed(self, armed: bool) -> None:
        with self._lock:
            self.armed = armed
        self._text(mavlink.MAV_SEVERITY_INFO, "Throttle armed" if armed else "Throttle disarmed")
        if armed and self.custom_mode == MODE_NUMBERS["TAKEOFF"] and not self.flying:
            self._fly_mode()

    def prearm_failures(self) -> list[str]:
        """What ArduPilot's pre-arm checks would say now (empty: it may arm)."""
        failures = []
        if self._mag_cal is not None:
            failures.append("Compass calibration running")
        if self._accel_cal is not None:
            failures.append("Accel calibration running")
        if self._job is not None:
            failures.append(f"{'/'.join(self._job.parts).capitalize()} calibration running")
        if not self._gps_fix:
            failures.append("GPS 1: not healthy")
        return failures

    def _arm_command(self, arm: bool, force: int) -> int:
        """COMPONENT_ARM_DISARM: ``force`` is param2 (ArduPilot: 2989 or 21196 arm without the pre-arm checks,
        21196 disarms in flight); a refusal says why in STATUSTEXTs before its FAILED."""
        if arm:
            failures = [] if self.armed or force in (FORCE_ARM, FORCE_DISARM) else self.prearm_failures()
            for failure in failures:
                self._text(mavlink.MAV_SEVERITY_CRITICAL, f"PreArm: {failure}")
            if failures:
                return mavlink.MAV_RESULT_FAILED
            if not self.armed:
                self._set_armed(True)
            return mavlink.MAV_RESULT_ACCEPTED
        i = max(self._index - 1, 0)
        if self.armed and force != FORCE_DISARM and self.flight.truth.airspeed[i] > 2.0:
            self._text(mavlink.MAV_SEVERITY_CRITICAL, "Disarm refused: flying")
            return mavlink.MAV_RESULT_FAILED
        if self.armed:
            self._set_armed(False)
        return mavlink.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ preflight calibration
    def _start_preflight(self, requester: _Requester, record: int, p: tuple) -> int | None:
        six_positions = p[4] == 1.0 and not (p[0] == 1.0 or p[2] == 1.0)
        parts = tuple(name for name, on in (("gyro", p[0] == 1.0), ("baro", p[2] == 1.0),
                                            ("accel", p[4] in (2.0, 4.0) or (p[4] == 1.0 and not six_positions)))
                      if on)
        if not parts and not six_positions:
            return mavlink.MAV_RESULT_UNSUPPORTED
        if self.armed or self._job is not None or self._mag_cal is not None or self._accel_cal is not None:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if six_positions:
            truth = self.flight.truth
            rng = np.random.default_rng(np.random.SeedSequence([self.flight.seed, 0xACC6, self._index]))
            self._accel_cal = AccelDialogue(truth.accel_offset, truth.accel_matrix, self._t, rng)
            self._finish(record, mavlink.MAV_RESULT_ACCEPTED)
            return mavlink.MAV_RESULT_ACCEPTED
        s = self.settings
        length = max({"gyro": s.gyro_cal_time, "baro": s.baro_cal_time, "accel": s.accel_cal_time}[x]
                     for x in parts)
        self._job = _PreflightJob(requester, record, parts, self._t, self._t + length, self._index,
                                  self._t)
        if "baro" in parts:
            self._text(mavlink.MAV_SEVERITY_INFO, "Updating barometer calibration")
        return None

    def _preflight_tick(self, i: int, t: float) -> None:
        job = self._job
        assert job is not None
        if t < job.end:
            if job.parts != ("gyro",) and t >= job.next_progress:  # gyro alone: one ack, like ArduPilot
                job.next_progress += self.settings.progress_interval
                pct = int(100.0 * (t - job.start) / (job.end - job.start))
                self._ack(job.requester, mavlink.MAV_RESULT_IN_PROGRESS, pct)
            return
        self._job = None
        log = self.flight.sensors
        window = slice(job.start_index, i + 1)
        tt, gyro, accel = log.imu_t[window], log.gyro[window], log.accel[window]
        ok = True
        if "gyro" in job.parts or "accel" in job.parts:
            still = calibrate_gyro(tt, gyro, accel, GyroCalibrationSettings(min_duration=0.9 * (t - job.start)))
            if not still.accepted:
                ok = False
                self._text(mavlink.MAV_SEVERITY_CRITICAL, f"Calibration failed: {still.reason}")
            elif "gyro" in job.parts:
                self.calibrations["gyro"] = {"offset": still.offset.tolist(), "fitness": still.fitness}
                self._text(mavlink.MAV_SEVERITY_INFO, "Gyro calibration complete")
        if ok and "accel" in job.parts:
            mean = accel.mean(axis=0)
            tilt = math.acos(max(-1.0, min(1.0, -mean[2] / float(np.linalg.norm(mean)))))
            if tilt > self.settings.accel_level_tolerance:
                ok = False
                self._text(mavlink.MAV_SEVERITY_CRITICAL, f"Accel cal failed: tilt {math.degrees(tilt):.1f} deg")
            else:
                offset = mean - np.array([0.0, 0.0, -_GRAVITY])
                self.calibrations["accel"] = {"offset": offset.tolist()}
                self._text(mavlink.MAV_SEVERITY_INFO, "Accel calibration complete")
        if ok and "baro" in job.parts:
            b0, b1 = self._baro_index[job.start_index], self._baro_index[i]
            self.calibrations["baro"] = {"ground_pressure": float(log.pressure[max(b0, 0):b1 + 1].mean())}
            self._text(mavlink.MAV_SEVERITY_INFO, "Barometer calibration complete")
        result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_FAILED
        self._finish(job.record, result)
        self._ack(job.requester, result)

    # ------------------------------------------------------------------ accelerometer 6-position calibration
    def _accel_cal_tick(self, t: float) -> None:
        dialogue = self._accel_cal
        assert dialogue is not None
        for send in dialogue.tick(t):
            if self._follow_dialogue and send.position in POSE_EULER and send.position != self._posed:
                self._posed = send.position
                self._turn_to_pose(send.position)
            if send.position == ACCEL_SUCCESS and dialogue.params is not None and "accel" not in self.calibrations:
                for name, value in dialogue.params.items():
                    self.params.set(name, value)
                self.calibrations["accel"] = {"six_positions": True, "params": dialogue.params}
            if send.text is not None:
                self._text(send.severity, send.text)
            self.conn.mav.command_long_send(0, 0, mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS, 0, float(send.position),
                                            0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        if dialogue.done:
            self._accel_cal = None
            if self._follow_dialogue:
                self._follow_dialogue = False
                self._turn_to_pose(1)  # set down level again

    # ------------------------------------------------------------------ compass calibration
    def _start_mag_cal(self, requester: _Requester, p: tuple) -> int:
        mask = int(p[0])
        if self.armed:
            self._text(mavlink.MAV_SEVERITY_NOTICE, "Disarm for compass calibration")
            return mavlink.MAV_RESULT_FAILED
        if mask != 0 and not mask & 1:
            return mavlink.MAV_RESULT_FAILED
        self._mag_cal = _MagCal(requester, self._t + max(float(p[3]), 0.0), retry=p[1] == 1.0,
                                autosave=p[2] == 1.0, next_progress=self._t)
        self._mag_report_pending = None
        return mavlink.MAV_RESULT_ACCEPTED

    def _save_mag_calibration(self, report: dict) -> None:
        """A compass fit saved, as ArduPilot saves one: its COMPASS_* parameters are in force from now on."""
        self.calibrations["mag"] = report
        for name, value in report["params"].items():
            self.params.set(name, value)

    def _mag_cal_tick(self, i: int, t: float) -> None:
        cal = self._mag_cal
        assert cal is not None
        m = self._mag_index[i]
        if t >= cal.start and m >= 0 and (i == 0 or m != self._mag_index[i - 1]):
            sample = self.flight.sensors.mag[m]
            cal.samples.append(sample)
            # coverage counts only samples that moved on from the last counted one: the noise of a
            # still vehicle about its mean would otherwise look like every direction
            if not cal.spread or np.linalg.norm(sample - cal.spread[-1]) >= self.settings.mag_cal_separation:
                cal.spread.append(sample)
        if t < cal.next_progress:
            return
        cal.next_progress += 1.0 / self.settings.mag_cal_rate
        coverage = 0.0
        if len(cal.spread) >= 10:
            x = np.asarray(cal.spread)
            coverage = sphere_coverage(x - x.mean(axis=0))
        pct = min(int(100.0 * coverage / self.settings.mag_cal_coverage), 99)
        cal.status = mavlink.MAG_CAL_RUNNING_STEP_ONE if pct < 50 else mavlink.MAG_CAL_RUNNING_STEP_TWO
        self.conn.mav.mag_cal_progress_send(0, 1, cal.status, cal.attempt, pct, [0] * 10, 0.0, 0.0, 0.0)
        if coverage >= self.settings.mag_cal_coverage:
            self._mag_cal_fit(cal)

    def _mag_cal_fit(self, cal: _MagCal) -> None:
        fit = calibrate_mag(np.asarray(cal.samples), units="gauss")
        if not fit.accepted and cal.retry and cal.attempt < MAG_CAL_MAX_ATTEMPTS:
            cal.attempt += 1
            cal.samples.clear()
            cal.spread.clear()
            self._text(mavlink.MAV_SEVERITY_INFO, f"Mag cal attempt {cal.attempt}: {fit.reason}"[:50])
            return
        self._mag_cal = None
        w = fit.matrix
        params = compass_parameters(1000.0 * fit.offset, w)  # ArduPilot's sign: calibrated = W (raw + ofs)
        ofs = np.array([params[f"COMPASS_OFS_{a}"] for a in "XYZ"])  # mG
        report = {"offset_mgauss": ofs.tolist(), "matrix": w.tolist(), "fitness_mgauss": 1000.0 * fit.fitness,
                  "accepted": fit.accepted, "reason": fit.reason, "saved": cal.autosave and fit.accepted,
                  "params": params}
        if report["saved"]:
            self._save_mag_calibration(report)
        else:
            self._mag_report_pending = report
        self._send_mag_report(report)
        self._text(mavlink.MAV_SEVERITY_INFO if fit.accepted else mavlink.MAV_SEVERITY_CRITICAL,
                   "Mag calibration successful" if fit.accepted else f"Mag cal failed: {fit.reason}")

    def _send_mag_report(self, report: dict) -> None:
        """MAG_CAL_REPORT of compass 0 with ``report`` (made by :meth:`_mag_cal_fit`); the next resend is due
        ``mag_report_interval`` s on."""
        ofs, w = report["offset_mgauss"], np.asarray(report["matrix"])
        status = mavlink.MAG_CAL_SUCCESS if report["accepted"] else mavlink.MAG_CAL_FAILED
        self.conn.mav.mag_cal_report_send(0, 1, status, int(report["saved"]), report["fitness_mgauss"],
                                          ofs[0], ofs[1], ofs[2], w[0, 0], w[1, 1], w[2, 2],
                                          w[0, 1], w[0, 2], w[1, 2], 0.0, 0, 0, 1.0)
        self._next_mag_report = self._t + self.settings.mag_report_interval


def run_vehicle(link: str, speed: float, scenario: str, seed: int, duration: float | None,
                stop: threading.Event | None = None) -> None:
    """``wingbeat sim --link``: simulate ``scenario`` (``duration`` s, its default when None) with
    ``seed`` and stream it over ``link`` at ``speed`` x real time (``math.inf``: as fast as possible)
    until the flight ends or ``stop`` is set."""
    flight = simulate(scenario, seed=seed, duration=duration)
    with SimVehicle(flight, link, VehicleSettings(speed=speed)) as vehicle:
        vehicle.run(stop)
