// Number formatting and unit conversion for display (the UI shows degrees; the wire carries rad).

export const RAD_TO_DEG = 180 / Math.PI;

/** Degrees from radians, null stays null. */
export function deg(rad: number | null | undefined): number | null {
  return rad == null || !Number.isFinite(rad) ? null : rad * RAD_TO_DEG;
}

/** A fixed-decimals string, "-" for missing values. */
export function fixed(x: number | null | undefined, digits = 1): string {
  return x == null || !Number.isFinite(x) ? "-" : x.toFixed(digits);
}

/** MAV_TYPE names of the vehicles a ground station for flapping wings meets; others show the number. */
const MAV_TYPES: Record<number, string> = {
  0: "generic", 1: "fixed wing", 2: "quadrotor", 10: "ground rover", 13: "hexarotor", 16: "flapping wing",
  19: "VTOL", 20: "VTOL",
};

export function mavTypeName(mavType: number | null): string {
  return mavType == null ? "type ?" : (MAV_TYPES[mavType] ?? `type ${mavType}`);
}

/** "mm:ss" of a duration in s (negative and missing show "--:--"); hours roll into the minutes. */
export function clock(seconds: number | null | undefined): string {
  if (seconds == null || !Number.isFinite(seconds) || seconds < 0) return "--:--";
  const s = Math.floor(seconds);
  return `${String(Math.floor(s / 60)).padStart(2, "0")}:${String(s % 60).padStart(2, "0")}`;
}

/** A distance for people: "850 m", "1.23 km"; "-" when missing. */
export function distance(m: number | null | undefined): string {
  if (m == null || !Number.isFinite(m)) return "-";
  return m < 1000 ? `${m.toFixed(0)} m` : `${(m / 1000).toFixed(2)} km`;
}

/** An ISO 8601 UTC time as "2025-06-15 15:06:40Z"; "-" when missing. */
export function utcTime(iso: string | null | undefined): string {
  if (!iso) return "-";
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? iso : `${d.toISOString().slice(0, 19).replace("T", " ")}Z`;
}

/** "mm:ss.s" of a duration in s ("--:--" when missing or negative). */
export function clockTenths(seconds: number | null | undefined): string {
  if (seconds == null || !Number.isFinite(seconds) || seconds < 0) return "--:--";
  return `${clock(seconds)}.${Math.floor((seconds * 10) % 10)}`;
}
