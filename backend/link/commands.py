"""Commands to a vehicle on a live link: the lifecycle of one command, from the request to a clear result.

    service = CommandService(link, on_change=store.set_commands)   # link: a LiveLink (started or not)
    record = service.submit_mode("LOITER", sysid=1)                  # a CommandRecord, state "queued"
    record = service.submit_calibration("gyro")                      # the first vehicle heard
    service.get(record.id).state                                     # "sent", "in_progress", "accepted", ...

Lifecycle (the MAVLink command protocol, as ArduPilot answers it). A submitted command is ``queued``; the
link thread's next pass (:meth:`CommandService.tick`, a LiveLink tick hook) sends its COMMAND_LONG:
``sent``, attempt 1. Without any answer within ``retry_interval`` s it is sent again with ``confirmation``
1, 2, ... up to ``retries`` times, then it is ``timed_out`` ("no answer after N attempts"). Calibrations are
never resent (ArduPilot does not take a resend for a retry: it would calibrate again): without an answer
within ``calibration_timeout`` s they time out, saying so. The answer is
the vehicle's COMMAND_ACK for that MAV_CMD:

* IN_PROGRESS: ``in_progress`` (with the ack's progress %): no more retries, and the command has
  ``progress_timeout`` s from each IN_PROGRESS (calibrations run for seconds to minutes) before it times out;
* ACCEPTED -> ``accepted``; DENIED -> ``denied``; UNSUPPORTED -> ``unsupported``; TEMPORARILY_REJECTED ->
  ``temporarily_rejected``; FAILED (and anything else) -> ``failed``; each with a text saying what it means
  and the STATUSTEXTs the vehicle sent meanwhile (ArduPilot explains a refusal there, e.g. "Disarm for
  compass calibration").

An ACK names the command, not the request, so one command per MAV_CMD is in flight per vehicle: a second
is refused (:class:`CommandRefused`), and a late ACK of an earlier attempt answers the one in flight. The
target is the vehicle asked for; without a sysid, the only vehicle on the link (with several, the caller
must say which: a new vehicle never changes where a command goes). While the link reports the vehicle
lost (no HEARTBEAT for ``lost_after`` s) its open commands wait, saying so, and nothing is sent; when it
comes back within ``lost_timeout`` s they are reconciled - a mode is resent if unanswered and confirmed by
the next HEARTBEAT, a calibration waits for its ACK, a compass calibration for its progress - else they
time out with that reason.

Modes: MAV_CMD_DO_SET_MODE, param1 MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 the custom mode, named from
pymavlink's table of the vehicle's firmware by its HEARTBEAT (:func:`~backend.link.decode.mode_table`: every
ArduPilot firmware; ArduPlane's numbers for the simulator's flapping wing, type 16; other vehicles take
mode numbers; INITIALISING and AVOID_ADSB are shown, never set). A mode asked while the vehicle is
INITIALISING is held (``queued``, saying so) until a HEARTBEAT shows it booted: ArduPlane answers it then
sets the mode of its RC switch anyway. After the ACK the next HEARTBEAT confirms it (``confirmed``), and
the HEARTBEATs of the next ``mode_watch`` s are watched: a vehicle that moves away by itself (ArduPlane's
RC mode switch after boot, AUTO without a mission falling back to RTL) turns ``confirmed`` False with
"reverted to MANUAL". A HEARTBEAT that shows the asked mode before any ACK does not accept the command (an RC
mode switch does that too): only the ACK does, or, for a vehicle that never acks, the last retry passing while the
HEARTBEAT shows it ("confirmed by HEARTBEAT").

Calibrations (MAV_CMD_PREFLIGHT_CALIBRATION): gyro param1 = 1; barometer param3 = 1; accelerometer
param5 = 4, ArduPilot's "simple" one-position calibration (offsets from a still, level vehicle) -
"accel6" (param5 = 1) ArduPilot's 6-position dialogue (below), and 2 is board-level trim only. ArduPilot runs
gyro and accel calibrations inside the command handler and acks only when done (a few s).
A calibration is refused here (:class:`CommandRefused`) while the HEARTBEAT says the vehicle is armed (ArduPilot
would answer FAILED and explain "Disarm to allow calibration" only after its ACK). The vehicle's STATUSTEXTs
of the ``text_window`` s after a final ACK are still attached to the result: where the vehicle gives its
reason, the result says it instead of this station's guess.

Accelerometer 6-position dialogue ("accel6", as ArduPlane SITL answers it: tests/data/arduplane_accelcal_6pos.json):
the vehicle acks the PREFLIGHT_CALIBRATION (``in_progress``), then asks for each pose with its own COMMAND_LONG
MAV_CMD_ACCELCAL_VEHICLE_POS (an :class:`~backend.link.decode.AccelCalPose`: the record's ``pose`` says which,
with ArduPilot's words, and its deadline waits for the operator); the operator places the vehicle and
:meth:`CommandService.confirm_accel_pose` answers with the same position (resent until acked; the ACK puts the
command back ``in_progress`` while the vehicle collects); the vehicle's SUCCESS ends it ``accepted`` (it saved
INS_ACCOFFS / INS_ACCSCAL), its FAILED ends it ``failed`` with its reasons. An ACK lost on the way is no dead end:
the vehicle asking for a pose (a new one, while the start or an answer waits for its ACK) shows it took that
message, as its ACK would have.

Compass (MAV_CMD_DO_START_MAG_CAL: all compasses, retry on failure, no autosave): ``in_progress`` with the
lowest completion % of the compasses in MAG_CAL_PROGRESS (ArduPilot SITL stays at 0 % if the vehicle is not
turned), each progress message extending the deadline; the MAG_CAL_REPORT of every compass seen ends it
(``report``: per compass status, fitness and offsets mGauss, autosaved). All SUCCESS and not autosaved: the
command is ``fitted`` and waits for the operator, who sees the fitness: :meth:`CommandService.accept_mag_cal`
sends MAV_CMD_DO_ACCEPT_MAG_CAL and the command is ``accepted`` on its ACK (ArduPilot then wants a reboot
before arming), or ``submit_cancel_mag_cal`` throws the fit away. A failure is ``failed`` with the statuses.
``submit_cancel_mag_cal`` sends
MAV_CMD_DO_CANCEL_MAG_CAL; its ACCEPTED ``cancelled`` the running compass calibration (ArduPilot then refuses
to arm until rebooted: the result says so).

Arming (MAV_CMD_COMPONENT_ARM_DISARM: param1 1 arm / 0 disarm; param2 21196 forces: arming without the
pre-arm checks, disarming in flight): resent while unanswered like a mode (ArduPilot acks a repeat, armed
already is ACCEPTED); a refusal (FAILED) carries the vehicle's reasons, "PreArm: ..." / "Arm: ..." STATUSTEXTs
sent before or just after its ACK; after ACCEPTED the next HEARTBEAT that shows it sets ``confirmed`` (one
still showing otherwise ``ARM_SHOW_S`` s after the ACK sets it False).

Thread-safety: one lock guards every command; ``submit_*`` and the readers run on any thread, ``tick`` and
the ``on_*`` feeds on the link thread (the ingest routes the vehicle's records to them). ``on_change``
is called with the lock held, so the published lists arrive in order; it must not call back into the service.
Times: ``created`` .. ``finished`` are Unix s (wall clock, for people); deadlines use ``clock`` (monotonic s).
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from types import MappingProxyType
from typing import Any, Literal, Protocol

from backend.link.decode import (
    ACCELCAL_FAILED,
    ACCELCAL_SUCCESS,
    BOOT_SETTLE_S,
    AccelCalPose,
    AvailableMode,
    CommandAck,
    CurrentMode,
    Heartbeat,
    MagCalProgress,
    MagCalReport,
    firmware_family,
    mavlink,
    mode_table,
    still_booting,
)
from backend.link.vehicle_modes import VehicleModes

log = logging.getLogger(__name__)

CommandKind = Literal["mode", "calibrate", "cancel_mag_cal", "arm"]
Sensor = Literal["gyro", "accel", "accel6", "baro", "mag"]
CommandState = Literal["queued", "sent", "in_progress", "fitted", "accepted", "denied", "unsupported",
                       "temporarily_rejected", "failed", "cancelled", "timed_out"]
FINAL_STATES: frozenset[str] = frozenset({"accepted", "denied", "unsupported", "temporarily_rejected", "failed",
                                          "cancelled", "timed_out"})
SENSORS: tuple[Sensor, ...] = ("gyro", "accel", "accel6", "baro", "mag")
ACCEL_POSES: dict[int, tuple[str, str]] = {  # ACCELCAL_VEHICLE_POS -> (name, ArduPilot's words: "Place vehicle ...")
    1: ("LEVEL", "level"), 2: ("LEFT", "on its LEFT side"), 3: ("RIGHT", "on its RIGHT side"),
    4: ("NOSEDOWN", "nose DOWN"), 5: ("NOSEUP", "nose UP"), 6: ("BACK", "on its BACK")}

UNSETTABLE_MODES = frozenset({"INITIALISING", "AVOID_ADSB"})
"""Modes a vehicle enters by itself (booting, ADS-B avoidance): shown, never asked for."""

_NO_MODE_LIST = frozenset({mavlink.MAV_RESULT_UNSUPPORTED, mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_DENIED})
_RESULT_STATES: Mapping[int, CommandState] = MappingProxyType({
    mavlink.MAV_RESULT_ACCEPTED: "accepted", mavlink.MAV_RESULT_DENIED: "denied",
    mavlink.MAV_RESULT_UNSUPPORTED: "unsupported", mavlink.MAV_RESULT_TEMPORARILY_REJECTED: "temporarily_rejected",
    mavlink.MAV_RESULT_FAILED: "failed", 6: "cancelled"})  # 6: MAV_RESULT_CANCELLED (newer MAVLink)
_MEANING: Mapping[str, str] = MappingProxyType({
    "denied": "the vehicle refuses this command", "unsupported": "the vehicle does not know this command",
    "temporarily_rejected": "the vehicle refuses it for now", "failed": "the vehicle could not do it",
    "cancelled": "the vehicle cancelled it"})
_HINTS: Mapping[tuple[str, str], str] = MappingProxyType({
    ("calibrate", "temporarily_rejected"): "ArduPilot refuses calibration while armed or while another calibration "
                                           "runs: disarm, keep the vehicle still and try again",
    ("calibrate", "failed"): "the vehicle moved or was not level: keep it still and level",
    ("mode", "failed"): "the vehicle has no such mode or cannot enter it now",
    ("mode", "denied"): "the vehicle refuses custom modes",
    ("arm", "failed"): "the vehicle's pre-arm checks failed (ArduPilot says which in \"PreArm: ...\")",
    ("arm", "denied"): "the vehicle refuses to arm or disarm now",
})
_MAG_CAL_STATUS = {k: v.name.removeprefix("MAG_CAL_") for k, v in mavlink.enums["MAG_CAL_STATUS"].items()}
VEHICLE_TEXT_KEEP = 10  # STATUSTEXTs kept per command
FORCE_ARM_DISARM = 21196.0  # COMPONENT_ARM_DISARM param2: arm without the pre-arm checks, disarm in flight
ARM_SHOW_S = 1.0  # wall s after an arm/disarm ACK: a HEARTBEAT showing otherwise may have left before it


def link_target(link: Any, sysid: int | None, lost_ok: bool = False) -> tuple[int, int]:
    """(sysid, compid) of vehicle ``sysid`` on ``link`` (its ``router.vehicles`` and ``health.vehicles``), or of
    the only vehicle heard when None (with several the caller must say which: a new vehicle never changes where
    a request goes). :class:`CommandRefused` when unknown, ambiguous or (unless ``lost_ok``) lost."""
    heard = link.router.vehicles
    if sysid is None:
        if not heard:
            raise CommandRefused("no vehicle heard on the link yet")
        if len(heard) > 1:
            raise CommandRefused(f"{len(heard)} vehicles on the link ({', '.join(map(str, heard))}): say which "
                                 "one (sysid)")
        sysid = next(iter(heard))
    target = heard.get(sysid)
    if target is None:
        raise CommandRefused(f"no vehicle {sysid} heard on the link")
    if not lost_ok and sysid not in link.health.vehicles:
        raise CommandRefused(f"vehicle {sysid} is lost (no HEARTBEAT): nothing sent would reach it")
    return target


def mode_names(autopilot: int | None, mav_type: int | None) -> Mapping[int, str]:
    """custom_mode -> name of every mode of a vehicle's firmware (empty when unknown: set modes by number)."""
    return MappingProxyType(mode_table(autopilot, mav_type))


def settable_modes(names: Mapping[int, str]) -> dict[int, str]:
    """The modes of ``names`` that a GCS may ask for (not :data:`UNSETTABLE_MODES`)."""
    return {n: name for n, name in names.items() if name not in UNSETTABLE_MODES}


def mode_label(custom_mode: int, names: Mapping[int, str]) -> str:
    """A mode as people read it: "LOITER (12)", or "mode 12" without a name."""
    name = names.get(custom_mode)
    return f"{name} ({custom_mode})" if name else f"mode {custom_mode}"


def result_name(result: int) -> str:
    """The MAV_RESULT enum name of ``result`` ("MAV_RESULT_ACCEPTED"), or "MAV_RESULT_<n>" for an unknown value."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT_{result}"


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD_{command}"


class CommandError(Exception):
    """A command that cannot be submitted; the message says why."""


class CommandRefused(CommandError):
    """Not now: a command of that MAV_CMD is in flight, or the vehicle is unknown or lost (HTTP 409)."""


class CommandInvalid(CommandError, ValueError):
    """A request that can never be right: an unknown sensor, a mode number out of range (HTTP 422)."""


class NotOffered(CommandInvalid):
    """A well-formed request this vehicle cannot take: a mode it does not offer, a parameter it does not have
    (HTTP 409: the vehicle, not the request, is in the way; another vehicle may take it)."""


@dataclass(frozen=True)
class CommandSettings:
    """Retries and timeouts, s (monotonic); ``keep``: commands kept (the oldest finished ones are forgotten)."""

    retry_interval: float = 1.5  # without any answer, before the command is sent again
    retries: int = 3  # resends after the first attempt
    calibration_timeout: float = 30.0  # a calibration (never resent) without any answer times out then
    progress_timeout: float = 30.0  # after an IN_PROGRESS or MAG_CAL_PROGRESS, before a running command times out
    mode_watch: float = 3.0  # after a mode's confirmation: HEARTBEATs watched for the vehicle moving away by itself
    lost_timeout: float = 30.0  # open commands of a lost vehicle wait this long for it to come back
    text_window: float = 1.5  # after a final ACK: the vehicle's STATUSTEXTs still attached (its reason comes late)
    boot_settle: float = BOOT_SETTLE_S  # after INITIALISING: a mode waits this long for the vehicle to stream
    keep: int = 50

    def __post_init__(self) -> None:
        for name in ("retry_interval", "calibration_timeout", "progress_timeout", "mode_watch", "lost_timeout",
                     "text_window", "boot_settle"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"CommandSettings.{name} must be a finite number of s > 0, got {value!r}")
        if not (isinstance(self.retries, int) and self.retries >= 0):
            raise ValueError(f"CommandSettings.retries must be an integer >= 0, got {self.retries!r}")
        if not (isinstance(self.keep, int) and self.keep >= 1):
            raise ValueError(f"CommandSettings.keep must be an integer >= 1, got {self.keep!r}")


@dataclass(frozen=True, slots=True)
class CommandRecord:
    """One command as the user sees it (a snapshot).

    id: sequential; kind and params: what was asked ({"mode", "custom_mode"} / {"sensor"} / {"arm", "force"});
    sysid, compid: the target; command: the MAV_CMD being sent (or last sent); state: module docstring;
    progress: % (None before any); attempts: COMMAND_LONGs sent; created / sent / updated / finished: Unix s
    (None: not yet); result: the MAV_RESULT name of the last ACK; text: what happened, in words;
    vehicle_text: the vehicle's STATUSTEXTs while in flight; report: the compass calibration's result;
    confirmed: for a mode, whether the HEARTBEAT after it shows that mode, for arming whether it shows the
    vehicle armed / disarmed as asked (None: not seen yet, or another command).
    """

    id: int
    kind: CommandKind
    params: Mapping[str, Any]
    sysid: int
    compid: int
    command: int
    command_name: str
    state: CommandState
    progress: float | None
    attempts: int
    created: float
    sent: float | None
    updated: float
    finished: float | None
    result: str | None
    text: str
    vehicle_text: tuple[str, ...]
    report: Mapping[str, Any] | None
    confirmed: bool | None
    pose: Mapping[str, Any] | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        out = asdict(self)
        out["params"], out["vehicle_text"] = dict(self.params), list(self.vehicle_text)
        return out


class CommandLink(Protocol):
    """What the service needs of a link (a :class:`~backend.link.live.LiveLink`)."""

    settings: Any  # .source_system, .lost_after
    router: Any  # .vehicles: sysid -> (sysid, compid)

    @property
    def health(self) -> Any: ...  # .vehicle (first heard), .vehicles (sysids up)

    def add_tick_hook(self, hook: Callable[[float], None]) -> None: ...

    def send_command_long(self, command: int, *params: float, confirmation: int = 0,
                          target: tuple[int, int] | None = None) -> None: ...


@dataclass
class _Command:
    """A command's mutable lifecycle (guarded by the service's lock)."""

    id: int
    kind: CommandKind
    params: dict[str, Any]
    target: tuple[int, int]
    command: int  # the MAV_CMD sent now
    mav_params: tuple[float, ...]
    uses: frozenset[int]  # every MAV_CMD it may be waiting an ACK of (one in flight per MAV_CMD and vehicle)
    retry_interval: float
    created: float
    state: CommandState = "queued"
    progress: float | None = None
    attempts: int = 0
    tries: int = 0  # sends of the current COMMAND_LONG
    sent: float | None = None
    updated: float = 0.0
    finished: float | None = None
    result: str | None = None
    text: str = "queued"
    vehicle_text: list[str] = field(default_factory=list)
    next_send: float = 0.0  # monotonic s: resend when no answer came by then
    deadline: float = math.inf  # monotonic s: in progress, time out then
    custom_mode: int | None = None  # mode: asked
    mode_before: int | None = None  # mode: the heartbeat's custom_mode at submission
    confirmed: bool | None = None
    watch_until: float = -math.inf  # monotonic s: mode confirmed, HEARTBEATs watched until then
    texts_until: float = -math.inf  # monotonic s: finished, the vehicle's STATUSTEXTs still attached until then
    result_text: str = ""  # finished: the result in words, before the vehicle's texts are added
    hint: str = ""  # finished: this station's reading of the result, shown when the vehicle gives no reason
    held_for_boot: bool = False  # mode: queued until the vehicle leaves INITIALISING
    resend: bool = True  # False: sent once only (calibrations)
    lost_since: float | None = None  # monotonic s: the vehicle is lost, the command waits for it
    shown: bool = False  # mode: a HEARTBEAT showed it before any ACK
    compasses: dict[int, int] = field(default_factory=dict)  # mag: compass id -> completion %
    reports: dict[int, dict[str, Any]] = field(default_factory=dict)  # mag: compass id -> its report
    saved: bool | None = None  # mag: the result is stored on the vehicle
    summary: str = ""  # mag: the reports in words
    pose: int | None = None  # accel6: the pose the vehicle asks for now (None: none asked, or collecting)
    poses_done: list[int] = field(default_factory=list)  # accel6: the poses confirmed and acked

    @property
    def done(self) -> bool:
        return self.state in FINAL_STATES

    @property
    def waiting(self) -> bool:
        """Sent and waiting for an ACK of ``command`` (not a compass calibration collecting samples)."""
        return self.state == "sent" or (self.state == "in_progress" and self.tries > 0)

    @property
    def collecting(self) -> bool:
        """A compass calibration the vehicle still runs or whose fit waits for the operator."""
        return self.state in ("in_progress", "fitted") and self.command == mavlink.MAV_CMD_DO_START_MAG_CAL

    def record(self) -> CommandRecord:
        report = None
        if self.reports or self.kind == "calibrate" and self.params.get("sensor") == "mag" and self.compasses:
            report = {"compasses": {str(k): dict(v) for k, v in sorted(self.reports.items())},
                      "progress": {str(k): v for k, v in sorted(self.compasses.items())}, "saved": self.saved}
        return CommandRecord(self.id, self.kind, dict(self.params), self.target[0], self.target[1], self.command,
                             command_name(self.command), self.state, self.progress, self.attempts, self.created,
                             self.sent, self.updated, self.finished, self.result, self.text,
                             tuple(self.vehicle_text), report, self.confirmed, self._pose())

    def _pose(self) -> dict[str, Any] | None:
        """accel6: the pose asked (position, ArduPilot's words) and those done; None for other commands."""
        if self.params.get("sensor") != "accel6":
            return None
        return {"asked": self.pose, "name": None if self.pose is None else ACCEL_POSES[self.pose][0],
                "words": None if self.pose is None else ACCEL_POSES[self.pose][1], "done": list(self.poses_done)}


class CommandService:
    """The command lifecycle on one link (module docstring). Registers :meth:`tick` as the link's tick hook."""

    def __init__(self, link: CommandLink, settings: CommandSettings = CommandSettings(),
                 on_change: Callable[[list[dict[str, Any]]], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.link = link
        self.settings = settings
        self.on_change = on_change
        self.clock = clock
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._commands: list[_Command] = []  # oldest first
        self._heartbeats: dict[int, Heartbeat] = {}  # sysid -> its latest
        self._booted: dict[int, float] = {}  # sysid -> clock s it left INITIALISING (inf: in it now)
        self.modes = VehicleModes(settings.retry_interval, settings.retries + 1)  # the vehicles' own lists
        link.add_tick_hook(self.tick)

    # ------------------------------------------------------------------ reading (any thread)
    def records(self, limit: int | None = None) -> list[CommandRecord]:
        """The commands, newest first (at most ``limit``)."""
        with self._lock:
            newest = self._commands[::-1][:limit]
            return [c.record() for c in newest]

    def get(self, command_id: int) -> CommandRecord | None:
        with self._lock:
            c = self._find(command_id)
            return None if c is None else c.record()

    # ------------------------------------------------------------------ submitting (any thread)
    def submit_mode(self, mode: str | int, sysid: int | None = None) -> CommandRecord:
        """Set the vehicle's flight mode by name (its family's table) or custom_mode number (any vehicle)."""
        with self._lock:
            target = self._target(sysid)
            hb = self._heartbeats.get(target[0])
            if hb is None:
                raise CommandRefused(f"no HEARTBEAT from vehicle {target[0]} yet: its modes are unknown")
            names, offered = self._mode_names(hb)
            number = _resolve_mode(mode, offered, firmware_family(hb.autopilot, hb.mav_type))
            c = self._add("mode", {"mode": names.get(number, str(number)), "custom_mode": number}, target,
                          mavlink.MAV_CMD_DO_SET_MODE,
                          (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(number)),
                          frozenset({mavlink.MAV_CMD_DO_SET_MODE}), self.settings.retry_interval)
            c.custom_mode, c.mode_before = number, hb.custom_mode
            if self._booting(hb, self.clock()):
                c.held_for_boot = True
                c.text = f"held: the vehicle is booting ({mode_label(hb.custom_mode, names)}); sent once it streams"
            return self._changed(c)

    def _mode_names(self, hb: Heartbeat) -> tuple[dict[int, str], dict[int, str]]:
        """A vehicle's modes (custom_mode -> name) and those a GCS may ask for: its own list when it gave it
        (AVAILABLE_MODES; NOT_USER_SELECTABLE ones not offered), else its firmware's table."""
        own = self.modes.table(hb.sysid)
        if own is not None:
            return ({m.custom_mode: m.name for m in own},
                    {m.custom_mode: m.name for m in own if _selectable(m)})
        names = dict(mode_names(hb.autopilot, hb.mav_type))
        return names, settable_modes(names)

    def mode_table(self, sysid: int, hb: Heartbeat | Mapping[str, Any] | None) -> dict[str, Any]:
        """``GET /api/modes`` of vehicle ``sysid`` (:func:`mode_table_body`) with its own list when it gave one."""
        return mode_table_body(sysid, hb, self.modes.table(sysid), self.modes.current(sysid))

    def submit_calibration(self, sensor: Sensor, sysid: int | None = None) -> CommandRecord:
        """Calibrate ``sensor`` ("gyro", "accel", "baro", "mag"; module docstring for the parameters)."""
        if sensor not in SENSORS:
            raise CommandInvalid(f"unknown sensor {sensor!r}; one of {', '.join(SENSORS)}")
        with self._lock:
            target = self._target(sysid)
            hb = self._heartbeats.get(target[0])
            if hb is not None and hb.armed:
                raise CommandRefused(f"vehicle {target[0]} is armed: calibration is done disarmed (ArduPilot refuses "
                                     "it armed, \"Disarm to allow calibration\"): disarm first")
            timeout = self.settings.calibration_timeout
            if sensor == "mag":
                # mask 0 = every compass, retry on failure, no autosave (the operator accepts), no delay, no reboot
                c = self._add("calibrate", {"sensor": sensor}, target, mavlink.MAV_CMD_DO_START_MAG_CAL,
                              (0.0, 1.0, 0.0, 0.0, 0.0),
                              frozenset({mavlink.MAV_CMD_DO_START_MAG_CAL, mavlink.MAV_CMD_DO_ACCEPT_MAG_CAL}), timeout)
            else:
                p = {"gyro": (1.0, 0.0, 0.0, 0.0, 0.0), "baro": (0.0, 0.0, 1.0, 0.0, 0.0),
                     "accel": (0.0, 0.0, 0.0, 0.0, 4.0), "accel6": (0.0, 0.0, 0.0, 0.0, 1.0)}[sensor]
                uses = {mavlink.MAV_CMD_PREFLIGHT_CALIBRATION}
                if sensor == "accel6":
                    uses.add(mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS)
                c = self._add("calibrate", {"sensor": sensor}, target, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, p,
                              frozenset(uses), timeout)
            c.resend = False
            return self._changed(c)

    def accept_mag_cal(self, sysid: int | None = None) -> CommandRecord:
        """Save the compass fit the operator has seen (a ``fitted`` calibration): MAV_CMD_DO_ACCEPT_MAG_CAL."""
        now = self.clock()
        with self._lock:
            target = self._target(sysid)
            c = self._mag_cal(target[0])
            if c is None or c.state != "fitted":
                raise CommandRefused(f"vehicle {target[0]} has no compass fit waiting to be accepted"
                                     + ("" if c is None else f" (its calibration is {c.state.replace('_', ' ')})"))
            c.command, c.mav_params, c.tries, c.result = mavlink.MAV_CMD_DO_ACCEPT_MAG_CAL, (0.0,), 0, None
            c.state = "sent"
            c.retry_interval, c.resend = self.settings.retry_interval, True
            c.text = f"accepted by the operator, saving: {c.summary}"
            self._send(c, now)
            return self._changed(c)

    def confirm_accel_pose(self, position: int, sysid: int | None = None) -> CommandRecord:
        """The operator placed the vehicle in ``position``, the pose its 6-position calibration asks for: answer
        with MAV_CMD_ACCELCAL_VEHICLE_POS (resent until the vehicle acks it)."""
        now = self.clock()
        with self._lock:
            target = self._target(sysid)
            c = self._accel6(target[0])
            if c is None or c.pose is None:
                raise CommandRefused(f"vehicle {target[0]} asks for no accelerometer calibration pose now"
                                     + ("" if c is None else f" ({c.text})"))
            if position != c.pose:
                raise CommandRefused(f"the vehicle asks for {ACCEL_POSES[c.pose][0]} ({c.pose}), not {position}: "
                                     f"place it {ACCEL_POSES[c.pose][1]}")
            c.command, c.mav_params = mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS, (float(position),)
            c.tries, c.result = 0, None
            c.state, c.retry_interval, c.resend = "sent", self.settings.retry_interval, True
            c.text = f"placed {ACCEL_POSES[position][1]}: telling the vehicle"
            self._send(c, now)
            return self._changed(c)

    def on_accel_pose(self, pose: AccelCalPose) -> None:
        """The vehicle asks for a pose of its 6-position calibration, or gives its result."""
        with self._lock:
            c = self._accel6(pose.sysid)
            if c is None:
                return
            c.updated = time.time()
            if pose.position == ACCELCAL_SUCCESS:  # it fits only once it has every pose: all were taken, even
                c.poses_done = list(ACCEL_POSES)  # one whose ACK was lost while it asked for nothing more
                c.pose, c.progress = None, 100.0
                self._finish(c, "accepted", "calibrated: the six poses fitted and saved by the vehicle "
                                            "(INS_ACCOFFS, INS_ACCSCAL)")
            elif pose.position == ACCELCAL_FAILED:
                c.pose = None
                self._finish(c, "failed", "the vehicle's accelerometer calibration failed")
            elif pose.position in ACCEL_POSES and pose.position not in c.poses_done and pose.position != c.pose:
                if c.state == "sent":  # asked on while our message waits for its ACK: the vehicle took it, the
                    self._accepted(c, self.clock())  # ACK was lost (it is not resent: it would start again)
                c.pose, c.state, c.deadline = pose.position, "in_progress", math.inf  # the operator's time
                c.progress = 100.0 * len(c.poses_done) / len(ACCEL_POSES)
                c.text = f"place the vehicle {ACCEL_POSES[pose.position][1]}, then confirm"
            else:
                return  # a repeat of a pose being answered or done
            self._publish()

    def submit_cancel_mag_cal(self, sysid: int | None = None) -> CommandRecord:
        """Cancel the vehicle's compass calibration (MAV_CMD_DO_CANCEL_MAG_CAL, every compass)."""
        with self._lock:
            target = self._target(sysid)
            c = self._add("cancel_mag_cal", {}, target, mavlink.MAV_CMD_DO_CANCEL_MAG_CAL, (0.0,),
                          frozenset({mavlink.MAV_CMD_DO_CANCEL_MAG_CAL}), self.settings.retry_interval)
            return self._changed(c)

    def submit_arm(self, arm: bool, force: bool = False, sysid: int | None = None) -> CommandRecord:
        """Arm (``arm`` True) or disarm the vehicle: MAV_CMD_COMPONENT_ARM_DISARM, param2 ``FORCE_ARM_DISARM``
        with ``force`` (arming skips the vehicle's pre-arm checks, disarming works in flight). Resent while
        unanswered (the vehicle acks a repeat: already armed is ACCEPTED); a refusal carries the vehicle's
        reasons ("PreArm: ..."); after ACCEPTED the next HEARTBEAT confirms it (``confirmed``)."""
        with self._lock:
            target = self._target(sysid)
            c = self._add("arm", {"arm": bool(arm), "force": bool(force)}, target, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                          (1.0 if arm else 0.0, FORCE_ARM_DISARM if force else 0.0),
                          frozenset({mavlink.MAV_CMD_COMPONENT_ARM_DISARM}), self.settings.retry_interval)
            return self._changed(c)

    def close(self, reason: str = "the link was closed") -> None:
        """Time out every unfinished command with ``reason`` (the link is going away)."""
        with self._lock:
            for c in self._commands:
                if not c.done:
                    self._finish(c, "timed_out", f"no answer: {reason}")
            self._publish()

    # ------------------------------------------------------------------ the link thread
    def tick(self, now: float) -> None:
        """Send queued commands, resend unanswered ones, time out the overdue and those of lost vehicles.
        ``now`` is the link's monotonic time; deadlines use ``clock`` (the same clock by default)."""
        now = self.clock()
        self._ask_modes(now)
        with self._lock:
            open_ = [c for c in self._commands if not c.done]
            if not open_:
                return
            up = set(self.link.health.vehicles)
            changed = False
            for c in open_:
                if c.target[0] not in up:
                    changed |= self._lost(c, now)
                    continue
                if c.lost_since is not None:
                    self._back(c, now)
                    changed = True
                if c.held_for_boot or c.state == "fitted":
                    continue
                if c.state == "queued" or c.state == "sent" and now >= c.next_send:
                    self._send(c, now)
                elif c.state == "in_progress" and now >= c.deadline:
                    self._finish(c, "timed_out", f"no progress for {self.settings.progress_timeout:g} s "
                                                 f"(last: {c.text})")
                else:
                    continue
                changed = True
            if changed:
                self._publish()

    def _ask_modes(self, now: float) -> None:
        """Ask the vehicles heard for their own mode lists (:class:`~backend.link.vehicle_modes.VehicleModes`)."""
        up = set(self.link.health.vehicles)
        asked = set()
        for sysid, index in self.modes.due(now):
            hb = self._heartbeats.get(sysid)
            if hb is None or sysid not in up or self._booting(hb, now):
                continue  # ArduPlane refuses it while INITIALISING: asked once it has booted
            try:
                self.link.send_command_long(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                            float(mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES), float(index),
                                            target=(sysid, hb.compid))
            except (ValueError, RuntimeError) as exc:  # the link refused to queue it: asked again at the next round
                log.warning("AVAILABLE_MODES request to vehicle %d not sent: %s", sysid, exc)
            asked.add(sysid)
        for sysid in asked:
            self.modes.asked(sysid, now)

    def on_available_mode(self, mode: AvailableMode) -> None:
        """An AVAILABLE_MODES entry of vehicle ``mode.sysid``."""
        self.modes.on_mode(mode)

    def on_current_mode(self, current: CurrentMode) -> None:
        """A CURRENT_MODE of vehicle ``current.sysid``."""
        self.modes.on_current(current)

    def on_ack(self, ack: CommandAck) -> None:
        """A COMMAND_ACK of vehicle ``ack.sysid`` (ACKs addressed to another GCS are ignored)."""
        if ack.target_system not in (0, self.link.settings.source_system):
            return
        now = self.clock()
        with self._lock:
            c = next((c for c in self._commands if not c.done and c.waiting and c.target[0] == ack.sysid
                      and c.command == ack.command), None)
            if c is None:
                if ack.command == mavlink.MAV_CMD_REQUEST_MESSAGE and ack.result in _NO_MODE_LIST:
                    self.modes.refused(ack.sysid)  # the service asks only for AVAILABLE_MODES with it
                return
            c.result = result_name(ack.result)
            c.updated = time.time()
            if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                c.state, c.deadline = "in_progress", now + self.settings.progress_timeout
                if 0 <= ack.progress <= 100:
                    c.progress = float(ack.progress)
                c.text = "in progress" + ("" if c.progress is None else f": {c.progress:g} %")
            elif ack.result == mavlink.MAV_RESULT_ACCEPTED:
                self._accepted(c, now)
            else:
                state = _RESULT_STATES.get(ack.result, "failed")
                hint = _HINTS.get((c.kind, state), _MEANING.get(state, ""))
                what = "saving the compass calibration" if c.command == mavlink.MAV_CMD_DO_ACCEPT_MAG_CAL else ""
                self._finish(c, state, f"{c.result.removeprefix('MAV_RESULT_')}{' ' + what if what else ''}", hint)
            self._publish()

    def on_heartbeat(self, hb: Heartbeat) -> None:
        """A HEARTBEAT of vehicle ``hb.sysid``: its modes, and the confirmation of mode commands."""
        now = self.clock()
        self.modes.heard(hb.sysid)
        with self._lock:
            self._heartbeats[hb.sysid] = hb
            if hb.initialising:
                self._booted[hb.sysid] = math.inf  # seen booting: the time it leaves is to come
            elif self._booted.get(hb.sysid) == math.inf:
                self._booted[hb.sysid] = now
            booting = self._booting(hb, now)
            changed = False
            for c in self._commands:
                if (c.kind == "arm" and c.target[0] == hb.sysid and c.state == "accepted" and c.confirmed is None
                        and (hb.armed == c.params["arm"] or time.time() - (c.finished or 0.0) > ARM_SHOW_S)):
                    c.confirmed = hb.armed == c.params["arm"]
                    shown = "armed" if hb.armed else "disarmed"
                    c.result_text += f"; the HEARTBEAT shows it {shown}" + ("" if c.confirmed else " (not as asked)")
                    c.text, c.updated, changed = self._render(c), time.time(), True
                if c.kind != "mode" or c.target[0] != hb.sysid or c.custom_mode is None:
                    continue
                if c.held_for_boot and not booting:
                    c.held_for_boot, c.mode_before = False, hb.custom_mode
                    c.text = "the vehicle has booted: sending"
                    changed = True
                elif c.done and c.state == "accepted" and c.confirmed is None:
                    self._confirm(c, hb, now)
                    changed = True
                elif c.confirmed and now <= c.watch_until and hb.custom_mode != c.custom_mode:
                    self._reverted(c, hb)
                    changed = True
                elif not c.done and c.state != "queued" and hb.custom_mode == c.custom_mode != c.mode_before:
                    c.shown = True  # not accepted yet: an RC mode switch shows a mode too; the ACK decides
                    changed = True
            if changed:
                self._publish()

    def on_status(self, sysid: int, text: str) -> None:
        """A STATUSTEXT of vehicle ``sysid``: kept with its commands in flight (ArduPilot explains refusals there)."""
        now = self.clock()
        with self._lock:
            changed = False
            for c in self._commands:
                if c.target[0] != sysid or c.state == "queued" or (c.done and now > c.texts_until):
                    continue
                c.vehicle_text = (c.vehicle_text + [text])[-VEHICLE_TEXT_KEEP:]
                if c.done:
                    c.text, c.updated = self._render(c), time.time()
                changed = True
            if changed:
                self._publish()

    def on_mag_progress(self, sysid: int, progress: MagCalProgress) -> None:
        """A MAG_CAL_PROGRESS of vehicle ``sysid``: the running compass calibration's completion."""
        now = self.clock()
        with self._lock:
            c = self._mag_cal(sysid)
            if c is None or c.command != mavlink.MAV_CMD_DO_START_MAG_CAL or c.state == "fitted":
                return
            c.compasses[progress.compass_id] = progress.completion_pct
            c.progress = float(min(c.compasses.values()))
            c.state, c.tries, c.deadline = "in_progress", 0, now + self.settings.progress_timeout
            c.updated = time.time()
            ids = ", ".join(str(k) for k in sorted(c.compasses))
            c.text = f"turn the vehicle through every orientation: {c.progress:g} % (attempt {progress.attempt}, " \
                     f"compass {ids})"
            self._publish()

    def on_mag_report(self, sysid: int, report: MagCalReport) -> None:
        """A MAG_CAL_REPORT of vehicle ``sysid``: one compass is done; when all are, the fit for the operator."""
        with self._lock:
            c = self._mag_cal(sysid)
            if c is None or c.command != mavlink.MAV_CMD_DO_START_MAG_CAL:
                return
            c.reports[report.compass_id] = {
                "status": _MAG_CAL_STATUS.get(report.cal_status, str(report.cal_status)),
                "autosaved": report.autosaved, "fitness_mgauss": report.fitness,
                "offsets_mgauss": report.offsets.tolist(), "diag": report.diag.tolist(),
                "offdiag": report.offdiag.tolist(), "scale_factor": report.scale_factor}
            c.compasses.setdefault(report.compass_id, 100)
            c.updated = time.time()
            if set(c.compasses) - set(c.reports):
                self._publish()
                return  # other compasses still running
            c.summary = summary = "; ".join(
                f"compass {k}: {r['status']}, fitness {r['fitness_mgauss']:.1f} mG, offsets "
                f"{', '.join(f'{x:.0f}' for x in r['offsets_mgauss'])} mG" for k, r in sorted(c.reports.items()))
            if any(r["status"] != "SUCCESS" for r in c.reports.values()):
                c.saved = False
                self._finish(c, "failed", f"compass calibration failed: {summary}")
            elif all(r["autosaved"] for r in c.reports.values()):
                c.saved, c.progress = True, 100.0
                self._finish(c, "accepted", f"saved by the vehicle: {summary}; {_REBOOT}")
            elif c.state != "fitted":  # the vehicle waits for the GCS to accept the result: the operator decides
                c.progress, c.state = 100.0, "fitted"
                c.text = f"fit done: {summary}; accept to save it, or cancel"
            self._publish()

    # ------------------------------------------------------------------ helpers (lock held)
    def _booting(self, hb: Heartbeat, now: float) -> bool:
        """A mode asked now would be overridden (:func:`~backend.link.decode.still_booting`)."""
        booted = self._booted.get(hb.sysid)
        return still_booting(hb, None if booted is None else max(0.0, now - booted), self.settings.boot_settle)

    def _find(self, command_id: int) -> _Command | None:
        return next((c for c in self._commands if c.id == command_id), None)

    def _accel6(self, sysid: int) -> _Command | None:
        return next((c for c in self._commands if not c.done and c.target[0] == sysid and c.kind == "calibrate"
                     and c.params.get("sensor") == "accel6"), None)

    def _mag_cal(self, sysid: int) -> _Command | None:
        return next((c for c in self._commands if not c.done and c.target[0] == sysid and c.kind == "calibrate"
                     and c.params.get("sensor") == "mag"), None)

    def _target(self, sysid: int | None) -> tuple[int, int]:
        return link_target(self.link, sysid)

    def _add(self, kind: CommandKind, params: dict[str, Any], target: tuple[int, int], command: int,
             mav_params: tuple[float, ...], uses: frozenset[int], retry_interval: float) -> _Command:
        busy = next((c for c in self._commands if not c.done and c.target[0] == target[0] and c.uses & uses), None)
        if busy is not None:
            raise CommandRefused(f"command {busy.id} ({_describe(busy)}) is still {busy.state.replace('_', ' ')} on "
                                 f"vehicle {target[0]}: one {command_name(next(iter(busy.uses & uses)))} at a "
                                 f"time (an ACK names only the command)")
        wall = time.time()
        c = _Command(next(self._ids), kind, params, target, command, mav_params, uses, retry_interval, wall,
                     updated=wall)
        self._commands.append(c)
        done = [x for x in self._commands if x.done]
        for old in done[:max(0, len(self._commands) - self.settings.keep)]:
            self._commands.remove(old)
        return c

    def _changed(self, c: _Command) -> CommandRecord:
        self._publish()
        return c.record()

    def _lost(self, c: _Command, now: float) -> bool:
        """(lock held) ``c``'s vehicle is lost: it waits, nothing is sent; True when its record changed."""
        if c.lost_since is None:
            c.lost_since = now
            c.text = (f"link lost (no HEARTBEAT from vehicle {c.target[0]}): waiting up to "
                      f"{self.settings.lost_timeout:g} s for it to come back; nothing is sent meanwhile")
            c.updated = time.time()
            return True
        if now - c.lost_since > self.settings.lost_timeout:
            self._finish(c, "timed_out", f"link lost: no HEARTBEAT from vehicle {c.target[0]} for "
                                         f"{self.settings.lost_timeout:g} s; the result is unknown")
            return True
        return False

    def _back(self, c: _Command, now: float) -> None:
        """(lock held) ``c``'s vehicle is heard again: reconcile - its deadlines move by the outage, a mode
        unanswered is resent (and its HEARTBEAT confirms it), a calibration waits for its ACK or progress."""
        outage = now - (c.lost_since or now)
        c.lost_since = None
        c.next_send, c.deadline = c.next_send + outage, c.deadline + outage
        if c.resend and c.state == "sent":
            c.next_send, c.tries = now, min(c.tries, self.settings.retries)  # one more try at once
        c.text = f"link back after {outage:.1f} s: " + ("waiting for its answer" if c.state != "queued" else "sending")
        c.updated = time.time()

    def _send(self, c: _Command, now: float) -> None:
        """(Re)send the COMMAND_LONG of ``c``, or time it out after its last retry."""
        if c.tries and not c.resend:
            self._finish(c, "timed_out", f"no answer within {c.retry_interval:g} s; not sent again (ArduPilot would "
                                         "calibrate again): check the vehicle before trying again")
            return
        if c.tries > self.settings.retries:
            waited = c.tries * c.retry_interval
            if c.shown:  # a vehicle that never acks modes
                c.confirmed = True
                self._finish(c, "accepted", f"confirmed by HEARTBEAT: no ACK after {c.tries} attempts over "
                                            f"{waited:g} s, but the HEARTBEAT shows the mode")
                return
            self._finish(c, "timed_out", f"no answer after {c.tries} attempts over {waited:g} s")
            return
        try:
            self.link.send_command_long(c.command, *c.mav_params, confirmation=c.tries, target=c.target)
        except (ValueError, RuntimeError) as exc:  # the link refused to queue it: the user must see why
            self._finish(c, "failed", f"could not send: {exc}")
            return
        c.tries += 1
        c.attempts += 1
        c.next_send = now + c.retry_interval
        wall = time.time()
        c.sent = c.sent or wall
        c.updated = wall
        if c.state == "queued":
            c.state, c.text = "sent", "sent, waiting for the ACK"
        elif c.tries > 1:
            c.text = f"no answer yet: sent again (attempt {c.tries})"

    def _accepted(self, c: _Command, now: float) -> None:
        if c.params.get("sensor") == "accel6":
            if c.command == mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS and c.pose is not None:
                c.poses_done.append(c.pose)
                c.text = f"{ACCEL_POSES[c.pose][0]} done: the vehicle is collecting"
                c.pose = None
            else:
                c.text = "started: the vehicle asks for each pose"
            c.state, c.tries, c.deadline = "in_progress", 0, now + self.settings.progress_timeout
            c.progress = 100.0 * len(c.poses_done) / len(ACCEL_POSES)
        elif c.command == mavlink.MAV_CMD_DO_START_MAG_CAL:
            c.state, c.tries, c.deadline = "in_progress", 0, now + self.settings.progress_timeout
            c.progress = c.progress or 0.0
            c.text = "started: turn the vehicle through every orientation"
        elif c.command == mavlink.MAV_CMD_DO_ACCEPT_MAG_CAL:
            c.saved = True
            self._finish(c, "accepted", f"saved: {c.summary}; {_REBOOT}")
        elif c.kind == "cancel_mag_cal":
            self._finish(c, "accepted", f"ACCEPTED; {_REBOOT_TO_ARM}")
            running = self._mag_cal(c.target[0])
            if running is not None:
                self._finish(running, "cancelled", f"cancelled by command {c.id} (DO_CANCEL_MAG_CAL accepted); "
                                                   f"{_REBOOT_TO_ARM}")
        elif c.kind == "mode":
            hb = self._heartbeats.get(c.target[0])
            self._finish(c, "accepted", "ACCEPTED; waiting for the HEARTBEAT to show the mode")
            if hb is not None and hb.custom_mode == c.custom_mode != c.mode_before:
                self._confirm(c, hb, now)  # the heartbeat came first
        else:
            if c.progress is not None:  # a calibration that reported progress (barometer: IN_PROGRESS 0 %)
                c.progress = 100.0
            self._finish(c, "accepted", "ACCEPTED")

    def _confirm(self, c: _Command, hb: Heartbeat, now: float) -> None:
        """The first HEARTBEAT after a mode's ACK: it shows the mode (then watched ``mode_watch`` s) or not."""
        names = mode_names(hb.autopilot, hb.mav_type)
        c.confirmed = hb.custom_mode == c.custom_mode
        head = c.result_text.split(";")[0]
        if c.confirmed:
            c.watch_until = now + self.settings.mode_watch
            c.result_text = f"{head}; the HEARTBEAT shows {mode_label(hb.custom_mode, names)}"
        else:
            c.result_text = (f"{head}; but the HEARTBEAT shows {mode_label(hb.custom_mode, names)}, not "
                             f"{mode_label(c.custom_mode or 0, names)}: the vehicle changed mode by itself "
                             f"(ArduPlane: AUTO without a mission falls back to RTL)")
        c.text, c.updated = self._render(c), time.time()

    def _reverted(self, c: _Command, hb: Heartbeat) -> None:
        """A confirmed mode the vehicle left by itself within ``mode_watch`` s."""
        names = mode_names(hb.autopilot, hb.mav_type)
        c.confirmed, c.watch_until = False, -math.inf
        after = time.time() - (c.finished or time.time())
        c.result_text = (f"{c.result_text.split(';')[0]}; shown, then reverted to {mode_label(hb.custom_mode, names)} "
                         f"by the vehicle {after:.1f} s later (ArduPlane: the RC mode switch after boot, a failsafe)")
        c.text, c.updated = self._render(c), time.time()
        log.info("command %d (%s) to %s: reverted to %s", c.id, _describe(c), c.target, hb.custom_mode)

    def _finish(self, c: _Command, state: CommandState, text: str, hint: str = "") -> None:
        c.state, c.result_text, c.hint = state, text, hint
        c.texts_until = self.clock() + self.settings.text_window
        c.text = self._render(c)
        c.finished = c.updated = time.time()
        log.info("command %d (%s) to %s: %s - %s", c.id, _describe(c), c.target, state, c.text)

    @staticmethod
    def _render(c: _Command) -> str:
        """A finished command's text: the result, and the vehicle's own reason (its STATUSTEXTs) where it
        refused or failed, else this station's hint."""
        if c.vehicle_text and c.state != "accepted":
            return f"{c.result_text}: the vehicle says {'; '.join(c.vehicle_text[-3:])}"
        return f"{c.result_text}: {c.hint}" if c.hint else c.result_text

    def _publish(self) -> None:
        if self.on_change is not None:
            self.on_change([c.record().as_dict() for c in self._commands[::-1]])


_REBOOT = "ArduPilot uses new compass offsets after a reboot"
_REBOOT_TO_ARM = "ArduPilot now refuses to arm until it is rebooted (\"PreArm: Compass calibrated requires reboot\")"


def _describe(c: _Command) -> str:
    if c.kind == "mode":
        return f"mode {c.params['mode']}"
    if c.kind == "calibrate":
        return f"calibrate {c.params['sensor']}"
    if c.kind == "arm":
        return ("force " if c.params["force"] else "") + ("arm" if c.params["arm"] else "disarm")
    return "cancel compass calibration"


def _resolve_mode(mode: str | int, names: Mapping[int, str], family: str | None) -> int:
    """The custom_mode of ``mode``: a name of ``names`` (any case), or a number (any number when the vehicle's
    modes are unknown, else one of its table)."""
    text = str(mode).strip()
    number = int(text) if text.isdigit() else None
    if number is None:
        by_name = {name: n for n, name in names.items()}
        number = by_name.get(text.upper())
        if number is None:
            offer = f"one of {', '.join(names.values())}" if names else "a custom_mode number (its modes are unknown)"
            raise NotOffered(f"unknown mode {text!r} for this vehicle{' (' + family + ')' if family else ''}: "
                                 f"{offer}")
    elif names and number not in names:
        raise NotOffered(f"mode number {number} is not a {family} mode: one of "
                             f"{', '.join(f'{n} {name}' for n, name in names.items())}")
    if not 0 <= number <= 0xFFFFFFFF:
        raise CommandInvalid(f"mode number {number} is out of range")
    return number


def _selectable(mode: AvailableMode) -> bool:
    """A GCS may offer it: not NOT_USER_SELECTABLE, nor one of :data:`UNSETTABLE_MODES` (ArduPlane 4.7 lists
    INITIALISING and AVOID_ADSB with properties 0)."""
    return mode.selectable and mode.name not in UNSETTABLE_MODES


def mode_table_body(sysid: int, hb: Heartbeat | Mapping[str, Any] | None, own: list[AvailableMode] | None = None,
                    current_mode: CurrentMode | None = None) -> dict[str, Any]:
    """``GET /api/modes``: sysid, family, modes [{"number", "name", "selectable", "standard_mode"}], current
    (custom_mode or None) of a vehicle whose latest HEARTBEAT is ``hb`` (a record or the store's dict; None:
    unknown, no modes); ``source`` "vehicle" when ``own`` (its AVAILABLE_MODES list) names them, "table" when
    its firmware's table does (None: neither); ``current_mode`` its CURRENT_MODE when it sends one."""
    if isinstance(hb, Mapping):
        autopilot, mav_type, current = hb.get("autopilot"), hb.get("mav_type"), hb.get("custom_mode")
    elif hb is not None:
        autopilot, mav_type, current = hb.autopilot, hb.mav_type, hb.custom_mode
    else:
        autopilot = mav_type = current = None
    names = mode_names(autopilot, mav_type)
    if own is not None:
        modes = [{"number": m.custom_mode, "name": m.name, "selectable": _selectable(m),
                  "standard_mode": m.standard_mode} for m in own]
    else:
        modes = [{"number": n, "name": name, "selectable": name not in UNSETTABLE_MODES, "standard_mode": None}
                 for n, name in names.items()]
    source = "vehicle" if own is not None else "table" if names else None
    shown = None if current_mode is None else {
        "custom_mode": current_mode.custom_mode, "intended_custom_mode": current_mode.intended_custom_mode,
        "standard_mode": current_mode.standard_mode}
    return {"sysid": sysid, "autopilot": autopilot, "mav_type": mav_type,
            "family": firmware_family(autopilot, mav_type), "source": source,
            "modes": modes, "current": current, "current_mode": shown}


__all__ = ["ACCEL_POSES", "ARM_SHOW_S", "CommandError", "CommandInvalid", "CommandKind", "CommandLink", "CommandRecord",
           "CommandRefused", "CommandService", "CommandSettings", "CommandState", "FINAL_STATES", "FORCE_ARM_DISARM",
           "NotOffered",
           "SENSORS", "Sensor", "command_name", "link_target", "mode_label", "mode_names", "mode_table_body",
           "result_name", "settable_modes"]
