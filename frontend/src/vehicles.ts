// The vehicle picker: one option per vehicle the server knows (``vehicles`` of every frame) plus "auto"
// (the server's default, the first heard: a new vehicle never takes over what the panels and commands follow). Picking one calls back with its sysid (null for auto).

import { mavTypeName } from "./format";
import type { VehicleSummary } from "./types";

const AUTO = "";

export class VehiclePicker {
  private readonly select: HTMLSelectElement;
  private shown = ""; // the option list last built, to rebuild only on a change

  constructor(select: HTMLSelectElement, onPick: (sysid: number | null) => void) {
    this.select = select;
    this.render([]);
    select.addEventListener("change", () => onPick(select.value === AUTO ? null : Number(select.value)));
  }

  /** The options for ``vehicles``; a picked vehicle no longer heard stays listed as "not heard". */
  render(vehicles: VehicleSummary[]): void {
    const picked = this.select.value;
    const options: [string, string][] = [[AUTO, vehicles.length > 1 ? "auto (first heard)" : "auto"]];
    for (const v of vehicles) options.push([String(v.sysid), `${v.sysid}: ${mavTypeName(v.mav_type)}${v.armed ? ", armed" : ""}`]);
    if (picked !== AUTO && !vehicles.some((v) => String(v.sysid) === picked)) options.push([picked, `${picked}: not heard`]);
    const key = JSON.stringify(options);
    if (key === this.shown) return;
    this.shown = key;
    this.select.replaceChildren(...options.map(([value, text]) =>
      Object.assign(document.createElement("option"), { value, textContent: text })));
    this.select.value = picked;
    this.select.dataset.count = String(vehicles.length);
  }
}
