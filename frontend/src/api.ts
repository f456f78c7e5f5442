// REST calls of the dashboard: link connect/disconnect (POST/DELETE /api/links), log replay (/api/logs,
// /api/replay, upload with progress), commands to the vehicle (/api/commands, /api/modes), its parameters
// (/api/params), the history reads and the flight library (/api/flights). Failures carry the server's problem
// body.

import type {
  CommandRecord, CommandRequest, Comparison, FieldProblem, Flight, FlightRun, RunJob, SettingsSchema, FlightChange, History, ImportJob, LogFile, AccelCalibration, MagCalibration, ModeTable, ParamListing,
  ParamSetRecord, ParamSets, Problem, SimState, ReplayChange, ReplayStatus, ReviewSceneRequest, ReviewSceneState, SeriesWindow,
} from "./types";

/** A failed API call, carrying the server's problem detail (status, title, detail). */
export class ApiError extends Error {
  constructor(readonly problem: Problem) {
    super(`${problem.status} ${problem.title}: ${problem.detail}`);
  }
}

/** "status title: detail" of an ApiError (the server's problem), else the error's text. */
export function problemText(e: unknown): string {
  return e instanceof ApiError ? `${e.problem.status} ${e.problem.title}: ${e.problem.detail}` : String(e);
}

/** The JSON of a response body, or null when it is empty or not JSON. */
function parseJson(text: string): unknown {
  try {
    return text ? JSON.parse(text) : null;
  } catch {
    return null;
  }
}

/** An ApiError from a failed response (problem body, else the status text and the raw body). */
function apiError(status: number, statusText: string, text: string): ApiError {
  const p = parseJson(text) as Partial<Problem> | null;
  return new ApiError({ status, title: p?.title ?? statusText, detail: p?.detail ?? (text || "no detail") });
}

function authHeaders(token: string): Record<string, string> {
  return token ? { Authorization: `Bearer ${token}` } : {};
}

async function call<T>(method: string, path: string, token: string, body?: unknown): Promise<T> {
  const headers: Record<string, string> = { Accept: "application/json", ...authHeaders(token) };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const resp = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const text = await resp.text();
  if (!resp.ok) throw apiError(resp.status, resp.statusText, text);
  return parseJson(text) as T;
}

export const connectLink = (url: string, token: string) => call<unknown>("POST", "/api/links", token, { url });
export const disconnectLink = (token: string) => call<{ disconnected: boolean }>("DELETE", "/api/links", token);

/** The replayable files of the server's log directory, newest first. */
export const listLogs = () => call<LogFile[]>("GET", "/api/logs", "");

/** Replace the source by a replay of the server's log ``name``; ``speed`` null = as fast as possible. */
export const openReplay = (name: string, speed: number | null, token: string) =>
  call<ReplayStatus>("POST", "/api/replay", token, { name, speed });

/** Pause / resume, change the speed (null = max) or seek (``t``: log s) the current replay. */
export type ReplayControl = ReplayChange;
export const controlReplay = (change: ReplayControl, token: string) =>
  call<ReplayStatus>("PATCH", "/api/replay", token, change);

/** POST ``file`` to ``path`` as the raw request body (application/octet-stream) with XMLHttpRequest, since
 * fetch reports no upload progress; ``onProgress`` gets the sent fraction 0..1. The answer's JSON. */
function postFile<T>(path: string, file: File, token: string, onProgress: (fraction: number) => void): Promise<T> {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", path);
    xhr.setRequestHeader("Content-Type", "application/octet-stream");
    xhr.setRequestHeader("Accept", "application/json");
    for (const [k, v] of Object.entries(authHeaders(token))) xhr.setRequestHeader(k, v);
    xhr.upload.onprogress = (ev) => {
      if (ev.lengthComputable && ev.total > 0) onProgress(ev.loaded / ev.total);
    };
    xhr.onload = () => {
      if (xhr.status >= 200 && xhr.status < 300) resolve(parseJson(xhr.responseText) as T);
      else reject(apiError(xhr.status, xhr.statusText, xhr.responseText));
    };
    xhr.onerror = () => reject(new ApiError({ status: 0, title: "network error", detail: "the upload did not reach the server" }));
    xhr.send(file);
  });
}

/** Upload ``file`` and open it for replay; ``onProgress`` gets the sent fraction 0..1. */
export const uploadLog = (file: File, token: string, onProgress: (fraction: number) => void) =>
  postFile<ReplayStatus>(`/api/replay/upload?name=${encodeURIComponent(file.name)}`, file, token, onProgress);

/** The last ``seconds`` s of decimated history of vehicle ``sysid`` (null: the server's default), or null
 * when that vehicle has sent no data yet (404). */
export async function fetchHistory(seconds: number, sysid: number | null): Promise<History | null> {
  const query = sysid == null ? "" : `&sysid=${sysid}`;
  try {
    return await call<History>("GET", `/api/history?seconds=${seconds}${query}`, "");
  } catch (e) {
    if (e instanceof ApiError && e.problem.status === 404) return null;
    throw e;
  }
}

/** Send a command to the vehicle (POST /api/commands): its record, state "queued"; results come in the frames. */
export const submitCommand = (request: CommandRequest, token: string) =>
  call<CommandRecord>("POST", "/api/commands", token, request);

/** The flight modes vehicle ``sysid`` offers (GET /api/modes). */
export const fetchModes = (sysid: number) => call<ModeTable>("GET", `/api/modes?sysid=${sysid}`, "");

/** The parameters of vehicle ``sysid`` whose name contains ``search`` (at most ``limit``), and the list's progress. */
export const fetchParams = (sysid: number, search: string, limit: number) =>
  call<ParamListing>("GET", `/api/params?sysid=${sysid}&search=${encodeURIComponent(search)}&limit=${limit}`, "");

/** Read the whole list of vehicle ``sysid`` again (POST /api/params/refresh). */
export const refreshParams = (sysid: number, token: string) =>
  call<unknown>("POST", "/api/params/refresh", token, { sysid });

/** Set parameter ``name`` of vehicle ``sysid`` (the user confirmed it): the set's record, state "queued". */
export const setParam = (name: string, value: number, sysid: number, token: string) =>
  call<ParamSetRecord>("PUT", `/api/params/${encodeURIComponent(name)}`, token, { value, confirm: true, sysid });

/** One set's record (GET /api/params/sets/{id}). */
export const fetchParamSet = (id: number) => call<ParamSetRecord>("GET", `/api/params/sets/${id}`, "");

/** A station-side calibration's sensor: its routes are /api/calibration/{sensor}. */
export type StationSensor = "mag" | "accel";
type StationState<S extends StationSensor> = S extends "mag" ? MagCalibration : AccelCalibration;

/** The station-side calibration of ``sensor`` of vehicle ``sysid`` (GET /api/calibration/{sensor}), or null when
 * none runs (409). */
export async function fetchStationCalibration<S extends StationSensor>(sensor: S, sysid: number):
  Promise<StationState<S> | null> {
  try {
    return await call<StationState<S>>("GET", `/api/calibration/${sensor}?sysid=${sysid}`, "");
  } catch (e) {
    if (e instanceof ApiError && e.problem.status === 409) return null;
    throw e;
  }
}

/** Start (again) collecting: the new session's state; ``extra``: e.g. the accelerometer's ``parameters`` (6, 9). */
export const startStationCalibration = <S extends StationSensor>(sensor: S, sysid: number, token: string,
  extra: Record<string, unknown> = {}) => call<StationState<S>>("POST", `/api/calibration/${sensor}`, token, { sysid, ...extra });

/** Fit what is collected now, whatever the coverage / the poses still asked for. */
export const fitStationCalibration = <S extends StationSensor>(sensor: S, sysid: number, token: string) =>
  call<StationState<S>>("POST", `/api/calibration/${sensor}/fit`, token, { sysid });

/** Accept the fit and set its parameters on the vehicle (the user confirmed it): the sets. */
export const uploadStationCalibration = (sensor: StationSensor, sysid: number, token: string) =>
  call<ParamSets>("POST", `/api/calibration/${sensor}/upload`, token, { sysid, confirm: true });

/** Set back the parameters in force when the session started (the user confirmed it): the sets. */
export const restoreStationCalibration = (sensor: StationSensor, sysid: number, token: string) =>
  call<ParamSets>("POST", `/api/calibration/${sensor}/restore`, token, { sysid, confirm: true });

/** The station's estimators use the accepted fit (``apply``), or no longer. */
export const applyStationCalibration = <S extends StationSensor>(sensor: S, sysid: number, apply: boolean,
  token: string) => call<StationState<S>>("POST", `/api/calibration/${sensor}/apply`, token, { sysid, apply });

/** End the session; nothing is uploaded. */
export const cancelStationCalibration = (sensor: StationSensor, sysid: number, token: string) =>
  call<null>("DELETE", `/api/calibration/${sensor}?sysid=${sysid}`, token);

/** The simulated vehicle the server hosts (GET /api/sim), or null when it hosts none (404). */
export async function fetchSim(): Promise<SimState | null> {
  try {
    return await call<SimState>("GET", "/api/sim", "");
  } catch (e) {
    if (e instanceof ApiError && e.problem.status === 404) return null;
    throw e;
  }
}

/** Turn the simulated vehicle through a calibration motion by itself (POST /api/sim/turn). */
export const turnSim = (motion: "mag" | "accel", token: string) =>
  call<SimState>("POST", "/api/sim/turn", token, { motion });

/** The library's flights, newest first; ``q``: only those whose vehicle, file, date, modes, notes or tags
 * contain it (searched by the server). */
export const listFlights = (q: string) =>
  call<Flight[]>("GET", `/api/flights${q ? `?q=${encodeURIComponent(q)}` : ""}`, "");

export const fetchFlight = (id: number) => call<Flight>("GET", `/api/flights/${id}`, "");

/** Change a flight's notes and/or tags: the flight. */
export const changeFlight = (id: number, change: FlightChange, token: string) =>
  call<Flight>("PATCH", `/api/flights/${id}`, token, change);

export const deleteFlight = (id: number, token: string) => call<null>("DELETE", `/api/flights/${id}`, token);

/** Upload ``file`` into the library: its import job (state "queued"; follow it with fetchImport). */
export const importFlight = (file: File, token: string, onProgress: (fraction: number) => void) =>
  postFile<ImportJob>(`/api/flights/import?name=${encodeURIComponent(file.name)}`, file, token, onProgress);

export const fetchImport = (job: number) => call<ImportJob>("GET", `/api/flights/imports/${job}`, "");

/** Series ``names`` of flight ``id`` over [t0, t1] (s, log time; null: the flight's start / end) in ``width``
 * min/max buckets. */
export function fetchSeries(id: number, names: string[], t0: number | null, t1: number | null,
  width: number): Promise<SeriesWindow> {
  const q = new URLSearchParams({ names: names.join(","), width: String(Math.round(width)) });
  if (t0 != null) q.set("t0", String(t0));
  if (t1 != null) q.set("t1", String(t1));
  return call<SeriesWindow>("GET", `/api/flights/${id}/series?${q}`, "");
}

/** The per-field problems of a 422 whose detail lists them ({field, message} each), else null. */
export function fieldProblems(e: unknown): FieldProblem[] | null {
  if (!(e instanceof ApiError) || e.problem.status !== 422) return null;
  const detail = e.problem.detail as unknown;
  return Array.isArray(detail) ? (detail as FieldProblem[]) : null;
}

/** The estimator settings form, with the defaults of flight ``id``'s vehicle type. */
export const fetchSettingsSchema = (id: number) =>
  call<SettingsSchema>("GET", `/api/estimator-settings?flight=${id}`, "");

/** Re-estimate flight ``id`` with ``settings`` (the overrides): its job (follow it with fetchRunJob). */
export const submitRun = (id: number, settings: Record<string, unknown>, token: string) =>
  call<RunJob>("POST", `/api/flights/${id}/runs`, token, { settings });

export const fetchRunJob = (job: number) => call<RunJob>("GET", `/api/flights/imports/${job}`, "");

export const listRuns = (id: number) => call<FlightRun[]>("GET", `/api/flights/${id}/runs`, "");

/** The metrics table of every run of flight ``id``. */
export const compareRuns = (id: number) => call<Comparison>("GET", `/api/flights/${id}/compare`, "");

/** Pose the review's 3D scene (PUT /api/review/scene, a change: the token): what it draws now. */
export const poseReviewScene = (request: ReviewSceneRequest, token: string) =>
  call<ReviewSceneState>("PUT", "/api/review/scene", token, request);
