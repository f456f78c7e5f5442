// The flight list (#/flights): the library's flights searched by the server (``q``), sorted by a click on a
// column header (again: the other way), notes and tags edited in place (PATCH, saved when the box changes),
// delete after a confirmation (DELETE). The id opens the flight's review.
// Read from the page (tests/browser): ``data-rows`` and ``data-sort`` ("key:asc|desc") on #flights-table,
// ``data-id`` on each row, ``data-save`` ("saving" | "saved" | "error") on a notes or tags box.

import { changeFlight, deleteFlight, listFlights, problemText } from "./api";
import { byId } from "./dom";
import { flightFields, parseTags, tagsText } from "./flightformat";
import { routeHash } from "./router";
import type { Flight, FlightChange } from "./types";

const SEARCH_DELAY_MS = 250; // typing pauses this long before the server is asked

type Value = string | number | null;

interface Column {
  key: string;
  label: string;
  /** What the column sorts by (null last). */
  sort: (f: Flight) => Value;
}

const COLUMNS: Column[] = [
  { key: "id", label: "id", sort: (f) => f.id },
  { key: "file", label: "file", sort: (f) => f.original_name.toLowerCase() },
  { key: "source", label: "source", sort: (f) => f.source },
  { key: "vehicle", label: "vehicle", sort: (f) => f.vehicle.sysid },
  { key: "start", label: "start (UTC)", sort: (f) => f.start_utc },
  { key: "duration", label: "duration", sort: (f) => f.duration_s },
  { key: "distance", label: "distance", sort: (f) => f.distance_m },
  { key: "max altitude", label: "max alt", sort: (f) => f.max_alt_m },
  { key: "tags", label: "tags", sort: (f) => tagsText(f.tags).toLowerCase() },
  { key: "notes", label: "notes", sort: (f) => f.notes.toLowerCase() },
];

function compare(a: Value, b: Value): number {
  if (a == null || b == null) return a == null ? (b == null ? 0 : 1) : -1;
  return a < b ? -1 : a > b ? 1 : 0;
}

export class FlightList {
  private readonly table = byId<HTMLTableElement>("flights-table");
  private readonly body = this.table.tBodies[0];
  private readonly search = byId<HTMLInputElement>("flights-search");
  private readonly empty = byId("flights-empty");
  private readonly error = byId("flights-error");
  private readonly dialog = byId<HTMLDialogElement>("flight-delete-dialog");
  private flights: Flight[] = [];
  private sortKey = "id";
  private descending = true; // newest first, as the server lists them
  private searchTimer: number | undefined;
  private request = 0; // the latest list request; older answers are dropped

  constructor(private readonly token: () => string) {
    this.renderHeader();
    this.search.addEventListener("input", () => {
      clearTimeout(this.searchTimer);
      this.searchTimer = window.setTimeout(() => void this.refresh(), SEARCH_DELAY_MS);
    });
  }

  /** List the flights matching the search box again. */
  async refresh(): Promise<void> {
    const request = ++this.request;
    try {
      const flights = await listFlights(this.search.value.trim());
      if (request !== this.request) return;
      this.flights = flights;
      this.showError("");
      this.render();
    } catch (e) {
      if (request === this.request) this.showError(problemText(e));
    }
  }

  private renderHeader(): void {
    const row = document.createElement("tr");
    for (const c of COLUMNS) {
      const th = document.createElement("th");
      const button = Object.assign(document.createElement("button"), { type: "button", textContent: c.label, className: "sort" });
      button.dataset.key = c.key;
      button.addEventListener("click", () => this.sortBy(c.key));
      th.append(button);
      row.append(th);
    }
    row.append(document.createElement("th"));
    this.table.tHead?.replaceChildren(row);
  }

  private sortBy(key: string): void {
    this.descending = key === this.sortKey ? !this.descending : false;
    this.sortKey = key;
    this.render();
  }

  private render(): void {
    const column = COLUMNS.find((c) => c.key === this.sortKey) ?? COLUMNS[0];
    const sign = this.descending ? -1 : 1;
    const sorted = [...this.flights].sort((a, b) => {
      const av = column.sort(a);
      const bv = column.sort(b);
      return av == null || bv == null ? compare(av, bv) : sign * compare(av, bv) || a.id - b.id;
    });
    this.body.replaceChildren(...sorted.map((f) => this.row(f)));
    this.table.dataset.rows = String(sorted.length);
    this.table.dataset.sort = `${this.sortKey}:${this.descending ? "desc" : "asc"}`;
    for (const th of this.table.tHead?.querySelectorAll("th") ?? []) th.removeAttribute("aria-sort");
    const th = this.table.tHead?.querySelector(`button[data-key="${CSS.escape(this.sortKey)}"]`)?.parentElement;
    th?.setAttribute("aria-sort", this.descending ? "descending" : "ascending");
    this.empty.hidden = sorted.length > 0;
    this.empty.textContent = this.search.value.trim() ? "no flight matches the search" : "no flights in the library yet";
  }

  private row(f: Flight): HTMLTableRowElement {
    const tr = document.createElement("tr");
    tr.dataset.id = String(f.id);
    const cell = (...children: (Node | string)[]) => {
      const td = document.createElement("td");
      td.append(...children);
      tr.append(td);
      return td;
    };
    cell(Object.assign(document.createElement("a"), { href: routeHash({ view: "flight", id: f.id }), textContent: String(f.id), className: "flight-open" }));
    const fields = flightFields(f);
    for (const key of ["file", "source", "vehicle", "start", "duration", "distance", "max altitude"]) {
      cell(fields[key]).dataset.col = key;
    }
    cell(this.editor(f, "tags", tagsText(f.tags), (text) => ({ tags: parseTags(text) })));
    cell(this.editor(f, "notes", f.notes, (text) => ({ notes: text })));
    const del = Object.assign(document.createElement("button"), { type: "button", textContent: "Delete", className: "flight-delete" });
    del.addEventListener("click", () => void this.confirmDelete(f));
    cell(del);
    return tr;
  }

  /** A box editing one field of ``f``; its change is saved (PATCH) with ``change(text)``. */
  private editor(f: Flight, field: "tags" | "notes", text: string, change: (text: string) => FlightChange): HTMLInputElement {
    const box = Object.assign(document.createElement("input"), { type: "text", value: text, className: `flight-${field}` });
    box.setAttribute("aria-label", `${field} of flight ${f.id}`);
    if (field === "tags") box.placeholder = "tag, tag";
    box.addEventListener("change", async () => {
      box.dataset.save = "saving";
      try {
        const saved = await changeFlight(f.id, change(box.value), this.token());
        Object.assign(f, { notes: saved.notes, tags: saved.tags });
        if (field === "tags") box.value = tagsText(saved.tags);
        box.dataset.save = "saved";
        box.title = "";
      } catch (e) {
        box.dataset.save = "error";
        box.title = problemText(e);
        this.showError(problemText(e));
      }
    });
    return box;
  }

  /** Ask (the delete dialog), then delete flight ``f`` and list again. */
  private async confirmDelete(f: Flight): Promise<void> {
    byId("flight-delete-name").textContent = `${f.id} (${f.original_name})`;
    this.dialog.returnValue = "";
    this.dialog.showModal();
    await new Promise((resolve) => this.dialog.addEventListener("close", resolve, { once: true }));
    if (this.dialog.returnValue !== "delete") return;
    try {
      await deleteFlight(f.id, this.token());
      this.showError("");
    } catch (e) {
      this.showError(problemText(e));
    }
    await this.refresh();
  }

  private showError(text: string): void {
    this.error.textContent = text;
    this.error.dataset.kind = text ? "error" : "";
  }
}
