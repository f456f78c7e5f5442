// One flight's review (#/flights/<id>): its summary, the timeline with the flight's events marked and the
// plots, the plots' cursors and the 3D scene's pose at the timeline's time; its re-estimation and the
// comparison of its runs.

import { fetchFlight, problemText } from "./api";
import { byId } from "./dom";
import { markEvents, markModes } from "./eventmarks";
import { flightFields, tagsText } from "./flightformat";
import { fixed } from "./format";
import { Reestimate } from "./reestimate";
import { ReviewMap } from "./reviewmap";
import { ReviewPlots } from "./reviewplots";
import { ReviewScene } from "./reviewscene";
import { Timeline } from "./timeline";
import type { Flight } from "./types";

export class FlightReview {
  private readonly root = byId("review-view");
  private readonly title = byId("review-title");
  private readonly summary = byId("review-summary");
  private readonly error = byId("review-error");
  private readonly plots = new ReviewPlots((text) => this.showError(text));
  private readonly map = new ReviewMap(byId("review-map"), byId("review-map-note"));
  private scene: ReviewScene | null = null; // (made in the constructor; the timeline calls back at once)
  private readonly timeline = new Timeline((t) => {
    this.plots.setCursor(t);
    this.map.setCursor(t);
    this.scene?.setTime(t);
  });
  private readonly reestimate: Reestimate;
  private opened = 0; // the latest open(); an older one's answers are dropped

  constructor(token: () => string) {
    this.reestimate = new Reestimate(token);
    this.scene = new ReviewScene(token);
    byId("review-zoom-reset").addEventListener("click", () => void this.plots.resetZoom());
  }

  /** Show flight ``id``: ``data-state`` on #review-view goes "loading", then "ready" or "error". */
  async open(id: number): Promise<void> {
    const opened = ++this.opened;
    this.root.dataset.flightId = String(id);
    this.root.dataset.state = "loading";
    this.showError("");
    this.title.textContent = `flight ${id}`;
    this.summary.replaceChildren();
    byId("review-events").replaceChildren();
    byId("review-modes").replaceChildren();
    this.plots.clear();
    this.map.close();
    this.scene?.close();
    this.timeline.setRange(0, 0); // (stops playing)
    try {
      const flight = await fetchFlight(id);
      if (opened !== this.opened) return;
      this.renderSummary(flight);
      void this.reestimate.open(id);
      void this.map.open(id);
      const span = await this.plots.load(id);
      if (opened !== this.opened) return;
      if (span == null) throw new Error(`flight ${id} has no series to plot`);
      this.scene?.open(id);
      this.timeline.setRange(span.t0, span.t1); // (the scene is posed at the start)
      markEvents(byId("review-events"), flight.events, span.t0, span.t1, (t) => this.timeline.seek(t));
      markModes(byId("review-modes"), flight.modes ?? [], span.t0, span.t1, (t) => this.timeline.seek(t));
      this.root.dataset.state = "ready";
    } catch (e) {
      if (opened !== this.opened) return;
      this.showError(problemText(e));
      this.root.dataset.state = "error";
    }
  }

  /** Leaving the review: playing stops. */
  close(): void {
    this.timeline.pause();
  }

  private renderSummary(f: Flight): void {
    this.title.textContent = `flight ${f.id}: ${f.original_name}`;
    const modes = (f.modes ?? []).map((m) => String(m.mode ?? "?"));
    const fields: Record<string, string> = {
      ...flightFields(f),
      "max altitude AMSL": f.max_alt_amsl_m == null ? "-" : `${fixed(f.max_alt_amsl_m, 1)} m`,
      "GPS fixes": String(f.gps_fixes),
      format: `${f.format}${f.compressed ? " (gzip)" : ""}, ${(f.size_bytes / 1e6).toFixed(2)} MB`,
      modes: modes.length ? [...new Set(modes)].join(", ") : "-",
      events: String(f.events.length),
      tags: tagsText(f.tags) || "-",
      notes: f.notes || "-",
    };
    this.summary.replaceChildren(...Object.entries(fields).flatMap(([k, v]) => [
      Object.assign(document.createElement("dt"), { textContent: k }),
      Object.assign(document.createElement("dd"), { textContent: v }),
    ]));
  }

  private showError(text: string): void {
    this.error.textContent = text;
    this.error.dataset.kind = text ? "error" : "";
  }
}
