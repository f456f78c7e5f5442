// The gyro bias our attitude filter learns in flight (issue 9): estimate, uncertainty, convergence.

import { byId } from "./dom";
import { RAD_TO_DEG } from "./format";
import type { Ours, Vec3 } from "./types";

type BiasFields = Pick<Ours, "gyro_bias" | "gyro_bias_sigma" | "bias_converged">;

function finite3(v: Vec3 | null | undefined): v is [number, number, number] {
  return v != null && v.length === 3 && v.every((x) => x != null && Number.isFinite(x));
}

/** "+0.12 -0.05 +0.31 deg/s", then " +-0.04" (the largest 1-sigma) and ", learning" until converged. */
export function gyroBiasText(ours: BiasFields | null | undefined): string {
  const b = ours?.gyro_bias;
  if (!finite3(b)) return "-";
  const axes = b.map((x) => `${x >= 0 ? "+" : ""}${(x * RAD_TO_DEG).toFixed(2)}`).join(" ");
  const sigma = ours?.gyro_bias_sigma;
  const spread = finite3(sigma) ? ` +-${(Math.max(...sigma) * RAD_TO_DEG).toFixed(2)}` : "";
  const learning = ours?.bias_converged === false ? ", learning" : "";
  return `${axes} deg/s${spread}${learning}`;
}

/** Show the bias in #gyro-bias; ``data-converged`` ("true", "false" or "" when not sent) for the style. */
export function renderGyroBias(ours: BiasFields | null | undefined): void {
  const e = byId("gyro-bias");
  e.textContent = gyroBiasText(ours);
  e.dataset.converged = ours?.bias_converged == null ? "" : String(ours.bias_converged);
}
