"""The pipeline: streaming equals batch, and the wiring does what the module docstring says."""

from __future__ import annotations

import numpy as np
import pytest

from backend.sim import simulate
from estimators.pipeline import GpsAcceleration, Pipeline, PipelineSettings, run_pipeline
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


def test_gps_acceleration_of_a_turn() -> None:
    """Uniform circular motion: the difference estimate points to the centre with v^2/r."""
    speed, radius = 6.5, 39.0
    omega = speed / radius
    diff = GpsAcceleration(span=1.0)
    a = None
    for t in np.arange(0.0, 5.0, 0.2):
        vel = speed * np.array([-np.sin(omega * t), np.cos(omega * t), 0.3])
        a = diff.update(float(t), vel)
    assert np.isnan(GpsAcceleration(1.0).update(0.0, np.zeros(3))).all()
    assert np.hypot(a[0], a[1]) == pytest.approx(speed**2 / radius, rel=0.02)
    assert a[2] == 0.0
