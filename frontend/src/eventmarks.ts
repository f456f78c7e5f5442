// A flight's events (backend/flights/summary.py: STATUSTEXT warnings, reboots, height-source switches, arming)
// as marks along the review's timeline, and its modes as bands under it; a click on one seeks there. ``data-events`` on the container: the
// marks shown.

import type { FlightEvent, FlightMode } from "./types";

/** What an event says, in a few words. */
export function eventText(e: FlightEvent): string {
  if (e.kind === "text") return `${e.text ?? ""}`.trim() || "status text";
  if (e.kind === "height_source") return `height source -> ${e.to ?? "?"}`;
  return e.kind;
}

/** The modes flown as coloured bands over [t0, t1] (s) in ``box``, each named in its title and text;
 * ``data-modes`` on the box: the bands shown. A click on a band seeks to its start. */
export function markModes(box: HTMLElement, modes: FlightMode[], t0: number, t1: number,
  seek: (t: number) => void): void {
  const inside = t1 > t0 ? modes.filter((m) => m.end >= t0 && m.start <= t1) : [];
  const names = [...new Set(inside.map((m) => m.mode))];
  box.replaceChildren(...inside.map((m) => {
    const band = Object.assign(document.createElement("button"), { type: "button", className: "mode-band" });
    const a = Math.max(m.start, t0), b = Math.min(m.end, t1);
    band.style.left = `${((a - t0) / (t1 - t0)) * 100}%`;
    band.style.width = `${((b - a) / (t1 - t0)) * 100}%`;
    band.style.background = MODE_COLOURS[names.indexOf(m.mode) % MODE_COLOURS.length];
    band.dataset.mode = m.mode;
    band.textContent = m.mode;
    band.title = `${m.mode}: ${m.start.toFixed(1)}-${m.end.toFixed(1)} s (${m.duration_s.toFixed(1)} s)`;
    band.addEventListener("click", () => seek(m.start));
    return band;
  }));
  box.dataset.modes = String(inside.length);
}

const MODE_COLOURS = ["#cfe2f3", "#d9ead3", "#fce5cd", "#ead1dc", "#fff2cc", "#d0e0e3", "#e6d5f5", "#f4cccc"];

/** Put a mark for each of ``events`` inside [t0, t1] (s) in ``box``; ``seek(t)`` on a click. */
export function markEvents(box: HTMLElement, events: FlightEvent[], t0: number, t1: number,
  seek: (t: number) => void): void {
  const inside = t1 > t0 ? events.filter((e) => e.t >= t0 && e.t <= t1) : [];
  box.replaceChildren(...inside.map((e) => {
    const mark = Object.assign(document.createElement("button"), { type: "button", className: "event-mark" });
    mark.style.left = `${((e.t - t0) / (t1 - t0)) * 100}%`;
    mark.dataset.kind = e.kind;
    mark.dataset.t = String(e.t);
    mark.title = `${e.t.toFixed(1)} s: ${eventText(e)}`;
    mark.setAttribute("aria-label", mark.title);
    mark.addEventListener("click", () => seek(e.t));
    return mark;
  }));
  box.dataset.events = String(inside.length);
}
