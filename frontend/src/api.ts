// REST calls of the dashboard: link connect/disconnect (POST/DELETE /api/links) and the history seed.

import type { History, Problem } from "./types";

/** A failed API call, carrying the server's problem detail (status, title, detail). */
export class ApiError extends Error {
  constructor(readonly problem: Problem) {
    super(`${problem.status} ${problem.title}: ${problem.detail}`);
  }
}

async function call<T>(method: string, path: string, token: string, body?: unknown): Promise<T> {
  const headers: Record<string, string> = { Accept: "application/json" };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (token) headers.Authorization = `Bearer ${token}`;
  const resp = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const text = await resp.text();
  let json: unknown = null;
  try {
    json = text ? JSON.parse(text) : null;
  } catch {
    json = null;
  }
  if (!resp.ok) {
    const p = json as Partial<Problem> | null;
    throw new ApiError({
      status: resp.status,
      title: p?.title ?? resp.statusText,
      detail: p?.detail ?? (text || "no detail"),
    });
  }
  return json as T;
}

export const connectLink = (url: string, token: string) => call<unknown>("POST", "/api/links", token, { url });
export const disconnectLink = (token: string) => call<{ disconnected: boolean }>("DELETE", "/api/links", token);

/** The last ``seconds`` s of decimated history, or null when no vehicle has sent data yet (404). */
export async function fetchHistory(seconds: number): Promise<History | null> {
  try {
    return await call<History>("GET", `/api/history?seconds=${seconds}`, "");
  } catch (e) {
    if (e instanceof ApiError && e.problem.status === 404) return null;
    throw e;
  }
}
