// The review's 3D scene: viser's page of the flight review (/viser-review/, backend/scene/review.py) in an
// iframe, posed at the timeline's cursor by PUT /api/review/scene, its tracks coloured as the "colour by"
// select says, with the legend the server answers.
//
// Cursor moves are sent latest-wins: at most one request is in flight; moves made meanwhile only replace the
// one cursor waiting, which is sent when the answer comes. A drag never queues requests, and where it stops
// is always drawn. Answers for a flight no longer shown are dropped.
// Read from the page (tests/browser), on #review-scene-panel: data-state ("idle" | "shown" | "error"),
// data-t (s: the states sample drawn), data-t-requested, data-color-by, data-has-gps, data-sent (requests
// sent) and data-poses (the server's count of poses drawn).

import { poseReviewScene, problemText } from "./api";
import { byId } from "./dom";
import { fixed } from "./format";
import type { ReviewColorBy, ReviewSceneState } from "./types";

const SCENE_URL = "/viser-review/";

export class ReviewScene {
  private readonly panel = byId("review-scene-panel");
  private readonly frame = byId<HTMLIFrameElement>("review-scene");
  private readonly colorBy = byId<HTMLSelectElement>("review-color-by");
  private readonly legend = byId("review-scene-legend");
  private readonly status = byId("review-scene-status");
  private flight: number | null = null;
  private t: number | null = null;
  private waiting = false; // a cursor (or colouring) not sent yet
  private inFlight = false;
  private sent = 0;

  constructor(private readonly token: () => string) {
    this.colorBy.addEventListener("change", () => this.request());
  }

  /** Show flight ``id`` from its first cursor (``setTime``) on. The iframe loads on the first flight (the
   * page's viewing cookie is set by then, which a private station asks of viser's page). */
  open(id: number): void {
    if (!this.frame.getAttribute("src")) this.frame.setAttribute("src", SCENE_URL);
    this.flight = id;
    this.t = null;
    this.waiting = false;
    this.panel.dataset.state = "idle";
    delete this.panel.dataset.t;
    this.legend.replaceChildren();
    this.status.textContent = "";
  }

  /** No flight: cursors are not sent, answers still coming are dropped. */
  close(): void {
    this.flight = null;
    this.waiting = false;
  }

  /** The cursor moved to ``t`` (s, log time). */
  setTime(t: number): void {
    if (this.flight == null) return;
    this.t = t;
    this.request();
  }

  private request(): void {
    if (this.flight == null || this.t == null) return;
    this.waiting = true;
    if (!this.inFlight) void this.drain();
  }

  /** Send the waiting cursor, then the one that came meanwhile, until none waits. */
  private async drain(): Promise<void> {
    this.inFlight = true;
    try {
      while (this.waiting && this.flight != null && this.t != null) {
        this.waiting = false;
        const flight = this.flight;
        const request = { flight_id: flight, run: 0, t: this.t, color_by: this.colorBy.value as ReviewColorBy };
        this.panel.dataset.sent = String(++this.sent);
        try {
          const state = await poseReviewScene(request, this.token());
          if (flight === this.flight) this.render(state);
        } catch (e) {
          if (flight === this.flight) this.showError(problemText(e));
        }
      }
    } finally {
      this.inFlight = false;
    }
  }

  private render(s: ReviewSceneState): void {
    const d = this.panel.dataset;
    d.state = "shown";
    d.colorBy = s.color_by;
    d.hasGps = String(s.has_gps);
    d.poses = String(s.poses);
    if (s.pose) {
      d.t = String(s.pose.t);
      d.tRequested = String(s.pose.t_requested);
    }
    const title = Object.assign(document.createElement("span"), { className: "legend-title", textContent: `${s.legend_title}:` });
    this.legend.replaceChildren(title, ...s.legend.map((e) => {
      const item = Object.assign(document.createElement("span"), { className: "legend-entry" });
      const swatch = Object.assign(document.createElement("span"), { className: "legend-swatch" });
      swatch.style.background = e.color;
      item.append(swatch, e.label);
      return item;
    }));
    this.legend.dataset.entries = String(s.legend.length);
    const p = s.pose;
    const parts = p == null ? [] : [
      `t ${p.t.toFixed(2)} s`,
      p.mode ?? "mode unknown",
      p.q == null ? "our attitude not aligned yet (vehicle hidden)"
        : p.attitude_error_deg == null ? "no onboard attitude" : `ours vs onboard ${fixed(p.attitude_error_deg, 1)} deg`,
    ];
    parts.push(s.has_gps ? `GPS track: ${s.tracks.gps} fixes` : `no GPS track: ${s.gps_note ?? "none"}`);
    this.status.textContent = parts.join(" | ");
    this.status.dataset.kind = "";
  }

  private showError(text: string): void {
    this.panel.dataset.state = "error";
    this.status.textContent = `the 3D scene did not follow: ${text}`;
    this.status.dataset.kind = "error";
  }
}
