"""The wire format: one pydantic model per answer of every route (``response_model``/return type), the one
place where the JSON the station sends is declared. The OpenAPI document (``app.openapi()``, written to
``frontend/openapi.json`` by ``wingbeat openapi``) is made from these, and the dashboard's TypeScript types
(``frontend/src/generated/api.ts``, openapi-typescript) from it: a field added here reaches the dashboard's
types at the next build; ``tests/backend/test_openapi_types.py`` fails when either drifts.

Conventions, for every module that adds routes:

- A model per answer, named for what it is (``Flight``, ``ImportJob``, ``ReplayStatus``), subclassing
  :class:`Wire`; the route declares it as its return type (or ``response_model=``) and returns a dict or the
  model. Fields are exactly the JSON the dashboard reads: what a model leaves out is dropped from the answer.
- A field that may be null is ``X | None`` without a default (required, nullable), as the handler always
  sends it; a field sent only sometimes has a default.
- Error answers are problems (:mod:`backend.api.problems`): declare each status a route answers with
  ``responses={404: {"model": Problem, "description": "..."}}`` (``FieldsProblem`` for errors per field);
  the document declares every 4xx/5xx answer as ``application/problem+json`` (:mod:`backend.openapi`).
- Request constraints the handler checks (patterns, lengths, ranges) go into the request model or the
  ``Query``/``Path`` declaration too, so that the document tells clients (and schemathesis) what is refused.

Sections below: common, telemetry, links, commands, params, replay and logs, flights (library, imports,
runs, series), and any new module's own section (review, review scene, ...).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_serializer
from pydantic_core.core_schema import SerializerFunctionWrapHandler

from backend.flights.intake import JobKind, JobState
from backend.flights.library import RunState, Source
from backend.flights.recorder import RecordingState
from backend.link.commands import CommandKind, CommandState
from backend.link.live import LinkState, StreamRequest, StreamState
from backend.link.params import ListState, SetState
from backend.link.replay import ReplayState


class Wire(BaseModel):
    """Base of every answer model: every field always sent (required; ``X | None`` where it may be null); a
    field the model does not declare is an error (a 500 in the tests that read the route), not dropped."""

    model_config = ConfigDict(extra="forbid")


class Sparse(Wire):
    """An answer model whose fields with a default are sent only when the handler set them (a kind-dependent
    field such as an event's ``text``): the JSON has exactly the keys the handler gave."""

    @model_serializer(mode="wrap")
    def _only_set(self, handler: SerializerFunctionWrapHandler):  # unannotated: the schema stays the model's
        data = handler(self)
        return {k: v for k, v in data.items() if k in self.model_fields_set or k not in type(self).model_fields}


Num = float | None
"""A number that is null when it is not finite or not known yet (JSON has no NaN)."""
Vec3 = tuple[Num, Num, Num]
"""A 3-vector (NED m or m/s, Euler rad roll/pitch/yaw, body rad/s); a component null when not finite."""


def _integral(value: Any) -> Any:
    return int(value) if isinstance(value, float) and value.is_integer() else value


def json_int(ge: int, le: int) -> Any:
    """An integer field of a strict request model in [ge, le], as JSON Schema counts integers (58.0 is 58;
    "58" is not one)."""
    return Annotated[int, Field(ge=ge, le=le), BeforeValidator(_integral)]


Sysid = json_int(1, 255)
"""A vehicle's MAVLink system id in a request."""


# --- common ---------------------------------------------------------------------------------------------
class Recording(Wire):
    """A live session's recording (backend/flights/recorder.py RecordingStatus): "stopped" says why in
    ``reason`` (the live view goes on); packets / bytes written; lost: packets not recorded."""

    state: RecordingState
    file: str
    started: float = Field(description="Unix s")
    packets: int
    bytes: int
    lost: int
    reason: str | None


class StreamStatus(Wire):
    """One message stream of a vehicle (backend/link/live.py StreamStatus): rates in Hz."""

    name: str
    wanted_hz: float
    asked_hz: float
    granted_hz: float | None
    state: StreamState
    rate_hz: float


class ForeignSender(Wire):
    """A sender the link ignores (backend/link/peers.py ForeignSender)."""

    address: str
    datagrams: int
    claimed_sysid: int | None


class LiveLinkHealth(Wire):
    """A live link's health (backend/link/live.py LinkHealth, its docstring says each field)."""

    connected: bool
    state: LinkState
    vehicle: tuple[int, int] | None = Field(description="(sysid, compid) of the first vehicle heard")
    vehicles: list[int]
    messages_per_s: float
    received: int
    lost: int
    loss_fraction: float
    crc_errors: int
    last_heartbeat_age_s: float | None
    stream_request: StreamRequest
    acks: int
    callback_errors: int
    streams: dict[str, list[StreamStatus]] = Field(description="per vehicle (sysid as text)")
    reopens: int
    link_error: str | None
    dropped_sends: int
    locked: dict[str, str] = Field(description="UDP: the address each vehicle (sysid as text) speaks from")
    foreign: list[ForeignSender]
    foreign_other: int
    not_allowed: int
    failures: int
    signing: bool
    signature_rejects: int
    recording: Recording | None


class ReplayProgress(Wire):
    """A log replay's own status (backend/link/replay.py ReplayStatus): times s of log time, speed x log time
    (null: as fast as possible)."""

    state: ReplayState
    t: float
    t_start: float
    t_end: float
    speed: float | None
    emitted: int
    total: int
    callback_errors: int
    error: str | None


class ReplayStatus(Wire):
    """GET /api/replay, and ``link.replay`` of a log source: the replay's status with the log's file name."""

    name: str
    state: ReplayState
    t: float
    t_start: float
    t_end: float
    speed: float | None
    emitted: int
    total: int
    callback_errors: int
    error: str | None


class OtherSourceHealth(Sparse):
    """The own health of a source that is neither a live link nor a replay (a source factory's own)."""

    model_config = ConfigDict(extra="allow")
    state: str | None = None


class Ingest(Wire):
    """The ingest's counters: records routed, rejected (non-finite), errors (exceptions), by record type."""

    records: int
    rejected: int
    errors: int
    by_type: dict[str, int] = Field(description="record class name -> count")


class Link(Sparse):
    """The source's health (backend/ingest.py Sources.health): kind "link" | "log", target (URL or log path),
    ``source`` its own health, the ingest counters; ``replay`` for a log."""

    kind: Literal["link", "log"]
    target: str
    source: LiveLinkHealth | ReplayProgress | OtherSourceHealth | None
    ingest: Ingest | None
    replay: ReplayStatus | None = None


# --- telemetry (backend/api/telemetry.py) --------------------------------------------------------------
class Health(Wire):
    """GET /api/health."""

    status: Literal["ok"]
    time: float = Field(description="server Unix s")
    link: Link | None
    vehicles: list[int] = Field(description="known system ids, the default first")
    ws_rate_hz: float


class VehicleSummary(Wire):
    """One known vehicle (GET /api/vehicles, ``vehicles`` of every frame); null fields until its heartbeat."""

    sysid: int
    mav_type: int | None
    custom_mode: int | None
    armed: bool | None
    t: float | None = Field(description="s, vehicle clock")


class Ours(Wire):
    """Our estimate (estimators.pipeline.VehicleState): Euler rad (ZYX), NED m and m/s about our origin."""

    t: Num
    aligned: bool
    q: list[Num] | None = Field(description="w, x, y, z")
    euler: Vec3 | None = Field(description="roll, pitch, yaw rad (ZYX)")
    gyro_bias: Vec3 | None = Field(description="rad/s, body: the bias our attitude filter subtracts")
    gyro_bias_sigma: Vec3 | None = Field(description="rad/s, its 1-sigma per axis")
    bias_converged: bool | None = Field(description="every 1-sigma below the filter's convergence bound")
    pos_ned: Vec3 | None
    vel_ned: Vec3 | None
    height_source: str | None
    origin_lla: Vec3 | None = Field(description="deg, deg, m AMSL")
    wingbeat_freq: Num = Field(description="Hz")


class OnboardAttitude(Wire):
    t: float
    q: list[Num] | None
    euler: Vec3 | None
    source: str


class OnboardPosition(Wire):
    t: float
    lat: float
    lon: float
    alt: float
    vel_ned: Vec3 | None
    source: str


class Onboard(Wire):
    """The vehicle's own estimate, latest of each."""

    attitude: OnboardAttitude | None
    position: OnboardPosition | None


class Measured(Wire):
    """The altitude each sensor gives alone: the latest GPS fix (m AMSL) and the barometer (pressure alt, m)."""

    gps_alt: Num
    baro_alt: Num


class Declination(Wire):
    rad: Num = Field(description="east positive")
    source: str


class Truth(Wire):
    """The simulator's truth (a simulated vehicle only)."""

    t: float
    q: list[Num] | None
    pos_ned: Vec3 | None
    lat: Num
    lon: Num
    alt: Num


class Heartbeat(Wire):
    t: float
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    mode: str = Field(description='the mode as the server names it: "AUTO (10)", or "mode 10"')
    armed: bool
    initialising: bool = Field(description="still booting (ArduPlane's INITIALISING): mode commands wait")
    streaming: bool


class StatusText(Wire):
    t: float
    severity: int
    text: str


class Vehicle(Wire):
    """One vehicle's latest (backend/store.py StateStore.snapshot): ours and onboard side by side."""

    sysid: int
    ours: Ours | None
    onboard: Onboard
    crosscheck_deg: Num
    height_source: str | None
    innovations: dict[str, Num] = Field(description="latest test ratio (NIS / gate^2; null: a check only) "
                                                    "per measurement component")
    measured: Measured
    declination: Declination | None
    truth: Truth | None
    heartbeat: Heartbeat | None
    warnings: list[str] = Field(description="what in the estimators' inputs limits our estimate now")
    status: list[StatusText]
    trajectory_points: int


class MagCalCompass(Wire):
    """One compass's calibration report."""

    status: str
    autosaved: bool | int
    fitness_mgauss: float
    offsets_mgauss: list[float]
    diag: list[float]
    offdiag: list[float]
    scale_factor: float


class MagCalReport(Wire):
    compasses: dict[str, MagCalCompass]
    progress: dict[str, float] = Field(description="% per compass id")
    saved: bool | None


class AccelPose(Wire):
    """The pose a 6-position accelerometer calibration asks for now (None: none, or the vehicle is collecting),
    in ArduPilot's names and words ("Place vehicle <words>"), and the poses done."""

    asked: int | None
    name: str | None
    words: str | None
    done: list[int]


class CommandParams(Sparse):
    """What was asked: {mode, custom_mode} / {sensor} / {arm, force} / {}."""

    mode: str = ""
    custom_mode: int = 0
    sensor: str = ""
    arm: bool = False
    force: bool = False


class CommandRecord(Wire):
    """A command to the vehicle and its result (backend/link/commands.py CommandRecord); times Unix s."""

    id: int
    kind: CommandKind
    params: CommandParams
    sysid: int
    compid: int
    command: int
    command_name: str
    state: CommandState
    progress: float | None = Field(description="%")
    attempts: int
    created: float
    sent: float | None
    updated: float
    finished: float | None
    result: str | None = Field(description="MAV_RESULT name of the last ACK")
    text: str
    vehicle_text: list[str]
    report: MagCalReport | None
    confirmed: bool | None
    pose: AccelPose | None = Field(description="the 6-position accelerometer calibration's pose (\"accel6\")")


class State(Wire):
    """GET /api/state: server time (Unix s), link health, one vehicle's snapshot, the newest commands."""

    time: float
    link: Link | None
    vehicle: Vehicle | None
    commands: list[CommandRecord] = Field(description="the newest commands (of every vehicle), newest first")


class History(Wire):
    """GET /api/history: decimated columns (t s, Euler rad, altitudes m up, velocity m/s NED)."""

    sysid: int
    columns: dict[str, list[Num]]
    height_sources: list[str]


class TrajectoryPoints(Wire):
    t: list[float]
    ned: list[list[float]] = Field(description="[n, e, d] m about our origin")


class Trajectory(Wire):
    """GET /api/trajectory: points of each kind (ours, onboard, gps) from ``cursor`` on."""

    sysid: int
    cursor: int
    next_cursor: int
    total: int
    points: dict[str, TrajectoryPoints]


class TelemetryFrame(State):
    """One frame of the /ws/telemetry WebSocket: the state body, the vehicle list and new trajectory points."""

    type: Literal["telemetry"]
    seq: int
    dropped: int = Field(description="frames this client skipped (it was slow)")
    trajectory: Trajectory | None
    vehicles: list[VehicleSummary]


# --- links (backend/api/links.py) ----------------------------------------------------------------------
class LinkAnswer(Wire):
    """GET / POST /api/links: the current source's health, or null."""

    link: Link | None


class Disconnected(Wire):
    disconnected: bool = Field(description="false when there was no source")


# --- commands (backend/api/commands.py) ----------------------------------------------------------------
class ModeEntry(Wire):
    number: int
    name: str
    selectable: bool = Field(True, description="false: MAV_MODE_PROPERTY_NOT_USER_SELECTABLE (shown, not offered)")
    standard_mode: int | None = Field(None, description="MAV_STANDARD_MODE the vehicle announces it as (its own list)")


class CurrentModeState(Wire):
    """A vehicle's CURRENT_MODE."""

    custom_mode: int
    intended_custom_mode: int
    standard_mode: int


class ModeTable(Wire):
    """GET /api/modes: the flight modes a vehicle offers (family null: set modes by number)."""

    sysid: int
    autopilot: int | None
    mav_type: int | None
    family: str | None
    source: Literal["vehicle", "table"] | None = Field(
        None, description="vehicle: its own AVAILABLE_MODES list; table: its firmware's (ArduPilot, PX4)")
    modes: list[ModeEntry]
    current: int | None
    current_mode: CurrentModeState | None = None


# --- params (backend/api/params.py) --------------------------------------------------------------------
class ParamEntry(Wire):
    """One parameter as the vehicle reported it."""

    name: str
    value: float
    param_type: int
    index: int | None
    type: str = Field(description='"REAL32", "INT8", ...')


class ParamListStatus(Wire):
    """Reading a vehicle's parameter list (backend/link/params.py ParamListStatus)."""

    sysid: int
    state: ListState
    received: int
    total: int | None
    missing: list[int]
    missing_count: int
    requests: int
    reads: int
    started: float | None
    finished: float | None
    text: str


class ParamListing(Wire):
    """GET /api/params: the list's progress and the parameters matching the search."""

    status: ParamListStatus
    matches: int
    params: list[ParamEntry]


class ParamSetRecord(Wire):
    """A parameter set and its answer (backend/link/params.py ParamSetRecord)."""

    id: int
    sysid: int
    name: str
    value: float
    previous: float | None
    stored: float | None
    param_type: int | None
    state: SetState
    attempts: int
    batch: int | None
    created: float
    finished: float | None
    text: str
    vehicle_text: list[str]


# --- replay and logs (backend/api/replay.py) -----------------------------------------------------------
class LogFile(Wire):
    """A replayable file of the server's log directory: size bytes, modified Unix s."""

    name: str
    size: int
    modified: float


# --- flights (backend/api/flights.py) ------------------------------------------------------------------
class FlightVehicle(Wire):
    sysid: int | None
    mav_type: int | None
    autopilot: int | None
    firmware: str | None


class FlightMode(Wire):
    """One stretch of a flight in one mode (backend/flights/summary.py): times in s of the log's clock."""

    mode: str
    custom_mode: int
    start: float
    end: float
    duration_s: float


class FlightEvent(Sparse):
    """A flight's event (backend/flights/summary.py): t s of the log's time; kind "text" (a STATUSTEXT of
    warning severity or worse: ``severity``, ``text``), "reboot", "height_source" (``to``: the new source),
    "armed", "disarmed", ..."""

    t: float
    kind: str
    severity: int = 0
    text: str = ""
    to: str = ""


class Flight(Wire):
    """One flight of the library (backend/flights/library.py Flight.to_json): duration_s s, distance_m m
    horizontal over the GPS fixes, max_alt_m m above the first fix, start_utc ISO 8601 or null."""

    id: int
    sha256: str
    source: Source
    file: str
    original_name: str
    size_bytes: int
    format: str
    compressed: bool
    sysid: int | None
    mav_type: int | None
    autopilot: int | None
    firmware: str | None
    vehicle: FlightVehicle
    start_utc: str | None
    duration_s: float
    distance_m: float | None
    max_alt_m: float | None
    max_alt_amsl_m: float | None
    gps_fixes: int
    modes: list[FlightMode] | None
    events: list[FlightEvent]
    calibration: dict[str, Num]
    note: str | None
    notes: str
    tags: list[str]
    imported_at: str


class ImportJob(Wire):
    """An import job or a re-estimation (``kind`` "run"; GET /api/flights/imports/{id}, backend/flights/intake.py
    ImportJob): progress 0..1; flight_id: the flight added, or the one a duplicate duplicates; times Unix s."""

    id: int
    name: str
    source: Source | None
    state: JobState
    progress: float
    flight_id: int | None
    message: str | None
    created: float
    finished: float | None
    kind: JobKind
    run_id: int | None


class FlightRun(Wire):
    """One run of a flight (GET /api/flights/{id}/runs); run 0 is the import's analysis; created UTC ISO 8601."""

    id: int
    flight_id: int
    created: str
    settings: dict[str, Any] = Field(description="the overrides of the vehicle's estimator settings")
    metrics: dict[str, Any] | None
    seconds: float | None
    state: RunState
    message: str | None


class ComparisonRow(Wire):
    """A run's line of the comparison table (backend/flights/library.py comparison_row)."""

    run: int
    state: RunState
    created: str
    settings: dict[str, Any]
    seconds: float | None
    periodic_correction: Any
    vs_onboard: dict[str, Any] | None
    vs_truth: dict[str, Any] | None
    nis: dict[str, Any] | None
    height_source_switches: int | None


class Comparison(Wire):
    """GET /api/flights/{id}/compare: one row per run."""

    flight_id: int
    runs: list[ComparisonRow]


class SeriesColumn(Wire):
    min: list[Num]
    max: list[Num]


class SeriesWindow(Wire):
    """GET /api/flights/{id}/series: min/max buckets over [t0, t1] (s, log time); t: each bucket's first sample
    time; null where a bucket holds no finite sample (backend/flights/series.py)."""

    t0: float
    t1: float
    t: list[float]
    columns: dict[str, SeriesColumn]
    absent: dict[str, str] = Field(default_factory=dict, description="names asked for that this flight (run) "
                                   "has no table for, each with why (left out of columns; not an error)")


class SettingValue(Sparse):
    """One setting of the estimator settings form (backend/flights/settings_schema.py): a value."""

    kind: Literal["value"]
    type: Literal["number", "integer", "boolean", "enum", "vector"]
    default: Any
    unit: str | None
    help: str | None
    choices: list[Any] = []
    length: int = 0


class SettingGroup(Wire):
    """A nested group of settings; an optional one is switched off with null."""

    kind: Literal["group"]
    optional: bool
    default_enabled: bool
    help: str | None
    fields: dict[str, SettingSpec]


class SettingCalibration(Wire):
    """A calibration result, kept from the flight (not editable)."""

    kind: Literal["calibration"]
    editable: Literal[False]
    optional: bool
    help: str | None


SettingSpec = Annotated[SettingValue | SettingGroup | SettingCalibration, Field(discriminator="kind")]


class SettingsSchema(Wire):
    """GET /api/estimator-settings: the form of the estimator settings."""

    title: str
    help: str | None
    infinity: str = Field(description='how a number spells infinity ("inf")')
    fields: dict[str, SettingSpec]


SettingGroup.model_rebuild()
SettingsSchema.model_rebuild()


# --- calibration (backend/api/calibration.py) ---------------------------------------------------------
class MagFit(Wire):
    """A fit of the magnetometer: ``calibrated = matrix @ (raw - offset)``; its COMPASS_* parameters."""

    offset_mgauss: list[float]
    matrix: list[list[float]]
    fitness_mgauss: float
    max_fitness_mgauss: float
    accepted: bool
    reason: str | None
    params: dict[str, float]


class VehicleMagFit(Wire):
    """The vehicle's own compass fit (a MAG_CAL_REPORT), beside the station's: as it reports it and as our model."""

    compass_id: int
    status: str = Field(description="MAG_CAL_STATUS without its prefix: SUCCESS, FAILED, BAD_ORIENTATION, ...")
    autosaved: bool
    fitness_mgauss: float
    offsets_mgauss: list[float] = Field(description="COMPASS_OFS_*: what the vehicle ADDS to the raw field, mG")
    diag: list[float]
    offdiag: list[float]
    scale_factor: float
    offset_mgauss: list[float] = Field(description="our model's offset (the negated offsets), mG")
    matrix: list[list[float]] = Field(description="our model's soft-iron matrix from diag and offdiag")


class MagCalibration(Wire):
    """A station-side magnetometer calibration (backend/calibration/mag_session.py ``snapshot``)."""

    sysid: int
    state: str = Field(description="collecting, fitted, refused (the last fit failed; collecting goes on), accepted")
    samples_seen: int
    samples_kept: int
    samples_dropped: int
    outliers: int
    coverage: float = Field(description="fraction of the 80 equal-area direction bins filled")
    target_coverage: float
    bins: list[list[int]] = Field(description="kept samples in each coverage bin, [band][sector] (8 x 10): bands "
                                  "of equal height in z from -1 up, sectors of longitude atan2(y, x) from -pi")
    bin_min_samples: int = Field(description="samples a bin needs to count as filled")
    points_mgauss: list[list[float]] = Field(description="the kept raw field samples (mG, body), thinned")
    fit: MagFit | None
    previous_params: dict[str, float] | None
    applied: bool = Field(description="the station's estimators of the vehicle use the fit")
    uploaded: bool = Field(description="the fit's parameters were sent to the vehicle")
    vehicle_fits: list[VehicleMagFit] = Field(description="the vehicle's own compass fits (its DO_START_MAG_CAL "
                                              "calibration's MAG_CAL_REPORTs during this session), by compass")


class StationAccelPose(Wire):
    """A still pose of an accelerometer calibration: its mean raw specific force and the face it is, if any."""

    mean_mps2: list[float] = Field(description="mean raw specific force, m/s^2, body FRD")
    face: str | None = Field(description="LEVEL, LEFT, RIGHT, NOSEDOWN, NOSEUP, BACK, or null (a tilted pose)")


class AccelFit(Wire):
    """A fit of the accelerometer: ``calibrated = matrix @ (raw - offset)``; its INS_ACC* parameters."""

    offset_mps2: list[float]
    matrix: list[list[float]]
    parameters: Literal[6, 9] = Field(description="6: offsets and scales; 9: and cross-axis terms")
    poses_used: int = Field(description="the poses fitted (as many as parameters: the residual is 0 by construction)")
    residual_mps2: float = Field(description="RMS of |calibrated| - g over the poses fitted, m/s^2")
    residual_mg: float = Field(description="the same in milli-g")
    residual_all_mps2: float | None = Field(description="RMS of |calibrated| - g over every pose held, m/s^2 (the "
                                            "6-parameter fit checked on the tilted poses)")
    max_residual_mps2: float
    accepted: bool
    reason: str | None
    params: dict[str, float] | None = Field(description="its INS_ACCOFFS_* / INS_ACCSCAL_*; null: ArduPilot cannot "
                                            "hold it (params_reason says why)")
    params_reason: str | None


class AccelCalibration(Wire):
    """A station-side accelerometer calibration (backend/calibration/accel_session.py ``snapshot``)."""

    sysid: int
    state: str = Field(description="collecting, fitted, refused (the last fit failed; collecting goes on), accepted")
    parameters: Literal[6, 9] = Field(description="the fit asked for: 6 (the six faces) or 9 (nine poses or more)")
    samples_seen: int
    samples_kept: int
    samples_dropped: int
    still: bool = Field(description="the vehicle is still now (the last still window)")
    poses: list[StationAccelPose]
    faces: list[str] = Field(description="the faces collected, in ArduPilot's order")
    asked: str | None = Field(description="the pose asked for next: a face, TILTED (any other still pose, for the "
                              "9-parameter fit), or null (nothing more is needed)")
    fit: AccelFit | None
    previous_params: dict[str, float] | None
    applied: bool = Field(description="the station's estimators of the vehicle use the fit")
    uploaded: bool = Field(description="the fit's parameters were sent to the vehicle")


class CalibrationSet(Wire):
    """One parameter set of an upload or a restore as the history keeps it."""

    id: int
    name: str
    value: float
    stored: float | None
    state: str
    text: str


class CalibrationRecord(Wire):
    """One calibration of the history (the flight library's ``calibrations`` table); times UTC ISO 8601."""

    id: int
    sysid: int
    sensor: Literal["mag", "accel"]
    started: str
    ended: str | None = Field(description="when it was cancelled, replaced by another or closed with the link")
    state: str = Field(description="collecting, fitted, refused, accepted; at its end cancelled, replaced (by "
                       "another start) or closed (with the link)")
    client: str | None = Field(description="the requester's address")
    user_agent: str | None
    operator: str | None = Field(description="the name the request gave, if any")
    previous: dict[str, float] | None = Field(description="the vehicle's parameters in force at the start")
    fit: dict[str, Any] | None = Field(description="the last fit: offset, matrix, fitness / residual, coverage or "
                                       "poses (the session's fit fields)")
    verdict: Literal["accepted", "refused"] | None
    reason: str | None
    params: dict[str, float] | None = Field(description="the fit's vehicle parameters")
    applied: str | None = Field(description="when the fit was applied to the station's estimators")
    unapplied: str | None = Field(description="when it was taken off them again")
    uploaded: str | None
    upload_sets: list[CalibrationSet] | None = Field(description="each set's outcome (as queued until all end)")
    restored: str | None
    restore_sets: list[CalibrationSet] | None


class CalibrationHistory(Wire):
    """GET /api/calibration/history: the calibrations, newest first."""

    calibrations: list[CalibrationRecord]


class ParamSets(Wire):
    """The parameter sets an upload or a restore queued, each confirmed on its own."""

    sets: list[ParamSetRecord]


class CalibrationScene(Wire):
    """GET /api/calibration/mag/scene: what the live 3D scene draws of a magnetometer calibration
    (backend/scene/calibration_view.py)."""

    sysid: int | None = Field(description="the calibrated vehicle drawn; null: no calibration is drawn")
    points: int = Field(description="samples drawn in the point cloud")
    bins_filled: int = Field(description="coverage bins drawn filled")
    ellipsoid: bool = Field(description="the fitted ellipsoid is drawn")
    radius_m: float = Field(description="the drawn sphere's radius (m; the field's strength at this scale)")


# --- review (backend/api/review.py) --------------------------------------------------------------------
class MapConfig(Wire):
    """GET /api/review/map: where the review map's tiles come from (settings.map_tiles_url)."""

    tiles_url: str | None = Field(description="a Leaflet tile URL template ({z}/{x}/{y}); null: no tiles, the "
                                  "track on a plain background")
    attribution: str


class MapTrack(Wire):
    """One track of the map: t (s, log time), lat / lon (deg), thinned to at most the points asked for."""

    t: list[float]
    lat: list[float]
    lon: list[float]


class FlightMapTracks(Wire):
    """GET /api/flights/{id}/track: the ours, onboard and GPS tracks of a run for the 2D map (empty without a GPS
    origin: ``note`` says so)."""

    flight_id: int
    run: int
    origin_lla: list[float] | None = Field(description="lat deg, lon deg, alt m AMSL: the first GPS fix")
    tracks: dict[str, MapTrack] = Field(description='"ours", "onboard", "gps" (a track with no point is empty)')
    note: str | None


class PhaseBins(Wire):
    """One quantity binned by flap phase: per bin its mean and standard deviation (m; null for an empty bin)
    and the sample count."""

    mean: list[Num]
    std: list[Num]
    count: list[int]


class PhaseView(Wire):
    """GET /api/flights/{id}/phase: heights binned by flap phase over [t0, t1] (backend/flights/phase.py)."""

    flight_id: int
    run: int
    t0: float
    t1: float
    bins: int
    phase_deg: list[float] = Field(description="each bin's centre")
    source: Literal["baro", "gps"] | None = Field(description="the measured height binned as the fuselage's")
    freq_hz: float | None = Field(description="median wingbeat frequency while locked")
    amplitude_m: float | None = Field(description="median modelled heave amplitude while locked")
    samples: int = Field(description="measured heights binned")
    estimate_samples: int = Field(description="states binned")
    fuselage: PhaseBins
    estimate: PhaseBins
    residual: PhaseBins
    note: str | None = Field(description="why the view is empty or partial")


class SeriesCatalog(Wire):
    """GET /api/flights/{id}/series/names: the series a run has, and those it has not with why."""

    names: list[str]
    absent: dict[str, str]



# --- review scene (backend/api/review_scene.py) --------------------------------------------------------
ColorBy = Literal["mode", "error", "track"]
"""What the review scene colours its tracks by: the flight mode, the cross-check error (attitude ours vs
onboard, deg), or the track (ours, onboard, GPS: the live scene's colours)."""


ReviewFlightId = Annotated[int, Field(ge=1), BeforeValidator(_integral)]
ReviewRunId = Annotated[int, Field(ge=0), BeforeValidator(_integral)]
"""Ids in a strict request model (58.0 is 58; "58" is not one), unbounded: an id no row can have is a 404."""


class ReviewSceneRequest(BaseModel):
    """PUT /api/review/scene: the flight run to show, the cursor time and the colouring."""

    model_config = ConfigDict(extra="forbid", strict=True)  # JSON's own types only, as the document says

    flight_id: ReviewFlightId = Field(description="a flight of the library")
    run: ReviewRunId = Field(0, description="its run (0: the import's analysis)")
    t: float | None = Field(None, allow_inf_nan=False,
                            description="s of log time in [t_start, t_end] (409 outside); null: the flight's start")
    color_by: ColorBy = "mode"


class ReviewLegendEntry(Wire):
    label: str
    color: str = Field(description='"#rrggbb"', pattern=r"^#[0-9a-f]{6}$")


class ReviewTrackPoints(Wire):
    """Points drawn per track (0: not drawn; each at most backend.scene.review.MAX_TRACK_POINTS)."""

    ours: int
    onboard: int
    gps: int


class ReviewScenePose(Wire):
    """The pose drawn: the states sample at or before the time asked for (backend/scene/review.py)."""

    t_requested: float = Field(description="s, log time, as asked")
    t: float = Field(description="s, log time of the sample drawn")
    index: int = Field(description="the sample's row in the run's states table")
    q: list[float] | None = Field(description="our attitude, body FRD -> NED, w x y z; null before alignment "
                                  "(the vehicle is hidden)")
    q_onboard: list[float] | None = Field(description="the onboard attitude (the ghost), w x y z; null: none")
    position_ned: list[float] | None = Field(description="our position, NED m about the first GPS fix; null: unknown")
    position_enu: list[float] = Field(description="where the vehicle and the ghost are drawn, the scene's ENU m "
                                      "(the origin while our position is unknown)")
    position_known: bool
    attitude_error_deg: float | None = Field(description="angle between ours and onboard, deg")
    mode: str | None = Field(description="the flight mode at the sample; null: none known")


class ReviewSceneState(Wire):
    """GET / PUT /api/review/scene: what the review's 3D scene (/viser-review/) shows; flight_id null and pose
    null until a flight is shown."""

    flight_id: int | None
    run: int | None
    color_by: ColorBy
    t_start: float | None = Field(description="s, log time of the run's first states sample")
    t_end: float | None = Field(description="s, log time of its last")
    has_gps: bool = Field(description="a GPS track is drawn")
    gps_note: str | None = Field(description="why no GPS track is drawn (null when one is)")
    tracks: ReviewTrackPoints
    legend_title: str
    legend: list[ReviewLegendEntry] = Field(description="the colours drawn, in order")
    pose: ReviewScenePose | None
    poses: int = Field(description="poses drawn since the server started (counts every PUT that drew)")
    scene: str = Field(description="the scene's page, bridged by the station")



EXTRA_SCHEMAS: tuple[type[BaseModel], ...] = (TelemetryFrame,)
"""Models of answers that are not a route's (the WebSocket's frames): added to the document's schemas."""


# --------------------------------------------------------------------------- the simulated vehicle (/api/sim)
SimMotion = Literal["mag", "accel"]


class SimSplice(Wire):
    """A flight segment that took over: what, at sim time ``t`` s; its generation and the stream's wait, wall s."""

    label: str
    t: float
    generation_s: float
    stall_s: float


class SimState(Wire):
    """The simulated vehicle now."""

    scenario: str = Field(description="the scenario it started from (circuit: the demo's)")
    sim_time: float = Field(description="s of simulation time streamed")
    mode: str = Field(description="its flight mode's name")
    armed: bool
    flying: bool = Field(description="moving through the air")
    at_rest: bool = Field(description="not moving at all")
    position_ned: list[float] = Field(description="true position now, NED m about the origin (home)")
    heading_deg: float = Field(description="true heading now, deg from north, clockwise")
    activity: str = Field(description="what the flight follows: 'script' (the circuit's), a mode, 'turn mag', ...")
    turning: SimMotion | None = Field(description="the calibration motion it is turning through, asked or under way")
    motions: list[SimMotion] = Field(description="the motions POST /api/sim/turn takes")
    can_turn: bool = Field(description="a turn would be taken now (disarmed, on the ground, not turning)")
    splices: list[SimSplice] = Field(description="the segments that took over, oldest first (the last 20)")
