// The /ws/telemetry WebSocket, reconnected by itself with exponential backoff (server restarts,
// network drops). Resumes the trajectory with ?cursor= so a reconnect does not resend old points;
// ?sysid= picks the vehicle (none: the server's default, the last heard).

import type { TelemetryFrame } from "./types";

export type SocketState = "connecting" | "open" | "closed";

export interface SocketOptions {
  onFrame: (frame: TelemetryFrame) => void;
  onState: (state: SocketState, retryInMs?: number) => void;
  onOpen?: () => void;
  minDelayMs?: number;
  maxDelayMs?: number;
}

export class TelemetrySocket {
  private delayMs: number;
  private cursor = 0;
  private sysid: number | null = null;
  private timer: number | undefined;
  private ws: WebSocket | null = null;

  constructor(private readonly opts: SocketOptions) {
    this.delayMs = opts.minDelayMs ?? 500;
  }

  private url(): string {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const vehicle = this.sysid == null ? "" : `&sysid=${this.sysid}`;
    return `${scheme}://${location.host}/ws/telemetry?cursor=${this.cursor}${vehicle}`;
  }

  /** The selected vehicle (null: the server's default). */
  get vehicle(): number | null {
    return this.sysid;
  }

  /** Stream vehicle ``sysid`` from now on: reconnects at once, its trajectory from the start. */
  selectVehicle(sysid: number | null): void {
    if (sysid === this.sysid) return;
    this.sysid = sysid;
    this.cursor = 0;
    const old = this.ws;
    this.ws = null;
    if (old) {
      old.onclose = null; // not a drop: no backoff
      old.onopen = null;
      old.onmessage = null;
      old.close();
    }
    window.clearTimeout(this.timer);
    this.start();
  }

  start(): void {
    this.opts.onState("connecting");
    const ws = new WebSocket(this.url());
    this.ws = ws;
    ws.onopen = () => {
      this.delayMs = this.opts.minDelayMs ?? 500;
      this.opts.onState("open");
      this.opts.onOpen?.();
    };
    ws.onmessage = (ev: MessageEvent<string>) => {
      const frame = JSON.parse(ev.data) as TelemetryFrame;
      if (frame.trajectory) this.cursor = frame.trajectory.next_cursor;
      this.opts.onFrame(frame);
    };
    ws.onclose = () => this.retry();
    // onerror is always followed by onclose, which schedules the retry.
  }

  private retry(): void {
    const wait = this.delayMs;
    this.delayMs = Math.min(this.delayMs * 2, this.opts.maxDelayMs ?? 10_000);
    this.opts.onState("closed", wait);
    window.clearTimeout(this.timer);
    this.timer = window.setTimeout(() => this.start(), wait);
  }
}
