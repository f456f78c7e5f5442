// Live uPlot charts over a rolling window of vehicle time. Each chart owns columnar buffers
// (t plus one column per series); rows are appended per telemetry frame and redrawn at most once per
// animation frame, so a 25 Hz socket never queues more drawing than the screen shows. Each draw writes
// ``data-rows`` (rows shown) and ``data-filled`` (labels of the series with a value in the newest row)
// on the chart's element, so what a chart shows can be read from the page (tests/browser).

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";

export interface SeriesSpec {
  label: string;
  color: string;
  dash?: number[];
}

const WINDOW_S = 60; // s of vehicle time shown
export const HEIGHT_PX = 190;

export class LiveChart {
  private readonly cols: (number | null)[][];
  private readonly plot: uPlot;
  private pending = false;

  constructor(private readonly el: HTMLElement, title: string, yLabel: string, private readonly series: SeriesSpec[]) {
    this.cols = [[], ...series.map(() => [])];
    const opts: uPlot.Options = {
      title,
      width: Math.max(el.clientWidth, 300),
      height: HEIGHT_PX,
      scales: { x: { time: false } },
      axes: [{ label: "t (s)" }, { label: yLabel }],
      series: [
        { label: "t" },
        ...series.map((s) => ({ label: s.label, stroke: s.color, dash: s.dash, width: 1.5, spanGaps: false, points: { show: false } })),
      ],
      legend: { live: false },
    };
    this.plot = new uPlot(opts, this.cols as uPlot.AlignedData, el);
    new ResizeObserver(() => this.plot.setSize({ width: Math.max(el.clientWidth, 300), height: HEIGHT_PX })).observe(el);
  }

  /** The newest t held (s), or -Infinity when empty. */
  get lastT(): number {
    const t = this.cols[0];
    return t.length ? (t[t.length - 1] as number) : -Infinity;
  }

  /** Forget every row (a new source or a server restart starts a new time base). */
  clear(): void {
    for (const c of this.cols) c.length = 0;
    this.schedule();
  }

  /** One row at vehicle time ``t`` (s); ignored unless newer than the last row. */
  push(t: number, values: (number | null)[]): void {
    if (!(t > this.lastT)) return;
    this.cols[0].push(t);
    for (let i = 0; i < values.length; i++) this.cols[i + 1].push(values[i] ?? null);
    this.trim();
    this.schedule();
  }

  private trim(): void {
    const t = this.cols[0] as number[];
    const start = t[t.length - 1] - WINDOW_S;
    let n = 0;
    while (n < t.length && t[n] < start) n++;
    if (n > 0) for (const c of this.cols) c.splice(0, n);
  }

  private schedule(): void {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      this.plot.setData(this.cols as uPlot.AlignedData);
      const last = this.cols[0].length - 1;
      this.el.dataset.rows = String(last + 1);
      this.el.dataset.filled = this.series.filter((_, i) => last >= 0 && this.cols[i + 1][last] != null)
        .map((s) => s.label).join(",");
    });
  }
}

export const OURS = "#1f77b4";
export const ONBOARD = "#ff7f0e";
export const PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf"];
