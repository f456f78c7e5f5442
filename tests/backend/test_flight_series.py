"""Plot series of a flight: derived columns (degrees, unwrapped yaw) and min/max decimation per pixel column."""

from __future__ import annotations

import numpy as np
import pytest

from backend.flights.series import FlightSeries, derive
from estimators.quaternion import from_euler


def states(t: np.ndarray, yaw: np.ndarray, onboard_yaw: np.ndarray) -> dict[str, np.ndarray]:
    zero = np.zeros_like(t)
    out = {"t": t}
    for prefix, psi in (("", yaw), ("onboard_", onboard_yaw)):
        q = from_euler(zero + 0.1, zero, psi)
        out.update({f"{prefix}q{c}": q[:, k] for k, c in enumerate("wxyz")})
        out.update({f"{prefix}{n}": zero + 1.0 for n in ("pos_n", "pos_e", "vel_n", "vel_e", "vel_d")})
        out[f"{prefix}pos_d"] = -5.0 - np.sin(t)
    return out


def test_yaw_through_180_is_continuous_and_the_error_is_the_rotation_between():
    t = np.linspace(0.0, 100.0, 20_001)
    yaw = np.radians(170.0 + 0.4 * t)  # passes +180 at t = 25 s and goes on to 210 deg
    cols = derive(states(t, np.angle(np.exp(1j * yaw)), np.angle(np.exp(1j * (yaw + np.radians(2.0))))))
    assert np.max(np.abs(np.diff(cols["yaw"]))) < 0.1  # no +-360 jump
    assert cols["yaw"][-1] == pytest.approx(210.0, abs=1e-6) and cols["roll"][0] == pytest.approx(np.degrees(0.1))
    assert np.allclose(cols["attitude_error"], 2.0, atol=1e-6)
    assert np.allclose(cols["alt"], 5.0 + np.sin(t))


def test_min_max_buckets_hold_the_envelope_of_every_sample():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 3600.0, 1 / 200.0)  # a one-hour 200 Hz flight
    series = FlightSeries(t, {"x": rng.normal(size=t.size), "gap": np.where((t > 100) & (t < 200), np.nan, 1.0)})
    out = series.window(["x", "gap"], 50.0, 250.0, width=400)
    assert len(out["t"]) == 400 and out["t0"] == 50.0 and out["t1"] == 250.0
    inside = (t >= 50.0) & (t <= 250.0)
    edges = np.searchsorted(t[inside], out["t"])  # each bucket's first sample
    y = series.columns["x"][inside]
    for k in (0, 17, 399):
        chunk = y[edges[k]:edges[k + 1] if k + 1 < len(edges) else None]
        assert out["columns"]["x"]["min"][k] == chunk.min() and out["columns"]["x"]["max"][k] == chunk.max()
    gap = out["columns"]["gap"]["min"]
    assert None in gap and gap[0] == 1.0 and gap[-1] == 1.0  # no value where the column has none
    whole = series.window(["x"], width=1000)
    assert min(whole["columns"]["x"]["min"]) == series.columns["x"].min()  # the whole flight's extremes kept
    assert max(whole["columns"]["x"]["max"]) == series.columns["x"].max() and len(whole["t"]) == 1000


def test_a_short_window_is_sent_raw_and_bad_requests_say_what_is_wrong():
    t = np.arange(0.0, 10.0, 0.5)
    series = FlightSeries(t, {"x": t * 2.0})
    out = series.window(["x"], 1.0, 3.0, width=100)
    assert out["t"] == [1.0, 1.5, 2.0, 2.5, 3.0] and out["columns"]["x"]["min"] == [2.0, 3.0, 4.0, 5.0, 6.0]
    with pytest.raises(ValueError, match="unknown series y; known: x"):
        series.window(["y"])
    with pytest.raises(ValueError, match="t1 > t0"):
        series.window(["x"], 5.0, 5.0)
    with pytest.raises(ValueError, match="width must be"):
        series.window(["x"], width=0)
