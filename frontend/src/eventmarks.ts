// A flight's events (backend/flights/summary.py: STATUSTEXT warnings, reboots, height-source switches) as
// marks along the review's timeline; a click on one seeks there. ``data-events`` on the container: the
// marks shown.

import type { FlightEvent } from "./types";

/** What an event says, in a few words. */
export function eventText(e: FlightEvent): string {
  if (e.kind === "text") return `${e.text ?? ""}`.trim() || "status text";
  if (e.kind === "height_source") return `height source -> ${e.to ?? "?"}`;
  return e.kind;
}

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
