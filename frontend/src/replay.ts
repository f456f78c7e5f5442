// The replay controls: open a log of the server's log directory or upload one (with progress), then
// play / pause, speed and a timeline that seeks. The state comes from every telemetry frame
// (``link.replay``), so nothing polls; the transport controls are disabled unless the source is a log.

import { controlReplay, listLogs, openReplay, problemText, uploadLog, type ReplayControl } from "./api";
import { byId } from "./dom";
import { clock } from "./format";
import type { Link, LogFile, ReplayStatus } from "./types";

/** Speeds offered (x log time); "max" is as fast as possible (null on the wire). */
export const SPEEDS: (number | null)[] = [0.1, 0.5, 1, 2, 5, 10, 50, 100, null];

const speedValue = (s: number | null) => (s == null ? "max" : String(s));
const speedOf = (value: string) => (value === "max" ? null : Number(value));

function megabytes(bytes: number): string {
  return `${(bytes / 1e6).toFixed(bytes < 1e7 ? 2 : 0)} MB`;
}

export class ReplayPanel {
  private readonly log = byId<HTMLSelectElement>("replay-log");
  private readonly open = byId<HTMLButtonElement>("replay-open");
  private readonly upload = byId<HTMLInputElement>("replay-upload");
  private readonly progress = byId<HTMLProgressElement>("replay-upload-progress");
  private readonly transport = byId<HTMLFieldSetElement>("replay-transport");
  private readonly play = byId<HTMLButtonElement>("replay-play");
  private readonly speed = byId<HTMLSelectElement>("replay-speed");
  private readonly timeline = byId<HTMLInputElement>("replay-timeline");
  private readonly time = byId("replay-time");
  private readonly state = byId("replay-state");
  private readonly error = byId("replay-error");
  private status: ReplayStatus | null = null;
  private dragging = false; // the timeline is being dragged: frames do not move it
  private statusError: string | null = null; // the error of the replay status last shown
  private pending = 0; // control requests in flight: frames do not overwrite the controls meanwhile

  /** ``token``: the API token to send (the link form's field). */
  constructor(private readonly token: () => string) {
    this.speed.replaceChildren(...SPEEDS.map((s) =>
      Object.assign(document.createElement("option"), { value: speedValue(s), textContent: s == null ? "max" : `${s}x` })));
    this.speed.value = speedValue(1);
    this.log.addEventListener("focus", () => void this.refreshLogs());
    this.open.addEventListener("click", () => void this.openSelected());
    this.upload.addEventListener("change", () => void this.uploadSelected());
    this.play.addEventListener("click", () => {
      const s = this.status;
      if (!s) return;
      if (s.state === "finished") void this.control({ t: s.t_start, paused: false });
      else void this.control({ paused: s.state !== "paused" });
    });
    this.speed.addEventListener("change", () => void this.control({ speed: speedOf(this.speed.value) }));
    this.timeline.addEventListener("input", () => {
      this.dragging = true;
      this.showTime(Number(this.timeline.value));
    });
    this.timeline.addEventListener("change", () => {
      this.dragging = false;
      void this.control({ t: Number(this.timeline.value) });
    });
    this.render(null);
    void this.refreshLogs();
  }

  /** The replay part of a frame's link (null / a live link: no replay). */
  render(link: Link | null): void {
    const status = link?.kind === "log" ? (link.replay ?? null) : null;
    this.status = status;
    this.transport.disabled = status == null || status.state === "failed";
    this.state.dataset.state = status?.state ?? "none";
    this.state.textContent = status ? `${status.state} ${status.name}` : link ? "live link" : "no source";
    const error = status?.error ?? null;
    if (error !== this.statusError) {
      // shown once, so that a later action's problem is not overwritten by every frame; gone with its source
      if (error) this.showError(error);
      else if (this.error.textContent === this.statusError) this.clearError();
      this.statusError = error;
    }
    if (this.pending > 0) return;
    this.play.textContent = status?.state === "paused" ? "Play" : status?.state === "finished" ? "Restart" : "Pause";
    if (status) this.showSpeed(status.speed);
    if (!this.dragging) {
      this.timeline.min = String(status?.t_start ?? 0);
      this.timeline.max = String(status?.t_end ?? 0);
      this.timeline.value = String(status?.t ?? 0);
      this.showTime(status?.t ?? null);
    }
  }

  private showSpeed(speed: number | null): void {
    const value = speedValue(speed);
    if (![...this.speed.options].some((o) => o.value === value)) {
      this.speed.append(Object.assign(document.createElement("option"), { value, textContent: `${speed}x` }));
    }
    this.speed.value = value;
  }

  /** "elapsed / duration" of log time ``t`` (s) relative to the log's start. */
  private showTime(t: number | null): void {
    const s = this.status;
    this.time.textContent = s && t != null ? `${clock(t - s.t_start)} / ${clock(s.t_end - s.t_start)}` : "--:-- / --:--";
  }

  private showError(text: string): void {
    this.error.textContent = text;
    this.error.dataset.kind = "error";
  }

  private clearError(): void {
    this.error.textContent = "";
    this.error.dataset.kind = "";
  }

  /** Fill the log select from GET /api/logs, keeping the selection (or selecting ``select``). */
  private async refreshLogs(select?: string): Promise<void> {
    let logs: LogFile[];
    try {
      logs = await listLogs();
    } catch (e) {
      this.showError(problemText(e));
      return;
    }
    const keep = select ?? this.log.value;
    this.log.replaceChildren(...logs.map((f) =>
      Object.assign(document.createElement("option"), { value: f.name, textContent: `${f.name} (${megabytes(f.size)})` })));
    if (logs.some((f) => f.name === keep)) this.log.value = keep;
    this.open.disabled = logs.length === 0;
  }

  private async openSelected(): Promise<void> {
    if (!this.log.value) return;
    this.clearError();
    try {
      await openReplay(this.log.value, speedOf(this.speed.value), this.token());
    } catch (e) {
      this.showError(problemText(e));
    }
  }

  private async uploadSelected(): Promise<void> {
    const file = this.upload.files?.[0];
    if (!file) return;
    this.clearError();
    this.progress.hidden = false;
    this.progress.value = 0;
    try {
      const status = await uploadLog(file, this.token(), (f) => (this.progress.value = f));
      await this.refreshLogs(status.name);
    } catch (e) {
      this.showError(problemText(e));
    } finally {
      this.progress.hidden = true;
      this.upload.value = ""; // choosing the same file again uploads it again
    }
  }

  private async control(change: ReplayControl): Promise<void> {
    this.clearError();
    this.pending++;
    try {
      await controlReplay(change, this.token());
    } catch (e) {
      this.showError(problemText(e));
    } finally {
      this.pending--;
    }
  }
}
