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

/** ArduPilot plane mode names by custom_mode (autopilot 3); other autopilots show the number. */
const ARDUPLANE_MODES: Record<number, string> = {
  0: "MANUAL", 1: "CIRCLE", 2: "STABILIZE", 3: "TRAINING", 4: "ACRO", 5: "FBWA", 6: "FBWB", 7: "CRUISE",
  8: "AUTOTUNE", 10: "AUTO", 11: "RTL", 12: "LOITER", 13: "TAKEOFF", 14: "AVOID_ADSB", 15: "GUIDED",
  16: "INITIALISING", 17: "QSTABILIZE", 18: "QHOVER", 19: "QLOITER", 20: "QLAND", 21: "QRTL", 22: "QAUTOTUNE",
  23: "QACRO", 24: "THERMAL", 25: "LOITER2QLAND",
};
const MAV_AUTOPILOT_ARDUPILOTMEGA = 3;

export function modeName(autopilot: number, customMode: number): string {
  const name = autopilot === MAV_AUTOPILOT_ARDUPILOTMEGA ? ARDUPLANE_MODES[customMode] : undefined;
  return name ? `${name} (${customMode})` : `custom ${customMode}`;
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
