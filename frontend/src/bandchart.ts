// A uPlot chart of decimated series (GET /api/flights/{id}/series): each series is drawn as its min and max
// lines with the band between them filled, so that a window of many samples per pixel shows the signal's
// envelope (a window sent raw has min = max: one line). A vertical cursor marks a time; dragging across the
// plot asks the owner to zoom (``onZoom``), a double click to zoom out (``onReset``): the owner sets the x
// window of every chart and feeds each the data of that window (./reviewplots.ts); a resize tells it
// (``onResize``) so that it can ask again at the new width. A legend click shows / hides a series' band.
//
// A sparse series (``sparse``: GPS fixes, baro samples, innovations among IMU-rate states on one t) is drawn
// across the buckets where it has no sample.
//
// Read from the page (tests/browser), on the chart's element: ``data-rows`` (buckets shown), ``data-t0`` /
// ``data-t1`` (the window the data was requested for, s), ``data-x-min`` / ``data-x-max`` (the x scale shown,
// s), ``data-width`` (buckets requested), ``data-cursor-t`` (the cursor's time, s), ``data-series`` (the names
// plotted, comma-separated), ``data-filled`` (those with a value in the window) and ``data-absent`` (those the
// flight has no table for).

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import { HEIGHT_PX, type SeriesSpec } from "./plots";
import type { SeriesWindow } from "./types";

/** A plotted series: ``name`` as the series endpoint names it. */
export interface BandSeries extends SeriesSpec {
  name: string;
  /** Drawn across buckets without a sample (a series on a slower time base than others of its chart). */
  sparse?: boolean;
}

export interface ChartHandlers {
  onZoom(t0: number, t1: number): void;
  onReset(): void;
  onResize(): void;
}

const BAND_ALPHA = "33"; // hex alpha of the band fill
const MIN_DRAG_PX = 3; // a shorter drag is a click, not a zoom

export class BandChart {
  private readonly plot: uPlot;
  private readonly cursor = document.createElement("div");
  private cursorT: number | null = null;

  constructor(private readonly el: HTMLElement, title: string, yLabel: string, readonly series: BandSeries[],
    handlers: ChartHandlers) {
    const lines: uPlot.Series[] = series.flatMap((s) => {
      const line = { stroke: s.color, dash: s.dash, width: 1.25, spanGaps: s.sparse ?? false, points: { show: false } };
      return [{ ...line, label: s.label }, { ...line, label: `${s.label} (min)`, class: "band-low" }];
    });
    const opts: uPlot.Options = {
      title,
      width: this.cssWidth(),
      height: HEIGHT_PX,
      scales: { x: { time: false } },
      axes: [{ label: "t (s, log time)" }, { label: yLabel }],
      series: [{ label: "t" }, ...lines],
      bands: series.map((s, i) => ({ series: [1 + 2 * i, 2 + 2 * i] as uPlot.Band.Bounds, fill: s.color + BAND_ALPHA })),
      legend: { live: false },
      cursor: {
        drag: { x: true, y: false, setScale: false },
        bind: { dblclick: () => () => { handlers.onReset(); return null; } },
      },
      hooks: {
        setSelect: [(u) => this.selected(u, handlers)],
        setScale: [(_u, key) => { if (key === "x") this.scaled(); }],
        setSeries: [(u, i) => { if (i != null && i % 2 === 1) u.setSeries(i + 1, { show: u.series[i].show }); }],
      },
    };
    this.plot = new uPlot(opts, [[], ...lines.map(() => [])] as uPlot.AlignedData, el);
    el.dataset.series = series.map((s) => s.name).join(",");
    this.cursor.className = "review-cursor";
    this.cursor.hidden = true;
    this.plot.over.append(this.cursor);
    this.resize = new ResizeObserver(() => {
      this.plot.setSize({ width: this.cssWidth(), height: HEIGHT_PX });
      this.placeCursor();
      handlers.onResize();
    });
    this.resize.observe(el);
  }

  private readonly resize: ResizeObserver;

  /** Remove the chart from the page (its element stays, empty). */
  destroy(): void {
    this.resize.disconnect();
    this.plot.destroy();
    for (const k of ["rows", "t0", "t1", "width", "series", "filled", "absent", "xMin", "xMax", "cursorT"]) delete this.el.dataset[k];
  }

  /** The plotting area's width in CSS px: the buckets to ask for. */
  get buckets(): number {
    return Math.max(1, Math.round(this.plot.over.clientWidth || this.cssWidth()));
  }

  /** The data of a series window; the x scale shows the window. */
  setWindow(w: SeriesWindow, width: number): void {
    const data: (number | null)[][] = [w.t];
    const filled: string[] = [];
    for (const s of this.series) {
      const c = w.columns[s.name];
      data.push(c?.max ?? w.t.map(() => null), c?.min ?? w.t.map(() => null));
      if (c?.max.some((v) => v != null)) filled.push(s.name);
    }
    const absent = Object.keys((w as { absent?: Record<string, string> }).absent ?? {});
    this.el.dataset.filled = filled.join(",");
    this.el.dataset.absent = absent.join(",");
    this.el.title = absent.length ? `not in this flight: ${absent.join(", ")}` : "";
    this.plot.batch(() => {
      this.plot.setData(data as uPlot.AlignedData, true);
      this.plot.setScale("x", { min: w.t0, max: w.t1 });
    });
    Object.assign(this.el.dataset, { rows: String(w.t.length), t0: String(w.t0), t1: String(w.t1), width: String(width) });
  }

  /** No data (a flight being opened). */
  clear(): void {
    this.plot.setData([[], ...this.series.flatMap(() => [[], []])] as uPlot.AlignedData, true);
    for (const k of ["rows", "t0", "t1", "width", "filled", "absent"]) delete this.el.dataset[k];
  }

  /** Whether the data held was asked for at the chart's present width. */
  get sized(): boolean {
    return this.el.dataset.width === String(this.buckets);
  }

  /** Show [t0, t1] (s) of the data held (until the owner feeds that window's data). */
  setX(t0: number, t1: number): void {
    this.plot.setScale("x", { min: t0, max: t1 });
  }

  /** Put the cursor at ``t`` (s); hidden outside the x window. */
  setCursor(t: number): void {
    this.cursorT = t;
    this.el.dataset.cursorT = String(t);
    this.placeCursor();
  }

  private cssWidth(): number {
    return Math.max(this.el.clientWidth, 300);
  }

  private placeCursor(): void {
    const t = this.cursorT;
    const { min, max } = this.plot.scales.x;
    const inside = t != null && min != null && max != null && t >= min && t <= max;
    this.cursor.hidden = !inside;
    if (inside) this.cursor.style.left = `${this.plot.valToPos(t, "x")}px`;
  }

  /** The x scale changed (a zoom, new data, a resize): the cursor and the data attributes follow. */
  private scaled(): void {
    const { min, max } = this.plot.scales.x;
    if (min != null && max != null) Object.assign(this.el.dataset, { xMin: String(min), xMax: String(max) });
    this.placeCursor();
  }

  /** A drag across the plot ended: zoom to its span (the selection is cleared; the owner zooms every chart). */
  private selected(u: uPlot, zoom: ChartHandlers): void {
    const { left, width } = u.select;
    if (width < MIN_DRAG_PX) return;
    const t0 = u.posToVal(left, "x");
    const t1 = u.posToVal(left + width, "x");
    u.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
    if (t1 > t0) zoom.onZoom(t0, t1);
  }
}
