// The Commands panel: the flight-mode select (GET /api/modes of the streamed vehicle) and "Set mode", the
// sensor calibrations, each behind a confirmation (the vehicle must be still and disarmed), the compass
// calibration's progress, its fit to accept (after seeing its fitness) or cancel, arm / disarm (a confirmation;
// "force" asks a second, explicit one: it skips the pre-arm checks), and the command log; a refusal shows the
// vehicle's own reasons ("PreArm: ...") in the log. Every
// command names its vehicle: the one shown (the picker's), written on the panel and in each confirmation. The records come in every telemetry frame
// (``commands``), so nothing polls. The controls are disabled unless the source is a live link with a vehicle.

import { fetchModes, problemText, submitCommand } from "./api";
import { byId } from "./dom";
import type { CommandRecord, CommandRequest, TelemetryFrame } from "./types";

type Sensor = "gyro" | "accel" | "baro" | "mag";

/** What each calibration calibrates, for the confirmation. */
const SENSOR_WORDS: Record<Sensor, string> = {
  gyro: "gyroscopes",
  accel: "accelerometers (simple calibration: the vehicle level)",
  baro: "barometer",
  mag: "compass (then turn the vehicle through every orientation)",
};
const STILL_AND_DISARMED = "The vehicle must be still and disarmed (ArduPilot refuses calibration while armed).";
const FINAL = new Set(["accepted", "denied", "unsupported", "temporarily_rejected", "failed", "cancelled", "timed_out"]);

/** "mode LOITER", "calibrate gyro", "cancel compass calibration". */
export function describe(r: CommandRecord): string {
  if (r.kind === "mode") return `mode ${r.params.mode ?? r.params.custom_mode}`;
  if (r.kind === "calibrate") return `calibrate ${r.params.sensor}`;
  if (r.kind === "arm") return `${r.params.force ? "force " : ""}${r.params.arm ? "arm" : "disarm"}`;
  return "cancel compass calibration";
}

/** The newest compass calibration of ``sysid`` among ``records`` (newest first). */
function magCalibration(records: CommandRecord[], sysid: number | null): CommandRecord | undefined {
  return records.find((r) => r.sysid === sysid && r.kind === "calibrate" && r.params.sensor === "mag");
}

function span(className: string, text: string): HTMLSpanElement {
  return Object.assign(document.createElement("span"), { className, textContent: text });
}

const MODES_RECHECK_MS = 2000; // a firmware table's names are asked again this often (the vehicle's own may come)

export class CommandsPanel {
  private readonly controls = byId<HTMLFieldSetElement>("commands-controls");
  private readonly modeSelect = byId<HTMLSelectElement>("mode-select");
  private readonly modeSet = byId<HTMLButtonElement>("mode-set");
  private readonly magProgress = byId<HTMLProgressElement>("mag-cal-progress");
  private readonly magAccept = byId<HTMLButtonElement>("cal-mag-accept");
  private magFit = ""; // the fitted compass calibration's text, shown in the accept confirmation
  private readonly log = byId<HTMLUListElement>("command-log");
  private readonly error = byId("command-error");
  private sysid: number | null = null;
  private modesFor = ""; // the vehicle (sysid/autopilot/type) whose modes the select shows
  private modeSource: string | null = null; // where the names come from: "vehicle" (its own list), "table"
  private modesLoadedAt = 0; // ms: a table's names are asked again until the vehicle's own list is there
  private modeNames = new Map<number, string>();
  private logShown = "";

  /** ``token``: the API token to send (the link form's field). */
  constructor(private readonly token: () => string) {
    this.modeSet.addEventListener("click", () => {
      const mode = this.modeSelect.value;
      if (this.sysid == null || !mode) return;
      if (!window.confirm(`Set vehicle ${this.sysid} to ${mode}?\n\nIt flies the new mode at once.`)) return;
      void this.send({ kind: "mode", mode, confirm: true, sysid: this.sysid });
    });
    this.magAccept.addEventListener("click", () => {
      if (this.sysid == null) return;
      if (!window.confirm(`Save this compass fit on vehicle ${this.sysid}?\n\n${this.magFit}`)) return;
      void this.send({ kind: "accept_mag_cal", sysid: this.sysid });
    });
    for (const sensor of Object.keys(SENSOR_WORDS) as Sensor[]) {
      byId(`cal-${sensor}`).addEventListener("click", () => this.calibrate(sensor));
    }
    byId("cal-mag-cancel").addEventListener("click", () => {
      if (this.sysid != null) void this.send({ kind: "cancel_mag_cal", sysid: this.sysid });
    });
    byId("arm").addEventListener("click", () => this.arm(true));
    byId("disarm").addEventListener("click", () => this.arm(false));
    this.render(null);
  }

  /** The panel for a frame (null: no frame yet). */
  render(frame: TelemetryFrame | null): void {
    const live = frame?.link?.kind === "link";
    const vehicle = frame?.vehicle ?? null;
    const hb = vehicle?.heartbeat ?? null;
    this.sysid = vehicle?.sysid ?? null;
    this.controls.disabled = !live || this.sysid == null;
    this.controls.title = !live ? "commands need a live link (not a log replay)" : this.sysid == null ? "no vehicle yet" : "";
    const target = this.sysid == null ? "-" : `to vehicle ${this.sysid}`;
    if (byId("command-target").textContent !== target) byId("command-target").textContent = target;
    const label = this.sysid == null ? "Set mode" : `Set mode of vehicle ${this.sysid}`;
    if (this.modeSet.textContent !== label) this.modeSet.textContent = label;
    const key = hb && this.sysid != null ? `${this.sysid}/${hb.autopilot}/${hb.mav_type}` : "";
    const stale = this.modeSource !== "vehicle" && Date.now() - this.modesLoadedAt > MODES_RECHECK_MS;
    if (live && key && (key !== this.modesFor || stale)) {
      this.modesFor = key;
      this.modesLoadedAt = Date.now();
      void this.loadModes(this.sysid as number, hb?.custom_mode ?? null);
    }
    this.renderModeState(hb?.custom_mode ?? null);
    const records = frame?.commands ?? [];
    this.renderMagProgress(records);
    this.renderLog(records);
  }

  private async loadModes(sysid: number, current: number | null): Promise<void> {
    try {
      const table = await fetchModes(sysid);
      const options = table.modes.map((m) =>
        Object.assign(document.createElement("option"), {
          value: m.name, disabled: m.selectable === false,
          textContent: `${m.name} (${m.number})${m.selectable === false ? " - not selectable" : ""}`,
        }));
      if (options.length === 0) {
        options.push(Object.assign(document.createElement("option"), { value: "", textContent: "no mode names for this vehicle" }));
      }
      this.modeSelect.replaceChildren(...options);
      const now = table.modes.find((m) => m.number === (current ?? table.current));
      if (now) this.modeSelect.value = now.name;
      this.modeSelect.dataset.family = table.family ?? "";
      this.modeSelect.dataset.source = table.source ?? "";
      this.modeSource = table.source ?? null;
      this.modeNames = new Map(table.modes.map((m) => [m.number, m.name]));
      this.modeSet.disabled = table.modes.length === 0;
    } catch (e) {
      this.modesFor = ""; // try again with the next frame
      this.show(problemText(e), "error");
    }
  }

  /** "LOITER now; names from the vehicle" (or "from the ArduPlane table"). */
  private renderModeState(current: number | null): void {
    const name = current == null ? "-" : this.modeNames.get(current) ?? `mode ${current}`;
    const from = this.modeSource === "vehicle" ? "names from the vehicle"
      : this.modeSource === "table" ? `names from the ${this.modeSelect.dataset.family || "firmware"} table` : "no names";
    const text = `${name} now; ${from}`;
    const el = byId("mode-source");
    if (el.textContent !== text) el.textContent = text;
  }

  private calibrate(sensor: Sensor): void {
    if (this.sysid == null) return;
    if (!window.confirm(`Calibrate the ${SENSOR_WORDS[sensor]} of vehicle ${this.sysid}?\n\n${STILL_AND_DISARMED}`)) return;
    void this.send({ kind: "calibrate", sensor, confirm: true, sysid: this.sysid });
  }

  /** Arm or disarm after a confirmation; forced, after a second one naming what forcing skips. */
  private arm(arm: boolean): void {
    if (this.sysid == null) return;
    const force = byId<HTMLInputElement>("arm-force").checked;
    const what = arm ? "Arm" : "Disarm";
    const risk = arm ? "The motors may start." : "A flying vehicle falls.";
    if (!window.confirm(`${what} vehicle ${this.sysid}?\n\n${risk}`)) return;
    if (force && !window.confirm(`FORCE: ${what.toLowerCase()} vehicle ${this.sysid} even though ${
      arm ? "its pre-arm checks fail (they are skipped)" : "it may be flying"}?`)) return;
    void this.send({ kind: "arm", arm, force, confirm: true, confirm_force: force, sysid: this.sysid });
  }

  private async send(request: CommandRequest): Promise<void> {
    this.show("", "");
    try {
      const record = await submitCommand(request, this.token());
      this.show(`command ${record.id} (${describe(record)}) sent`, "ok");
    } catch (e) {
      this.show(problemText(e), "error");
    }
  }

  private show(text: string, kind: string): void {
    this.error.textContent = text;
    this.error.dataset.kind = kind;
  }

  /** The progress of this vehicle's newest compass calibration, and its fit to accept. */
  private renderMagProgress(records: CommandRecord[]): void {
    const mag = magCalibration(records, this.sysid);
    this.magAccept.hidden = mag?.state !== "fitted";
    this.magFit = mag?.state === "fitted" ? mag.text : "";
    const value = mag?.progress ?? 0;
    if (this.magProgress.value !== value) this.magProgress.value = value;
    this.magProgress.dataset.state = mag?.state ?? "none";
    this.magProgress.title = mag ? `compass calibration ${mag.state.replaceAll("_", " ")}: ${value} %` : "no compass calibration";
  }

  private renderLog(records: CommandRecord[]): void {
    const key = JSON.stringify(records.map((r) => [r.id, r.state, r.attempts, r.text, r.progress]));
    if (key === this.logShown) return;
    this.logShown = key;
    this.log.replaceChildren(...records.map((r) => {
      const li = document.createElement("li");
      li.dataset.id = String(r.id);
      li.dataset.state = r.state;
      const pill = span("pill", r.state.replaceAll("_", " ") + (r.state === "in_progress" && r.progress != null ? ` ${r.progress} %` : ""));
      pill.dataset.state = r.state;
      li.append(
        span("command-time", new Date(r.created * 1000).toLocaleTimeString()),
        span("command-what", `#${r.id} ${describe(r)} (vehicle ${r.sysid})`),
        pill,
        span("command-attempts", `${r.attempts} ${r.attempts === 1 ? "attempt" : "attempts"}`),
        span("command-text", r.text),
      );
      li.title = FINAL.has(r.state) ? `${r.result ?? "no ACK"}; ${r.vehicle_text.join("; ")}` : r.command_name;
      return li;
    }));
  }
}
