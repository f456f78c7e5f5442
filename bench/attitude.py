"""BROAD attitude benchmark: our filter against the plain paper filter, imufusion, ahrs Madgwick, VQF.

Prints, per method, the mean total and inclination RMSE (deg, over movement samples, BROAD metric),
the throughput in samples/s, and the ratios to ours (error / ours, ours' speed / theirs), then
the per-trial table for ours and an ablation (ours with one option switched off at a time, the paper
filter with one option switched on). Data: $WINGBEAT_SHARED_DATA/broad or <repo>/../shared/data/broad.
Run: ``.venv/bin/python -m bench.attitude``.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import scipy.io

from estimators.attitude import PAPER_SETTINGS, AttitudeSettings, estimate_attitude
from estimators.metrics import attitude_rmse, ned_to_enu
from estimators.quaternion import multiply

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("WINGBEAT_SHARED_DATA", REPO.parent / "shared" / "data")) / "broad"
NWU_TO_ENU = np.array([np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])  # +90 deg about z: north -> ENU y

Trial = dict  # the loadmat dict of one trial
Method = Callable[[Trial], np.ndarray]  # -> (N, 4) body -> ENU


def ours(settings: AttitudeSettings) -> Method:
    def run(d: Trial) -> np.ndarray:
        t = np.arange(d["imu_gyr"].shape[0]) / float(d["sampling_rate"])
        return ned_to_enu(estimate_attitude(t, d["imu_gyr"], d["imu_acc"], d["imu_mag"], settings))
    return run


def imufusion_default(d: Trial) -> np.ndarray:
    """x-io Fusion, default settings (ENU output convention), per-sample update with dt."""
    import imufusion

    ahrs = imufusion.Ahrs()
    settings = imufusion.AhrsSettings()
    settings.convention = imufusion.CONVENTION_ENU
    settings.sample_rate = float(d["sampling_rate"])
    ahrs.set_settings(settings)
    # Fusion wants a z-up body in its ENU convention: an FRD body (the simulator) is turned 180 deg about
    # x into FLU, and the estimate turned back (q_frd = q_flu (x) q_x180).
    frd = d.get("frd_body", False)
    flip = np.array([1.0, -1.0, -1.0]) if frd else np.ones(3)
    gyr = np.degrees(d["imu_gyr"]) * flip
    acc = d["imu_acc"] / 9.80665 * flip  # g, reads +1 up at rest as BROAD does
    mag = np.ascontiguousarray(d["imu_mag"] * flip)
    dt = 1.0 / float(d["sampling_rate"])
    out = np.empty((gyr.shape[0], 4))
    for i in range(gyr.shape[0]):
        ahrs.set_sample_period(dt)
        ahrs.update(gyr[i], acc[i], mag[i])
        out[i] = ahrs.get_quaternion()
    return multiply(out, np.array([0.0, 1.0, 0.0, 0.0])) if frd else out


def madgwick(d: Trial) -> np.ndarray:
    """ahrs.filters.Madgwick, MARG, beta = 0.12 (BROAD's best single gain); its earth frame is NWU."""
    from ahrs.filters import Madgwick

    q = Madgwick(gyr=d["imu_gyr"], acc=d["imu_acc"], mag=d["imu_mag"],
                 frequency=float(d["sampling_rate"]), gain=0.12).Q
    return multiply(NWU_TO_ENU, q)


def vqf_default(d: Trial) -> np.ndarray:
    """VQF default parameters, causal updateBatch, 9D (ENU) output."""
    from vqf import VQF

    return VQF(1.0 / float(d["sampling_rate"])).updateBatch(
        np.ascontiguousarray(d["imu_gyr"]), np.ascontiguousarray(d["imu_acc"]),
        np.ascontiguousarray(d["imu_mag"]))["quat9D"]


def evaluate(method: Method, trials: list[tuple[str, Trial]]) -> tuple[np.ndarray, float]:
    """Per-trial (total, heading, inclination) RMSE in deg and the throughput in samples/s."""
    rows, samples, seconds = [], 0, 0.0
    for _, d in trials:
        start = time.perf_counter()
        q = method(d)
        seconds += time.perf_counter() - start
        samples += q.shape[0]
        r = attitude_rmse(q, d["opt_quat"], d["movement"] == 1)
        rows.append([r["total"], r["heading"], r["inclination"]])
    return np.array(rows), samples / seconds


def simulator_trial(seed: int = 0) -> Trial:
    """The simulated circuit as a BROAD-like trial: calibrated sensors (the vehicle's own calibration
    run), magnetometer held at IMU rate, truth in ENU, scored after 5 s of convergence."""
    from backend.evaluation import calibrate_vehicle
    from backend.sim import simulate
    from backend.sim.export import held_mag

    flight = simulate("circuit", seed=seed)
    cal = calibrate_vehicle(flight)
    log = flight.sensors
    rate = 1.0 / float(np.median(np.diff(log.imu_t)))
    return {"imu_gyr": cal.gyro.apply(log.gyro), "imu_acc": cal.accel.apply(log.accel),
            "imu_mag": cal.mag.apply(held_mag(log.imu_t, log.mag_t, log.mag)), "sampling_rate": rate,
            "opt_quat": ned_to_enu(flight.truth.q), "movement": (log.imu_t >= 5.0).astype(int),
            "frd_body": True, "flight": flight, "calibrations": cal}


def ours_in_pipeline(d: Trial) -> np.ndarray:
    """Our attitude as the whole pipeline computes it (GPS turn compensation; simulated trials only);
    the alignment window repeats the first estimate."""
    from backend.evaluation import pipeline_settings
    from estimators.pipeline import run_pipeline

    flight = d["flight"]
    track = run_pipeline(flight.sensors, pipeline_settings(flight, d["calibrations"]))
    q = np.empty((flight.sensors.imu_t.size, 4))
    start = q.shape[0] - track.q.shape[0]
    q[:start], q[start:] = track.q[0], track.q
    return ned_to_enu(q)


def baselines(defaults: AttitudeSettings) -> dict[str, Method]:
    """Ours, the plain paper filter and the published filters, each with its default settings."""
    return {
        "ours": ours(defaults),
        "paper (plain ECF)": ours(PAPER_SETTINGS),
        "imufusion default": imufusion_default,
        "ahrs Madgwick b=0.12": madgwick,
        "VQF default": vqf_default,
    }


def print_table(title: str, results: list[dict]) -> None:
    """One row per method: mean RMSE (deg), samples/s, error and speed ratios to the first row."""
    base = results[0]
    print(title)
    print(f"{'method':28s} {'total':>7s} {'incl':>6s} {'head':>6s} {'samples/s':>11s} "
          f"{'err/ours':>8s} {'ours faster':>11s}")
    for r in results:
        r["error_ratio"] = r["total_deg"] / base["total_deg"]
        r["speed_ratio"] = base["samples_per_s"] / r["samples_per_s"]
        print(f"{r['method']:28s} {r['total_deg']:7.2f} {r['inclination_deg']:6.2f} {r['heading_deg']:6.2f} "
              f"{r['samples_per_s']:11.3g} {r['error_ratio']:8.2f} {r['speed_ratio']:10.1f}x")


def score(methods: dict[str, Method], trials: list[tuple[str, Trial]]) -> tuple[list[dict], dict]:
    """Mean RMSE and throughput per method, and the per-trial RMSE arrays."""
    results, per_trial = [], {}
    for name, method in methods.items():
        rmse, rate = evaluate(method, trials)
        per_trial[name] = rmse
        mean = rmse.mean(axis=0)
        results.append({"method": name, "total_deg": float(mean[0]), "heading_deg": float(mean[1]),
                        "inclination_deg": float(mean[2]), "samples_per_s": float(rate)})
    return results, per_trial


def run() -> list[dict]:
    """Run the benchmark and print its tables; returns one dict per method and data set."""
    defaults = AttitudeSettings()
    sim = [("circuit", simulator_trial())]
    ours(defaults)(sim[0][1])  # compile (cached) before timing
    ours_in_pipeline(sim[0][1])  # compile the pipeline's kernels before timing
    methods = baselines(defaults)
    methods = {"ours": methods.pop("ours"), "ours in the pipeline (+GPS)": ours_in_pipeline, **methods}
    sim_results, _ = score(methods, sim)
    print_table("Simulated flapping-wing circuit (seed 0, 300 s, 4 Hz wingbeat, 3 cm heave), RMSE vs truth",
                sim_results)
    print()
    paths = sorted(DATA.glob("*.mat"))
    if not paths:
        print(f"bench.attitude: BROAD skipped, no trials in {DATA} (set WINGBEAT_SHARED_DATA)")
        return sim_results
    trials = [(p.name[:2], scipy.io.loadmat(p, squeeze_me=True)) for p in paths]
    methods = baselines(defaults)
    ablation = {
        "ours, no NED accel filter": dataclasses.replace(defaults, accel_tau=0.0),
        "ours, no mag rejection": dataclasses.replace(defaults, mag_rejection=False),
        "ours, no rest bias": dataclasses.replace(defaults, rest_bias=False),
        "ours + accel gate 3 deg": dataclasses.replace(defaults, accel_gate=np.radians(3.0)),
        "ours + accel norm 10%": dataclasses.replace(defaults, accel_norm_tolerance=0.1),
        "paper + NED accel filter": dataclasses.replace(PAPER_SETTINGS, kp=1.0, accel_tau=2.0),
        "paper + mag rejection": dataclasses.replace(PAPER_SETTINGS, mag_rejection=True),
        "paper + rest bias": dataclasses.replace(PAPER_SETTINGS, rest_bias=True),
    }
    methods.update({name: ours(s) for name, s in ablation.items()})
    results, per_trial = score(methods, trials)
    print_table(f"BROAD, {len(trials)} trials, mean RMSE over movement samples (VQF published: 2.91 / 0.66)",
                results)
    print("\nper trial, total / inclination RMSE deg")
    names = ["ours", "paper (plain ECF)", "imufusion default", "VQF default"]
    print("trial " + " ".join(f"{n[:17]:>17s}" for n in names))
    for i, (label, _) in enumerate(trials):
        cells = (f"{per_trial[n][i, 0]:8.2f} {per_trial[n][i, 2]:8.2f}" for n in names)
        print(f"{label:5s} " + " ".join(cells))
    return sim_results + results


if __name__ == "__main__":
    run()
