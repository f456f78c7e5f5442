// The JSON the server sends and takes: every wire shape is an alias of the types generated from the API
// document (frontend/openapi.json, made by `python -m backend.openapi` from backend/api/schemas.py; its
// TypeScript, src/generated/api.ts, by openapi-typescript in `npm run build`). No shape is written here by
// hand: change the pydantic model and rebuild. Angles in rad, positions in m NED about our origin,
// velocities m/s NED.

import type { components } from "./generated/api";

type Schemas = components["schemas"];

export type Vec3 = NonNullable<Schemas["Ours"]["euler"]>;

/** A live link's health (backend/link/live.py LinkHealth). */
export type LiveLinkHealth = Schemas["LiveLinkHealth"];
/** The source's own health as the view reads it: a live link's fields, absent for another source (a log
 * replay sends its own status: ``state`` is then the replay's). */
export type LinkSourceHealth = Partial<Omit<LiveLinkHealth, "state">> & { state?: string | null };
/** A live session's recording: "stopped" says why in ``reason`` (the live view goes on). */
export type RecordingStatus = Schemas["Recording"];
/** A sender the link ignores (backend/link/peers.py ForeignSender). */
export type ForeignSender = Schemas["ForeignSender"];
/** One message stream of a vehicle (backend/link/live.py StreamStatus): rates in Hz. */
export type StreamStatus = Schemas["StreamStatus"];

/** PATCH /api/replay: pause / resume, a new speed (null = max), a seek (``t``: log s); a field left out is
 * unchanged. */
export type ReplayChange = Schemas["ReplayChange"];
/** GET /api/replay and ``link.replay`` of a log source: times are log s, speed x log time (null = max). */
export type ReplayStatus = Schemas["ReplayStatus"];
export type ReplayState = ReplayStatus["state"];
export type Link = Schemas["Link"];

/** One known vehicle (GET /api/vehicles, ``vehicles`` of every frame); null fields until its heartbeat. */
export type VehicleSummary = Schemas["VehicleSummary"];
/** A replayable file of the server's log directory (GET /api/logs); size bytes, modified Unix s. */
export type LogFile = Schemas["LogFile"];

export type Ours = Schemas["Ours"];
export type Onboard = Schemas["Onboard"];
export type Heartbeat = Schemas["Heartbeat"];
export type Vehicle = Schemas["Vehicle"];

/** A command to the vehicle and its result (backend/link/commands.py CommandRecord); times Unix s. */
export type CommandRecord = Schemas["CommandRecord"];
export type CommandState = CommandRecord["state"];
/** GET /api/modes: the flight modes a vehicle offers (family null: set modes by number). */
export type ModeTable = Schemas["ModeTable"];
/** POST /api/commands bodies. */
export type CommandRequest = Schemas["ModeRequest"] | Schemas["CalibrateRequest"] | Schemas["AcceptMagCalRequest"]
  | Schemas["CancelMagCalRequest"] | Schemas["AccelPoseRequest"] | Schemas["ArmRequest"];

/** One parameter as the vehicle reported it (GET /api/params). */
export type ParamEntry = Schemas["ParamEntry"];
/** GET /api/params: the list's progress and the parameters matching the search. */
export type ParamListing = Schemas["ParamListing"];
/** A parameter set and its answer (backend/link/params.py ParamSetRecord). */
export type ParamSetRecord = Schemas["ParamSetRecord"];

/** GET /api/calibration/mag: a station-side magnetometer calibration (coverage, kept points mG, fit, verdict). */
export type MagCalibration = Schemas["MagCalibration"];
/** A station-side magnetometer fit: ``calibrated = matrix @ (raw - offset)`` (mG) and its COMPASS_*. */
export type MagFit = Schemas["MagFit"];
/** POST /api/calibration/mag/upload and /restore: the parameter sets queued, each confirmed on its own. */
export type ParamSets = Schemas["ParamSets"];
/** GET /api/calibration/mag/scene: what the live 3D scene draws of the calibration. */
export type CalibrationScene = Schemas["CalibrationScene"];
/** One compass of the vehicle's own calibration report (MAG_CAL_REPORT). */
export type MagCalCompass = Schemas["MagCalCompass"];
/** GET /api/calibration/accel: a station-side accelerometer calibration (poses held, faces, the pose asked, fit). */
export type AccelCalibration = Schemas["AccelCalibration"];
/** GET /api/sim: the simulated vehicle the server hosts (``wingbeat demo``). */
export type SimState = Schemas["SimState"];

/** One /ws/telemetry frame: the state body, the vehicle list and the new trajectory points. */
export type TelemetryFrame = Schemas["TelemetryFrame"];
/** GET /api/history: decimated columns (t s, Euler rad, altitudes m up, velocity m/s NED). */
export type History = Schemas["History"];

/** Error bodies of the API (backend/api/problems.py, application/problem+json). */
export type Problem = Schemas["Problem"];
/** One bad setting of a 422 (its path, e.g. "attitude.kp", and what is wrong). */
export type FieldProblem = Schemas["FieldProblem"];

/** One flight of the library (GET /api/flights, backend/flights/library.py Flight.to_json). */
export type Flight = Schemas["Flight"];
/** One stretch of a flight in one mode (backend/flights/summary.py): times in s of the log's clock. */
export type FlightMode = Schemas["FlightMode"];
/** A flight's event: t s of the log's time; kind "text", "reboot", "height_source" (``to``), ... */
export type FlightEvent = Schemas["FlightEvent"];
/** PATCH /api/flights/{id}: a field left out is unchanged. */
export type FlightChange = Schemas["FlightChange"];

/** An import job (GET /api/flights/imports/{id}, backend/flights/intake.py ImportJob); progress 0..1. */
export type ImportJob = Schemas["ImportJob"];
export type ImportState = ImportJob["state"];
/** A re-estimation job (GET /api/flights/imports/{job}, kind "run"). */
export type RunJob = Schemas["ImportJob"];

/** GET /api/flights/{id}/series: min/max buckets over [t0, t1] (s, log time); ``absent``: names the run has
 * no table for, each with why. */
export type SeriesWindow = Schemas["SeriesWindow"];
/** GET /api/flights/{id}/series/names: the series of a run, and those it lacks with why. */
export type SeriesCatalog = Schemas["SeriesCatalog"];
/** GET /api/review/map: the review map's tile source (null: the track on a plain background). */
export type MapConfig = Schemas["MapConfig"];
/** One track of GET /api/flights/{id}/track: t (s, log time) and lat / lon (deg). */
export type MapTrack = Schemas["MapTrack"];
export type FlightMapTracks = Schemas["FlightMapTracks"];
/** GET /api/flights/{id}/phase (backend/flights/phase.py): quantities binned by flap phase. */
export type PhaseBins = Schemas["PhaseBins"];
export type PhaseView = Schemas["PhaseView"];

/** The estimator settings form (GET /api/estimator-settings, backend/flights/settings_schema.py). */
export type SettingValue = Schemas["SettingValue"];
export type SettingGroup = Schemas["SettingGroup"];
export type SettingCalibration = Schemas["SettingCalibration"];
export type SettingSpec = SettingValue | SettingGroup | SettingCalibration;
export type SettingsSchema = Schemas["SettingsSchema"];

/** One run of a flight (GET /api/flights/{id}/runs); run 0 is the import's analysis. */
export type FlightRun = Schemas["FlightRun"];
/** GET /api/flights/{id}/compare: one row per run (backend/flights/library.py comparison_row). */
export type Comparison = Schemas["Comparison"];

/** PUT /api/review/scene: the flight run to show at ``t`` (s, log time), coloured by ``color_by``. */
export type ReviewSceneRequest = Schemas["ReviewSceneRequest"];
/** What the review's 3D scene colours its tracks by (backend/scene/review.py). */
export type ReviewColorBy = NonNullable<ReviewSceneRequest["color_by"]>;
/** GET / PUT /api/review/scene: what the review's 3D scene (/viser-review/) shows and the pose it drew. */
export type ReviewSceneState = Schemas["ReviewSceneState"];
