// Importing a log into the library from the browser: the chosen file is uploaded (POST /api/flights/import,
// progress of the bytes sent), then its import job is followed (GET /api/flights/imports/{job}, progress of
// the analysis) until the flight is added, found to duplicate one (named), or refused (the server's reason).
// Read from the page (tests/browser): ``data-state`` ("uploading", then the job's states, or "error" when the
// upload itself failed) and ``data-flight-id`` on #flights-import-status.

import { fetchImport, importFlight, problemText } from "./api";
import { byId } from "./dom";
import { routeHash } from "./router";
import type { ImportJob, ImportState } from "./types";

const POLL_MS = 300;
const FINAL: ImportState[] = ["added", "duplicate", "refused", "failed"];

const sleep = (ms: number) => new Promise((resolve) => setTimeout(resolve, ms));

export class FlightImport {
  private readonly input = byId<HTMLInputElement>("flights-upload");
  private readonly progress = byId<HTMLProgressElement>("flights-import-progress");
  private readonly status = byId("flights-import-status");

  /** ``onFinished``: a job ended (the list may have changed). */
  constructor(private readonly token: () => string, private readonly onFinished: (job: ImportJob) => void) {
    this.input.addEventListener("change", () => void this.importChosen());
  }

  private async importChosen(): Promise<void> {
    const file = this.input.files?.[0];
    if (!file) return;
    this.input.disabled = true;
    this.progress.hidden = false;
    delete this.status.dataset.flightId;
    try {
      this.show("uploading", `uploading ${file.name}`, 0);
      let job = await importFlight(file, this.token(), (f) => this.show("uploading", `uploading ${file.name}`, f));
      while (!FINAL.includes(job.state)) {
        this.show(job.state, `${job.state} ${job.name}`, job.progress);
        await sleep(POLL_MS);
        job = await fetchImport(job.id);
      }
      this.finished(job);
      this.onFinished(job);
    } catch (e) {
      this.show("error", problemText(e), null);
    } finally {
      this.progress.hidden = true;
      this.input.disabled = false;
      this.input.value = ""; // choosing the same file again imports it again
    }
  }

  private finished(job: ImportJob): void {
    const id = job.flight_id;
    if (id != null) this.status.dataset.flightId = String(id);
    const text = job.state === "added" ? `added ${job.name} as flight ${id}`
      : job.state === "duplicate" ? `${job.name} is already in the library: flight ${id}`
      : `${job.state} ${job.name}: ${job.message ?? "no reason given"}`;
    this.show(job.state, text, null);
    if (id != null && (job.state === "added" || job.state === "duplicate")) {
      this.status.append(" ", Object.assign(document.createElement("a"), { href: routeHash({ view: "flight", id }), textContent: "open" }));
    }
  }

  /** The status line; ``fraction`` (0..1) on the progress bar, null: not shown. */
  private show(state: ImportState | "uploading" | "error", text: string, fraction: number | null): void {
    this.status.dataset.state = state;
    this.status.textContent = text;
    if (fraction != null) this.progress.value = fraction;
  }
}
