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
