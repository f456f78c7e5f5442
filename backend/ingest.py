"""Records in, estimates out: the ONE code path of live links, log replay and the simulator.

:class:`Ingest` is the ``on_record`` callback of any source (``LiveLink``, ``LogReplay``, a test's fake):
sensor samples (IMU, magnetometer, GPS, barometer) go to a per-vehicle
:class:`~estimators.pipeline.Pipeline` and its state to the :class:`~backend.store.StateStore` (every
sample for the latest state; history rows decimated to ``history_rate_hz`` and our trajectory to
``trajectory_rate_hz``, both in vehicle time); the vehicle's own estimate, truth, heartbeats and status
texts go to the store as they are; whether a vehicle's inputs allow a trustworthy estimate is checked as
they arrive (:class:`~backend.input_check.LiveInputMonitor`, the rule of ``wingbeat analyze``'s warnings) and
the warnings are in its snapshot. A ``Reboot`` starts the vehicle's pipeline again. Magnetic declination
(DESIGN: the vehicle's own, else the World
Magnetic Model at the first fix): a ``Declination`` record (a link's COMPASS_DEC / SENSOR_OFFSETS, a
replayed log's) is applied to the vehicle's pipeline at once and kept for it across ``reset``; a vehicle
without one gets :func:`backend.geomag.declination_at_fix` at its first GPS fix, dated by the vehicle's latest
``UtcTime`` (a replayed log's UTC, a live vehicle's SYSTEM_TIME or the link's arrival clock) at the fix's time,
else now. The store's snapshot says which is in use. It runs on the source's thread and never raises into it: a record
with a non-finite number is counted in ``rejected``, an exception in ``errors`` (and logged). With a
:class:`~backend.link.commands.CommandService` in ``Ingest.commands`` (a live link's), the vehicle's answers
(``CommandAck``, ``MagCalProgress``, ``MagCalReport``, ``AccelCalPose``) and its heartbeats and status texts are
fed to it too;
likewise its ``Parameter`` values and status texts to a :class:`~backend.link.params.ParamService` in
``Ingest.params``, and its magnetometer and IMU samples and MAG_CAL_REPORTs to the station-side calibrations
(:class:`~backend.calibration.service.StationCalibrations`) in ``Ingest.calibrations``.

:class:`Sources` owns the one running source of the server, its Ingest and, for a live link, its command
service: connect a link URL, open a log (read in full by its replay's reader - a child process that is
killed when another source is chosen meanwhile - before it replaces anything), disconnect, read its
health, reach the current replay or command service.

Vehicles are told apart by system id: records carry none, so they belong to the vehicle named by the last
``VehicleTag`` (which a live link's router puts before each change of vehicle) or HEARTBEAT
(``default_sysid`` before any).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import math
import threading
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

import numpy as np

from backend.calibration.service import CalibrationHistory, StationCalibrations
from backend.flights.recorder import RecorderSettings, TlogRecorder
from backend.geomag import WMM_SOURCE, declination_at_fix
from backend.input_check import LiveInputMonitor
from backend.link.commands import CommandService
from backend.link.decode import (
    AccelCalPose,
    AvailableMode,
    CommandAck,
    CurrentMode,
    Declination,
    Heartbeat,
    MagCalProgress,
    MagCalReport,
    OnboardAttitude,
    OnboardPosition,
    Parameter,
    Reboot,
    Record,
    StatusText,
    TruthState,
    UtcTime,
    VehicleTag,
    is_finite_record,
)
from backend.link.log_process import LogReader, LogReadStopped, read_log_isolated
from backend.link.logs import LogError
from backend.link.params import ParamService
from backend.link.replay import ReplayStatus, validate_speed
from backend.link.spec import parse_link
from backend.store import StateStore
from backend.vehicle_types import pipeline_settings_for
from estimators import quaternion
from estimators.calibration import CalibrationResult
from estimators.geodesy import lla_to_ned, pressure_altitude
from estimators.pipeline import HEIGHT_SOURCES, Pipeline, PipelineSettings, VehicleState
from estimators.samples import BaroSample, GpsSample, ImuSample, MagSample

if TYPE_CHECKING:
    from backend.link.live import LiveLinkSettings

log = logging.getLogger(__name__)

PIPELINE_SAMPLES = (ImuSample, MagSample, GpsSample, BaroSample)


@dataclass
class _Track:
    """Per-vehicle ingest state: the pipeline and the latest side values of the history rows."""

    pipeline: Pipeline
    inputs: LiveInputMonitor  # whether the pipeline's inputs allow a trustworthy estimate
    onboard_euler: np.ndarray
    onboard_alt: float = math.nan
    gps_alt: float = math.nan
    baro_alt: float = math.nan
    next_history_t: float = -math.inf
    next_ours_t: float = -math.inf
    next_onboard_t: float = -math.inf
    last_imu_t: float = -math.inf  # of the last aligned IMU sample
    last_onboard_t: float = -math.inf  # of the last onboard position
    declination_source: str | None = None  # where the pipeline's declination came from (None: its default)


TIME_TOLERANCE = 1e-6  # s: a sample this close to its decimation slot is on it (float jitter of t)


def _due(t: float, next_t: float, last_t: float) -> bool:
    """Decimation: t reached the next slot, or time stepped back (a new flight or a seek)."""
    return t >= next_t - TIME_TOLERANCE or t < last_t


class Ingest:
    """The ``on_record`` callback that feeds the pipeline and the store (module docstring).

    ``pipeline_settings``: used for every vehicle; None (the server's default) = each vehicle's from its
    type as its HEARTBEAT gives it (:func:`backend.vehicle_types.pipeline_settings_for`, the rule of
    ``wingbeat analyze``). ``history_rate_hz`` / ``trajectory_rate_hz``: decimation of history rows and of
    our and the onboard trajectory points, Hz of vehicle time (GPS fixes are all kept).
    """

    def __init__(self, store: StateStore, pipeline_settings: PipelineSettings | None = None,
                 history_rate_hz: float = 50.0, trajectory_rate_hz: float = 10.0, default_sysid: int = 1) -> None:
        if not (history_rate_hz > 0.0 and trajectory_rate_hz > 0.0):
            raise ValueError(f"rates must be > 0 Hz, got {history_rate_hz}, {trajectory_rate_hz}")
        self.store = store
        self.pipeline_settings = pipeline_settings
        self._mav_types: dict[int, int] = {}  # vehicle type by sysid, from its heartbeats
        self._history_dt = 1.0 / history_rate_hz
        self._trajectory_dt = 1.0 / trajectory_rate_hz
        self._default_sysid = default_sysid
        self._sysid = default_sysid
        self._tracks: dict[int, _Track] = {}
        self._declinations: dict[int, Declination] = {}  # the vehicle's own, by sysid (kept across reset)
        self._utc_offsets: dict[int, float] = {}  # s, UTC - vehicle time of its latest UtcTime, by sysid (likewise)
        self.commands: CommandService | None = None  # fed the vehicle's answers (set once, by Sources)
        self.params: ParamService | None = None  # fed its PARAM_VALUEs and status texts (likewise)
        self.calibrations: StationCalibrations | None = None  # fed its mag and IMU samples, MAG_CAL_REPORTs (likewise)
        self._station_calibrations: dict[int, dict[str, CalibrationResult]] = {}  # sysid -> sensor -> the station's
        # own (any thread sets)
        self._restart: set[int] = set()  # vehicles whose estimator starts again at their next record (any thread)
        # written by the source thread only; other threads read momentary values
        self.records = 0
        self.by_type: Counter[str] = Counter()
        self.rejected = 0
        self.errors = 0

    @property
    def counters(self) -> dict[str, Any]:
        """records, rejected (non-finite), errors (exceptions), by_type (record class name -> count)."""
        return {"records": self.records, "rejected": self.rejected, "errors": self.errors,
                "by_type": dict(self.by_type)}

    def reset(self) -> None:
        """Forget every vehicle's pipeline (e.g. after a replay seek); the store is left as it is, and so is
        each vehicle's own declination (a new pipeline starts with it)."""
        self._tracks.clear()
        self._sysid = self._default_sysid

    def on_record(self, record: Record) -> None:
        """Route one record (any thread, one at a time); never raises."""
        self.records += 1
        self.by_type[type(record).__name__] += 1
        try:
            if not is_finite_record(record):
                self.rejected += 1
                return
            self._route(record)
        except Exception:
            self.errors += 1
            log.exception("ingest failed on %s", type(record).__name__)

    def apply_calibration(self, sysid: int, sensor: str, calibration: CalibrationResult | None) -> None:
        """Estimate vehicle ``sysid`` with ``calibration`` of what its ``sensor`` ("mag": the field in gauss,
        "accel": the specific force in m/s^2) reports (None: as reported): its estimator starts again at its next
        sample with it (any thread; the station-side calibration's "apply")."""
        own = {**self._station_calibrations.get(sysid, {})}
        if calibration is None:
            own.pop(sensor, None)
        else:
            own[sensor] = calibration
        self._station_calibrations[sysid] = own
        self._restart.add(sysid)

    def _track(self) -> _Track:
        if self._sysid in self._restart:
            self._restart.discard(self._sysid)
            self._tracks.pop(self._sysid, None)
        track = self._tracks.get(self._sysid)
        if track is None:
            settings = self.pipeline_settings or pipeline_settings_for(self._mav_types.get(self._sysid))
            station = self._station_calibrations.get(self._sysid, {})
            if station:
                settings = dataclasses.replace(settings, **{f"{k}_calibration": v for k, v in station.items()})
            track = self._tracks[self._sysid] = _Track(Pipeline(settings), LiveInputMonitor(settings.attitude),
                                                       np.full(3, np.nan))
            own = self._declinations.get(self._sysid)
            if own is not None:
                self._set_declination(track, own.declination, own.source)
        return track

    def _set_declination(self, track: _Track, rad: float, source: str) -> None:
        track.pipeline.set_declination(rad)
        track.declination_source = source
        self.store.set_declination(self._sysid, rad, source)

    def _declination(self, record: Declination) -> None:
        """The vehicle's own declination: over the model's, from now on (the heading turns with it)."""
        if record.source == "COMPASS_DEC" and record.declination == 0.0:
            return  # ArduPilot's unset value, before COMPASS_AUTODEC computes its own: not a declination
        self._declinations[self._sysid] = record
        self._set_declination(self._track(), record.declination, record.source)

    def _route(self, record: Record) -> None:
        if isinstance(record, MagCalReport) and self.calibrations is not None:  # (and to the commands below)
            self.calibrations.on_mag_report(self._sysid, record)
        if isinstance(record, VehicleTag):
            self._sysid = record.sysid
        elif isinstance(record, Heartbeat):
            self._sysid = record.sysid
            if self._mav_types.get(record.sysid) != record.mav_type:
                # samples decoded before the vehicle's first heartbeat started a pipeline for an unknown
                # type: start again with the settings of its type
                self._tracks.pop(record.sysid, None)
                self._mav_types[record.sysid] = record.mav_type
            self.store.set_heartbeat(record.sysid, record)
            if self.commands is not None:
                self.commands.on_heartbeat(record)
        elif isinstance(record, PIPELINE_SAMPLES):
            self._sample(record)
        elif isinstance(record, Reboot):
            self._sysid = record.sysid
            self._tracks.pop(record.sysid, None)  # its estimator starts again from the next samples
            log.info("vehicle %d rebooted at t=%.1f s: its estimator starts again", record.sysid, record.t)
        elif isinstance(record, OnboardAttitude):
            self._track().onboard_euler = quaternion.to_euler(record.q)
            self.store.set_onboard_attitude(self._sysid, record)
        elif isinstance(record, OnboardPosition):
            self._onboard_position(record)
        elif isinstance(record, TruthState):
            self.store.set_truth(self._sysid, record)
        elif isinstance(record, StatusText):
            self.store.add_status(self._sysid, record)
            if self.commands is not None:
                self.commands.on_status(self._sysid, record.text)
            if self.params is not None:
                self.params.on_status(self._sysid, record.text)
        elif isinstance(record, Parameter):
            if self.params is not None:
                self.params.on_param(self._sysid, record)
        elif isinstance(record, Declination):
            self._declination(record)
        elif isinstance(record, UtcTime):
            self._utc_offsets[self._sysid] = record.unix - record.t
        elif self.commands is None:
            return  # a command answer without a command service (a replayed log's): nothing asked it
        elif isinstance(record, CommandAck):
            self.commands.on_ack(record)
        elif isinstance(record, MagCalProgress):
            self.commands.on_mag_progress(self._sysid, record)
        elif isinstance(record, MagCalReport):
            self.commands.on_mag_report(self._sysid, record)
        elif isinstance(record, AccelCalPose):
            self.commands.on_accel_pose(record)
        elif isinstance(record, AvailableMode):
            self.commands.on_available_mode(record)
        elif isinstance(record, CurrentMode):
            self.commands.on_current_mode(record)

    def _sample(self, sample: ImuSample | MagSample | GpsSample | BaroSample) -> None:
        if isinstance(sample, MagSample) and self.calibrations is not None:
            self.calibrations.on_mag(self._sysid, sample)
        elif isinstance(sample, ImuSample) and self.calibrations is not None:
            self.calibrations.on_imu(self._sysid, sample)
        track = self._track()
        pipeline = track.pipeline
        if track.inputs.observe(sample):
            self.store.set_input_warnings(self._sysid, track.inputs.warnings)
        first_fix = isinstance(sample, GpsSample) and pipeline.origin_lla is None
        state = pipeline.step(sample)
        if first_fix and pipeline.origin_lla is not None and track.declination_source is None:
            offset = self._utc_offsets.get(self._sysid)
            when = None if offset is None else dt.datetime.fromtimestamp(sample.t + offset, dt.UTC)
            self._set_declination(track, declination_at_fix(pipeline.origin_lla, when), WMM_SOURCE)  # at this fix
            state = pipeline.state
        self.store.set_state(self._sysid, state)
        if isinstance(sample, GpsSample):
            track.gps_alt = sample.alt
            if state.origin_lla is not None and sample.fix_type >= pipeline.settings.min_fix_type:
                ned = lla_to_ned(np.array([sample.lat, sample.lon, sample.alt]), state.origin_lla)
                self.store.append_trajectory(self._sysid, "gps", sample.t, ned)
        elif isinstance(sample, BaroSample):
            track.baro_alt = float(pressure_altitude(sample.pressure))
        if isinstance(sample, GpsSample | BaroSample):
            self.store.set_measurements(self._sysid, pipeline.test_ratios, track.gps_alt, track.baro_alt)
        elif isinstance(sample, ImuSample) and state.aligned:
            self._imu_outputs(track, state)

    def _imu_outputs(self, track: _Track, state: VehicleState) -> None:
        t, last_t = state.t, track.last_imu_t
        track.last_imu_t = t
        if _due(t, track.next_history_t, last_t):
            track.next_history_t = t + self._history_dt
            alt = math.nan if state.origin_lla is None else float(state.origin_lla[2] - state.pos_ned[2])
            roll, pitch, yaw = state.euler
            o_roll, o_pitch, o_yaw = track.onboard_euler
            self.store.append_history(self._sysid, {
                "t": t, "roll": roll, "pitch": pitch, "yaw": yaw, "onboard_roll": o_roll,
                "onboard_pitch": o_pitch, "onboard_yaw": o_yaw, "alt": alt, "onboard_alt": track.onboard_alt,
                "gps_alt": track.gps_alt, "baro_alt": track.baro_alt, "vel_n": state.vel_ned[0],
                "vel_e": state.vel_ned[1], "vel_d": state.vel_ned[2],
                "height_source": float(HEIGHT_SOURCES.index(state.height_source)),
                "wingbeat_freq": state.wingbeat_freq})
        if state.origin_lla is not None and _due(t, track.next_ours_t, last_t):
            track.next_ours_t = t + self._trajectory_dt
            self.store.append_trajectory(self._sysid, "ours", t, state.pos_ned)

    def _onboard_position(self, record: OnboardPosition) -> None:
        track = self._track()
        track.onboard_alt = record.alt
        self.store.set_onboard_position(self._sysid, record)
        origin, last_t = track.pipeline.origin_lla, track.last_onboard_t
        track.last_onboard_t = record.t
        if origin is not None and _due(record.t, track.next_onboard_t, last_t):
            track.next_onboard_t = record.t + self._trajectory_dt
            ned = lla_to_ned(np.array([record.lat, record.lon, record.alt]), origin)
            self.store.append_trajectory(self._sysid, "onboard", record.t, ned)


# --------------------------------------------------------------------------- the server's source


class Source(Protocol):
    """What the server runs: a LiveLink, a LogReplay, or a test's fake (calls on_record from its thread)."""

    def start(self) -> None: ...

    def stop(self) -> None: ...


class ReplaySource(Source, Protocol):
    """A log replay as the server drives it: a :class:`~backend.link.replay.LogReplay` (or a test's fake)."""

    path: Path  # the log file

    def start(self, paused: bool = False, background: bool = False) -> None: ...

    def stop(self) -> None: ...

    def pause(self) -> None: ...

    def resume(self) -> None: ...

    def seek(self, t: float) -> None: ...

    def set_speed(self, speed: float) -> None: ...

    def wait_loaded(self, timeout: float | None = None) -> bool: ...

    @property
    def status(self) -> ReplayStatus: ...


AnySource = TypeVar("AnySource", bound=Source)

SourceFactory = Callable[[str, Callable[[Record], None]], Source]
"""(canonical link URL, on_record) -> a not yet started source."""

LogFactory = Callable[[Path, Callable[[Record], None], Callable[[float], None], float, LogReader], ReplaySource]
"""(log path, on_record, on_seek, speed, reader) -> a not yet started replay that reads with ``reader``."""

CommandFactory = Callable[[Source, Callable[[list[dict[str, Any]]], None]], CommandService | None]
"""(a started source, on_change) -> its command service, or None when it takes no commands."""


def live_link_factory(url: str, on_record: Callable[[Record], None],
                      settings: LiveLinkSettings | None = None, recordings: Path | None = None,
                      recorder_settings: RecorderSettings | None = None,
                      on_recorded: Callable[[Path], None] | None = None) -> Source:
    """The default source of a link URL: a :class:`~backend.link.live.LiveLink` (default settings unless
    given: the server passes its allow-list and signing key), its session recorded into a new .tlog of the
    directory ``recordings`` (none: not recorded) handed to ``on_recorded`` when it closes."""
    from backend.link.live import LiveLink, LiveLinkSettings

    recorder = None
    if recordings is not None:
        recorder = TlogRecorder.create(recordings, url, recorder_settings or RecorderSettings(), on_recorded)
    return LiveLink(url, on_record, settings or LiveLinkSettings(), recorder)


def live_command_factory(source: Source, on_change: Callable[[list[dict[str, Any]]], None]) -> CommandService | None:
    """The command service of a :class:`~backend.link.live.LiveLink` (default settings); None for any other
    source (a log replay, a test's fake): those take no commands."""
    from backend.link.live import LiveLink

    return CommandService(source, on_change=on_change) if isinstance(source, LiveLink) else None


def live_param_factory(source: Source) -> ParamService | None:
    """The parameter service of a :class:`~backend.link.live.LiveLink` (default settings); None otherwise."""
    from backend.link.live import LiveLink

    return ParamService(source) if isinstance(source, LiveLink) else None


def log_replay_factory(path: Path, on_record: Callable[[Record], None], on_seek: Callable[[float], None],
                       speed: float = 1.0, reader: LogReader = read_log_isolated) -> ReplaySource:
    """The default source of a log file: ``backend.link.replay.LogReplay`` at ``speed`` (x log time, or
    math.inf) reading with ``reader``; ``on_seek`` is told of every jump so the estimators restart there."""
    from backend.link.replay import LogReplay

    return LogReplay(path, on_record, speed=speed, on_seek=on_seek, reader=reader)


def jsonable(value: Any) -> Any:
    """Dataclasses, mappings, sequences and numbers as JSON values (NaN and inf -> None)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [jsonable(v) for v in value]
    if isinstance(value, bool | int | str) or value is None:
        return value
    if isinstance(value, float | np.floating | np.integer):
        v = float(value)
        return v if math.isfinite(v) else None
    return str(value)


class Sources:
    """The server's one source at a time, with the Ingest that feeds ``store`` from it.

    ``command_factory`` gives a started source its command service (None: no source takes commands;
    the server passes :func:`live_command_factory`); it publishes its records into the store.

    ``log_reader`` reads the logs opened (the server binds
    :func:`~backend.link.log_process.read_log_isolated` to its settings' limits).

    Thread-safety: connect/open_log/disconnect are serialised by a lock (they block while the old
    source stops; open_log holds it only before and after its log is read, so that a connect, disconnect or
    another open_log meanwhile stops that read); ``health``, ``replay`` and ``commands`` may be read from
    any thread.
    """

    def __init__(self, store: StateStore, pipeline_settings: PipelineSettings | None = None,
                 link_factory: SourceFactory = live_link_factory, log_factory: LogFactory = log_replay_factory,
                 history_rate_hz: float = 50.0, trajectory_rate_hz: float = 10.0,
                 command_factory: CommandFactory | None = None,
                 param_factory: Callable[[Source], ParamService | None] | None = None,
                 log_reader: LogReader = read_log_isolated) -> None:
        self.store = store
        self.pipeline_settings = pipeline_settings  # None: each vehicle's from its type (Ingest)
        self.link_factory = link_factory
        self.log_factory = log_factory
        self.log_reader = log_reader
        self.command_factory = command_factory
        self.commands: CommandService | None = None  # the current source's, if it takes commands
        self.param_factory = param_factory  # likewise its parameter service (the server: live_param_factory)
        self.params: ParamService | None = None
        self.calibrations: StationCalibrations | None = None  # its station-side calibrations (with params)
        self.calibration_history: CalibrationHistory | None = None  # where they are kept (the server: its library)
        self._rates = (history_rate_hz, trajectory_rate_hz)
        self._lock = threading.RLock()  # (open_log replaces the source while it holds it)
        self._reading: ReplaySource | None = None  # the replay whose log is being read, not yet the source
        self.source: Source | None = None
        self.ingest: Ingest | None = None
        self.kind: str | None = None  # "link" | "log"
        self.target: str | None = None  # the link URL or log path

    def connect(self, url: str) -> None:
        """Replace the source by a link to ``url``. Raises LinkSpecError for a bad URL (nothing is
        changed then), LinkOpenError (or the factory's error) when it cannot be opened (no source then)."""
        spec = parse_link(url)

        def open_link(ingest: Ingest) -> Source:
            source = self.link_factory(spec.url, ingest.on_record)
            source.start()
            return source

        self._replace("link", spec.url, open_link)

    def open_log(self, path: Path, speed: float = 1.0, paused: bool = False) -> ReplaySource:
        """Read the log at ``path`` in full, then replace the source by its replay at ``speed`` (x log time,
        or math.inf), playing or waiting at its start when ``paused``, and return it. The current source runs
        on while the log is read and stays when it cannot be read: LogError (the reader's text) then. A
        connect, disconnect or another open_log while it is read stops the read (its reader process killed):
        LogReadStopped then. ValueError for a bad speed (nothing is changed then)."""
        speed = validate_speed(speed)
        ingest = self._ingest()
        replay = self.log_factory(path, ingest.on_record, lambda _t: ingest.reset(), speed, self.log_reader)
        with self._lock:
            self._stop_reading()
            self._reading = replay
        replay.start(paused=True, background=True)  # held at its start until it is the source
        replay.wait_loaded()
        with self._lock:
            if self._reading is not replay:  # another source was chosen meanwhile: it stopped this replay
                raise LogReadStopped(f"{path}: another source was chosen while this log was read")
            self._reading = None
            status = replay.status
            if status.state == "failed":
                replay.stop()
                raise LogError(status.error or f"{path}: the log could not be read")
            self._replace("log", str(path), lambda _ingest: replay, ingest)
            if not paused:
                replay.resume()
        return replay

    def _ingest(self) -> Ingest:
        return Ingest(self.store, self.pipeline_settings, *self._rates)

    def _replace(self, kind: str, target: str, open_source: Callable[[Ingest], AnySource],
                 ingest: Ingest | None = None) -> AnySource:
        """Stop a log being read and the current source, clear the store, then make ``open_source(ingest)``
        (a new Ingest unless given) the source."""
        with self._lock:
            self._stop_reading()
            self._stop_current()
            self.store.clear()
            ingest = self._ingest() if ingest is None else ingest
            source = open_source(ingest)
            if self.command_factory is not None:
                ingest.commands = self.command_factory(source, self.store.set_commands)
            if self.param_factory is not None:
                ingest.params = self.param_factory(source)
            if ingest.params is not None:
                ingest.calibrations = StationCalibrations(ingest.params, apply=ingest.apply_calibration,
                                                          history=self.calibration_history)
            self.source, self.ingest, self.kind, self.target = source, ingest, kind, target
            self.commands, self.params = ingest.commands, ingest.params
            self.calibrations = ingest.calibrations
        self.publish_health()
        return source

    def disconnect(self) -> bool:
        """Stop the source (True) or do nothing when there is none (False)."""
        with self._lock:
            had = self.source is not None
            self._stop_reading()
            self._stop_current()
        self.publish_health()
        return had

    def publish_health(self) -> None:
        """Copy the source's health into the store now (e.g. after a replay control), not only at the
        telemetry hub's next health interval."""
        self.store.set_link(self.health())

    def replay(self) -> ReplaySource | None:
        """The current source when it is a log replay, else None."""
        source, kind = self.source, self.kind
        return source if kind == "log" else None  # type: ignore[return-value]  # a "log" source is a ReplaySource

    def _stop_reading(self) -> None:  # with the lock held
        """Stop the replay whose log is being read (its reader killed); its open_log raises LogReadStopped."""
        reading, self._reading = self._reading, None
        if reading is not None:
            reading.stop()

    def _stop_current(self) -> None:  # with the lock held
        source, kind, commands, params = self.source, self.kind, self.commands, self.params
        calibrations = self.calibrations
        self.source, self.ingest, self.kind, self.target, self.commands, self.params = (None,) * 6
        self.calibrations = None
        if source is not None:
            try:
                source.stop()
            except Exception:  # a source that fails to stop must not keep the server from replacing it
                log.exception("stopping the %s source failed", kind)
        if commands is not None:
            commands.close("the link was closed")
        if params is not None:
            params.close("the link was closed")
        if calibrations is not None:
            calibrations.close()

    def health(self) -> dict[str, Any] | None:
        """The source's kind ("link" | "log"), target, its own health (LiveLink ``health`` / replay
        ``status``) and the ingest counters, plus for a log ``replay`` (:func:`replay_body`), JSON-ready;
        None without a source."""
        source, ingest, kind, target = self.source, self.ingest, self.kind, self.target
        if source is None or ingest is None or target is None:
            return None
        detail = getattr(source, "health", None)
        if detail is None:
            detail = getattr(source, "status", None)
        if callable(detail):
            detail = detail()
        out = {"kind": kind, "target": target, "source": jsonable(detail), "ingest": ingest.counters}
        if kind == "log" and isinstance(detail, ReplayStatus):
            out["replay"] = replay_body(target, detail)
        return out


def replay_body(path: str | Path, status: ReplayStatus) -> dict[str, Any]:
    """A replay's status as the API shows it, JSON-ready: ``name`` (the log's file name), state, t, t_start,
    t_end (s of log time), speed (x log time; None = as fast as possible), emitted, total, callback_errors,
    error (None unless state "failed")."""
    return {"name": Path(path).name, **jsonable(status)}
