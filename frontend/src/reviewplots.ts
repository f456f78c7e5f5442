// The review's plots of one flight, fed by GET /api/flights/{id}/series at each plot's pixel width: attitude
// ours vs onboard (yaw arrives unwrapped), the attitude error, altitude ours vs onboard and velocity NED.
// Zooming one plot zooms them all: each shows the new window at once from the data it holds, then asks the
// server for that window at full resolution (responses of an older zoom are dropped). A double click zooms
// back out to the whole flight; a plot resized asks again at its new width.

import { fetchSeries, problemText } from "./api";
import { BandChart, type BandSeries } from "./bandchart";
import { byId } from "./dom";
import { ONBOARD, OURS, PALETTE } from "./plots";

const dashed = [6, 4];
const RESIZE_DELAY_MS = 300; // a resize settles this long before the series are asked again

/** Ours (solid) and onboard (dashed) of each ``[label, series name, colour]``. */
function oursVsOnboard(parts: [string, string, string][]): BandSeries[] {
  return parts.flatMap(([label, name, color]) => [
    { label: `${label} ours`, name, color },
    { label: `${label} onboard`, name: `onboard_${name}`, color, dash: dashed },
  ]);
}

/** The time span (s, log time) of a flight's series. */
export interface Span {
  t0: number;
  t1: number;
}

export class ReviewPlots {
  private readonly charts: BandChart[];
  private flight: number | null = null;
  private extent: Span | null = null;
  private window: Span | null = null; // the zoom shown; null: the whole flight
  private resizeTimer: number | undefined;
  private seq = 0; // the current load or zoom; older responses are dropped

  /** ``onError``: a failed series request's text. */
  constructor(private readonly onError: (text: string) => void) {
    const zoom = {
      onZoom: (t0: number, t1: number) => void this.zoom(t0, t1),
      onReset: () => void this.resetZoom(),
      onResize: () => this.resized(),
    };
    this.charts = [
      new BandChart(byId("review-plot-attitude"), "Attitude: ours vs onboard", "deg", oursVsOnboard([
        ["roll", "roll", PALETTE[0]], ["pitch", "pitch", PALETTE[2]], ["yaw (unwrapped)", "yaw", PALETTE[3]],
      ]), zoom),
      new BandChart(byId("review-plot-attitude-error"), "Attitude error (ours vs onboard)", "deg", [
        { label: "error", name: "attitude_error", color: PALETTE[3] },
      ], zoom),
      new BandChart(byId("review-plot-altitude"), "Altitude (up, about the first GPS fix)", "m", [
        { label: "ours", name: "alt", color: OURS }, { label: "onboard", name: "onboard_alt", color: ONBOARD, dash: dashed },
      ], zoom),
      new BandChart(byId("review-plot-velocity"), "Velocity (NED)", "m/s", oursVsOnboard([
        ["N", "vel_n", PALETTE[0]], ["E", "vel_e", PALETTE[2]], ["D", "vel_d", PALETTE[3]],
      ]), zoom),
    ];
  }

  /** No flight: every plot empty, answers still coming dropped. */
  clear(): void {
    this.flight = null;
    this.extent = null;
    this.window = null;
    this.seq++;
    for (const c of this.charts) c.clear();
  }

  /** Show flight ``id`` whole; its time span (null when its series could not be read). */
  async load(id: number): Promise<Span | null> {
    this.clear();
    this.flight = id;
    const windows = await this.fetchAll(null, null);
    const first = windows?.[0];
    if (first) this.extent = { t0: first.t0, t1: first.t1 };
    return this.extent;
  }

  /** Every plot shows [t0, t1] (s), then that window's data at full resolution. */
  async zoom(t0: number, t1: number): Promise<void> {
    this.window = { t0, t1 };
    for (const c of this.charts) c.setX(t0, t1);
    await this.fetchAll(t0, t1);
  }

  /** Back to the whole flight. */
  async resetZoom(): Promise<void> {
    if (this.extent) await this.zoom(this.extent.t0, this.extent.t1);
  }

  /** The cursor of every plot at ``t`` (s). */
  setCursor(t: number): void {
    for (const c of this.charts) c.setCursor(t);
  }

  /** Ask again, at the new widths, once resizing settles (unless every plot holds data of its width). */
  private resized(): void {
    clearTimeout(this.resizeTimer);
    this.resizeTimer = window.setTimeout(() => {
      if (this.extent == null || this.charts.every((c) => c.sized)) return;
      void this.fetchAll(this.window?.t0 ?? null, this.window?.t1 ?? null);
    }, RESIZE_DELAY_MS);
  }

  /** Each plot's series over [t0, t1] (null: the flight's ends) at its width, shown unless a newer load or
   * zoom began meanwhile; the windows, or null when dropped or failed. */
  private async fetchAll(t0: number | null, t1: number | null) {
    const id = this.flight;
    if (id == null) return null;
    const seq = ++this.seq;
    try {
      const windows = await Promise.all(this.charts.map((c) => {
        const width = c.buckets;
        return fetchSeries(id, c.series.map((s) => s.name), t0, t1, width).then((w) => ({ w, width }));
      }));
      if (seq !== this.seq) return null;
      windows.forEach(({ w, width }, i) => this.charts[i].setWindow(w, width));
      return windows.map(({ w }) => w);
    } catch (e) {
      if (seq === this.seq) this.onError(problemText(e));
      return null;
    }
  }
}
