// The review's own reads (backend/api/review.py and the series route with ``run``): the map's tile source
// and tracks, the phase-averaged view, the series of a run. GETs only (no token).

import { ApiError } from "./api";
import type { FlightMapTracks, MapConfig, PhaseView, Problem, SeriesWindow } from "./types";

export type { FlightMapTracks, MapConfig, MapTrack, PhaseBins, PhaseView } from "./types";

/** A series window of a run, with the names absent from its tables (each with why). */
export type RunSeriesWindow = SeriesWindow;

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
