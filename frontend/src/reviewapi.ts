// The review's own reads (backend/api/review.py and the series route with ``run``): the map's tile source
// and tracks, the phase-averaged view, the series of a run. GETs only (no token).

import { ApiError } from "./api";
import type { Problem, SeriesWindow } from "./types";

/** GET /api/review/map. */
export interface MapConfig {
  tiles_url: string | null;
  attribution: string;
}

/** One track of GET /api/flights/{id}/track: t (s, log time) and lat / lon (deg). */
export interface MapTrack {
  t: number[];
  lat: number[];
  lon: number[];
}

/** GET /api/flights/{id}/track. */
export interface FlightMapTracks {
  flight_id: number;
  run: number;
  origin_lla: number[] | null;
  tracks: Record<"ours" | "onboard" | "gps", MapTrack>;
  note: string | null;
}

/** A quantity binned by flap phase. */
export interface PhaseBins {
  mean: (number | null)[];
  std: (number | null)[];
  count: number[];
}

/** GET /api/flights/{id}/phase (backend/flights/phase.py). */
export interface PhaseView {
  flight_id: number;
  run: number;
  t0: number;
  t1: number;
  bins: number;
  phase_deg: number[];
  source: "baro" | "gps" | null;
  freq_hz: number | null;
  amplitude_m: number | null;
  samples: number;
  estimate_samples: number;
  fuselage: PhaseBins;
  estimate: PhaseBins;
  residual: PhaseBins;
  note: string | null;
}

/** A series window with the names absent from the run's tables (each with why). */
export type RunSeriesWindow = SeriesWindow & { absent?: Record<string, string> };

async function get<T>(path: string): Promise<T> {
  const resp = await fetch(path, { headers: { Accept: "application/json" } });
  const text = await resp.text();
  let body: unknown = null;
  try {
    body = text ? JSON.parse(text) : null;
  } catch {
    body = null;
  }
  if (!resp.ok) {
    const p = body as Partial<Problem> | null;
    throw new ApiError({ status: resp.status, title: p?.title ?? resp.statusText, detail: p?.detail ?? (text || "no detail") });
  }
  return body as T;
}

function query(params: Record<string, string | number | null | undefined>): string {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) if (v != null) q.set(k, String(v));
  return q.toString();
}

export const fetchMapConfig = () => get<MapConfig>("/api/review/map");

export const fetchTracks = (id: number, run = 0, points = 2000) =>
  get<FlightMapTracks>(`/api/flights/${id}/track?${query({ run, points })}`);

export const fetchPhase = (id: number, t0: number | null, t1: number | null, run = 0, bins = 36) =>
  get<PhaseView>(`/api/flights/${id}/phase?${query({ t0, t1, run, bins })}`);

/** ``names`` of run ``run`` over [t0, t1] (null: the flight's ends) in ``width`` min/max buckets. */
export const fetchRunSeries = (id: number, names: string[], t0: number | null, t1: number | null, width: number,
  run = 0) => get<RunSeriesWindow>(`/api/flights/${id}/series?${query({ names: names.join(","), t0, t1,
  width: Math.round(width), run })}`);
