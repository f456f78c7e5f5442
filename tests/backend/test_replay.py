"""LogReplay: record order, pacing, pause / resume / seek, speed, determinism, bad files, stopping."""

from __future__ import annotations

import math
import struct
import threading
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from backend.link.decode import (
    Heartbeat,
    ImuSample,
    OnboardAttitude,
    OnboardPosition,
    TruthState,
)
from backend.link.logs import LogError
from backend.link.replay import LogReplay, ReplayError, validate_speed
from backend.link.spec import mavlink
from estimators import quaternion
from estimators.samples import BaroSample, MagSample

IMU_HZ = 100
SECONDS = 3.0
T0 = 1.0  # s, boot time of the first synthetic message


def write_tlog(path: Path, messages: list) -> None:
    """A telemetry log: each message behind its 8-byte big-endian receive time in us."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with path.open("wb") as f:
        for i, msg in enumerate(messages):
            f.write(struct.pack(">Q", 1_700_000_000_000_000 + i * 10_000) + msg.pack(mav))


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    """3 s of a flapping-wing ArduPilot vehicle: IMU + mag 100 Hz; baro 20 Hz; ATTITUDE, GLOBAL_POSITION_INT
    and SIMSTATE 10 Hz, at the same boot times as IMU samples (ties)."""
    msgs = [mavlink.MAVLink_heartbeat_message(16, 3, 0, 0, 4, 3)]
    for i in range(int(SECONDS * IMU_HZ)):
        ms = round(1e3 * T0) + 10 * i
        msgs.append(mavlink.MAVLink_raw_imu_message(ms * 1000, 0, 0, -1000, 10 * i % 7, 0, 0, 200, 0, -500))
        if i % 5 == 0:
            msgs.append(mavlink.MAVLink_scaled_pressure_message(ms, 1013.0 - 0.01 * i, 0.0, 2000))
        if i % 10 == 0:
            msgs.append(mavlink.MAVLink_attitude_message(ms, 0.1, -0.2, 0.001 * i, 0, 0, 0))
            msgs.append(mavlink.MAVLink_global_position_int_message(ms, 473_977_000 + i, 85_455_000, 500_000,
                                                                    1000, 100, 0, 0, 0))
            msgs.append(mavlink.MAVLink_simstate_message(0.1, -0.2, 0.001 * i, 0, 0, 0, 0, 0, 0,
                                                         473_977_000 + i, 85_455_000))
    path = tmp_path_factory.mktemp("replay") / "synthetic.tlog"
    write_tlog(path, msgs)
    return path


class Collector:
    """on_record / on_seek that keep what they got, with the wall time of each record."""

    def __init__(self) -> None:
        self.records: list = []
        self.walls: list[float] = []
        self.events: list = []  # records and ("seek", t), in call order

    def record(self, r) -> None:
        self.records.append(r)
        self.walls.append(time.monotonic())
        self.events.append(r)

    def seek(self, t: float) -> None:
        self.events.append(("seek", t))


def same_record(a, b) -> bool:
    if type(a) is not type(b):
        return False
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if x is None or y is None or not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


def play(path: Path, speed: float, timeout: float = 10.0, **kwargs) -> tuple[LogReplay, Collector]:
    got = Collector()
    replay = LogReplay(path, got.record, speed=speed, on_seek=got.seek, **kwargs)
    replay.start()
    assert replay.wait_finished(timeout)
    replay.stop()
    return replay, got


# --------------------------------------------------------------------------- order and content
def test_synthetic_records_are_time_ordered_with_fixed_ties_and_heartbeats(synthetic):
    fractions: list[float] = []
    replay, got = play(synthetic, math.inf, progress=fractions.append)
    assert fractions and fractions[-1] == 1.0
    recs = got.records
    s = replay.status
    assert s.state == "finished" and s.emitted == s.total == len(recs) and s.callback_errors == 0
    n = int(SECONDS * IMU_HZ)
    counts = {k: sum(type(r) is k for r in recs) for k in (ImuSample, MagSample, BaroSample, OnboardAttitude,
                                                          OnboardPosition, TruthState, Heartbeat)}
    assert counts == {ImuSample: n, MagSample: n, BaroSample: n // 5, OnboardAttitude: n // 10,
                      OnboardPosition: n // 10, TruthState: n // 10, Heartbeat: 3}
    times = [r.t for r in recs]
    assert times == sorted(times) and s.t_start == pytest.approx(T0) and s.t_end == pytest.approx(T0 + 2.99)
    # at t = T0: heartbeat, sensors (IMU, mag, baro), onboard (attitude, position), truth
    first = [type(r) for r in recs if r.t == recs[0].t]
    assert first == [Heartbeat, ImuSample, MagSample, BaroSample, OnboardAttitude, OnboardPosition, TruthState]
    beats = [r for r in recs if isinstance(r, Heartbeat)]
    assert [b.t for b in beats] == pytest.approx([T0, T0 + 1, T0 + 2])
    assert (beats[0].sysid, beats[0].compid, beats[0].mav_type, beats[0].autopilot) == (1, 1, 16, 3)
    truth = next(r for r in recs if isinstance(r, TruthState) and r.t > T0 + 1.5)
    k = round((truth.t - T0) * IMU_HZ)
    np.testing.assert_allclose(truth.q, quaternion.from_euler_one(0.1, -0.2, 0.001 * k), atol=1e-6)
    assert truth.lat == pytest.approx((473_977_000 + k) * 1e-7) and truth.alt is None and truth.pos_ned is None


def test_speed_inf_and_speed_50_give_the_same_records(shared_data):
    path = shared_data / "logs" / "px4-quad-realflight-cubeorange-hop.ulg"
    _, fast = play(path, math.inf)
    start = time.monotonic()
    replay, paced = play(path, 50.0)
    elapsed = time.monotonic() - start
    duration = replay.status.t_end - replay.status.t_start
    assert len(fast.records) == len(paced.records) == replay.status.total > 7000
    assert all(same_record(a, b) for a, b in zip(fast.records, paced.records, strict=True))
    assert elapsed > duration / 50 * 0.9  # paced (a loaded machine may only make it slower)


def test_sitl_tlog_replays_onboard_and_truth(shared_data):
    replay, got = play(shared_data / "sitl" / "arduplane_sitl_flight.tlog", math.inf, timeout=30.0)
    flight = replay.flight
    assert flight is not None and flight.truth is not None
    truth = [r for r in got.records if isinstance(r, TruthState)]
    assert len(truth) == np.unique(flight.truth.att_t).size > 1000
    assert sum(isinstance(r, OnboardAttitude) for r in got.records) == flight.onboard.att_t.size
    times = [r.t for r in got.records]
    assert times == sorted(times)
    assert all(isinstance(r, Heartbeat) and r.autopilot == 3 for r in got.records[:1])


# --------------------------------------------------------------------------- pacing and controls
def test_pacing_at_10x_follows_log_time(synthetic):
    start = time.monotonic()
    replay, got = play(synthetic, 10.0)
    elapsed = time.monotonic() - start
    assert elapsed > 2.99 / 10 * 0.95
    log_dt = np.array([r.t for r in got.records]) - got.records[0].t
    wall_dt = (np.array(got.walls) - got.walls[0]) * 10.0
    assert np.min(wall_dt - log_dt) > -0.5  # log s: never ahead of log time by 50 ms of wall time at 10x
    assert np.median(np.abs(wall_dt - log_dt)) < 0.5  # and mostly on it (lateness on a loaded machine aside)


def test_pacing_of_a_segment_near_the_end_of_a_real_log(shared_data):
    got = Collector()
    replay = LogReplay(shared_data / "logs" / "px4-quad-realflight-cubeorange-hop.ulg", got.record, speed=10.0,
                       on_seek=got.seek)
    replay.start(paused=True)
    replay.seek(replay.status.t_end - 3.0)
    start = time.monotonic()
    replay.resume()
    assert replay.wait_finished(5.0)
    elapsed = time.monotonic() - start
    replay.stop()
    assert elapsed > 0.28  # 3 s of log at 10x: paced from the seek target, not from the start
    assert got.events[0] == ("seek", replay.status.t_end - 3.0) and got.records[0].t >= replay.status.t_end - 3.0


def test_pause_stops_emission_and_resume_continues(synthetic):
    got = Collector()
    replay = LogReplay(synthetic, got.record, speed=2.0)
    replay.start()
    time.sleep(0.3)
    replay.pause()
    time.sleep(0.05)  # the record in hand, if any, is delivered
    held = len(got.records)
    time.sleep(0.4)
    assert replay.status.state == "paused" and len(got.records) == held and 0 < held < replay.status.total
    t_paused = replay.status.t
    replay.set_speed(math.inf)
    replay.resume()
    assert replay.wait_finished(5.0)
    replay.stop()
    assert len(got.records) == replay.status.total and replay.status.t > t_paused
    times = [r.t for r in got.records]
    assert times == sorted(times)


def test_seek_jumps_and_calls_on_seek_first(synthetic):
    got = Collector()
    replay = LogReplay(synthetic, got.record, speed=math.inf, on_seek=got.seek)
    replay.start(paused=True)
    replay.seek(T0 + 2.5)
    replay.resume()
    assert replay.wait_finished(5.0)
    assert got.events[0] == ("seek", T0 + 2.5)
    assert got.records[0].t >= T0 + 2.5 and min(r.t for r in got.records) == got.records[0].t
    tail = len(got.records)
    assert tail == sum(1 for r in play(synthetic, math.inf)[1].records if r.t >= T0 + 2.5)
    # a finished replay plays again from a seek back; the records before the seek target are skipped
    replay.seek(T0 + 1.999)
    assert replay.wait_finished(5.0)
    replay.stop()
    again = got.events[tail + 2:]  # after the first seek, the tail and the second seek
    assert got.events[tail + 1] == ("seek", T0 + 1.999) and again[0].t >= T0 + 1.999
    assert isinstance(again[0], Heartbeat) and again[0].t == pytest.approx(T0 + 2.0)
    assert replay.status.emitted == len(got.records) == tail + len(again)


def test_speed_validation_and_controls_before_start(synthetic):
    for bad in (0.05, 100.5, -1.0, float("nan"), 0.0, "fast", True):
        with pytest.raises(ValueError, match="speed"):
            validate_speed(bad)
        with pytest.raises(ValueError, match="speed"):
            LogReplay(synthetic, print, speed=bad)
    assert validate_speed(0.1) == 0.1 and validate_speed(100) == 100.0 and validate_speed(math.inf) == math.inf
    replay = LogReplay(synthetic, print)
    assert replay.status.state == "loading"
    for control in (replay.pause, replay.resume, lambda: replay.seek(1.0)):
        with pytest.raises(ReplayError, match="not started"):
            control()
    replay.stop()  # harmless before start
    with pytest.raises(ValueError, match="finite"):
        replay.seek(float("inf"))


def test_bad_file_raises_log_error_at_start(tmp_path):
    path = tmp_path / "garbage.tlog"
    path.write_bytes(np.random.default_rng(1).bytes(10_000))
    replay = LogReplay(path, print)
    with pytest.raises(LogError, match=str(path)) as raised:
        replay.start()
    assert replay.status.state == "failed" and replay.status.error == str(raised.value)
    with pytest.raises(LogError, match="no such file"):
        LogReplay(tmp_path / "missing.ulg", print).start()


def test_a_bad_file_read_in_the_background_fails_in_the_status(tmp_path):
    path = tmp_path / "garbage.bin"
    path.write_bytes(np.random.default_rng(2).bytes(10_000))
    replay = LogReplay(path, print)
    replay.start(background=True)  # returns at once: the thread reads the log
    assert replay.wait_loaded(10.0)
    s = replay.status
    assert s.state == "failed" and str(path) in s.error and s.total == s.emitted == 0
    with pytest.raises(ReplayError, match="failed"):
        replay.seek(1.0)
    replay.stop()


def test_background_load_keeps_a_pause_given_while_loading(synthetic):
    got = Collector()
    replay = LogReplay(synthetic, got.record, speed=math.inf, progress=lambda _fraction: replay.pause())
    replay.start(background=True)  # the progress callback pauses it while it reads
    assert replay.wait_loaded(10.0)
    assert replay.status.state == "paused" and replay.status.error is None and not got.records
    replay.seek(T0 + 2.5)
    replay.resume()
    assert replay.wait_finished(10.0)
    replay.stop()
    assert got.records and got.records[0].t >= T0 + 2.5


def test_stop_midway_is_clean_and_callback_errors_are_counted(synthetic):
    got = Collector()

    def on_record(r) -> None:
        got.record(r)
        if isinstance(r, BaroSample):
            raise RuntimeError("consumer bug")

    replay = LogReplay(synthetic, on_record, speed=1.0)
    replay.start()
    with pytest.raises(ReplayError, match="already started"):
        replay.start()
    time.sleep(0.5)
    replay.stop()
    stopped = len(got.records)
    assert not any(t.name == "log-replay" and t.is_alive() for t in threading.enumerate())
    time.sleep(0.1)
    s = replay.status
    assert len(got.records) == stopped == s.emitted and 0 < stopped < s.total
    assert s.callback_errors == sum(isinstance(r, BaroSample) for r in got.records) > 0
