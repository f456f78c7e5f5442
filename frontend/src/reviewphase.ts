// The phase-averaged view over one wingbeat (GET /api/flights/{id}/phase over the plots' window): the
// fuselage's measured heave (the wingbeat band of the baro height), our modelled heave and their residual,
// each binned by flap phase (mean, with the spread of the fuselage and residual as bands: mean +- 1 sd), in cm.
// Read from the page (tests/browser), on the chart's element: ``data-bins``, ``data-samples`` (measured
// heights binned), ``data-filled`` (the quantities with a value), ``data-t0`` / ``data-t1`` (the window) and
// ``data-note`` (why the view is empty or partial; also shown under the chart).

import uPlot from "uplot";
import { HEIGHT_PX, PALETTE } from "./plots";
import { type PhaseBins, type PhaseView, fetchPhase } from "./reviewapi";

const BAND_ALPHA = "33";
const CM = 100;

const QUANTITIES: { key: "fuselage" | "estimate" | "residual"; label: string; color: string; spread: boolean }[] = [
  { key: "fuselage", label: "fuselage (measured)", color: PALETTE[0], spread: true },
  { key: "estimate", label: "our heave model", color: PALETTE[1], spread: false },
  { key: "residual", label: "residual", color: PALETTE[3], spread: true },
];

function scaled(v: (number | null)[]): (number | null)[] {
  return v.map((x) => (x == null ? null : x * CM));
}

export class PhasePlot {
  private readonly plot: uPlot;
  private readonly chartBox = document.createElement("div");
  private readonly note = document.createElement("p");

  constructor(private readonly el: HTMLElement) {
    this.note.className = "review-phase-note";
    el.replaceChildren(this.chartBox, this.note);
    const series: uPlot.Series[] = [{ label: "phase (deg)" }];
    const bands: uPlot.Band[] = [];
    for (const q of QUANTITIES) {
      const line = { stroke: q.color, width: 1.5, spanGaps: true, points: { show: false } };
      series.push({ ...line, label: q.label });
      if (q.spread) {
        const edge = { ...line, width: 0.5, label: `${q.label} +1 sd`, class: "band-low" };
        series.push(edge, { ...edge, label: `${q.label} -1 sd` });
        bands.push({ series: [series.length - 2, series.length - 1] as uPlot.Band.Bounds, fill: q.color + BAND_ALPHA });
      }
    }
    this.plot = new uPlot({
      title: "Phase-averaged over one wingbeat (binned by flap phase)",
      width: this.cssWidth(),
      height: HEIGHT_PX,
      scales: { x: { time: false, range: [0, 360] } },
      axes: [{ label: "flap phase (deg)", values: (_u, ticks) => ticks.map((v) => `${v}`) }, { label: "height (cm)" }],
      series,
      bands,
      legend: { live: false },
      cursor: { drag: { x: false, y: false } },
    }, [[], ...series.slice(1).map(() => [])] as uPlot.AlignedData, this.chartBox);
    new ResizeObserver(() => this.resetSize()).observe(el);
  }

  /** Fit the chart to its element's width. */
  resetSize(): void {
    this.plot.setSize({ width: this.cssWidth(), height: HEIGHT_PX });
  }

  clear(): void {
    this.plot.setData([[], ...this.plot.series.slice(1).map(() => [])] as uPlot.AlignedData);
    this.note.textContent = "";
    for (const k of ["bins", "samples", "filled", "note", "t0", "t1"]) delete this.el.dataset[k];
  }

  /** The view of flight ``id`` over [t0, t1] (null: its ends), shown while ``current()`` holds. */
  async load(id: number, t0: number | null, t1: number | null, current: () => boolean): Promise<void> {
    let view: PhaseView;
    try {
      view = await fetchPhase(id, t0, t1);
    } catch (e) {
      if (current()) this.show(null, String(e));
      return;
    }
    if (current()) this.show(view, view.note);
  }

  private show(view: PhaseView | null, note: string | null): void {
    if (view == null) {
      this.clear();
    } else {
      const data: (number | null)[][] = [view.phase_deg];
      const filled: string[] = [];
      for (const q of QUANTITIES) {
        const bins: PhaseBins = view[q.key];
        data.push(scaled(bins.mean));
        if (bins.mean.some((v) => v != null)) filled.push(q.key);
        if (q.spread) {
          data.push(bins.mean.map((m, i) => (m == null || bins.std[i] == null ? null : (m + bins.std[i]!) * CM)));
          data.push(bins.mean.map((m, i) => (m == null || bins.std[i] == null ? null : (m - bins.std[i]!) * CM)));
        }
      }
      this.plot.setData(data as uPlot.AlignedData);
      Object.assign(this.el.dataset, { bins: String(view.bins), samples: String(view.samples), filled: filled.join(","),
        t0: String(view.t0), t1: String(view.t1) });
    }
    const freq = view?.freq_hz != null ? ` wingbeat ${view.freq_hz.toFixed(2)} Hz` : "";
    const amp = view?.amplitude_m != null ? `, modelled heave ${(view.amplitude_m * CM).toFixed(1)} cm` : "";
    const src = view?.source ? `, measured: ${view.source} (${view.samples} samples)` : "";
    this.note.textContent = note ?? (view ? `${freq}${amp}${src}`.trim() : "");
    this.el.dataset.note = note ?? "";
  }

  private cssWidth(): number {
    return Math.max(this.el.clientWidth, 300);
  }
}
