// The Wingbeat dashboard: one reconnecting telemetry socket feeds the panels and the live plots;
// the link form drives POST/DELETE /api/links. The 3D scene is viser's own page in an iframe (/viser/).

import "./style.css";
import { ApiError, connectLink, disconnectLink, fetchHistory } from "./api";
import { deg } from "./format";
import { LiveChart, ONBOARD, OURS, PALETTE } from "./plots";
import { TelemetrySocket } from "./socket";
import type { History, TelemetryFrame, Vehicle } from "./types";
import { oursAltitude, renderLink, renderSocketState, renderVehicle } from "./view";

const HISTORY_SEED_S = 60;
const TOKEN_KEY = "wingbeat.token";

function byId<T extends HTMLElement>(id: string): T {
  const e = document.getElementById(id);
  if (!e) throw new Error(`dashboard element #${id} is missing`);
  return e as T;
}

const dashed = [6, 4];
const attitude = new LiveChart(byId("plot-attitude"), "Attitude", "deg", [
  { label: "roll ours", color: PALETTE[0] }, { label: "roll onboard", color: PALETTE[0], dash: dashed },
  { label: "pitch ours", color: PALETTE[2] }, { label: "pitch onboard", color: PALETTE[2], dash: dashed },
  { label: "yaw ours", color: PALETTE[3] }, { label: "yaw onboard", color: PALETTE[3], dash: dashed },
]);
const altitude = new LiveChart(byId("plot-altitude"), "Altitude", "m AMSL", [
  { label: "ours", color: OURS }, { label: "onboard", color: ONBOARD, dash: dashed },
]);
const velocity = new LiveChart(byId("plot-velocity"), "Velocity (NED)", "m/s", [
  { label: "N ours", color: PALETTE[0] }, { label: "N onboard", color: PALETTE[0], dash: dashed },
  { label: "E ours", color: PALETTE[2] }, { label: "E onboard", color: PALETTE[2], dash: dashed },
  { label: "D ours", color: PALETTE[3] }, { label: "D onboard", color: PALETTE[3], dash: dashed },
]);
const charts = [attitude, altitude, velocity];
let innovations: { chart: LiveChart; keys: string[] } | null = null;

function clearCharts(): void {
  for (const c of charts) c.clear();
  innovations?.chart.clear();
}

/** Fill the plots from the server's decimated history (after a (re)connect). */
function seed(h: History): void {
  const c = h.columns;
  const t = c.t ?? [];
  const at = (name: string, i: number) => c[name]?.[i] ?? null;
  for (let i = 0; i < t.length; i++) {
    const ti = t[i];
    if (ti == null) continue;
    attitude.push(ti, [deg(at("roll", i)), deg(at("onboard_roll", i)), deg(at("pitch", i)),
      deg(at("onboard_pitch", i)), deg(at("yaw", i)), deg(at("onboard_yaw", i))]);
    altitude.push(ti, [at("alt", i), at("onboard_alt", i)]);
    velocity.push(ti, [at("vel_n", i), null, at("vel_e", i), null, at("vel_d", i), null]);
  }
}

function plotInnovations(t: number, inn: Record<string, number | null>): void {
  const keys = Object.keys(inn).sort();
  if (!innovations || innovations.keys.join() !== keys.join()) {
    const host = byId("plot-innovations");
    host.replaceChildren();
    const chart = new LiveChart(host, "Innovations", "", keys.map((k, i) => ({ label: k, color: PALETTE[i % PALETTE.length] })));
    innovations = { chart, keys };
  }
  innovations.chart.push(t, keys.map((k) => inn[k]));
}

function plotFrame(v: Vehicle): void {
  const t = v.ours?.t;
  if (t == null) return;
  if (t < attitude.lastT - 1) clearCharts(); // a new source or a restarted vehicle: new time base
  const oe = v.ours?.euler;
  const be = v.onboard.attitude?.euler;
  attitude.push(t, [deg(oe?.[0]), deg(be?.[0]), deg(oe?.[1]), deg(be?.[1]), deg(oe?.[2]), deg(be?.[2])]);
  altitude.push(t, [oursAltitude(v), v.onboard.position?.alt ?? null]);
  const ov = v.ours?.vel_ned;
  const bv = v.onboard.position?.vel_ned;
  velocity.push(t, [ov?.[0] ?? null, bv?.[0] ?? null, ov?.[1] ?? null, bv?.[1] ?? null, ov?.[2] ?? null, bv?.[2] ?? null]);
  if (v.innovations) plotInnovations(t, v.innovations);
}

function onFrame(frame: TelemetryFrame): void {
  renderLink(frame);
  renderVehicle(frame.vehicle);
  if (frame.vehicle) plotFrame(frame.vehicle);
}

async function onOpen(): Promise<void> {
  try {
    const h = await fetchHistory(HISTORY_SEED_S);
    if (h) {
      clearCharts(); // the history covers the frames that came in while it was fetched
      seed(h);
    }
  } catch {
    // the live frames fill the plots anyway
  }
}

function setupLinkForm(): void {
  const form = byId<HTMLFormElement>("link-form");
  const url = byId<HTMLInputElement>("link-url");
  const token = byId<HTMLInputElement>("api-token");
  const error = byId("link-error");
  token.value = localStorage.getItem(TOKEN_KEY) ?? "";
  const run = async (action: () => Promise<unknown>, done: string) => {
    localStorage.setItem(TOKEN_KEY, token.value);
    error.textContent = "";
    error.dataset.kind = "";
    try {
      await action();
      error.textContent = done;
      error.dataset.kind = "ok";
    } catch (e) {
      error.textContent = e instanceof ApiError ? `${e.problem.status} ${e.problem.title}: ${e.problem.detail}` : String(e);
      error.dataset.kind = "error";
    }
  };
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    void run(() => connectLink(url.value.trim(), token.value), `connected ${url.value.trim()}`);
  });
  byId("link-disconnect").addEventListener("click", () => void run(() => disconnectLink(token.value), "disconnected"));
}

setupLinkForm();
new TelemetrySocket({ onFrame, onState: renderSocketState, onOpen: () => void onOpen() }).start();
