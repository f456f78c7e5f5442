// Rendering a telemetry frame into the page (stable element ids, used by tests/browser).

import { renderGyroBias } from "./bias";
import { byId } from "./dom";
import { deg, fixed } from "./format";
import type { LinkSourceHealth, StreamStatus, TelemetryFrame, Vec3, Vehicle } from "./types";

/** Cross-check angle (deg) above which the cross-check shows the warning colour. */
export const CROSSCHECK_WARN_DEG = 5;


function setText(id: string, text: string): void {
  const e = byId(id);
  if (e.textContent !== text) e.textContent = text;
}

/** Replace the items of list ``id`` with ``lines`` (only when they changed). */
function setLines(id: string, lines: string[]): void {
  const list = byId(id);
  const joined = lines.join("\n");
  if (list.dataset.lines === joined) return;
  list.dataset.lines = joined;
  list.replaceChildren(...lines.map((l) => Object.assign(document.createElement("li"), { textContent: l })));
}

/** One stream as people read it: "HIGHRES_IMU 34.5 Hz (granted 33.6 of 200)". */
export function streamLine(s: StreamStatus): string {
  const asked = s.state === "granted" ? `granted ${fixed(s.granted_hz, 1)} of ${fixed(s.wanted_hz, 0)}`
    : s.state === "refused" ? `refused down to ${fixed(s.asked_hz, 1)}` : s.state.replace("_", " ");
  return `${s.name} ${fixed(s.rate_hz, 1)} Hz (${asked})`;
}

/** Our altitude (m AMSL) from the origin altitude and the NED down position. */
export function oursAltitude(v: Vehicle): number | null {
  const o = v.ours;
  const h0 = o?.origin_lla?.[2];
  const d = o?.pos_ned?.[2];
  return h0 == null || d == null ? null : h0 - d;
}

function component(v: Vec3 | null | undefined, i: number): number | null {
  return v?.[i] ?? null;
}

export function renderLink(frame: TelemetryFrame): void {
  const link = frame.link;
  const src: LinkSourceHealth | null = link?.source ?? null;
  const state = link == null ? "none" : (src?.state ?? (link.kind === "log" ? "replay" : "unknown"));
  const pill = byId("link-state");
  pill.dataset.state = state;
  setText("link-state", state);
  setText("link-target", link ? `${link.kind} ${link.target}` : "-");
  setText("msg-rate", fixed(src?.messages_per_s, 0));
  setText("loss", src?.loss_fraction == null ? "-" : `${(src.loss_fraction * 100).toFixed(2)} %`);
  setText("crc-errors", src?.crc_errors == null ? "-" : String(src.crc_errors));
  setText("heartbeat-age", src?.last_heartbeat_age_s == null ? "-" : `${src.last_heartbeat_age_s.toFixed(1)} s`);
  setText("ws-dropped", String(frame.dropped));
  setText("link-reopens", src?.reopens == null ? "-" : String(src.reopens));
  setText("link-closed-reason", src?.link_error ? `closed: ${src.link_error}; reopening` : "");
  renderLinkGuard(src);
  const sysid = frame.vehicle?.sysid;
  const streams = sysid == null ? [] : (src?.streams?.[String(sysid)] ?? []);
  setLines("stream-rates", streams.map(streamLine));
}

/** Who the link listens to: each vehicle's address, signing, and what it ignores (with the reason). */
function renderLinkGuard(src: LinkSourceHealth | null): void {
  const locked = Object.entries(src?.locked ?? {}).map(([sysid, at]) => `${sysid} @ ${at}`);
  setText("link-locked", locked.length ? locked.join(", ") : "-");
  const rejects = src?.signature_rejects ?? 0;
  setText("link-signing", src?.signing == null ? "-" : src.signing ? `on (${rejects} rejected)` : "off");
  const ignored = (src?.foreign ?? []).map((f) =>
    `ignored ${f.address}: ${f.datagrams} datagrams` + (f.claimed_sysid == null ? "" : `, says sysid ${f.claimed_sysid}`));
  if (src?.foreign_other) ignored.push(`ignored ${src.foreign_other} datagrams from other senders`);
  if (src?.not_allowed) ignored.push(`ignored ${src.not_allowed} messages of system ids not allowed`);
  if (src?.failures) ignored.push(`the link failed ${src.failures} times and was restarted`);
  setLines("link-ignored", ignored);
  byId("link-ignored").hidden = ignored.length === 0;
  renderRecording(src);
}

/** Where the live session is recorded, or why it is not (any more). */
function renderRecording(src: LinkSourceHealth | null): void {
  const rec = src?.recording ?? null;
  const el = byId("link-recording");
  el.dataset.state = rec?.state ?? (src?.connected == null ? "" : "off");
  if (rec == null) {
    setText("link-recording", src?.connected == null ? "-" : "off");
    return;
  }
  const name = rec.file.split("/").pop() ?? rec.file;
  const size = `${(rec.bytes / 2 ** 20).toFixed(1)} MiB`;
  const lost = rec.lost ? `, ${rec.lost} packets not recorded` : "";
  setText("link-recording", rec.state === "stopped" ? `stopped: ${rec.reason ?? "unknown"} (${name}, ${size}${lost})`
    : `${name}, ${rec.packets} packets, ${size}`);
  el.title = rec.file;
}

export function renderVehicle(v: Vehicle | null): void {
  const hb = v?.heartbeat ?? null;
  setText("sysid", v ? String(v.sysid) : "-");
  setText("mode", hb ? (hb.initialising ? `${hb.mode}, booting` : hb.mode) : "-");
  byId("mode").dataset.initialising = hb ? String(hb.initialising) : "";
  setText("armed", hb ? (hb.armed ? "ARMED" : "disarmed") : "-");
  byId("armed").dataset.armed = hb ? String(hb.armed) : "";
  const hs = v?.height_source ?? "-";
  setText("height-source", hs);
  byId("height-source").dataset.source = hs;
  const f = v?.ours?.wingbeat_freq;
  setText("wingbeat-freq", f == null ? "-" : `${f.toFixed(2)} Hz`);
  renderGyroBias(v?.ours);
  setText("vehicle-time", v?.ours?.t == null ? "-" : `${v.ours.t.toFixed(2)} s`);

  const ours = v?.ours?.euler;
  const onboard = v?.onboard.attitude?.euler;
  ["roll", "pitch", "yaw"].forEach((name, i) => {
    setText(`${name}-ours`, fixed(deg(component(ours, i)), 2));
    setText(`${name}-onboard`, fixed(deg(component(onboard, i)), 2));
  });
  setText("alt-ours", v ? fixed(oursAltitude(v), 2) : "-");
  setText("alt-onboard", fixed(v?.onboard.position?.alt, 2));
  ["vn", "ve", "vd"].forEach((name, i) => {
    setText(`${name}-ours`, fixed(component(v?.ours?.vel_ned, i), 2));
    setText(`${name}-onboard`, fixed(component(v?.onboard.position?.vel_ned, i), 2));
  });

  const cc = v?.crosscheck_deg ?? null;
  const ccEl = byId("crosscheck");
  ccEl.dataset.level = cc == null ? "none" : cc > CROSSCHECK_WARN_DEG ? "warn" : "ok";
  setText("crosscheck", cc == null ? "-" : `${cc.toFixed(2)} deg`);
  ccEl.title = `warning above ${CROSSCHECK_WARN_DEG} deg between our attitude and the onboard one`;

  setLines("status-log", (v?.status ?? []).slice(-5).map((s) => `${s.t.toFixed(1)} s [${s.severity}] ${s.text}`));
  const warnings = v?.warnings ?? [];
  setLines("input-warnings", warnings);
  byId("input-warnings").hidden = warnings.length === 0;
}

export function renderSocketState(state: string, retryInMs?: number): void {
  const e = byId("ws-state");
  e.dataset.state = state;
  if (state === "closed") {
    // the server is unreachable: the last link state it sent is stale
    byId("link-state").dataset.state = "lost";
    setText("link-state", "no server");
  }
  setText("ws-state", state === "closed" && retryInMs != null ? `offline, retry in ${(retryInMs / 1000).toFixed(1)} s` : state === "open" ? "live" : state);
}
