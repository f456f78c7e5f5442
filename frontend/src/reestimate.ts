// The review's "Re-estimate" section: a settings form generated from GET /api/estimator-settings (one input
// per number / integer / boolean / choice, grouped; optional groups with an "on" box), "Re-run" POSTs only the
// changed fields and follows the job; a 422's message per field is shown beside its input. Below: the flight's
// runs and the comparison table of all of them (refreshed when a run is done).
//
// Test hooks: #reestimate-form[data-state] ("loading", "ready", "submitting", "invalid", "error"),
// #reestimate-status[data-state] (the job's state: "queued", "running", "done", "failed", or "invalid",
// "error"), #reestimate-runs[data-rows], #reestimate-compare[data-runs]; each input carries data-path
// ("attitude.kp") and its message is .field-error[data-field="attitude.kp"].

import {
  compareRuns, fetchRunJob, fetchSettingsSchema, fieldProblems, listRuns, problemText, submitRun,
} from "./api";
import { byId } from "./dom";
import type { Comparison, FlightRun, SettingGroup, SettingSpec, SettingValue } from "./types";

const POLL_MS = 250;
const FINAL = new Set(["done", "failed"]);

/** One editable value of the form. */
interface Input {
  path: string[];
  spec: SettingValue;
  el: HTMLInputElement | HTMLSelectElement;
  error: HTMLElement;
}

/** One optional group's "on" box. */
interface Toggle {
  path: string[];
  defaultOn: boolean;
  el: HTMLInputElement;
}

function el<K extends keyof HTMLElementTagNameMap>(tag: K, props: Partial<HTMLElementTagNameMap[K]> = {},
  ...children: Node[]): HTMLElementTagNameMap[K] {
  const e = Object.assign(document.createElement(tag), props);
  e.append(...children);
  return e;
}

/** A default as the text of its input. */
function defaultText(value: unknown): string {
  return value == null ? "" : String(value);
}

/** A number field's text as JSON: "inf"/"-inf" kept as text, a number, else the raw text (the server says
 * what is wrong with it). */
function numberValue(text: string): unknown {
  const t = text.trim();
  if (/^[+-]?inf(inity)?$/i.test(t)) return t.toLowerCase();
  const n = Number(t);
  return t !== "" && Number.isFinite(n) ? n : t;
}

/** Set ``value`` at ``path`` of the nested ``into``. */
function setPath(into: Record<string, unknown>, path: string[], value: unknown): void {
  let node = into;
  for (const key of path.slice(0, -1)) {
    if (node[key] == null || typeof node[key] !== "object") node[key] = {};
    node = node[key] as Record<string, unknown>;
  }
  node[path[path.length - 1]] = value;
}

function fmt(v: unknown): string {
  if (v == null) return "-";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toPrecision(4);
  return typeof v === "object" ? JSON.stringify(v) : String(v);
}

/** The numeric leaves of a comparison row as "vs_onboard.attitude_deg.total" -> value. */
function leaves(obj: unknown, prefix: string, out: Map<string, unknown>): void {
  if (obj != null && typeof obj === "object" && !Array.isArray(obj)) {
    for (const [k, v] of Object.entries(obj)) leaves(v, prefix ? `${prefix}.${k}` : k, out);
  } else if (typeof obj === "number" || obj === null) {
    out.set(prefix, obj);
  }
}

export class Reestimate {
  private readonly form = byId<HTMLFormElement>("reestimate-form");
  private readonly fieldsBox = byId("reestimate-fields");
  private readonly status = byId("reestimate-status");
  private readonly runsTable = byId<HTMLTableElement>("reestimate-runs");
  private readonly compareTable = byId<HTMLTableElement>("reestimate-compare");
  private inputs: Input[] = [];
  private toggles: Toggle[] = [];
  private flightId = 0;
  private opened = 0;

  constructor(private readonly token: () => string) {
    this.form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      void this.rerun();
    });
    byId("reestimate-reset").addEventListener("click", () => this.resetForm());
  }

  /** Load the form, the runs and the comparison of flight ``id``. */
  async open(id: number): Promise<void> {
    const opened = ++this.opened;
    this.flightId = id;
    this.form.dataset.state = "loading";
    this.setStatus("", "");
    this.fieldsBox.replaceChildren();
    this.inputs = [];
    this.toggles = [];
    this.runsTable.replaceChildren();
    this.compareTable.replaceChildren();
    delete this.compareTable.dataset.runs;
    try {
      const schema = await fetchSettingsSchema(id);
      if (opened !== this.opened) return;
      this.fieldsBox.replaceChildren(...this.renderFields(schema.fields, []));
      this.form.dataset.state = "ready";
      await this.refreshRuns();
    } catch (e) {
      if (opened !== this.opened) return;
      this.form.dataset.state = "error";
      this.setStatus("error", problemText(e));
    }
  }

  private renderFields(fields: Record<string, SettingSpec>, path: string[]): HTMLElement[] {
    const out: HTMLElement[] = [];
    const values: HTMLElement[] = [];
    for (const [name, spec] of Object.entries(fields)) {
      const here = [...path, name];
      if (spec.kind === "group") out.push(this.renderGroup(name, spec, here));
      else if (spec.kind === "value") {
        const row = this.renderValue(name, spec, here);
        if (row) values.push(row);
      }
    }
    return [...values, ...out];
  }

  private renderGroup(name: string, spec: SettingGroup, path: string[]): HTMLElement {
    const legend = el("legend", { textContent: name, title: spec.help ?? "" });
    const box = el("fieldset", { className: "settings-group" }, legend);
    box.dataset.group = path.join(".");
    if (spec.optional) {
      const on = el("input", { type: "checkbox", checked: spec.default_enabled, className: "group-on" });
      on.dataset.path = path.join(".");
      legend.append(" ", el("label", {}, on, document.createTextNode(" on")));
      const sync = () => box.classList.toggle("off", !on.checked);
      on.addEventListener("change", sync);
      sync();
      this.toggles.push({ path, defaultOn: spec.default_enabled, el: on });
    }
    box.append(...this.renderFields(spec.fields, path));
    return box;
  }

  private renderValue(name: string, spec: SettingValue, path: string[]): HTMLElement | null {
    let input: HTMLInputElement | HTMLSelectElement;
    if (spec.type === "boolean") {
      input = el("input", { type: "checkbox", checked: spec.default === true });
    } else if (spec.type === "enum") {
      input = el("select", {}, ...(spec.choices ?? []).map((c) => el("option", { value: String(c), textContent: String(c) })));
      input.value = defaultText(spec.default);
    } else if (spec.type === "number" || spec.type === "integer") {
      input = el("input", { type: "text", inputMode: "decimal", size: 9, value: defaultText(spec.default),
        placeholder: defaultText(spec.default) });
    } else {
      return null; // vectors: not edited here
    }
    const key = path.join(".");
    input.dataset.path = key;
    input.id = `setting-${key.replace(/\./g, "-")}`;
    input.title = spec.help ?? "";
    const error = el("span", { className: "field-error" });
    error.dataset.field = key;
    const unit = spec.unit ? ` ${spec.unit}` : "";
    this.inputs.push({ path, spec, el: input, error });
    return el("div", { className: "setting" },
      el("label", { htmlFor: input.id, textContent: name, title: spec.help ?? "" }), input,
      el("span", { className: "setting-unit", textContent: unit }), error);
  }

  private resetForm(): void {
    for (const { spec, el: input } of this.inputs) {
      if (input instanceof HTMLInputElement && input.type === "checkbox") input.checked = spec.default === true;
      else input.value = defaultText(spec.default);
    }
    for (const t of this.toggles) {
      t.el.checked = t.defaultOn;
      t.el.dispatchEvent(new Event("change"));
    }
    this.clearErrors();
  }

  /** The overrides: only what differs from the defaults; an optional group switched off is null, one switched
   * on is {} plus its changed fields; the fields of a group that is off are left out. */
  overrides(): Record<string, unknown> {
    const out: Record<string, unknown> = {};
    const off = this.toggles.filter((t) => !t.el.checked).map((t) => t.path.join("."));
    const isOff = (path: string[]) => off.some((p) => path.join(".").startsWith(`${p}.`));
    for (const t of this.toggles) {
      if (isOff(t.path)) continue;
      if (!t.el.checked && t.defaultOn) setPath(out, t.path, null);
      else if (t.el.checked && !t.defaultOn) setPath(out, t.path, {});
    }
    for (const { path, spec, el: input } of this.inputs) {
      if (isOff(path)) continue;
      if (input instanceof HTMLInputElement && input.type === "checkbox") {
        if (input.checked !== (spec.default === true)) setPath(out, path, input.checked);
      } else if (input.value.trim() !== defaultText(spec.default)) {
        setPath(out, path, spec.type === "enum" ? input.value : numberValue(input.value));
      }
    }
    return out;
  }

  private clearErrors(): void {
    for (const { error, el: input } of this.inputs) {
      error.textContent = "";
      input.removeAttribute("aria-invalid");
    }
  }

  private async rerun(): Promise<void> {
    const id = this.flightId;
    const opened = this.opened;
    this.clearErrors();
    this.form.dataset.state = "submitting";
    this.setStatus("submitting", "submitting…");
    let job;
    try {
      job = await submitRun(id, this.overrides(), this.token());
    } catch (e) {
      if (opened !== this.opened) return;
      const problems = fieldProblems(e);
      if (problems) {
        const loose: string[] = [];
        for (const p of problems) {
          const input = this.inputs.find((i) => i.path.join(".") === p.field);
          if (input) {
            input.error.textContent = p.message;
            input.el.setAttribute("aria-invalid", "true");
          } else {
            loose.push(`${p.field || "settings"}: ${p.message}`);
          }
        }
        this.form.dataset.state = "invalid";
        this.setStatus("invalid", `settings refused (${problems.length} field${problems.length === 1 ? "" : "s"})`
          + (loose.length ? `: ${loose.join("; ")}` : ""));
      } else {
        this.form.dataset.state = "error";
        this.setStatus("error", problemText(e));
      }
      return;
    }
    this.form.dataset.state = "ready";
    while (opened === this.opened) {
      this.setStatus(job.state, `run job ${job.id}: ${job.state}${job.state === "running" ? ` ${Math.round((job.progress ?? 0) * 100)}%` : ""}`
        + (job.message ? ` (${job.message})` : ""));
      if (job.run_id != null) this.status.dataset.runId = String(job.run_id);
      if (FINAL.has(job.state)) break;
      await new Promise((r) => setTimeout(r, POLL_MS));
      try {
        job = await fetchRunJob(job.id);
      } catch (e) {
        this.setStatus("error", problemText(e));
        return;
      }
    }
    if (opened === this.opened) await this.refreshRuns();
  }

  private setStatus(state: string, text: string): void {
    this.status.dataset.state = state;
    this.status.textContent = text;
    if (!state) delete this.status.dataset.runId;
  }

  private async refreshRuns(): Promise<void> {
    const id = this.flightId;
    const [runs, comparison] = await Promise.all([listRuns(id), compareRuns(id)]);
    if (id !== this.flightId) return;
    this.renderRuns(runs);
    this.renderComparison(comparison);
  }

  private renderRuns(runs: FlightRun[]): void {
    const head = el("tr", {}, ...["run", "state", "settings", "seconds", "message"].map((h) => el("th", { textContent: h })));
    const rows = runs.map((r) => {
      const tr = el("tr", {}, el("td", { textContent: String(r.id) }), el("td", { textContent: r.state }),
        el("td", { textContent: r.settings && Object.keys(r.settings).length ? JSON.stringify(r.settings) : "(defaults)" }),
        el("td", { textContent: fmt(r.seconds) }), el("td", { textContent: r.message ?? "" }));
      tr.dataset.run = String(r.id);
      return tr;
    });
    this.runsTable.replaceChildren(el("thead", {}, head), el("tbody", {}, ...rows));
    this.runsTable.dataset.rows = String(runs.length);
  }

  private renderComparison(c: Comparison): void {
    const flat = c.runs.map((row) => {
      const m = new Map<string, unknown>();
      for (const key of ["vs_onboard", "vs_truth", "nis"] as const) leaves(row[key], key, m);
      m.set("height_source_switches", row.height_source_switches ?? null);
      return m;
    });
    const columns = [...new Set(flat.flatMap((m) => [...m.keys()]))];
    const head = el("tr", {}, el("th", { textContent: "run" }), el("th", { textContent: "state" }),
      el("th", { textContent: "s" }), ...columns.map((k) => el("th", { textContent: k.replace(/\./g, " ") })));
    const rows = c.runs.map((row, i) => {
      const tr = el("tr", {}, el("td", { textContent: String(row.run) }), el("td", { textContent: row.state }),
        el("td", { textContent: fmt(row.seconds) }),
        ...columns.map((k) => {
          const td = el("td", { textContent: fmt(flat[i].get(k)) });
          td.dataset.col = k;
          return td;
        }));
      tr.dataset.run = String(row.run);
      return tr;
    });
    this.compareTable.replaceChildren(el("thead", {}, head), el("tbody", {}, ...rows));
    this.compareTable.dataset.runs = String(c.runs.length);
  }
}
