// The dashboard's live plots and what feeds them: telemetry frames feed every plot; GET /api/history
// seeds them after a (re)connect (the innovations plot only fills from frames).

import { byId } from "./dom";
import { deg } from "./format";
import { LiveChart, ONBOARD, OURS, PALETTE } from "./plots";
import type { History, Vehicle } from "./types";
import { oursAltitude } from "./view";

const dashed = [6, 4];
const GPS = PALETTE[2];
const BARO = PALETTE[4];

/** Index of the first history row after the last step back in time (a replay seek or a restarted
 * vehicle keeps older rows of a later time in the server's ring buffer): the rows of the current run. */
function runStart(t: (number | null)[]): number {
  for (let i = t.length - 1; i > 0; i--) {
    const a = t[i - 1];
    const b = t[i];
    if (a != null && b != null && b < a) return i;
  }
  return 0;
}

export class DashboardCharts {
  private readonly attitude = new LiveChart(byId("plot-attitude"), "Attitude", "deg", [
    { label: "roll ours", color: PALETTE[0] }, { label: "roll onboard", color: PALETTE[0], dash: dashed },
    { label: "pitch ours", color: PALETTE[2] }, { label: "pitch onboard", color: PALETTE[2], dash: dashed },
    { label: "yaw ours", color: PALETTE[3] }, { label: "yaw onboard", color: PALETTE[3], dash: dashed },
  ]);
  private readonly heights = new LiveChart(byId("plot-height-sources"), "Altitude by source", "m", [
    { label: "ours (AMSL)", color: OURS }, { label: "onboard (AMSL)", color: ONBOARD, dash: dashed },
    { label: "GPS (AMSL)", color: GPS }, { label: "baro (pressure alt)", color: BARO },
  ]);
  private readonly velocity = new LiveChart(byId("plot-velocity"), "Velocity (NED)", "m/s", [
    { label: "N ours", color: PALETTE[0] }, { label: "N onboard", color: PALETTE[0], dash: dashed },
    { label: "E ours", color: PALETTE[2] }, { label: "E onboard", color: PALETTE[2], dash: dashed },
    { label: "D ours", color: PALETTE[3] }, { label: "D onboard", color: PALETTE[3], dash: dashed },
  ]);
  private readonly wingbeat = new LiveChart(byId("plot-wingbeat"), "Wingbeat frequency", "Hz", [
    { label: "ours", color: OURS },
  ]);
  private innovations: { chart: LiveChart; keys: string[] } | null = null;

  /** Forget every row (a new source, a new vehicle or a server restart starts a new time base). */
  clear(): void {
    for (const c of [this.attitude, this.heights, this.velocity, this.wingbeat]) c.clear();
    this.innovations?.chart.clear();
  }

  /** One telemetry frame's vehicle; clears first when its time stepped back (new source, seek back). */
  pushFrame(v: Vehicle): void {
    const t = v.ours?.t;
    if (t == null) return;
    if (t < this.attitude.lastT - 1) this.clear();
    const oe = v.ours?.euler;
    const be = v.onboard.attitude?.euler;
    this.attitude.push(t, [deg(oe?.[0]), deg(be?.[0]), deg(oe?.[1]), deg(be?.[1]), deg(oe?.[2]), deg(be?.[2])]);
    const ov = v.ours?.vel_ned;
    const bv = v.onboard.position?.vel_ned;
    this.velocity.push(t, [ov?.[0] ?? null, bv?.[0] ?? null, ov?.[1] ?? null, bv?.[1] ?? null, ov?.[2] ?? null,
      bv?.[2] ?? null]);
    this.heights.push(t, [oursAltitude(v), v.onboard.position?.alt ?? null, v.measured?.gps_alt ?? null,
      v.measured?.baro_alt ?? null]);
    this.wingbeat.push(t, [v.ours?.wingbeat_freq ?? null]);
    if (v.innovations && Object.keys(v.innovations).length) this.pushInnovations(t, v.innovations);
  }

  /** History rows of the current run (the seed after a connect); rows not newer than a plot's last are
   * skipped. */
  pushHistory(h: History): void {
    const c = h.columns;
    const t = c.t ?? [];
    const at = (name: string, i: number) => c[name]?.[i] ?? null;
    for (let i = runStart(t); i < t.length; i++) {
      const ti = t[i];
      if (ti == null) continue;
      this.heights.push(ti, [at("alt", i), at("onboard_alt", i), at("gps_alt", i), at("baro_alt", i)]);
      this.attitude.push(ti, [deg(at("roll", i)), deg(at("onboard_roll", i)), deg(at("pitch", i)),
        deg(at("onboard_pitch", i)), deg(at("yaw", i)), deg(at("onboard_yaw", i))]);
      this.velocity.push(ti, [at("vel_n", i), null, at("vel_e", i), null, at("vel_d", i), null]);
      this.wingbeat.push(ti, [at("wingbeat_freq", i)]);
    }
  }

  private pushInnovations(t: number, inn: Record<string, number | null>): void {
    const keys = Object.keys(inn).sort();
    if (!this.innovations || this.innovations.keys.join() !== keys.join()) {
      const host = byId("plot-innovations");
      host.replaceChildren();
      const chart = new LiveChart(host, "Innovations / test ratios", "",
        keys.map((k, i) => ({ label: k, color: PALETTE[i % PALETTE.length] })));
      this.innovations = { chart, keys };
    }
    this.innovations.chart.push(t, keys.map((k) => inn[k]));
  }
}
