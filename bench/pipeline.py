"""Whole-pipeline re-estimation speed: a one-hour 200 Hz simulated flight (720k IMU samples).

The goal (issue 2): the batch pipeline (calibration, filters, attitude, periodic, position) re-estimates
the whole flight in under 1 s on one core, and at least at imufusion's samples/s measured in the same
run (its per-sample update over the same IMU data is the anchor), so that dragging a gain slider shows
the whole flight re-estimated at once. Also timed: the streaming form per sample (a live link's cost).
Run: ``.venv/bin/python -m bench pipeline``.
"""

from __future__ import annotations

import time

import numpy as np

from backend.evaluation import calibrate_vehicle, pipeline_settings
from backend.sim import simulate
from bench.attitude import imufusion_default
from estimators.pipeline import Pipeline, run_pipeline
from estimators.samples import ImuSample

HOUR = 3600.0
ANCHOR_SAMPLES = 100_000  # imufusion samples timed (its rate is flat; extrapolated to the hour)
STREAM_SAMPLES = 20_000  # samples fed to the streaming pipeline


def best_of(n: int, func) -> float:
    """Shortest wall time of ``n`` calls, s."""
    times = []
    for _ in range(n):
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    return min(times)


def imufusion_rate(gyro: np.ndarray, accel: np.ndarray, mag: np.ndarray, rate_hz: float) -> float:
    """imufusion.Ahrs (default settings, bench.attitude's harness) per-sample updates per second."""
    trial = {"imu_gyr": gyro, "imu_acc": accel, "imu_mag": mag, "sampling_rate": rate_hz, "frd_body": True}
    start = time.perf_counter()
    imufusion_default(trial)
    return gyro.shape[0] / (time.perf_counter() - start)


def run() -> dict:
    """Print the table; returns the figures."""
    print("simulating a one-hour circuit ...", flush=True)
    flight = simulate("circuit", seed=0, duration=HOUR)
    settings = pipeline_settings(flight, calibrate_vehicle(flight))
    log = flight.sensors
    n = log.imu_t.size
    run_pipeline(simulate("circuit", seed=1).sensors, settings)  # compile (cached) outside the timing
    batch_s = best_of(3, lambda: run_pipeline(log, settings))

    samples = log.samples()
    stream = Pipeline(settings)
    count, start = 0, time.perf_counter()
    for sample in samples:
        stream.step(sample)
        count += isinstance(sample, ImuSample)
        if count >= STREAM_SAMPLES:
            break
    stream_rate = count / (time.perf_counter() - start)

    held = np.clip(np.searchsorted(log.mag_t, log.imu_t[:ANCHOR_SAMPLES], side="right") - 1, 0, None)
    anchor = imufusion_rate(log.gyro[:ANCHOR_SAMPLES], log.accel[:ANCHOR_SAMPLES], log.mag[held],
                            1.0 / float(np.median(np.diff(log.imu_t))))
    ours = n / batch_s
    print(f"one-hour flight: {n} IMU, {log.gps_t.size} GPS, {log.baro_t.size} baro, {log.mag_t.size} mag samples")
    print(f"{'what':44s} {'seconds':>8s} {'IMU samples/s':>14s} {'vs imufusion':>13s}")
    print(f"{'whole pipeline, batch (goal < 1 s)':44s} {batch_s:8.3f} {ours:14.3g} {ours / anchor:12.1f}x")
    print(f"{'whole pipeline, streaming (live links)':44s} {n / stream_rate:8.1f} {stream_rate:14.3g} "
          f"{stream_rate / anchor:12.2f}x")
    print(f"{'imufusion attitude alone, per sample (anchor)':44s} {n / anchor:8.3f} {anchor:14.3g} {1.0:12.1f}x")
    return {"batch_s": batch_s, "batch_rate": ours, "stream_rate": stream_rate, "imufusion_rate": anchor}


if __name__ == "__main__":
    run()
