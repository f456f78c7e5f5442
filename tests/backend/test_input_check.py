"""One rule for whether the estimators' inputs allow a trustworthy estimate: the live monitor's verdicts
over a sliding window of vehicle time, and the words shared with ``wingbeat analyze``."""

from __future__ import annotations

import numpy as np

from backend.input_check import InputSummary, LiveInputMonitor, input_warnings
from estimators.attitude import AttitudeSettings
from estimators.samples import GpsSample, ImuSample, MagSample

ATTITUDE = AttitudeSettings()


def imu(t: float) -> ImuSample:
    return ImuSample(t, np.zeros(3), np.array([0.0, 0.0, -9.81]))


def gps(t: float) -> GpsSample:
    return GpsSample(t, 47.0, 8.0, 500.0, np.zeros(3), 1.0, 1.5, 0.2, 3, 10)


def feed(monitor: LiveInputMonitor, imu_hz: float, seconds: float, start: float = 0.0) -> list[list[str]]:
    """IMU at ``imu_hz`` with a magnetometer on every sample and 5 Hz GPS (late by 0.15 s, as fix times are);
    the verdicts given."""
    verdicts = []
    samples = [imu(t) for t in np.arange(start, start + seconds, 1.0 / imu_hz)]
    samples += [MagSample(s.t, np.array([0.2, 0.0, 0.4])) for s in samples]
    samples += [gps(t - 0.15) for t in np.arange(start + 0.2, start + seconds, 0.2)]
    for s in sorted(samples, key=lambda s: s.t + (0.15 if isinstance(s, GpsSample) else 0.0)):  # arrival order
        if monitor.observe(s):
            verdicts.append(list(monitor.warnings))
    return verdicts


def test_a_fast_imu_with_compass_and_gps_has_no_warning_and_a_slow_one_is_named():
    monitor = LiveInputMonitor(ATTITUDE)
    verdicts = feed(monitor, 50.0, 20.0)
    assert len(verdicts) >= 10 and all(v == [] for v in verdicts), verdicts
    slow = feed(monitor, 1.0, 20.0, start=20.0)  # the rate falls: said within a window
    assert slow[-1][0] == input_warnings(InputSummary(1.0, 0, 0.0, True, True), ATTITUDE)[0]
    assert slow[-1][0].startswith("IMU at 1.0 Hz (below 20 Hz)")
    assert " IMU gaps over 0.5 s " in slow[-1][1]  # 1 s apart: each one a gap


def test_first_verdict_after_one_window_and_missing_sensors_are_said():
    monitor = LiveInputMonitor(ATTITUDE, window=5.0)
    verdicts = []
    for t in np.arange(0.0, 12.0, 0.01):
        if monitor.observe(imu(t)):
            verdicts.append((t, list(monitor.warnings)))
    assert verdicts[0][0] >= 5.0  # no verdict on the first samples of a window
    assert verdicts[-1][1] == ["no magnetometer: our heading is not observable (gyro only)",
                               "no GPS: position is dead reckoning, no turn compensation"]


def test_gaps_are_counted_in_the_window():
    monitor = LiveInputMonitor(ATTITUDE, window=5.0)
    times = list(np.arange(0.0, 4.0, 0.01)) + list(np.arange(5.0, 8.0, 0.01))  # a 1 s gap (max_dt 0.5 s)
    for t in times:
        monitor.observe(imu(t))
    assert any(w.startswith("1 IMU gaps over 0.5 s") for w in monitor.warnings), monitor.warnings
