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
  8: "AUTOTUNE", 10: "AUTO", 11: "RTL", 12: "LOITER", 13: "TAKEOFF", 15: "GUIDED",
};
const MAV_AUTOPILOT_ARDUPILOTMEGA = 3;

export function modeName(autopilot: number, customMode: number): string {
  const name = autopilot === MAV_AUTOPILOT_ARDUPILOTMEGA ? ARDUPLANE_MODES[customMode] : undefined;
  return name ? `${name} (${customMode})` : `custom ${customMode}`;
}
