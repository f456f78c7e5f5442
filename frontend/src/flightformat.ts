// How a library flight's fields read in the list and the review (shared by both).

import { clock, distance, fixed, mavTypeName, utcTime } from "./format";
import type { Flight } from "./types";

/** "sysid 1, flapping wing, ArduPlane V4.5" (the parts the log knows). */
export function vehicleText(f: Flight): string {
  const v = f.vehicle;
  const parts = [v.sysid == null ? null : `sysid ${v.sysid}`, v.mav_type == null ? null : mavTypeName(v.mav_type), v.firmware];
  return parts.filter((p) => p).join(", ") || "-";
}

/** The flight's fields as people read them, in the list's order. */
export function flightFields(f: Flight): Record<string, string> {
  return {
    file: f.original_name,
    source: f.source,
    vehicle: vehicleText(f),
    start: utcTime(f.start_utc),
    duration: clock(f.duration_s),
    distance: distance(f.distance_m),
    "max altitude": f.max_alt_m == null ? "-" : `${fixed(f.max_alt_m, 1)} m`,
  };
}

/** Tags as typed in one box: "a, b" <-> ["a", "b"]. */
export const tagsText = (tags: string[]) => tags.join(", ");
export const parseTags = (text: string) => text.split(",").map((t) => t.trim()).filter((t) => t !== "");
