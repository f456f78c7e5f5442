// The review's plots of one flight, fed by GET /api/flights/{id}/series at each plot's pixel width: attitude
// ours vs onboard vs truth (yaw arrives unwrapped), the attitude error, position N/E (with the GPS fixes),
// velocity NED, altitude by source (ours, onboard, GPS, baro, truth), the position filter's innovations and
// test ratios per fused component, the wingbeat frequency, and the phase-averaged view over one wingbeat
// (./reviewphase.ts). Names a flight has no table for (a log without truth, a flight imported before the
// derived tables) are left empty and listed in the chart's ``data-absent``.
// Zooming one plot zooms them all: each shows the new window at once from the data it holds, then asks the
// server for that window at full resolution (responses of an older zoom are dropped). A double click zooms
// back out to the whole flight; a plot resized asks again at its new width.
// Runs of the flight chosen under "Overlay runs" add each run's own estimate (``perRun`` series) to every
// plot, dotted, named "<label> run N" (series ``name@N``).

import { listRuns, problemText } from "./api";
import { BandChart, type BandSeries } from "./bandchart";
import { byId } from "./dom";
import { ONBOARD, OURS, PALETTE } from "./plots";
import { type RunSeriesWindow, fetchRunSeries } from "./reviewapi";
import { PhasePlot } from "./reviewphase";
import type { FlightRun } from "./types";

const dashed = [6, 4];
const dotted = [2, 3];
const TRUTH = "#333333";
const RESIZE_DELAY_MS = 300; // a resize settles this long before the series are asked again
const OVERLAY_COLORS = ["#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"];
const COMPONENTS: [string, string][] = [["gps N", "gps_n"], ["gps E", "gps_e"], ["gps D", "gps_d"],
  ["gps vD", "gps_vd"], ["baro", "baro"]];

/** A plotted series; ``perRun``: a run's own estimate (overlaid for each run chosen). */
interface PlotSeries extends BandSeries {
  perRun?: boolean;
}

interface ChartSpec {
  id: string;
  title: string;
  unit: string;
  series: PlotSeries[];
}

/** Ours (solid, per run), onboard (dashed) and, with ``truth``, truth (dotted) of each ``[label, name, colour]``. */
function oursVsOnboard(parts: [string, string, string][], truth = false): PlotSeries[] {
  return parts.flatMap(([label, name, color]) => [
    { label: `${label} ours`, name, color, perRun: true },
    { label: `${label} onboard`, name: `onboard_${name}`, color, dash: dashed },
    ...(truth ? [{ label: `${label} truth`, name: `truth_${name}`, color: TRUTH, dash: dotted }] : []),
  ]);
}

const CHARTS: ChartSpec[] = [
  { id: "review-plot-attitude", title: "Attitude: ours vs onboard vs truth", unit: "deg", series: oursVsOnboard([
    ["roll", "roll", PALETTE[0]], ["pitch", "pitch", PALETTE[2]], ["yaw (unwrapped)", "yaw", PALETTE[3]],
  ], true) },
  { id: "review-plot-attitude-error", title: "Attitude error (ours vs onboard, ours vs truth)", unit: "deg", series: [
    { label: "vs onboard", name: "attitude_error", color: PALETTE[3], perRun: true },
    { label: "vs truth", name: "truth_attitude_error", color: TRUTH, dash: dotted, perRun: true },
  ] },
  { id: "review-plot-position", title: "Position N / E (about the first GPS fix)", unit: "m", series: [
    ...oursVsOnboard([["N", "pos_n", PALETTE[0]], ["E", "pos_e", PALETTE[2]]]),
    { label: "N GPS", name: "gps_pos_n", color: PALETTE[4], sparse: true },
    { label: "E GPS", name: "gps_pos_e", color: PALETTE[5], sparse: true },
  ] },
  { id: "review-plot-velocity", title: "Velocity (NED)", unit: "m/s", series: oursVsOnboard([
    ["N", "vel_n", PALETTE[0]], ["E", "vel_e", PALETTE[2]], ["D", "vel_d", PALETTE[3]],
  ]) },
  { id: "review-plot-altitude", title: "Altitude by source (up, about the first GPS fix)", unit: "m", series: [
    { label: "ours", name: "alt", color: OURS, perRun: true },
    { label: "onboard", name: "onboard_alt", color: ONBOARD, dash: dashed },
    { label: "GPS", name: "alt_gps", color: PALETTE[2], sparse: true },
    { label: "baro", name: "alt_baro", color: PALETTE[4], sparse: true },
    { label: "truth", name: "truth_alt", color: TRUTH, dash: dotted },
  ] },
  { id: "review-plot-innovations", title: "Innovations (position filter, per fused component)", unit: "m, m/s",
    series: COMPONENTS.map(([label, c], i) => ({ label, name: `innov_${c}`, color: PALETTE[i], sparse: true, perRun: true })) },
  { id: "review-plot-test-ratios", title: "Test ratios (NIS / gate²: rejected above 1)", unit: "ratio",
    series: COMPONENTS.map(([label, c], i) => ({ label, name: `test_ratio_${c}`, color: PALETTE[i], sparse: true, perRun: true })) },
  { id: "review-plot-wingbeat", title: "Wingbeat frequency (while locked)", unit: "Hz", series: [
    { label: "wingbeat", name: "wingbeat_hz", color: PALETTE[6], perRun: true },
  ] },
];

/** The chart's element: the page's own, else one made in the plots panel (in CHARTS' order). */
function chartElement(id: string): HTMLElement {
  const found = document.getElementById(id);
  if (found) return found;
  const el = Object.assign(document.createElement("div"), { id, className: "plot" });
  byId("review-plots").append(el);
  return el;
}

/** ``extra``'s columns added to ``into`` (their times merged: the union, null where a column has none). */
export function mergeWindows(into: RunSeriesWindow, extra: RunSeriesWindow): RunSeriesWindow {
  const absent = { ...(into.absent ?? {}), ...(extra.absent ?? {}) };
  if (into.t.length === extra.t.length && into.t.every((v, i) => v === extra.t[i])) {
    return { ...into, columns: { ...into.columns, ...extra.columns }, absent };
  }
  const t = [...new Set([...into.t, ...extra.t])].sort((a, b) => a - b);
  const at = new Map(t.map((v, i) => [v, i]));
  const spread = (w: RunSeriesWindow) => Object.fromEntries(Object.entries(w.columns).map(([name, c]) => {
    const min: (number | null)[] = t.map(() => null);
    const max: (number | null)[] = t.map(() => null);
    w.t.forEach((v, i) => {
      const k = at.get(v)!;
      min[k] = c.min[i];
      max[k] = c.max[i];
    });
    return [name, { min, max }];
  }));
  return { t0: into.t0, t1: into.t1, t, columns: { ...spread(into), ...spread(extra) }, absent };
}

/** The time span (s, log time) of a flight's series. */
export interface Span {
  t0: number;
  t1: number;
}

export class ReviewPlots {
  private charts: BandChart[] = [];
  private readonly phase = new PhasePlot(chartElement("review-plot-phase"));
  private readonly overlayBox = byId("review-overlay");
  private readonly overlayList = byId("review-overlay-runs");
  private readonly absentNote = Object.assign(document.createElement("p"), { id: "review-plots-note", className: "review-plots-note" });
  private flight: number | null = null;
  private extent: Span | null = null;
  private window: Span | null = null; // the zoom shown; null: the whole flight
  private overlays: number[] = []; // runs overlaid
  private resizeTimer: number | undefined;
  private seq = 0; // the current load or zoom; older responses are dropped

  /** ``onError``: a failed series request's text. */
  constructor(private readonly onError: (text: string) => void) {
    this.build();
    this.overlayBox.after(this.absentNote);
    this.overlayBox.addEventListener("toggle", () => {
      if ((this.overlayBox as HTMLDetailsElement).open) void this.refreshRuns();
    });
  }

  /** The charts for the overlays chosen (made anew: uPlot's series are fixed at creation). */
  private build(): void {
    const handlers = {
      onZoom: (t0: number, t1: number) => void this.zoom(t0, t1),
      onReset: () => void this.resetZoom(),
      onResize: () => this.resized(),
    };
    for (const c of this.charts) c.destroy();
    for (const spec of CHARTS) chartElement(spec.id).replaceChildren();
    this.charts = CHARTS.map((spec) => {
      const extra = this.overlays.flatMap((run, k) => spec.series.filter((s) => s.perRun).map((s) => ({
        ...s, label: `${s.label} run ${run}`, name: `${s.name}@${run}`, color: OVERLAY_COLORS[k % OVERLAY_COLORS.length],
        dash: dotted, perRun: false,
      })));
      return new BandChart(chartElement(spec.id), spec.title, spec.unit, [...spec.series, ...extra], handlers);
    });
    this.phase.resetSize();
  }

  /** No flight: every plot empty, answers still coming dropped. */
  clear(): void {
    this.flight = null;
    this.extent = null;
    this.window = null;
    this.seq++;
    if (this.overlays.length) {
      this.overlays = [];
      this.build();
    }
    for (const c of this.charts) c.clear();
    this.phase.clear();
    this.absentNote.textContent = "";
    this.overlayList.replaceChildren();
    this.overlayBox.dataset.overlaid = "";
  }

  /** Show flight ``id`` whole; its time span (null when its series could not be read). */
  async load(id: number): Promise<Span | null> {
    this.clear();
    this.flight = id;
    void this.refreshRuns();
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

  /** Overlay runs ``runs`` (ids other than 0) on every plot. */
  async setOverlays(runs: number[]): Promise<void> {
    this.overlays = runs.filter((r) => r !== 0);
    this.overlayBox.dataset.overlaid = this.overlays.join(",");
    for (const box of this.overlayList.querySelectorAll<HTMLInputElement>("input[type=checkbox]")) {
      box.checked = this.overlays.includes(Number(box.value));
    }
    this.build();
    if (this.flight != null && this.extent != null) {
      if (this.window) for (const c of this.charts) c.setX(this.window.t0, this.window.t1);
      await this.fetchAll(this.window?.t0 ?? null, this.window?.t1 ?? null);
    }
  }

  /** The runs of the flight that can be overlaid (done re-estimations), as checkboxes. */
  private async refreshRuns(): Promise<void> {
    const id = this.flight;
    if (id == null) return;
    let runs: FlightRun[];
    try {
      runs = await listRuns(id);
    } catch {
      return;
    }
    if (id !== this.flight) return;
    const done = runs.filter((r) => r.id !== 0 && r.state === "done");
    const items = done.map((r) => {
      const box = Object.assign(document.createElement("input"), { type: "checkbox", value: String(r.id),
        checked: this.overlays.includes(r.id) });
      box.dataset.run = String(r.id);
      box.addEventListener("change", () => {
        const chosen = [...this.overlayList.querySelectorAll<HTMLInputElement>("input:checked")].map((b) => Number(b.value));
        void this.setOverlays(chosen);
      });
      const label = document.createElement("label");
      label.append(box, ` run ${r.id}`);
      return label;
    });
    this.overlayList.replaceChildren(...(items.length ? items
      : [Object.assign(document.createElement("span"), { textContent: "no re-estimation of this flight yet" })]));
  }

  /** Under the controls: how many series this flight lacks, by reason (a flight imported before the derived
   * tables, a log without truth, a run without the periodic correction). */
  private sayAbsent(windows: RunSeriesWindow[]): void {
    const byReason = new Map<string, Set<string>>();
    for (const w of windows) {
      for (const [name, why] of Object.entries(w.absent ?? {})) {
        if (!byReason.has(why)) byReason.set(why, new Set());
        byReason.get(why)!.add(name);
      }
    }
    this.absentNote.textContent = [...byReason].map(([why, names]) =>
      `${names.size} series not shown (${[...names].slice(0, 3).join(", ")}${names.size > 3 ? ", ..." : ""}): ${why}.`).join(" ");
  }

  /** Ask again, at the new widths, once resizing settles (unless every plot holds data of its width). */
  private resized(): void {
    clearTimeout(this.resizeTimer);
    this.resizeTimer = window.setTimeout(() => {
      if (this.extent == null || this.charts.every((c) => c.sized)) return;
      void this.fetchAll(this.window?.t0 ?? null, this.window?.t1 ?? null);
    }, RESIZE_DELAY_MS);
  }

  /** One chart's window: run 0's series and each overlaid run's own (renamed ``name@run``), merged. */
  private async chartWindow(id: number, spec: ChartSpec, t0: number | null, t1: number | null,
    width: number): Promise<RunSeriesWindow> {
    const own = spec.series.map((s) => s.name);
    const perRun = spec.series.filter((s) => s.perRun).map((s) => s.name);
    const [base, ...runs] = await Promise.all([
      fetchRunSeries(id, own, t0, t1, width, 0),
      ...this.overlays.map((run) => fetchRunSeries(id, perRun, t0, t1, width, run)),
    ]);
    return runs.reduce((w, r, k) => {
      const run = this.overlays[k];
      const rename = (o: Record<string, unknown>) => Object.fromEntries(Object.entries(o).map(([n, v]) => [`${n}@${run}`, v]));
      return mergeWindows(w, { ...r, columns: rename(r.columns) as RunSeriesWindow["columns"],
        absent: rename(r.absent ?? {}) as Record<string, string> });
    }, base);
  }

  /** Each plot's series over [t0, t1] (null: the flight's ends) at its width, shown unless a newer load or
   * zoom began meanwhile; the windows, or null when dropped or failed. */
  private async fetchAll(t0: number | null, t1: number | null) {
    const id = this.flight;
    if (id == null) return null;
    const seq = ++this.seq;
    void this.phase.load(id, t0, t1, () => seq === this.seq);
    try {
      const windows = await Promise.all(this.charts.map((c, i) => {
        const width = c.buckets;
        return this.chartWindow(id, CHARTS[i], t0, t1, width).then((w) => ({ w, width }));
      }));
      if (seq !== this.seq) return null;
      windows.forEach(({ w, width }, i) => this.charts[i].setWindow(w, width));
      this.sayAbsent(windows.map(({ w }) => w));
      return windows.map(({ w }) => w);
    } catch (e) {
      if (seq === this.seq) this.onError(problemText(e));
      return null;
    }
  }
}
