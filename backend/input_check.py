"""Whether the estimators' inputs allow a trustworthy estimate: ONE rule, for a recorded flight
(``wingbeat analyze``'s warnings) and for a live link or a replay (the warnings of the dashboard's frames).

    input_warnings(InputSummary(imu_rate_hz=1.0, imu_gaps=0, imu_gap_s=0.0, has_mag=True, has_gps=True),
                   settings.attitude)   # ["IMU at 1.0 Hz (below 20 Hz): rotations between samples are lost ..."]

:class:`LiveInputMonitor` keeps the same summary over a sliding window of one vehicle's samples (vehicle
time, s), so that a link whose IMU arrives at 1 Hz says so while it flies.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from estimators.attitude import AttitudeSettings
from estimators.samples import GpsSample, ImuSample, MagSample

MIN_IMU_RATE_HZ = 20.0  # below it, rotations between samples are lost (a telemetry link's 1-10 Hz RAW_IMU)


@dataclass(frozen=True, slots=True)
class InputSummary:
    """What reached the estimators: IMU rate (Hz, None when no IMU sample came), IMU gaps longer than
    the attitude filter's ``max_dt`` (count, and s in all), whether magnetometer and GPS samples came."""

    imu_rate_hz: float | None
    imu_gaps: int
    imu_gap_s: float
    has_mag: bool
    has_gps: bool


def input_warnings(summary: InputSummary, attitude: AttitudeSettings) -> list[str]:
    """What in the inputs limits our estimate, in words (empty: nothing)."""
    out = []
    rate = summary.imu_rate_hz
    if rate is None:
        out.append("no IMU samples: no attitude estimate")
    elif rate < MIN_IMU_RATE_HZ:
        out.append(f"IMU at {rate:.1f} Hz (below {MIN_IMU_RATE_HZ:.0f} Hz): rotations between samples are lost, "
                   "so our attitude is a coarse one")
    if summary.imu_gaps:
        out.append(f"{summary.imu_gaps} IMU gaps over {attitude.max_dt:g} s ({summary.imu_gap_s:.0f} s in all): "
                   "after each the attitude restarts from the accelerometer (and compass)")
    if not summary.has_mag:
        out.append("no magnetometer: heading from the GPS course once flying faster than "
                   f"{attitude.gps_heading_min_speed:g} m/s" if attitude.gps_heading
                   else "no magnetometer: our heading is not observable (gyro only)")
    if not summary.has_gps:
        out.append("no GPS: position is dead reckoning, no turn compensation")
    return out


class LiveInputMonitor:
    """One vehicle's :class:`InputSummary` over the last ``window`` s of its samples (vehicle time);
    the warnings are worked out first after one whole window, then at most once per ``every`` s."""

    SEEK_BACK = 30.0  # s: a sample this far behind the newest is a replay's seek back (streams lag far less)

    def __init__(self, attitude: AttitudeSettings, window: float = 5.0, every: float = 1.0) -> None:
        self.attitude = attitude
        self.window = window
        self.every = every
        self.warnings: list[str] = []
        self._reset()

    def _reset(self) -> None:
        self._imu: deque[float] = deque()  # t of the IMU samples of the window
        self._gaps: deque[tuple[float, float]] = deque()  # (t, length s) of the IMU gaps of the window
        self._last_mag = self._last_gps = -math.inf
        self._now = -math.inf  # the newest sample's t: streams interleave a little out of order
        self._next = -math.inf

    def observe(self, sample: ImuSample | MagSample | GpsSample | object) -> bool:
        """Count one sample; True when the warnings were worked out again (read :attr:`warnings`)."""
        t = getattr(sample, "t", None)
        if t is None:
            return False
        if t < self._now - self.SEEK_BACK:
            self._reset()
        if self._now == -math.inf:
            self._next = t + self.window  # the first verdict after a whole window
        self._now = max(self._now, t)
        if isinstance(sample, ImuSample):
            if self._imu and t - self._imu[-1] > self.attitude.max_dt:
                self._gaps.append((t, t - self._imu[-1]))
            self._imu.append(t)
        elif isinstance(sample, MagSample):
            self._last_mag = t
        elif isinstance(sample, GpsSample):
            self._last_gps = t
        if self._now < self._next:
            return False
        self._next = self._now + self.every
        old = self._now - self.window
        while self._imu and self._imu[0] < old:
            self._imu.popleft()
        while self._gaps and self._gaps[0][0] < old:
            self._gaps.popleft()
        span = self._imu[-1] - self._imu[0] if self._imu else 0.0
        rate = None if not self._imu else (len(self._imu) - 1) / span if span > 0.0 else 0.0
        summary = InputSummary(rate, len(self._gaps), sum(g for _, g in self._gaps),
                               self._last_mag >= old, self._last_gps >= old)
        self.warnings = input_warnings(summary, self.attitude)
        return True
