// The plots of a station-side magnetometer fit (uPlot): the field's norm of every kept sample before the fit (raw,
// mG) and after it (|M (raw - c)|), which a good fit makes flat at the field's strength; and the histogram of the
// radial residual after the fit (|M (raw - c)| - its median, mG), titled with the fit's fitness (its RMS)
// against the acceptance limit. Each draw writes ``data-samples`` on its element (tests/browser).

import uPlot from "uplot";
import { HEIGHT_PX, PALETTE } from "./plots";
import type { MagFit } from "./types";

const HISTOGRAM_BINS = 30;

/** |matrix (p - offset)| of each point (mG). */
export function calibratedNorms(points: number[][], fit: MagFit): number[] {
  const [c, m] = [fit.offset_mgauss, fit.matrix];
  return points.map((p) => {
    const d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
    return Math.hypot(...m.map((row) => row[0] * d[0] + row[1] * d[1] + row[2] * d[2]));
  });
}

function median(values: number[]): number {
  const s = [...values].sort((a, b) => a - b);
  return s.length ? (s.length % 2 ? s[(s.length - 1) / 2] : (s[s.length / 2 - 1] + s[s.length / 2]) / 2) : NaN;
}

/** Bin centres and counts of ``values`` in ``bins`` equal bins over [-span, span]. */
export function histogram(values: number[], span: number, bins: number): { centres: number[]; counts: number[] } {
  const width = (2 * span) / bins;
  const counts = new Array<number>(bins).fill(0);
  for (const v of values) counts[Math.min(bins - 1, Math.max(0, Math.floor((v + span) / width)))]++;
  return { centres: counts.map((_, i) => -span + (i + 0.5) * width), counts };
}

function chart(el: HTMLElement, title: string, xLabel: string, yLabel: string, series: uPlot.Series[],
  extra: Partial<uPlot.Options> = {}): uPlot {
  return new uPlot({
    title,
    width: Math.max(el.clientWidth, 300),
    height: HEIGHT_PX,
    scales: { x: { time: false } },
    axes: [{ label: xLabel }, { label: yLabel }],
    series: [{ label: xLabel }, ...series],
    legend: { live: false },
    ...extra,
  }, [[], ...series.map(() => [])] as uPlot.AlignedData, el);
}

export class MagFitPlots {
  private readonly norms: uPlot;
  private readonly residuals: uPlot;
  private shown = "";

  constructor(private readonly normEl: HTMLElement, private readonly residualEl: HTMLElement) {
    const line = (label: string, color: string, dash?: number[]): uPlot.Series =>
      ({ label, stroke: color, dash, width: 1.2, points: { show: false } });
    this.norms = chart(normEl, "Field norm of each kept sample", "sample", "mG", [
      line("before the fit (raw)", PALETTE[3]), line("after the fit", PALETTE[0]),
      line("strength (median after)", PALETTE[2], [6, 4]),
    ]);
    this.residuals = chart(residualEl, "Radial residual after the fit", "residual (mG)", "samples", [
      { label: "samples", stroke: PALETTE[0], fill: PALETTE[0] + "66", paths: uPlot.paths.bars!({ size: [0.9, 40] }),
        points: { show: false } },
    ], { cursor: { drag: { x: false, y: false } } });
    for (const [el, plot] of [[normEl, this.norms], [residualEl, this.residuals]] as const) {
      new ResizeObserver(() => plot.setSize({ width: Math.max(el.clientWidth, 300), height: HEIGHT_PX })).observe(el);
    }
  }

  /** The kept ``points`` (raw mG) before and after ``fit`` (null: before only); ``key`` skips an unchanged draw. */
  show(points: number[][], fit: MagFit | null, key: string): void {
    if (key === this.shown) return;
    this.shown = key;
    const index = points.map((_, i) => i);
    const raw = points.map((p) => Math.hypot(p[0], p[1], p[2]));
    const after = fit ? calibratedNorms(points, fit) : [];
    const strength = median(after);
    this.norms.setData([index, raw, fit ? after : raw.map(() => null),
      raw.map(() => (fit ? strength : null))] as uPlot.AlignedData);
    this.normEl.dataset.samples = String(points.length);
    this.normEl.dataset.fitted = String(fit != null);
    if (!fit) {
      this.residuals.setData([[], []]);
      this.residualEl.dataset.samples = "0";
      return;
    }
    const residual = after.map((n) => n - strength);
    const span = Math.max(3 * fit.fitness_mgauss, fit.max_fitness_mgauss, 1);
    const h = histogram(residual, span, HISTOGRAM_BINS);
    this.residuals.setData([h.centres, h.counts]);
    const title = this.residuals.root.querySelector(".u-title");
    if (title) {
      title.textContent = `Radial residual after the fit: fitness ${fit.fitness_mgauss.toFixed(1)} mG RMS ` +
        `(limit ${fit.max_fitness_mgauss.toFixed(0)} mG)`;
    }
    this.residualEl.dataset.samples = String(residual.length);
  }
}
