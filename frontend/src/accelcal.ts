// The wizard's accelerometer step: ArduPilot's own 6-position calibration driven from the station. "Start" sends
// MAV_CMD_PREFLIGHT_CALIBRATION (param5 = 1, POST /api/commands {"kind": "calibrate", "sensor": "accel6"}, behind a
// confirmation); the vehicle asks for each pose with MAV_CMD_ACCELCAL_VEHICLE_POS (the record's ``pose``: asked,
// ArduPilot's name and words, those done), shown here as a picture of the vehicle in that pose (inline SVG, seen
// from behind for the level / side / back poses, from its left for nose down / up) with its name; "Vehicle is in
// position" answers with the same position ({"kind": "accel_pose", "position"}); the six poses' progress and the
// vehicle's result (it saves INS_ACCOFFS / INS_ACCSCAL itself). Everything comes in the telemetry frames'
// ``commands``: nothing polls.

import { problemText, submitCommand } from "./api";
import { byId } from "./dom";
import type { CommandRecord, CommandRequest } from "./types";

/** ArduPilot's ACCELCAL_VEHICLE_POS order (backend/link/commands.py ACCEL_POSES). */
export const POSES: { position: number; name: string; words: string }[] = [
  { position: 1, name: "LEVEL", words: "level" },
  { position: 2, name: "LEFT", words: "on its LEFT side" },
  { position: 3, name: "RIGHT", words: "on its RIGHT side" },
  { position: 4, name: "NOSEDOWN", words: "nose DOWN" },
  { position: 5, name: "NOSEUP", words: "nose UP" },
  { position: 6, name: "BACK", words: "on its BACK" },
];

const SVG_NS = "http://www.w3.org/2000/svg";
// seen from behind: fuselage section, wings, the fin on top (the vehicle's left on the picture's left)
const REAR = `<ellipse cx="0" cy="0" rx="9" ry="9" fill="#5a5a64"/>
  <path d="M-9 0 L-70 -4 L-70 4 Z M9 0 L70 -4 L70 4 Z" fill="#e68c28"/>
  <path d="M0 -9 L-4 -30 L4 -30 Z" fill="#5a5a64"/><text x="-66" y="-10" font-size="11">L</text>
  <text x="58" y="-10" font-size="11">R</text>`;
// seen from its left side: nose to the picture's right, the fin on top at the tail
const SIDE = `<path d="M-55 -4 L45 -5 Q60 0 45 5 L-55 4 Z" fill="#5a5a64"/>
  <path d="M-55 -4 L-62 -26 L-48 -4 Z" fill="#5a5a64"/><ellipse cx="5" cy="0" rx="14" ry="4" fill="#e68c28"/>
  <text x="50" y="-10" font-size="11">nose</text>`;
const VIEW: Record<number, { body: string; angle: number }> = {
  1: { body: REAR, angle: 0 }, 2: { body: REAR, angle: -90 }, 3: { body: REAR, angle: 90 },
  4: { body: SIDE, angle: 90 }, 5: { body: SIDE, angle: -90 }, 6: { body: REAR, angle: 180 },
};

/** An inline SVG of the vehicle in pose ``position`` (1-6) above the ground, ``size`` px wide. */
export function posePicture(position: number, size: number): SVGSVGElement {
  const svg = document.createElementNS(SVG_NS, "svg");
  svg.setAttribute("viewBox", "-80 -80 160 170");
  svg.setAttribute("width", String(size));
  svg.setAttribute("height", String(Math.round(size * 170 / 160)));
  svg.setAttribute("role", "img");
  const pose = POSES[position - 1];
  svg.setAttribute("aria-label", `the vehicle ${pose.words}`);
  svg.dataset.position = String(position);
  const { body, angle } = VIEW[position];
  svg.innerHTML = `<g transform="translate(0 ${position === 1 || position === 6 ? 50 : 5}) rotate(${angle})">${body}</g>
    <line x1="-78" y1="80" x2="78" y2="80" stroke="#8a949e" stroke-width="3"/>`;
  return svg;
}

/** The newest 6-position accelerometer calibration of ``sysid`` among ``records`` (newest first). */
function accel6(records: CommandRecord[], sysid: number | null): CommandRecord | undefined {
  return records.find((r) => r.sysid === sysid && r.kind === "calibrate" && r.params.sensor === "accel6");
}

export class AccelDialogue {
  private readonly start = byId<HTMLButtonElement>("calib-accel-start");
  private readonly confirm = byId<HTMLButtonElement>("calib-accel-confirm");
  private readonly picture = byId("calib-accel-picture");
  private readonly asked = byId("calib-accel-asked");
  private readonly poses = byId<HTMLOListElement>("calib-accel-poses");
  private readonly result = byId("calib-accel-result");
  private readonly error = byId("calib-accel-error");
  private sysid: number | null = null;
  private askedPosition: number | null = null;
  private shown = "";

  constructor(private readonly token: () => string) {
    this.poses.replaceChildren(...POSES.map((p) => {
      const li = document.createElement("li");
      li.dataset.position = String(p.position);
      li.dataset.state = "pending";
      li.append(posePicture(p.position, 56), Object.assign(document.createElement("span"), { textContent: p.name }));
      return li;
    }));
    this.start.addEventListener("click", () => {
      if (this.sysid == null) return;
      if (!window.confirm(`Calibrate the accelerometers of vehicle ${this.sysid} in six positions?\n\nThe vehicle ` +
        "must be disarmed; it asks for each position in turn, and saves the result itself.")) return;
      void this.send({ kind: "calibrate", sensor: "accel6", confirm: true, sysid: this.sysid });
    });
    this.confirm.addEventListener("click", () => {
      if (this.sysid != null && this.askedPosition != null) {
        void this.send({ kind: "accel_pose", position: this.askedPosition, sysid: this.sysid });
      }
    });
  }

  /** The dialogue of vehicle ``sysid`` from the frame's command records. */
  render(sysid: number | null, records: CommandRecord[]): void {
    this.sysid = sysid;
    const r = accel6(records, sysid);
    const pose = r?.pose ?? null;
    const key = JSON.stringify([sysid, r?.id, r?.state, pose, r?.text]);
    if (key === this.shown) return;
    this.shown = key;
    const running = r != null && !["accepted", "failed", "denied", "unsupported", "temporarily_rejected",
      "cancelled", "timed_out"].includes(r.state);
    this.start.disabled = running;
    this.askedPosition = running ? (pose?.asked ?? null) : null;
    this.confirm.disabled = this.askedPosition == null;
    const done = new Set(pose?.done ?? []);
    for (const li of this.poses.querySelectorAll<HTMLLIElement>("li")) {
      const position = Number(li.dataset.position);
      li.dataset.state = done.has(position) ? "done" : position === this.askedPosition ? "asked" : "pending";
    }
    if (this.askedPosition != null) {
      this.picture.replaceChildren(posePicture(this.askedPosition, 160));
      this.asked.textContent = `Place vehicle ${pose?.words ?? POSES[this.askedPosition - 1].words}, hold it still, ` +
        "then press \"Vehicle is in position\"";
    } else {
      this.picture.replaceChildren();
      this.asked.textContent = running ? "the vehicle is collecting: hold it still" : "";
    }
    this.asked.dataset.position = String(this.askedPosition ?? "");
    this.result.textContent = r ? `${r.state.replaceAll("_", " ")}: ${done.size} / 6 positions; ${r.text}` : "";
    this.result.dataset.state = r?.state ?? "none";
  }

  private async send(request: CommandRequest): Promise<void> {
    this.error.textContent = "";
    try {
      await submitCommand(request, this.token());
    } catch (e) {
      this.error.textContent = problemText(e);
    }
  }
}
