// The wizard's accelerometer fitted by the station (/api/calibration/accel): choose the 6-parameter fit (the six
// faces: offsets and scales, what ArduPilot holds) or the 9-parameter one (nine poses or more: and cross-axis
// terms); Start; the pose asked for next shown as a picture and named (a face, or "TILTED": any other still pose),
// the six faces collected, the poses held and whether the vehicle is still now; the fit (offset m/s^2, matrix,
// the residual m/s^2 and milli-g against its limit over the poses fitted and over every pose held, the verdict
// and its reason, its INS_ACC* parameters); Accept and upload (confirmation, each set followed), apply to the
// station's estimators, restore (confirmation), cancel. Polled (POLL_MS) while a live link has a vehicle.
// Readable from the page: ``data-state`` on #calib-acc (idle, collecting, fitted, refused, accepted), ``data-asked``
// on #calib-acc-asked, each face's ``data-state`` (collected / asked / pending) in #calib-acc-faces.

import { POSES, posePicture } from "./accelcal";
import {
  applyStationCalibration, cancelStationCalibration, fetchStationCalibration, fitStationCalibration, problemText,
  restoreStationCalibration, startStationCalibration, uploadStationCalibration,
} from "./api";
import { byId } from "./dom";
import { fixed } from "./format";
import { ParamSetsList } from "./paramsets";
import type { AccelCalibration, ParamSets } from "./types";

const POLL_MS = 500;
const MG_PER_MPS2 = 1000 / 9.80665;

function row(label: string, ...values: string[]): HTMLTableRowElement {
  const tr = document.createElement("tr");
  tr.append(Object.assign(document.createElement("th"), { textContent: label }),
    ...values.map((v) => Object.assign(document.createElement("td"), { textContent: v })));
  return tr;
}

export class AccelStation {
  private readonly box = byId("calib-acc");
  private readonly parameters = byId<HTMLSelectElement>("calib-acc-parameters");
  private readonly picture = byId("calib-acc-picture");
  private readonly asked = byId("calib-acc-asked");
  private readonly faces = byId<HTMLOListElement>("calib-acc-faces");
  private readonly fitTable = byId<HTMLTableElement>("calib-acc-fit");
  private readonly verdict = byId("calib-acc-verdict");
  private readonly apply = byId<HTMLButtonElement>("calib-acc-apply");
  private readonly error = byId("calib-acc-error");
  private readonly sets = new ParamSetsList(byId<HTMLUListElement>("calib-acc-sets"));
  private sysid: number | null = null;
  private cal: AccelCalibration | null = null;
  private timer: number | undefined;
  private loading = false;

  constructor(private readonly token: () => string) {
    this.faces.replaceChildren(...POSES.map((p) => {
      const li = document.createElement("li");
      li.dataset.face = p.name;
      li.dataset.state = "pending";
      li.append(posePicture(p.position, 56), Object.assign(document.createElement("span"), { textContent: p.name }));
      return li;
    }));
    byId("calib-acc-start").addEventListener("click", () => void this.act(() =>
      startStationCalibration("accel", this.target(), this.token(), { parameters: Number(this.parameters.value) })));
    byId("calib-acc-fit-now").addEventListener("click", () =>
      void this.act(() => fitStationCalibration("accel", this.target(), this.token())));
    this.apply.addEventListener("click", () => void this.act(() =>
      applyStationCalibration("accel", this.target(), !(this.cal?.applied ?? false), this.token())));
    byId("calib-acc-upload").addEventListener("click", () => void this.upload());
    byId("calib-acc-restore").addEventListener("click", () => void this.restore());
    byId("calib-acc-cancel").addEventListener("click", () => void this.cancel());
    this.render();
  }

  /** Follow vehicle ``sysid`` of a live link (null: none; polling stops). */
  follow(sysid: number | null): void {
    this.sysid = sysid;
    window.clearInterval(this.timer);
    this.timer = sysid != null ? window.setInterval(() => void this.load(), POLL_MS) : undefined;
    if (sysid != null) void this.load();
    else this.show(null);
  }

  private target(): number {
    if (this.sysid == null) throw new Error("no vehicle");
    return this.sysid;
  }

  private async load(): Promise<void> {
    if (this.sysid == null || this.loading) return;
    this.loading = true;
    try {
      this.show(await fetchStationCalibration("accel", this.sysid));
    } catch (e) {
      this.say(problemText(e));
    } finally {
      this.loading = false;
    }
  }

  private async act(call: () => Promise<AccelCalibration>): Promise<void> {
    this.say("");
    try {
      this.show(await call());
    } catch (e) {
      this.say(problemText(e));
    }
  }

  private async cancel(): Promise<void> {
    this.say("");
    try {
      await cancelStationCalibration("accel", this.target(), this.token());
      this.show(null);
      this.sets.clear();
    } catch (e) {
      this.say(problemText(e));
    }
  }

  private changes(to: Record<string, number>, from: Record<string, number> | null): string {
    return Object.entries(to).map(([k, v]) => `${k}: ${from?.[k] != null ? fixed(from[k], 4) : "?"} -> ${fixed(v, 4)}`)
      .join("\n");
  }

  private async upload(): Promise<void> {
    const fit = this.cal?.fit;
    if (this.sysid == null || !fit?.params) return;
    if (!window.confirm(`Upload this accelerometer calibration to vehicle ${this.sysid}?\n\nresidual ` +
      `${fixed(fit.residual_mps2, 3)} m/s^2; it flies with it at once:\n\n` +
      `${this.changes(fit.params, this.cal?.previous_params ?? null)}`)) return;
    await this.followSets(() => uploadStationCalibration("accel", this.target(), this.token()), "upload");
  }

  private async restore(): Promise<void> {
    const previous = this.cal?.previous_params;
    if (this.sysid == null || !previous) return;
    if (!window.confirm(`Restore the accelerometer parameters vehicle ${this.sysid} had when this calibration ` +
      `started?\n\n${this.changes(previous, this.cal?.fit?.params ?? null)}`)) return;
    await this.followSets(() => restoreStationCalibration("accel", this.target(), this.token()), "restore");
  }

  private async followSets(call: () => Promise<ParamSets>, what: string): Promise<void> {
    this.say("");
    try {
      const records = (await call()).sets;
      void this.load();
      const outcome = await this.sets.follow(records, what);
      this.say(outcome.ok ? "" : outcome.text);
    } catch (e) {
      this.say(problemText(e));
    }
  }

  private say(text: string): void {
    this.error.textContent = text;
  }

  private show(cal: AccelCalibration | null): void {
    this.cal = cal;
    this.render();
  }

  private render(): void {
    const cal = this.cal;
    this.box.dataset.state = cal?.state ?? "idle";
    const collected = new Set(cal?.faces ?? []);
    const asked = cal?.state === "collecting" || cal?.state === "refused" ? cal.asked : null;
    for (const li of this.faces.querySelectorAll<HTMLLIElement>("li")) {
      const face = li.dataset.face ?? "";
      li.dataset.state = collected.has(face) ? "collected" : face === asked ? "asked" : "pending";
    }
    const pose = POSES.find((p) => p.name === asked);
    const key = String(asked);
    if (this.picture.dataset.asked !== key) {
      this.picture.dataset.asked = key;
      this.picture.replaceChildren(...(pose ? [posePicture(pose.position, 140)] : []));
    }
    this.asked.dataset.asked = asked ?? "";
    this.asked.textContent = cal == null ? "" : asked == null ? "No more poses needed." : pose ?
      `Hold the vehicle ${pose.words} (${pose.name}), still${cal.still ? ": still now" : ""}` :
      `Hold the vehicle still in any other tilted pose (${cal.poses.length} of 9 poses held)`;
    byId("calib-acc-counts").textContent = cal == null ? "-" : `${cal.parameters}-parameter fit; faces ` +
      `${collected.size} / 6, poses held ${cal.poses.length}; samples seen ${cal.samples_seen}, kept ${cal.samples_kept}`;
    const fit = cal?.fit ?? null;
    this.fitTable.replaceChildren(...(fit ? [
      row("offset (m/s^2)", ...fit.offset_mps2.map((x) => fixed(x, 4))),
      ...fit.matrix.map((r, i) => row(i === 0 ? "matrix" : "", ...r.map((x) => fixed(x, 5)))),
      row("residual, poses fitted", `${fixed(fit.residual_mps2, 4)} m/s^2`, `${fixed(fit.residual_mg, 1)} mg`,
        `limit ${fixed(fit.max_residual_mps2, 3)} m/s^2 (${fixed(fit.max_residual_mps2 * MG_PER_MPS2, 0)} mg)`),
      row("residual, every pose held", fit.residual_all_mps2 == null ? "-" : `${fixed(fit.residual_all_mps2, 4)} m/s^2`,
        fit.residual_all_mps2 == null ? "" : `${fixed(fit.residual_all_mps2 * MG_PER_MPS2, 1)} mg`),
      row("parameters", `${fit.parameters} from ${fit.poses_used} poses`),
      ...(fit.params ? Object.entries(fit.params).map(([k, v]) => row(k, fixed(v, 5))) :
        [row("INS_ACC*", fit.params_reason ?? "-")]),
    ] : []));
    this.verdict.textContent = fit == null ? "" : fit.accepted ? `Accepted: residual ${fixed(fit.residual_mps2, 4)} ` +
      `m/s^2 <= ${fixed(fit.max_residual_mps2, 3)}` : `Refused: ${fit.reason ?? "the fit failed"}`;
    this.verdict.dataset.verdict = fit == null ? "none" : fit.accepted ? "accepted" : "refused";
    for (const id of ["calib-acc-fit-now", "calib-acc-cancel"]) byId<HTMLButtonElement>(id).disabled = cal == null;
    byId<HTMLButtonElement>("calib-acc-upload").disabled = !fit?.accepted || fit.params == null || !!cal?.uploaded;
    byId<HTMLButtonElement>("calib-acc-restore").disabled = cal?.previous_params == null;
    this.apply.disabled = !fit?.accepted || !!cal?.uploaded;
    this.apply.textContent = cal?.applied ? "Stop applying to the station's estimators" : "Apply to the station's estimators";
  }
}
