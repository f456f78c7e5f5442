// The /ws/telemetry WebSocket, reconnected by itself with exponential backoff (server restarts,
// network drops). Resumes the trajectory with ?cursor= so a reconnect does not resend old points.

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
  private timer: number | undefined;

  constructor(private readonly opts: SocketOptions) {
    this.delayMs = opts.minDelayMs ?? 500;
  }

  private url(): string {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    return `${scheme}://${location.host}/ws/telemetry?cursor=${this.cursor}`;
  }

  start(): void {
    this.opts.onState("connecting");
    const ws = new WebSocket(this.url());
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
