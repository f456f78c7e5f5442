// The parameter sets an upload or a restore of a station-side calibration queued, each followed (GET
// /api/params/sets/{id}) until the vehicle answered it, listed with its state: ``data-state`` and ``data-name`` on
// each item, ``data-what`` (upload / restore) and, once all answered, ``data-done`` ("confirmed" / "failed") on
// the list (tests/browser).

import { fetchParamSet } from "./api";
import { fixed } from "./format";
import type { ParamSetRecord } from "./types";

const POLL_MS = 250;
const FINAL = new Set(["confirmed", "rounded", "refused", "timed_out"]);

export class ParamSetsList {
  constructor(private readonly list: HTMLUListElement) {}

  clear(): void {
    this.list.replaceChildren();
    delete this.list.dataset.done;
  }

  /** Show ``records`` (of an ``what``) and follow them until each is answered; a summary of the outcome. */
  async follow(records: ParamSetRecord[], what: string): Promise<{ text: string; ok: boolean }> {
    this.list.dataset.what = what;
    this.render(records);
    while (records.some((r) => !FINAL.has(r.state))) {
      await new Promise((resolve) => window.setTimeout(resolve, POLL_MS));
      records = await Promise.all(records.map((r) => (FINAL.has(r.state) ? r : fetchParamSet(r.id))));
      this.render(records);
    }
    const failed = records.filter((r) => r.state !== "confirmed" && r.state !== "rounded");
    this.list.dataset.done = failed.length ? "failed" : "confirmed";
    return failed.length ? { text: `${what}: ${failed.length} of ${records.length} parameters not confirmed`, ok: false }
      : { text: `${what}: all ${records.length} parameters confirmed by the vehicle`, ok: true };
  }

  private render(records: ParamSetRecord[]): void {
    delete this.list.dataset.done;
    this.list.replaceChildren(...records.map((r) => {
      const li = document.createElement("li");
      li.dataset.state = r.state;
      li.dataset.name = r.name;
      const pill = Object.assign(document.createElement("span"), { className: "pill", textContent: r.state.replaceAll("_", " ") });
      pill.dataset.state = r.state;
      li.append(`${r.name} = ${fixed(r.value, 4)} `, pill, ` ${r.text}`);
      return li;
    }));
  }
}
