"""The pipeline: streaming equals batch, and the wiring does what the module docstring says."""

from __future__ import annotations

import numpy as np
import pytest

from backend.sim import simulate
from estimators import quaternion
from estimators.attitude import AttitudeSettings
from estimators.pipeline import Pipeline, PipelineSettings, run_pipeline
from estimators.samples import ImuSample, MagSample, SensorLog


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
            rows.append((state.t, state.q, state.pos_ned, state.vel_ned, state.gyro_bias, state.gyro_bias_sigma,
                         state.bias_converged))

    for sample in log.samples():
        if isinstance(sample, ImuSample):
            record()
        pipeline.step(sample)
    record()
    assert len(rows) == batch.t.size
    t, q, pos, vel, bias, sigma, converged = (np.array(c) for c in zip(*rows, strict=True))
    np.testing.assert_array_equal(t, batch.t)
    np.testing.assert_allclose(q, batch.q, atol=1e-12)
    np.testing.assert_allclose(bias, batch.gyro_bias, rtol=0.0, atol=1e-15)
    np.testing.assert_allclose(sigma, batch.gyro_bias_sigma, rtol=0.0, atol=1e-15)
    np.testing.assert_array_equal(converged, batch.bias_converged)
    assert not converged[0] and converged[-1]  # unknown at the start, learned by the end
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


def still_samples(yaw_deg: float, declination: float, seconds: float, rate: float = 100.0) -> list:
    """A level vehicle at rest heading ``yaw_deg`` (true), in a field pointing ``declination`` rad east
    of north (dip 60 deg): IMU and magnetometer samples at ``rate`` Hz."""
    q = quaternion.from_euler(np.array([0.0]), np.array([0.0]), np.radians([yaw_deg]))[0]
    dip = np.radians(60.0)
    field_ned = np.array([np.cos(dip) * np.cos(declination), np.cos(dip) * np.sin(declination), np.sin(dip)])
    accel = quaternion.rotate(q, np.array([0.0, 0.0, -9.80665]), inverse=True)
    field = quaternion.rotate(q, field_ned, inverse=True)
    out: list = []
    for t in np.arange(0.0, seconds, 1.0 / rate):
        out += [ImuSample(float(t), np.zeros(3), accel), MagSample(float(t), field)]
    return out


def yaw_deg(state) -> float:
    return float(np.degrees(state.euler[2]))


def test_set_declination_before_and_after_alignment() -> None:
    declination = 0.2  # rad east
    before = Pipeline()
    before.set_declination(declination)  # before alignment: the initial heading uses it
    for sample in still_samples(30.0, declination, 3.0):
        state = before.step(sample)
    assert state.aligned and yaw_deg(state) == pytest.approx(30.0, abs=1e-6)
    assert before.settings.attitude.declination == declination

    after = Pipeline()  # aligned on declination 0: the heading is the magnetic one, 0.2 rad short
    samples = still_samples(30.0, declination, 6.0)
    for sample in samples[:300]:
        state = after.step(sample)
    assert state.aligned and yaw_deg(state) == pytest.approx(30.0 - np.degrees(declination), abs=1e-3)
    bias = after.attitude.gyro_bias
    after.set_declination(declination)  # the attitude turns by the change at once ...
    assert yaw_deg(after.state) == pytest.approx(30.0, abs=1e-3)
    np.testing.assert_array_equal(after.attitude.gyro_bias, bias)
    for sample in samples[300:]:  # ... and stays there: the field now agrees with the heading
        state = after.step(sample)
    assert yaw_deg(state) == pytest.approx(30.0, abs=1e-3)
    with pytest.raises(ValueError):
        after.set_declination(float("nan"))


def test_set_declination_mid_flight_fixes_the_heading(short_flight) -> None:
    """A pipeline that learns the declination 20 s into a flight is, from then on, as good as one that
    had it from the start (the heading is turned, not left to converge at kp_mag)."""
    truth, log = short_flight.truth, short_flight.sensors
    informed = Pipeline(PipelineSettings(attitude=AttitudeSettings(declination=truth.declination)))
    late = Pipeline()  # declination 0 until t = 20 s
    errors = []
    for sample in log.samples():
        if sample.t >= 20.0 and late.settings.attitude.declination == 0.0:
            late.set_declination(truth.declination)
        a, b = informed.step(sample), late.step(sample)
        if isinstance(sample, ImuSample) and b.aligned and sample.t > 20.0:
            errors.append(float(np.degrees(quaternion.angle_between(a.q, b.q))))
        if sample.t > 40.0:
            break
    assert abs(np.degrees(truth.declination)) > 2.0  # the flight's declination is worth correcting
    assert max(errors) < 0.5, f"the late pipeline's attitude differs from the informed one by up to {max(errors)} deg"


def test_a_lossy_link_in_flapping_flight_never_turns_the_attitude_over(short_flight) -> None:
    """A loaded station's UDP buffer overflows: its IMU stream arrives in bursts between 0.6-1.3 s gaps
    (measured, SimVehicle at 8x on a 2-core machine with two CPU hogs). One sample's specific force in
    flapping flight is not gravity (|f| from 0 to 6 g): re-anchoring the tilt on it put ours upside down.
    After a gap in flight q is carried on instead, within the error of a gap's unmeasured rotation."""
    log, truth = short_flight.sensors, short_flight.truth
    rng = np.random.default_rng(0)
    keep = np.ones(log.imu_t.size, bool)
    t = 5.0
    while t < log.imu_t[-1]:  # bursts of 0.05-0.15 s between gaps of 0.6-1.3 s
        burst = rng.uniform(0.05, 0.15)
        gap = rng.uniform(0.6, 1.3)
        keep[(log.imu_t >= t + burst) & (log.imu_t < t + burst + gap)] = False
        t += burst + gap
    lossy = SensorLog(imu_t=log.imu_t[keep], gyro=log.gyro[keep], accel=log.accel[keep], mag_t=log.mag_t,
                      mag=log.mag, baro_t=log.baro_t, pressure=log.pressure, temperature=log.temperature,
                      gps_t=log.gps_t, gps_lla=log.gps_lla, gps_vel=log.gps_vel, gps_acc=log.gps_acc)
    track = run_pipeline(lossy, PipelineSettings())
    q_true = truth.q[np.searchsorted(truth.t, track.t)]
    down = [quaternion.rotate(q, np.array([0.0, 0.0, 1.0]), inverse=True) for q in (track.q, q_true)]  # in body
    tilt = np.degrees(np.arccos(np.clip(np.sum(down[0] * down[1], axis=1), -1.0, 1.0)))
    print(f"tilt error: median {np.median(tilt):.1f}, 99th {np.percentile(tilt, 99):.1f}, max {tilt.max():.1f} deg")
    assert (~keep).sum() > 0.8 * keep.size  # most samples lost
    assert tilt.max() < 45.0 and np.median(tilt) < 10.0, f"tilt error up to {tilt.max():.0f} deg"
