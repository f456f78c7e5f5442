// The JSON the server sends: GET /api/state and the /ws/telemetry frames (backend/api/telemetry.py,
// backend/store.py). Angles in rad, positions in m NED about our origin, velocities m/s NED.

export type Vec3 = [number | null, number | null, number | null];

/** LiveLink health (backend/link/live.py LinkHealth); a log replay sends its own status instead. */
export interface LinkSourceHealth {
  connected?: boolean;
  state?: string; // "up" | "lost" | "waiting" ...
  messages_per_s?: number;
  received?: number;
  lost?: number;
  loss_fraction?: number;
  crc_errors?: number;
  last_heartbeat_age_s?: number | null;
  /** Per vehicle (sysid as a string): each requested message's negotiation and measured rate. */
  streams?: Record<string, StreamStatus[]>;
  /** Times a closed connection was reopened; why it is closed now (null while open). */
  reopens?: number;
  link_error?: string | null;
  /** UDP: the address each vehicle speaks from (sysid as a string); senders ignored meanwhile. */
  locked?: Record<string, string>;
  foreign?: ForeignSender[];
  foreign_other?: number;
  /** Messages of system ids outside the allow-list; loop passes that failed (and restarted the link). */
  not_allowed?: number;
  failures?: number;
  signing?: boolean;
  signature_rejects?: number;
  /** The session's .tlog (backend/flights/recorder.py RecordingStatus); null when not recorded. */
  recording?: RecordingStatus | null;
  [key: string]: unknown;
}

/** A live session's recording: "stopped" says why in ``reason`` (the live view goes on). */
export interface RecordingStatus {
  state: "recording" | "stopped" | "closed";
  file: string;
  started: number;
  packets: number;
  bytes: number;
  lost: number;
  reason: string | null;
}

/** A sender the link ignores (backend/link/peers.py ForeignSender). */
export interface ForeignSender {
  address: string;
  datagrams: number;
  claimed_sysid: number | null;
}

/** One message stream of a vehicle (backend/link/live.py StreamStatus): rates in Hz. */
export interface StreamStatus {
  name: string;
  wanted_hz: number;
  asked_hz: number;
  granted_hz: number | null;
  state: "waiting" | "asking" | "granted" | "refused" | "data_stream";
  rate_hz: number;
}

export type ReplayState = "loading" | "playing" | "paused" | "finished" | "failed";

/** GET /api/replay and ``link.replay`` of a log source: times are log s, speed x log time (null = max). */
export interface ReplayStatus {
  name: string;
  state: ReplayState;
  t: number;
  t_start: number;
  t_end: number;
  speed: number | null;
  emitted: number;
  total: number;
  error: string | null;
}

export interface Link {
  kind: string; // "link" | "log"
  target: string;
  source: LinkSourceHealth | null;
  ingest: { records: number; rejected: number; errors: number } | null;
  /** The replay's status when ``kind`` is "log". */
  replay?: ReplayStatus | null;
}

/** One known vehicle (GET /api/vehicles, ``vehicles`` of every frame); null fields until its heartbeat. */
export interface VehicleSummary {
  sysid: number;
  mav_type: number | null;
  custom_mode: number | null;
  armed: boolean | null;
  t: number | null; // s, vehicle clock
}

/** A replayable file of the server's log directory (GET /api/logs); size bytes, modified Unix s. */
export interface LogFile {
  name: string;
  size: number;
  modified: number;
}

export interface Ours {
  t: number | null;
  aligned: boolean;
  q: number[] | null;
  euler: Vec3 | null; // roll, pitch, yaw rad (ZYX)
  pos_ned: Vec3 | null;
  vel_ned: Vec3 | null;
  height_source: string | null;
  origin_lla: Vec3 | null; // deg, deg, m AMSL
  wingbeat_freq: number | null; // Hz
  gyro_bias: Vec3 | null; // rad/s, body: the bias our attitude filter subtracts
  gyro_bias_sigma?: Vec3 | null; // rad/s, its 1-sigma per axis
  bias_converged?: boolean | null; // every 1-sigma below the filter's convergence bound
}

export interface Onboard {
  attitude: { t: number; euler: Vec3 | null; source: string } | null;
  position: { t: number; lat: number; lon: number; alt: number; vel_ned: Vec3 | null; source: string } | null;
}

export interface Heartbeat {
  t: number;
  mav_type: number;
  autopilot: number;
  base_mode: number;
  custom_mode: number;
  /** The mode as the server names it for this autopilot and vehicle type: "AUTO (10)", or "mode 10". */
  mode: string;
  armed: boolean;
  /** Still booting (ArduPlane's INITIALISING, or nothing streamed yet): mode commands wait. */
  initialising: boolean;
}

export interface Vehicle {
  sysid: number;
  ours: Ours | null;
  onboard: Onboard;
  crosscheck_deg: number | null;
  height_source: string | null;
  heartbeat: Heartbeat | null;
  status: { t: number; severity: number; text: string }[];
  /** What in the estimators' inputs limits our estimate now (IMU too slow, gaps, no compass or GPS). */
  warnings: string[];
  trajectory_points: number;
  /** Latest test ratio (NIS / gate^2, accepted when <= 1; null: a check only) per measurement component. */
  innovations: Record<string, number | null>;
  /** The altitude each sensor gives alone: the latest GPS fix (m AMSL) and the barometer (pressure alt, m). */
  measured: { gps_alt: number | null; baro_alt: number | null };
}

export type CommandState =
  | "queued" | "sent" | "in_progress" | "fitted" | "accepted" | "denied" | "unsupported" | "temporarily_rejected"
  | "failed" | "cancelled" | "timed_out";

/** A command to the vehicle and its result (backend/link/commands.py CommandRecord); times Unix s. */
export interface CommandRecord {
  id: number;
  kind: "mode" | "calibrate" | "cancel_mag_cal" | "arm";
  params: { mode?: string; custom_mode?: number; sensor?: string; arm?: boolean; force?: boolean };
  sysid: number;
  compid: number;
  command: number;
  command_name: string;
  state: CommandState;
  progress: number | null; // %
  attempts: number;
  created: number;
  sent: number | null;
  updated: number;
  finished: number | null;
  result: string | null; // MAV_RESULT name of the last ACK
  text: string;
  vehicle_text: string[];
  report: { compasses: Record<string, unknown>; progress: Record<string, number>; saved: boolean | null } | null;
  confirmed: boolean | null;
}

/** GET /api/modes: the flight modes a vehicle offers (family null: set modes by number). */
export interface ModeTable {
  sysid: number;
  autopilot: number | null;
  mav_type: number | null;
  family: string | null;
  modes: { number: number; name: string }[];
  current: number | null;
}

/** POST /api/commands bodies. */
export type CommandRequest =
  | { kind: "mode"; mode: string | number; confirm: boolean; sysid: number }
  | { kind: "calibrate"; sensor: "gyro" | "accel" | "baro" | "mag"; confirm: boolean; sysid: number }
  | { kind: "accept_mag_cal"; sysid: number }
  | { kind: "cancel_mag_cal"; sysid: number }
  | { kind: "arm"; arm: boolean; force: boolean; confirm: boolean; confirm_force: boolean; sysid: number };

/** One parameter as the vehicle reported it (GET /api/params). */
export interface ParamEntry {
  name: string;
  value: number;
  param_type: number;
  type: string; // "REAL32", "INT8", ...
  index: number | null;
}

/** GET /api/params: the list's progress and the parameters matching the search. */
export interface ParamListing {
  status: {
    sysid: number;
    state: "idle" | "requesting" | "complete" | "incomplete" | "failed";
    received: number;
    total: number | null;
    missing: number[];
    missing_count: number;
    text: string;
  };
  matches: number;
  params: ParamEntry[];
}

/** A parameter set and its answer (backend/link/params.py ParamSetRecord). */
export interface ParamSetRecord {
  id: number;
  sysid: number;
  name: string;
  value: number;
  previous: number | null;
  stored: number | null;
  state: "queued" | "sent" | "confirmed" | "rounded" | "refused" | "timed_out";
  attempts: number;
  text: string;
  vehicle_text: string[];
}

export interface TelemetryFrame {
  type: "telemetry";
  seq: number;
  dropped: number;
  time: number; // server Unix s
  link: Link | null;
  vehicle: Vehicle | null;
  /** The newest commands (of every vehicle), newest first. */
  commands?: CommandRecord[];
  vehicles?: VehicleSummary[];
  trajectory: { next_cursor: number } | null;
}

/** GET /api/history: decimated columns (t s, Euler rad, altitudes m up, velocity m/s NED). */
export interface History {
  sysid: number;
  columns: Record<string, (number | null)[]>;
  height_sources: string[];
}

/** Error bodies of the API (backend/api/problems.py). */
export interface Problem {
  status: number;
  title: string;
  detail: string;
}

/** One flight of the library (GET /api/flights, backend/flights/library.py Flight.to_json): duration_s s,
 * distance_m m horizontal over the GPS fixes, max_alt_m m above the first fix, start_utc ISO 8601 or null. */
export interface Flight {
  id: number;
  sha256: string;
  source: "recorded" | "imported";
  file: string;
  original_name: string;
  size_bytes: number;
  format: string;
  compressed: boolean;
  vehicle: { sysid: number | null; mav_type: number | null; autopilot: number | null; firmware: string | null };
  start_utc: string | null;
  duration_s: number;
  distance_m: number | null;
  max_alt_m: number | null;
  max_alt_amsl_m: number | null;
  gps_fixes: number;
  modes: FlightMode[] | null;
  events: FlightEvent[];
  notes: string;
  tags: string[];
  imported_at: string;
}

/** A flight's event (backend/flights/summary.py): t s of the log's time; kind "text" (a STATUSTEXT of warning
 * severity or worse), "reboot", "height_source" (``to``: the new source), ... */
/** One stretch of a flight in one mode (backend/flights/summary.py): times in s of the log's clock. */
export interface FlightMode {
  mode: string;
  custom_mode: number;
  start: number;
  end: number;
  duration_s: number;
}

export interface FlightEvent {
  t: number;
  kind: string;
  severity?: number;
  text?: string;
  to?: string;
}

/** PATCH /api/flights/{id}: a field left out is unchanged. */
export interface FlightChange {
  notes?: string;
  tags?: string[];
}

export type ImportState = "queued" | "importing" | "added" | "duplicate" | "refused" | "failed";

/** An import job (GET /api/flights/imports/{id}, backend/flights/intake.py ImportJob); progress 0..1;
 * flight_id: the flight added, or the one a duplicate duplicates. */
export interface ImportJob {
  id: number;
  name: string;
  source: string;
  state: ImportState;
  progress: number;
  flight_id: number | null;
  message: string | null;
  created: number;
  finished: number | null;
}

/** GET /api/flights/{id}/series: min/max buckets over [t0, t1] (s, log time); t: each bucket's first sample
 * time; null where a bucket holds no finite sample (backend/flights/series.py). */
export interface SeriesWindow {
  t0: number;
  t1: number;
  t: number[];
  columns: Record<string, { min: (number | null)[]; max: (number | null)[] }>;
}

/** One setting of GET /api/estimator-settings (backend/flights/settings_schema.py): a value, a nested group
 * (optional ones are switched off with null) or a calibration (not editable). */
export interface SettingValue {
  kind: "value";
  type: "number" | "integer" | "boolean" | "enum" | "vector";
  default: unknown;
  unit: string | null;
  help: string | null;
  choices?: unknown[];
  length?: number;
}
export interface SettingGroup {
  kind: "group";
  optional: boolean;
  default_enabled: boolean;
  help: string | null;
  fields: Record<string, SettingSpec>;
}
export interface SettingCalibration {
  kind: "calibration";
  editable: false;
  help: string | null;
}
export type SettingSpec = SettingValue | SettingGroup | SettingCalibration;
export interface SettingsSchema {
  title: string;
  help: string | null;
  infinity: string;
  fields: Record<string, SettingSpec>;
}

/** A re-estimation job (GET /api/flights/imports/{job}, kind "run"). */
export interface RunJob {
  id: number;
  state: string; // "queued" | "running" | "done" | "failed"
  progress: number;
  flight_id: number | null;
  message: string | null;
  kind?: string;
  run_id?: number | null;
}

/** One run of a flight (GET /api/flights/{id}/runs); run 0 is the import's analysis. */
export interface FlightRun {
  id: number;
  flight_id: number;
  created: number;
  settings: Record<string, unknown> | null;
  metrics: Record<string, unknown> | null;
  seconds: number | null;
  state: string;
  message: string | null;
}

/** GET /api/flights/{id}/compare: one row per run (backend/flights/library.py comparison_row). */
export interface Comparison {
  flight_id: number;
  runs: Array<Record<string, unknown> & { run: number; state: string }>;
}

/** One bad setting of a 422 (its path, e.g. "attitude.kp", and what is wrong). */
export interface FieldProblem {
  field: string;
  message: string;
}
