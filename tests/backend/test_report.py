"""report.png's thinning (backend.report._envelope): a long series is drawn as the lowest, highest and first
missing sample of each stretch - the peaks kept, the gaps kept, a few thousand points."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from backend.report import BUCKETS, _envelope, write_report


def test_a_short_series_is_drawn_whole() -> None:
    t = np.arange(5 * BUCKETS, dtype=float)
    y = np.sin(t)
    tt, yy = _envelope(t, y)
    assert tt is t and yy is y


def test_a_long_series_keeps_its_peaks_and_its_gaps() -> None:
    n = 720_001
    t = np.arange(n, dtype=float)  # (t is the index: the thinned points tell where they came from)
    rng = np.random.default_rng(2)
    y = np.mod(np.cumsum(rng.normal(0.0, 2.0, n)), 360.0) - 180.0  # a yaw: wraps at +-180
    y[1:][np.abs(np.diff(y)) > 180.0] = np.nan  # (report._euler_deg: no line across a wrap)
    y[5000:9000] = np.nan  # no data
    y[123_456] = 500.0  # a spike
    tt, yy = _envelope(t, y)
    assert yy.size <= 5 * BUCKETS and np.all(np.diff(tt) >= 0)
    assert np.nanmax(yy) == 500.0 and np.nanmin(yy) == np.nanmin(y)
    assert np.array_equal(yy[np.isfinite(yy)], y[tt[np.isfinite(yy)].astype(int)])  # real samples
    missing = np.concatenate([[0], np.cumsum(np.isnan(y))])
    i, j = tt[:-1].astype(int), tt[1:].astype(int)
    joined = np.isfinite(yy[:-1]) & np.isfinite(yy[1:])
    assert np.all(missing[j[joined] + 1] - missing[i[joined]] == 0)  # no line drawn across a missing sample
    assert np.isnan(yy[(tt >= 5000) & (tt < 9000)]).any()


def test_the_report_of_an_hour_at_200_hz(tmp_path: Path) -> None:
    t = np.arange(0.0, 3600.0, 0.005)
    q = np.column_stack([np.cos(t / 100), np.sin(t / 100), np.zeros(t.size), np.zeros(t.size)])
    pos = np.column_stack([np.cos(t / 60) * 100, np.sin(t / 60) * 100, -t / 100])
    path = tmp_path / "report.png"
    write_report(path, "an hour", t, {"ours": (q, pos), "onboard": (q[::-1], pos)}, pos[::40])
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_euler_angles_given_draw_as_those_converted_here() -> None:
    from backend.report import _euler_deg
    from estimators.quaternion import to_euler

    t = np.linspace(0.0, 600.0, 5000)
    q = np.column_stack([np.cos(t / 20), np.zeros(t.size), np.zeros(t.size), np.sin(t / 20)])  # yaw wraps
    q[100:140] = np.nan  # (absent rows)
    assert np.array_equal(_euler_deg(q, to_euler(q)), _euler_deg(q), equal_nan=True)
    assert np.isnan(_euler_deg(q)[100:140]).all() and np.isnan(_euler_deg(q)[:, 2]).sum() > 40  # and the wraps
