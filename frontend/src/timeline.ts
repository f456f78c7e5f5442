// The review's timeline over a flight's time (s, log time): a range input to drag, a number box to type a
// time, play / pause at a chosen speed (advanced once per animation frame). Every move calls ``onTime``.
// Read from the page (tests/browser): ``data-t`` and ``data-playing`` on #review-timeline.

import { byId } from "./dom";
import { clockTenths } from "./format";

/** Playback speeds offered (x flight time). */
export const REVIEW_SPEEDS = [0.1, 0.25, 0.5, 1, 2, 5, 10, 50];

export class Timeline {
  private readonly box = byId("review-timeline");
  private readonly range = byId<HTMLInputElement>("review-time-range");
  private readonly input = byId<HTMLInputElement>("review-time-input");
  private readonly play = byId<HTMLButtonElement>("review-play");
  private readonly speed = byId<HTMLSelectElement>("review-speed");
  private readonly clock = byId("review-clock");
  private t0 = 0;
  private t1 = 0;
  private t = 0;
  private frame: number | null = null; // the pending animation frame while playing
  private last = 0; // ms of the previous animation frame

  constructor(private readonly onTime: (t: number) => void) {
    this.speed.replaceChildren(...REVIEW_SPEEDS.map((s) =>
      Object.assign(document.createElement("option"), { value: String(s), textContent: `${s}x` })));
    this.speed.value = "1";
    this.range.addEventListener("input", () => this.seek(Number(this.range.value)));
    this.input.addEventListener("change", () => {
      const t = Number(this.input.value);
      if (this.input.value !== "" && Number.isFinite(t)) this.seek(t);
      this.input.value = this.t.toFixed(2); // the time shown, clamped to the flight
    });
    this.play.addEventListener("click", () => (this.frame == null ? this.start() : this.pause()));
    this.setRange(0, 0);
  }

  /** A new flight's span [t0, t1] (s); paused at its start. */
  setRange(t0: number, t1: number): void {
    this.pause();
    this.t0 = t0;
    this.t1 = Math.max(t0, t1);
    for (const e of [this.range, this.input]) {
      e.min = String(this.t0);
      e.max = String(this.t1);
    }
    this.box.toggleAttribute("data-empty", this.t1 <= this.t0);
    this.seek(this.t0);
  }

  /** Move to ``t`` (s, clamped to the flight). */
  seek(t: number): void {
    this.t = Math.min(this.t1, Math.max(this.t0, t));
    this.show();
    this.onTime(this.t);
  }

  pause(): void {
    if (this.frame != null) cancelAnimationFrame(this.frame);
    this.frame = null;
    this.play.textContent = "Play";
    this.box.dataset.playing = "false";
  }

  private start(): void {
    if (this.t >= this.t1) this.seek(this.t0); // at the end: play again from the start
    this.play.textContent = "Pause";
    this.box.dataset.playing = "true";
    this.last = performance.now();
    this.frame = requestAnimationFrame((now) => this.tick(now));
  }

  private tick(now: number): void {
    const dt = Math.max(0, now - this.last) / 1000;
    this.last = now;
    this.seek(this.t + dt * Number(this.speed.value));
    if (this.t >= this.t1) this.pause();
    else this.frame = requestAnimationFrame((n) => this.tick(n));
  }

  private show(): void {
    this.range.value = String(this.t);
    if (document.activeElement !== this.input) this.input.value = this.t.toFixed(2);
    this.clock.textContent = `${clockTenths(this.t - this.t0)} / ${clockTenths(this.t1 - this.t0)}`;
    this.box.dataset.t = String(this.t);
  }
}
