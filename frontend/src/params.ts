// The Parameters panel: "Read parameters" (POST /api/params/refresh) and the list's progress (received / total,
// missing), a search over the names (server-side, GET /api/params?search=), and a click on a parameter opens the
// set dialog: the new value, an explicit "Set NAME on vehicle N" as the confirmation, then the vehicle's answer
// (confirmed / rounded to X / refused / timed out) in the dialog. Polls once a second while a live link has a
// vehicle; the controls are disabled otherwise.

import { fetchParamSet, fetchParams, problemText, refreshParams, setParam } from "./api";
import { byId } from "./dom";
import type { ParamEntry, ParamListing, ParamSetRecord, TelemetryFrame } from "./types";

const POLL_MS = 1000;
const SHOWN = 200; // rows at most: search to narrow
const FINAL = new Set(["confirmed", "rounded", "refused", "timed_out"]);

/** "12.3", "1" - the 7 significant digits a float32 holds. */
function shown(value: number): string {
  return String(Number(value.toPrecision(7)));
}

/** The progress line of a listing. */
export function progressText(l: ParamListing): string {
  const s = l.status;
  if (s.state === "idle") return "not read yet";
  const counts = `${s.received} / ${s.total ?? "?"}`;
  const missing = s.missing_count ? `, ${s.missing_count} missing` : "";
  return `${s.state}: ${counts}${missing}`;
}

/** A set's answer in words, for the dialog. */
export function answerText(r: ParamSetRecord): string {
  if (r.state === "queued" || r.state === "sent") return `${r.state}, attempt ${r.attempts}...`;
  return r.state === "timed_out" ? `timed out: ${r.text}` : r.text; // "confirmed: ...", "rounded to ...", "refused: ..."
}

export class ParamsPanel {
  private readonly controls = byId<HTMLFieldSetElement>("params-controls");
  private readonly search = byId<HTMLInputElement>("params-search");
  private readonly body = byId<HTMLTableElement>("params-table").tBodies[0];
  private readonly progress = byId("params-progress");
  private readonly error = byId("params-error");
  private readonly dialog = byId<HTMLDialogElement>("param-dialog");
  private readonly valueInput = byId<HTMLInputElement>("param-dialog-value");
  private readonly result = byId("param-dialog-result");
  private readonly setButton = byId<HTMLButtonElement>("param-dialog-set");
  private sysid: number | null = null;
  private live = false;
  private editing: ParamEntry | null = null;
  private shownKey = "";
  private timer: number | undefined;

  constructor(private readonly token: () => string) {
    byId("params-refresh").addEventListener("click", () => void this.refresh());
    this.search.addEventListener("input", () => void this.load());
    byId("param-form").addEventListener("submit", (ev) => {
      ev.preventDefault();
      void this.submit();
    });
    byId("param-dialog-close").addEventListener("click", () => this.dialog.close());
  }

  /** Follow the streamed vehicle and whether the source is a live link (a telemetry frame). */
  render(frame: TelemetryFrame | null): void {
    const live = frame?.link?.kind === "link" && frame.vehicle?.sysid != null;
    const sysid = frame?.vehicle?.sysid ?? null;
    if (live === this.live && sysid === this.sysid) return;
    this.live = live;
    this.sysid = sysid;
    this.controls.disabled = !live;
    window.clearInterval(this.timer);
    this.timer = live ? window.setInterval(() => void this.load(), POLL_MS) : undefined;
    if (live) void this.load();
  }

  private async refresh(): Promise<void> {
    if (this.sysid == null) return;
    try {
      await refreshParams(this.sysid, this.token());
      this.error.textContent = "";
      await this.load();
    } catch (e) {
      this.error.textContent = problemText(e);
    }
  }

  private async load(): Promise<void> {
    if (this.sysid == null) return;
    try {
      const listing = await fetchParams(this.sysid, this.search.value.trim(), SHOWN);
      this.renderListing(listing);
    } catch (e) {
      this.error.textContent = problemText(e);
    }
  }

  private renderListing(l: ParamListing): void {
    const text = progressText(l) + (l.matches > l.params.length ? ` (${l.params.length} of ${l.matches} shown)` : "");
    if (this.progress.textContent !== text) this.progress.textContent = text;
    this.progress.dataset.state = l.status.state;
    this.progress.title = l.status.text;
    const key = JSON.stringify(l.params.map((p) => [p.name, p.value]));
    if (key === this.shownKey) return;
    this.shownKey = key;
    this.body.replaceChildren(...l.params.map((p) => {
      const tr = document.createElement("tr");
      tr.dataset.name = p.name;
      for (const text of [p.name, shown(p.value), p.type]) {
        tr.append(Object.assign(document.createElement("td"), { textContent: text }));
      }
      tr.addEventListener("click", () => this.open(p));
      return tr;
    }));
  }

  private open(p: ParamEntry): void {
    this.editing = p;
    byId("param-dialog-name").textContent = p.name;
    byId("param-dialog-type").textContent = `(${p.type})`;
    byId("param-dialog-target").textContent = `vehicle ${this.sysid}`;
    byId("param-dialog-current").textContent = shown(p.value);
    this.valueInput.value = shown(p.value);
    this.setButton.textContent = `Set ${p.name} on vehicle ${this.sysid}`;
    this.setButton.disabled = false;
    this.showResult("", "none");
    this.dialog.showModal();
  }

  /** The dialog's Set: the explicit confirmation; then the vehicle's answer, polled until final. */
  private async submit(): Promise<void> {
    const p = this.editing;
    const value = Number(this.valueInput.value);
    if (p == null || this.sysid == null || this.valueInput.value === "" || !Number.isFinite(value)) return;
    this.setButton.disabled = true;
    try {
      let record = await setParam(p.name, value, this.sysid, this.token());
      this.showResult(answerText(record), record.state);
      while (!FINAL.has(record.state)) {
        await new Promise((resolve) => window.setTimeout(resolve, 250));
        record = await fetchParamSet(record.id);
        this.showResult(answerText(record), record.state);
      }
      void this.load();
    } catch (e) {
      this.showResult(problemText(e), "error");
    } finally {
      this.setButton.disabled = false;
    }
  }

  private showResult(text: string, state: string): void {
    this.result.textContent = text;
    this.result.dataset.state = state;
  }
}
