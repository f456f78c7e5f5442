"""The pipeline: streaming equals batch, and the wiring does what the module docstring says."""

from __future__ import annotations

import numpy as np
import pytest

from backend.sim import simulate
from estimators import quaternion
from estimators.pipeline import Pipeline, PipelineSettings, run_pipeline
from estimators.samples import ImuSample, SensorLog


@pytest.fixture(scope="module")
def short_flight():
    return simulate("circuit", seed=3, duration=90.0)


def test_streaming_equals_batch(short_flight) -> None:
    log = short_flight.sensors
    settings = PipelineSettings()
    batch = run_pipeline(log, settings)
    pipeline = Pipeline(settings)
    rows = []

    def record() -> None:  # batch row i = the state after every event with t <= imu_t[i]
        state = pipeline.state
        if state.aligned:
            rows.append((state.t, state.q, state.pos_ned, state.vel_ned))

    for sample in log.samples():
        if isinstance(sample, ImuSample):
            record()
        pipeline.step(sample)
    record()
    assert len(rows) == batch.t.size
    t, q, pos, vel = (np.array(c) for c in zip(*rows, strict=True))
    np.testing.assert_array_equal(t, batch.t)
    np.testing.assert_allclose(q, batch.q, atol=1e-12)
    np.testing.assert_allclose(pos, batch.pos_ned, atol=1e-9)
    np.testing.assert_allclose(vel, batch.vel_ned, atol=1e-9)
    np.testing.assert_array_equal(pipeline.origin_lla, batch.origin_lla)


def test_alignment_window_and_origin(short_flight) -> None:
    log = short_flight.sensors
    track = run_pipeline(log, PipelineSettings(align_time=2.0))
    assert track.t[0] >= log.imu_t[0] + 2.0
    assert track.t[0] - log.imu_t[0] < 2.0 + 1e-2
    np.testing.assert_array_equal(track.origin_lla, log.gps_lla[0])


def test_log_shorter_than_alignment_is_refused() -> None:
    log = SensorLog(imu_t=np.arange(10) * 0.005, gyro=np.zeros((10, 3)),
                    accel=np.tile([0.0, 0.0, -9.81], (10, 1)))
    with pytest.raises(ValueError, match="alignment"):
        run_pipeline(log, PipelineSettings(align_time=1.0))


def test_alignment_on_the_take_off_run_assumes_level() -> None:
    """A log that starts while accelerating (1 g forward): the tilt cannot come from f, so level."""
    t = np.arange(0.0, 2.0, 0.01)
    ramp = np.minimum(t, 1.0) * 9.0
    accel = np.column_stack([ramp, np.zeros_like(t), np.full_like(t, -9.80665)])
    log = SensorLog(imu_t=t, gyro=np.zeros((t.size, 3)), accel=accel,
                    mag_t=t.copy(), mag=np.tile([0.3, 0.0, 0.3], (t.size, 1)))
    track = run_pipeline(log, PipelineSettings())
    roll, pitch, yaw = quaternion.to_euler(track.q[0])
    assert abs(roll) < 1e-9 and abs(pitch) < 1e-9 and abs(yaw) < 1e-6  # field points north: yaw 0
    tilted = run_pipeline(log, PipelineSettings(align_still_tolerance=10.0))  # trusting f: pitched up
    assert np.degrees(quaternion.to_euler(tilted.q[0])[1]) > 10.0


def test_streaming_state_reports_the_wingbeat(short_flight) -> None:
    """Mid-flight the tracker is locked and reports the simulated wingbeat frequency (Hz)."""
    truth = short_flight.truth
    pipeline = Pipeline()
    seen = []
    for sample in short_flight.sensors.samples():
        state = pipeline.step(sample)
        if isinstance(sample, ImuSample) and 40.0 <= sample.t <= 50.0:
            seen.append((state.wingbeat_freq, truth.wingbeat_freq[np.searchsorted(truth.t, sample.t)]))
        if sample.t > 50.0:
            break
    est, true = np.array(seen).T
    assert np.all(np.isfinite(est))
    assert np.max(np.abs(est - true)) < 0.2
    assert np.isnan(Pipeline(PipelineSettings(periodic=None)).state.wingbeat_freq)
