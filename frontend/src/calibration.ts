// The calibration wizard of the live dashboard (issue 12): choose the sensor, then follow its steps.
//
// Compass (the station's own fit, /api/calibration/mag): Start (optionally the vehicle's own compass calibration,
// DO_START_MAG_CAL, at the same time) -> "turn the vehicle" with the coverage (% and the 80 bins: a grid of 8
// bands of z by 10 sectors of longitude, as the 3D scene draws them around the vehicle) -> the fit, automatic at
// the target coverage or "Fit now" -> its offset (mG), matrix, fitness (mG) against the limit, the verdict and its
// reason, beside the vehicle's own fit when it runs (its MAG_CAL_REPORT: offsets, diagonal, off-diagonal, fitness),
// the field's norm before / after and the residual histogram (./calibrationplots.ts) -> "Accept and upload"
// (confirmation listing each COMPASS_* old -> new), each parameter set shown confirmed or failed as the vehicle
// answers; "Apply to the station's estimators"; "Restore previous values" (confirmation); "Cancel".
// Accelerometer: the vehicle's 6-position dialogue (./accelcal.ts).
// The session's state is polled (POLL_MS) while a live link has a vehicle; the vehicle's own calibration comes in
// the telemetry frames. What is shown can be read from the page: ``data-state`` on #calibration-panel (idle,
// collecting, fitted, refused, accepted), ``data-coverage`` (0-1) and ``data-filled`` on #calib-mag-bins, each set's
// ``data-state`` in #calib-mag-sets, ``data-sim`` (present / absent: GET /api/sim answered) on #calib-sim-turn.

import { AccelDialogue } from "./accelcal";
import { AccelStation } from "./accelstation";
import {
  applyStationCalibration, cancelStationCalibration, fetchSim, fetchStationCalibration, fitStationCalibration,
  problemText, restoreStationCalibration, startStationCalibration, submitCommand, turnSim, uploadStationCalibration,
} from "./api";
import { MagFitPlots } from "./calibrationplots";
import { byId } from "./dom";
import { fixed } from "./format";
import { ParamSetsList } from "./paramsets";
import type { CommandRecord, MagCalCompass, MagCalibration, ParamSetRecord, SimState, TelemetryFrame } from "./types";

const POLL_MS = 500;
const AXES = ["X", "Y", "Z"];
const STEPS = ["start", "turn", "fit", "accept"] as const;

/** The step of a session's state (null: none running). */
function step(cal: MagCalibration | null): (typeof STEPS)[number] {
  if (cal == null) return "start";
  if (cal.state === "accepted") return "accept";
  return cal.fit != null ? "fit" : "turn";
}

/** The newest compass calibration the vehicle itself runs (DO_START_MAG_CAL) of ``sysid``. */
function vehicleMagCal(records: CommandRecord[], sysid: number | null): CommandRecord | undefined {
  return records.find((r) => r.sysid === sysid && r.kind === "calibrate" && r.params.sensor === "mag");
}

function cell(tag: "td" | "th", text: string, className = ""): HTMLElement {
  return Object.assign(document.createElement(tag), { textContent: text, className });
}

function row(label: string, ...values: string[]): HTMLTableRowElement {
  const tr = document.createElement("tr");
  tr.append(cell("th", label), ...values.map((v) => cell("td", v)));
  return tr;
}

const triple = (v: number[] | undefined, digits: number) => (v ? v.map((x) => fixed(x, digits)).join(", ") : "-");

export class CalibrationWizard {
  private readonly panel = byId("calibration-panel");
  private readonly controls = byId<HTMLFieldSetElement>("calib-controls");
  private readonly sensor = byId<HTMLSelectElement>("calib-sensor");
  private readonly error = byId("calib-error");
  private readonly coverage = byId<HTMLProgressElement>("calib-mag-coverage");
  private readonly bins = byId<HTMLTableElement>("calib-mag-bins");
  private readonly fits = byId<HTMLTableElement>("calib-mag-fits");
  private readonly matrix = byId<HTMLTableElement>("calib-mag-matrix");
  private readonly verdict = byId("calib-mag-verdict");
  private readonly sets = new ParamSetsList(byId<HTMLUListElement>("calib-mag-sets"));
  private readonly turn = byId<HTMLButtonElement>("calib-sim-turn");
  private readonly apply = byId<HTMLButtonElement>("calib-mag-apply");
  private readonly plots = new MagFitPlots(byId("calib-plot-norm"), byId("calib-plot-residual"));
  private readonly accel: AccelDialogue;
  private readonly station: AccelStation;
  private sim: SimState | null = null;
  private simAsked = false; // GET /api/sim answered once for this source (null: the server hosts none)
  private sysid: number | null = null;
  private live = false;
  private cal: MagCalibration | null = null;
  private onboard: CommandRecord | undefined;
  private timer: number | undefined;
  private loading = false;

  /** ``token``: the API token to send (the link form's field). */
  constructor(private readonly token: () => string) {
    this.accel = new AccelDialogue(token);
    this.station = new AccelStation(token);
    this.turn.addEventListener("click", () => void this.turnSim());
    this.sensor.addEventListener("change", () => this.showSensor());
    byId("calib-mag-start").addEventListener("click", () => void this.start());
    byId("calib-mag-fit").addEventListener("click",
      () => void this.act(() => fitStationCalibration("mag", this.target(), this.token())));
    byId("calib-mag-upload").addEventListener("click", () => void this.upload());
    byId("calib-mag-restore").addEventListener("click", () => void this.restore());
    this.apply.addEventListener("click", () =>
      void this.act(() => applyStationCalibration("mag", this.target(), !(this.cal?.applied ?? false), this.token())));
    byId("calib-mag-cancel").addEventListener("click", () => void this.cancel());
    this.showSensor();
    this.renderSession();
  }

  /** Follow the streamed vehicle, the source, and the vehicle's own calibrations (a telemetry frame). */
  render(frame: TelemetryFrame | null): void {
    const live = frame?.link?.kind === "link" && frame.vehicle?.sysid != null;
    const sysid = frame?.vehicle?.sysid ?? null;
    const records = frame?.commands ?? [];
    this.accel.render(sysid, records);
    const onboard = vehicleMagCal(records, sysid);
    if (JSON.stringify(onboard) !== JSON.stringify(this.onboard)) {
      this.onboard = onboard;
      this.renderFits();
    }
    if (live === this.live && sysid === this.sysid) return;
    this.live = live;
    this.sysid = sysid;
    this.controls.disabled = !live;
    this.controls.title = live ? "" : "calibration needs a live link to a vehicle (not a log replay)";
    byId("calib-target").textContent = sysid == null ? "-" : `vehicle ${sysid}`;
    this.followStation();
    this.simAsked = false;
    window.clearInterval(this.timer);
    this.timer = live ? window.setInterval(() => void this.load(), POLL_MS) : undefined;
    if (live) void this.load();
    else this.show(null);
  }

  /** The simulated vehicle's state, when the server hosts one: the turn button follows it. */
  private async loadSim(): Promise<void> {
    if (this.simAsked && this.sim == null) return;
    this.simAsked = true;
    this.sim = await fetchSim();
    this.turn.hidden = this.sim == null;
    this.turn.dataset.sim = this.sim == null ? "absent" : "present";
    if (this.sim == null) return;
    const motion = this.sensor.value === "mag" ? "mag" : "accel";
    this.turn.disabled = !this.sim.can_turn;
    this.turn.title = this.sim.turning ? `turning (${this.sim.turning})` : this.sim.can_turn ? "" :
      "the simulated vehicle turns itself only disarmed on the ground";
    this.turn.dataset.motion = motion;
    this.turn.dataset.turning = this.sim.turning ?? "";
  }

  private async turnSim(): Promise<void> {
    try {
      this.sim = await turnSim(this.sensor.value === "mag" ? "mag" : "accel", this.token());
      this.say(`the simulated vehicle turns itself (${this.sim.turning})`, "ok");
    } catch (e) {
      this.say(problemText(e), "error");
    }
  }

  private target(): number {
    if (this.sysid == null) throw new Error("no vehicle");
    return this.sysid;
  }

  private showSensor(): void {
    const mag = this.sensor.value === "mag";
    byId("calib-mag").hidden = !mag;
    byId("calib-accel").hidden = mag;
    this.panel.dataset.sensor = this.sensor.value;
    this.followStation();
  }

  /** The station's accelerometer session is polled only while its sensor is shown. */
  private followStation(): void {
    this.station.follow(this.live && this.sensor.value === "accel" ? this.sysid : null);
  }

  private async load(): Promise<void> {
    if (this.sysid == null || this.loading) return;
    this.loading = true;
    try {
      this.show(await fetchStationCalibration("mag", this.sysid));
      await this.loadSim();
    } catch (e) {
      this.say(problemText(e), "error");
    } finally {
      this.loading = false;
    }
  }

  /** Run ``call`` (a change of the session), show its answer or its refusal. */
  private async act(call: () => Promise<MagCalibration>): Promise<void> {
    this.say("", "");
    try {
      this.show(await call());
    } catch (e) {
      this.say(problemText(e), "error");
    }
  }

  private async start(): Promise<void> {
    if (this.sysid == null) return;
    const onboard = byId<HTMLInputElement>("calib-mag-onboard").checked;
    if (onboard && !window.confirm(`Also run the compass calibration of vehicle ${this.sysid} itself?\n\n` +
      "The vehicle must be disarmed; its own fit is shown beside the station's.")) return;
    await this.act(() => startStationCalibration("mag", this.target(), this.token()));
    if (onboard) {
      try {
        await submitCommand({ kind: "calibrate", sensor: "mag", confirm: true, sysid: this.target() }, this.token());
      } catch (e) {
        this.say(`the vehicle's own compass calibration: ${problemText(e)}`, "error");
      }
    }
    this.sets.clear();
  }

  private async cancel(): Promise<void> {
    if (this.sysid == null) return;
    this.say("", "");
    try {
      await cancelStationCalibration("mag", this.sysid, this.token());
      if (this.onboard && ["in_progress", "fitted"].includes(this.onboard.state)) {
        await submitCommand({ kind: "cancel_mag_cal", sysid: this.sysid }, this.token());
      }
      this.show(null);
      this.say("calibration cancelled: nothing was uploaded", "ok");
    } catch (e) {
      this.say(problemText(e), "error");
    }
  }

  /** The COMPASS_* an upload (``to`` the fit's) or a restore would set, old -> new, for the confirmation. */
  private changes(to: Record<string, number>, from: Record<string, number> | null): string {
    return Object.entries(to).map(([k, v]) => `${k}: ${from?.[k] != null ? fixed(from[k], 3) : "?"} -> ${fixed(v, 3)}`)
      .join("\n");
  }

  private async upload(): Promise<void> {
    const fit = this.cal?.fit;
    if (this.sysid == null || !fit) return;
    if (!window.confirm(`Upload this compass calibration to vehicle ${this.sysid}?\n\nfitness ` +
      `${fixed(fit.fitness_mgauss, 1)} mG (limit ${fixed(fit.max_fitness_mgauss, 0)}); it flies with it at once:\n\n` +
      `${this.changes(fit.params, this.cal?.previous_params ?? null)}`)) return;
    await this.followSets(() => uploadStationCalibration("mag", this.target(), this.token()), "upload");
  }

  private async restore(): Promise<void> {
    const previous = this.cal?.previous_params;
    if (this.sysid == null || !previous) return;
    if (!window.confirm(`Restore the compass parameters vehicle ${this.sysid} had when this calibration started?\n\n` +
      `${this.changes(previous, this.cal?.fit?.params ?? null)}`)) return;
    await this.followSets(() => restoreStationCalibration("mag", this.target(), this.token()), "restore");
  }

  /** Queue the sets (``call``), then follow each until the vehicle answered it (#calib-mag-sets). */
  private async followSets(call: () => Promise<{ sets: ParamSetRecord[] }>, what: string): Promise<void> {
    this.say("", "");
    try {
      const records = (await call()).sets;
      void this.load();
      const outcome = await this.sets.follow(records, what);
      this.say(outcome.text, outcome.ok ? "ok" : "error");
    } catch (e) {
      this.say(problemText(e), "error");
    }
  }

  private say(text: string, kind: string): void {
    this.error.textContent = text;
    this.error.dataset.kind = kind;
  }

  private show(cal: MagCalibration | null): void {
    this.cal = cal;
    this.renderSession();
    this.renderFits();
  }

  private renderSession(): void {
    const cal = this.cal;
    this.panel.dataset.state = cal?.state ?? "idle";
    const current = step(cal);
    for (const li of byId("calib-mag-steps").querySelectorAll<HTMLLIElement>("li")) {
      const i = STEPS.indexOf(li.dataset.step as (typeof STEPS)[number]);
      li.dataset.state = i < STEPS.indexOf(current) ? "done" : i === STEPS.indexOf(current) ? "current" : "todo";
    }
    byId("calib-mag-instruction").textContent = cal == null ? "Start, then turn the vehicle slowly through every orientation." :
      cal.fit == null ? `Turn the vehicle: every bin of the sphere wants samples (the fit runs at ${fixed(100 * cal.target_coverage, 0)} % coverage, or press "Fit now").` :
        cal.state === "refused" ? "The fit was refused (below): keep turning the vehicle, the next fit follows." :
          cal.state === "accepted" ? "Uploaded: the vehicle corrects its field with the new parameters." :
            "The fit is good: accept and upload it, or apply it to the station's estimators only.";
    const coverage = cal?.coverage ?? 0;
    this.coverage.value = coverage;
    const filled = cal ? cal.bins.flat().filter((n) => n >= cal.bin_min_samples).length : 0;
    byId("calib-mag-coverage-text").textContent = cal ? `${fixed(100 * coverage, 0)} % (${filled} / 80 bins; target ` +
      `${fixed(100 * cal.target_coverage, 0)} %)` : "-";
    byId("calib-mag-counts").textContent = cal ? `samples seen ${cal.samples_seen}, kept ${cal.samples_kept}` +
      `${cal.samples_dropped ? `, dropped ${cal.samples_dropped}` : ""}, left out of the fit ${cal.outliers}` : "-";
    this.renderBins(cal, filled);
    for (const id of ["calib-mag-fit", "calib-mag-cancel"]) byId<HTMLButtonElement>(id).disabled = cal == null;
    byId<HTMLButtonElement>("calib-mag-upload").disabled = !cal?.fit?.accepted || cal.uploaded;
    byId<HTMLButtonElement>("calib-mag-restore").disabled = cal?.previous_params == null;
    this.apply.disabled = !cal?.fit?.accepted || cal.uploaded;
    this.apply.textContent = cal?.applied ? "Stop applying to the station's estimators" : "Apply to the station's estimators";
    this.apply.dataset.applied = String(cal?.applied ?? false);
    const points = cal?.points_mgauss ?? [];
    this.plots.show(points, cal?.fit ?? null, JSON.stringify([cal?.samples_kept, cal?.fit?.fitness_mgauss, cal?.state]));
  }

  private renderBins(cal: MagCalibration | null, filled: number): void {
    const bins = cal?.bins ?? [];
    this.bins.dataset.coverage = String(cal?.coverage ?? 0);
    this.bins.dataset.filled = String(filled);
    const key = JSON.stringify(bins);
    if (this.bins.dataset.key === key) return;
    this.bins.dataset.key = key;
    const rows = [...bins].reverse().map((band, i) => {  // the top band (z up to 1) first
      const tr = document.createElement("tr");
      tr.title = `band ${bins.length - i} of z`;
      tr.append(...band.map((n, sector) => {
        const td = document.createElement("td");
        td.dataset.filled = String(cal != null && n >= cal.bin_min_samples);
        td.title = `${n} samples (sector ${sector + 1} of longitude)`;
        return td;
      }));
      return tr;
    });
    this.bins.replaceChildren(...rows);
  }

  /** The station's fit beside the vehicle's own (its MAG_CAL_REPORT), as COMPASS_* offsets, diagonal and
   * off-diagonal, the fitness against the limit and the verdict; the station's matrix. */
  private renderFits(): void {
    const fit = this.cal?.fit ?? null;
    const compasses = Object.entries(this.onboard?.report?.compasses ?? {}) as [string, MagCalCompass][];
    const progress = this.onboard?.report?.progress ?? {};
    const p = fit?.params;
    const head = document.createElement("tr");
    head.append(cell("th", ""), cell("th", "station"), ...compasses.map(([id]) => cell("th", `vehicle (compass ${id})`)));
    if (!compasses.length && this.onboard) head.append(cell("th", "vehicle"));
    const vehicleOnly = !compasses.length && this.onboard ? [`${this.onboard.state.replaceAll("_", " ")} ${
      Object.values(progress).map((v) => `${fixed(v, 0)} %`).join(", ")}`] : [];
    const station = (names: string[], digits: number) => (p ? names.map((n) => fixed(p[n], digits)).join(", ") : "-");
    this.fits.replaceChildren(head,
      row("offsets (COMPASS_OFS, mG)", station(AXES.map((a) => `COMPASS_OFS_${a}`), 1),
        ...compasses.map(([, c]) => triple(c.offsets_mgauss, 1)), ...vehicleOnly),
      row("diagonal (COMPASS_DIA)", station(AXES.map((a) => `COMPASS_DIA_${a}`), 3),
        ...compasses.map(([, c]) => triple(c.diag, 3))),
      row("off-diagonal (COMPASS_ODI)", station(AXES.map((a) => `COMPASS_ODI_${a}`), 3),
        ...compasses.map(([, c]) => triple(c.offdiag, 3))),
      row("fitness (mG)", fit ? `${fixed(fit.fitness_mgauss, 2)} (limit ${fixed(fit.max_fitness_mgauss, 0)})` : "-",
        ...compasses.map(([, c]) => fixed(c.fitness_mgauss, 2))),
      row("verdict", fit ? (fit.accepted ? "accepted" : "refused") : "-", ...compasses.map(([, c]) => c.status)),
    );
    this.matrix.replaceChildren(...(fit ? fit.matrix.map((r, i) =>
      row(i === 0 ? "matrix M" : "", ...r.map((x) => fixed(x, 4)))) : []),
      ...(fit ? [row("offset c (mG)", ...fit.offset_mgauss.map((x) => fixed(x, 1)))] : []));
    this.verdict.textContent = fit == null ? "" : fit.accepted ?
      `Accepted: fitness ${fixed(fit.fitness_mgauss, 2)} mG <= ${fixed(fit.max_fitness_mgauss, 0)} mG` :
      `Refused: ${fit.reason ?? "the fit failed"}`;
    this.verdict.dataset.verdict = fit == null ? "none" : fit.accepted ? "accepted" : "refused";
  }
}
