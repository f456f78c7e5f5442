"""read_log on the shared public and SITL logs (facts from their READMEs), and on bad files."""

from __future__ import annotations

import dataclasses
import gzip
import struct
from pathlib import Path

import numpy as np
import pytest

from backend.link.decode import mavlink
from backend.link.logs import FlightLog, LogError, ardupilot_mav_type, read_log
from estimators import quaternion

# file -> (format, duration s, README first fix (lat, lon) or None, README fix>=3 count or None)
LOGS = {
    "logs/ardupilot-copter-realflight-dronekit-log171.bin": ("dataflash", 242.6, (-35.3623714, 149.1658533), 1038),
    "logs/ardupilot-plane-realflight-erle-pxf-20141205.bin": ("dataflash", 767.5, (42.8539001, -2.6449613), 4121),
    "logs/ardupilot-copter-realflight-ubc-mission2.tlog": ("tlog", 1393.8, (49.2573182, -123.2431035), 1628),
    "logs/px4-quad-realflight-cubeorange-hop.ulg": ("ulog", 33.3, None, 165),
    "logs/ardupilot-quadplane-sitl-uavlogviewer-vtol.tlog": ("tlog", 207.6, (-35.3629847, 149.1649392), 799),
    "logs/ardupilot-sub-realdive-ardusub-small.bin": ("dataflash", 23.7, None, 0),
    "sitl/arduplane_sitl_flight.BIN.gz": ("dataflash", 258.7, (-35.363262, 149.165237), None),
    "sitl/arduplane_sitl_flight.tlog": ("tlog", 339.7, (-35.363262, 149.165237), None),
    "sitl/arduplane_sitl_takeoff_speedup.tlog.gz": ("tlog", None, (-35.363262, 149.165237), None),
}
SITL = [name for name in LOGS if "sitl" in name]
REAL = [name for name in LOGS if name not in SITL]
STARTS_IN_FLIGHT = {"logs/ardupilot-quadplane-sitl-uavlogviewer-vtol.tlog"}  # logging began airborne
NO_BARO_OR_MAG = {"logs/ardupilot-plane-realflight-erle-pxf-20141205.bin"}  # LOG_BITMASK 334


@pytest.fixture(scope="module")
def logs(shared_data: Path) -> dict[str, FlightLog]:
    """Every shared log, read once for the module (the .gz SITL files are large)."""
    return {name: read_log(shared_data / name) for name in LOGS}


@pytest.mark.parametrize("name", LOGS)
def test_every_log_reads_with_ordered_streams(logs, name):
    log = logs[name]
    fmt, duration, _, _ = LOGS[name]
    s = log.sensors
    assert log.format == fmt and log.compressed == name.endswith(".gz")
    assert s.imu_t.size > 100
    if duration is not None:
        assert log.duration == pytest.approx(duration, abs=max(3.0, 0.01 * duration))
    for t in (s.imu_t, s.mag_t, s.baro_t, s.gps_t, log.onboard.att_t, log.onboard.local_t):
        assert np.all(np.diff(t) > 0.0)
    for column in (s.gyro, s.accel, s.mag, s.pressure, s.gps_lla, s.gps_vel, s.gps_acc, log.onboard.q):
        assert np.all(np.isfinite(column))


@pytest.mark.parametrize("name", [n for n in LOGS if n not in STARTS_IN_FLIGHT])
def test_accelerometer_reads_gravity_and_gyro_is_small_at_rest(logs, name):
    s = logs[name].sensors
    rest = s.imu_t < s.imu_t[0] + 1.0
    assert np.median(np.linalg.norm(s.accel[rest], axis=1)) == pytest.approx(9.81, abs=0.7)
    assert np.median(s.accel[rest, 2]) < -8.0  # FRD: a level vehicle's specific force points up (-z)
    assert np.median(np.linalg.norm(s.gyro[rest], axis=1)) < 0.1  # rad/s


@pytest.mark.parametrize("name", LOGS)
def test_gps_first_fix_and_fix_count_match_the_readme(logs, name):
    _, _, first_fix, count = LOGS[name]
    s = logs[name].sensors
    if first_fix is not None:
        np.testing.assert_allclose(s.gps_lla[0, :2], first_fix, atol=1e-4)
    if count is not None:
        assert s.gps_t.size == pytest.approx(count, rel=0.01, abs=1)
    if s.gps_t.size:
        assert np.all((s.gps_acc >= 0.0) & (s.gps_acc < 100.0))
        assert np.median(np.linalg.norm(s.gps_vel, axis=1)) < 40.0  # m/s, no unit slip (cm/s would be 100x)


@pytest.mark.parametrize("name", [n for n in LOGS if n not in NO_BARO_OR_MAG])
def test_baro_pressure_and_mag_field_are_plausible(logs, name):
    s = logs[name].sensors
    assert s.baro_t.size > 0 and s.mag_t.size > 0
    assert np.all((s.pressure > 80e3) & (s.pressure < 105e3))  # Pa (ArduSub's BARO 0 is the enclosure's)
    assert np.all((s.temperature > -20.0) & (s.temperature < 80.0))  # degC
    norm = np.median(np.linalg.norm(s.mag, axis=1))
    # ArduSub's own compass calibration makes 0.91 G of a ~0.58 G field (the corrected field is logged)
    high = 1.0 if "ardusub" in name else 0.7
    assert 0.2 < norm < high  # gauss


def test_a_log_without_baro_or_mag_says_so_by_empty_streams(logs):
    s = logs["logs/ardupilot-plane-realflight-erle-pxf-20141205.bin"].sensors
    assert s.baro_t.size == 0 and s.mag_t.size == 0 and s.mag.shape == (0, 3)


@pytest.mark.parametrize("name", LOGS)
def test_onboard_attitude_present_and_truth_only_in_sitl(logs, name):
    log = logs[name]
    assert log.onboard.att_t.size > 100
    np.testing.assert_allclose(np.linalg.norm(log.onboard.q, axis=1), 1.0, atol=1e-6)
    assert (log.truth is not None) == (name in SITL)


@pytest.mark.parametrize("name", SITL)
def test_onboard_attitude_is_close_to_sitl_truth(logs, name):
    log = logs[name]
    truth, onboard = log.truth, log.onboard
    idx = np.clip(np.searchsorted(truth.att_t, onboard.att_t, side="right") - 1, 0, truth.att_t.size - 1)
    diff = np.abs(np.degrees(quaternion.to_euler(onboard.q) - quaternion.to_euler(truth.q[idx])))
    assert np.median(diff[:, 0]) < 0.5 and np.median(diff[:, 1]) < 0.5  # roll, pitch deg


def test_sitl_dataflash_carries_true_position_and_velocity(logs):
    truth = logs["sitl/arduplane_sitl_flight.BIN.gz"].truth
    assert truth.local_t.size > 10_000 and truth.local_source == "SIM2"
    assert np.max(-truth.pos_ned[:, 2]) > 60.0  # climbed to the 60 m take-off altitude and above
    assert np.all(np.isfinite(truth.lla))  # SIM carries altitude


def test_reboot_in_the_sitl_tlog_gives_one_monotonic_time_base(logs):
    log = logs["sitl/arduplane_sitl_flight.tlog"]
    assert len(log.reboots) == 1 and 50.0 < log.reboots[0] < 60.0  # README: reboot 55 s into the tlog
    t = log.sensors.imu_t
    assert np.all(np.diff(t) > 0.0)
    gap = np.max(np.diff(t))
    assert 1.0 < gap < 10.0  # the reboot: ~2 s reconnect, then boot, not a step back of 55 s
    assert log.duration == pytest.approx(338.0, abs=3.0)  # tlog: 339.7 s wall


def test_multi_system_tlog_keeps_the_autopilot(logs):
    log = logs["logs/ardupilot-copter-realflight-ubc-mission2.tlog"]
    assert log.sysids == [1, 51, 255]
    assert (log.vehicle.sysid, log.vehicle.autopilot, log.vehicle.mav_type) == (1, 3, 2)  # ArduPilot quad
    assert log.vehicle.firmware == "APM:Copter V3.5.7 (b11c6af3)"
    assert log.declination == pytest.approx(0.288, abs=1e-3)  # Vancouver, ~16.5 deg east


def test_declination_and_parameters(logs):
    assert logs["logs/ardupilot-sub-realdive-ardusub-small.bin"].declination == pytest.approx(0.2618, abs=1e-4)
    assert np.degrees(logs["logs/px4-quad-realflight-cubeorange-hop.ulg"].declination) == pytest.approx(11.3, abs=0.5)
    log171 = logs["logs/ardupilot-copter-realflight-dronekit-log171.bin"]
    assert log171.params["COMPASS_AUTODEC"] == 1.0 and log171.declination is None  # computed onboard, not logged
    assert logs["logs/px4-quad-realflight-cubeorange-hop.ulg"].vehicle.firmware.startswith("PX4 v1.15.0")


def test_truncated_copies_keep_what_was_read(shared_data, tmp_path):
    for name in ("logs/ardupilot-copter-realflight-ubc-mission2.tlog",
                 "logs/ardupilot-copter-realflight-dronekit-log171.bin"):
        whole = read_log(shared_data / name)
        data = (shared_data / name).read_bytes()
        cut = tmp_path / Path(name).name
        cut.write_bytes(data[: len(data) // 2 + 17])  # mid-message (checked: not a message boundary)
        part = read_log(cut)
        assert part.truncated_at is not None and part.note and str(part.truncated_at) in part.note
        assert 0.3 * whole.sensors.imu_t.size < part.sensors.imu_t.size < 0.7 * whole.sensors.imu_t.size
        np.testing.assert_array_equal(part.sensors.imu_t, whole.sensors.imu_t[: part.sensors.imu_t.size])
        cut.write_bytes(data[:300])  # before any IMU sample
        with pytest.raises(LogError, match=str(cut)):
            read_log(cut)
    ulog = (shared_data / "logs/px4-quad-realflight-cubeorange-hop.ulg").read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(ulog[: len(ulog) // 2])
    assert 0 < read_log(cut).sensors.imu_t.size < 6163


def test_cut_gzip_gives_a_partial_log_with_a_note(shared_data, tmp_path):
    raw = (shared_data / "logs/ardupilot-quadplane-sitl-uavlogviewer-vtol.tlog").read_bytes()
    packed = gzip.compress(raw)
    cut = tmp_path / "vtol.tlog.gz"
    cut.write_bytes(packed[: len(packed) // 2])
    log = read_log(cut)
    assert log.compressed and log.format == "tlog" and "gzip" in log.note and log.truncated_at is not None
    assert 0 < log.sensors.imu_t.size < 794


def test_progress_rises_to_one(shared_data):
    seen: list[float] = []
    read_log(shared_data / "logs/ardupilot-copter-realflight-ubc-mission2.tlog", progress=seen.append)
    assert len(seen) > 10 and seen[-1] == 1.0 and all(0.0 <= x <= 1.0 for x in seen)
    assert seen == sorted(seen)


# --------------------------------------------------------------------------- bad files (no shared data)
@pytest.mark.parametrize("suffix", [".tlog", ".bin", ".ulg", ".gz", ""])
def test_bad_files_raise_log_error_naming_the_file(tmp_path, suffix):
    rng = np.random.default_rng(0)
    for kind, content in [("empty", b""), ("text", b"time,lat,lon\n0,1,2\n" * 50),
                          ("random", rng.bytes(20_000))]:
        path = tmp_path / f"{kind}{suffix}"
        path.write_bytes(content)
        with pytest.raises(LogError, match=str(path)):
            read_log(path)
    with pytest.raises(LogError, match="no such file"):
        read_log(tmp_path / f"missing{suffix}")


def write_tlog(path: Path, messages: list) -> None:
    """A telemetry log: each message behind its 8-byte big-endian receive time in us."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with path.open("wb") as f:
        for i, msg in enumerate(messages):
            f.write(struct.pack(">Q", 1_700_000_000_000_000 + i * 10_000) + msg.pack(mav))


def test_synthetic_tlog_counts_a_non_finite_sample_and_a_log_without_imu_is_refused(tmp_path):
    heartbeat = mavlink.MAVLink_heartbeat_message(16, 3, 0, 0, 4, 3)  # a flapping-wing ArduPilot vehicle
    imu = [mavlink.MAVLink_raw_imu_message(1_000_000 + 10_000 * i, 0, 0, -1000, 0, 0, 0, 200, 0, -500)
           for i in range(5)]
    baro = [mavlink.MAVLink_scaled_pressure_message(1005, p, 0.0, 2000) for p in (1013.0, float("nan"))]
    path = tmp_path / "synthetic.tlog"
    write_tlog(path, [heartbeat, *imu, *baro])
    log = read_log(path)
    assert log.vehicle.mav_type == 16 and log.sensors.imu_t.size == 5
    assert log.sensors.pressure.tolist() == [101300.0] and log.rejected == {"baro:non_finite": 1}
    np.testing.assert_allclose(log.sensors.accel[0], [0.0, 0.0, -9.80665])
    write_tlog(path, [heartbeat, *baro])
    with pytest.raises(LogError, match="no IMU data"):
        read_log(path)


@pytest.mark.parametrize(("firmware", "mav_type"), [
    ("ArduPlane V4.7.0-dev (2598e9d4)", 1), ("APM:Copter V3.3-dev (ae3192b8)", 2), ("ArduSub V4.1.0", 12),
    ("ArduRover V4.5.0", 10), ("PX4 v1.15", None), (None, None)])
def test_dataflash_vehicle_type_from_the_firmware_name(firmware, mav_type) -> None:
    assert ardupilot_mav_type(firmware) == mav_type


# --------------------------------------------------------------------------- columnar reader = pymavlink reference
def assert_same_flight(ours: object, ref: object, where: str = "log") -> None:
    """Equal FlightLogs: every field, arrays bit for bit (NaN where NaN) with their dtype and shape."""
    if dataclasses.is_dataclass(ours):
        for f in dataclasses.fields(ours):
            assert_same_flight(getattr(ours, f.name), getattr(ref, f.name), f"{where}.{f.name}")
    elif isinstance(ours, np.ndarray):
        assert ours.dtype == ref.dtype and ours.shape == ref.shape, where
        assert np.array_equal(ours, ref, equal_nan=True), where
    else:
        assert ours == ref, where


@pytest.mark.parametrize("name", [n for n in LOGS if LOGS[n][0] != "ulog"])
def test_columnar_reader_gives_the_reference_flight_log(logs, shared_data, name):
    assert_same_flight(logs[name], read_log(shared_data / name, reference=True))


@pytest.mark.parametrize(("name", "seed"), [("logs/ardupilot-quadplane-sitl-uavlogviewer-vtol.tlog", 1),
                                            ("logs/ardupilot-copter-realflight-dronekit-log171.bin", 2)])
def test_damaged_log_reads_as_the_reference_does(shared_data, tmp_path, name, seed):
    rng = np.random.default_rng(seed)
    data = bytearray((shared_data / name).read_bytes()[:400_000])
    for at in rng.integers(0, len(data), 30).tolist():
        data[at:at + 3] = rng.bytes(5)  # garbage in place of 3 bytes
    path = tmp_path / f"damaged{Path(name).suffix}"
    path.write_bytes(bytes(data[:-77]))
    ours, ref = read_log(path), read_log(path, reference=True)
    assert ours.note is not None and ref.note is not None
    if ours.format == "dataflash":  # the notes word the damage differently (pymavlink's: its stderr lines)
        assert "reading stopped at byte 22056" in ours.note  # an undefined type ends pymavlink's index too
        ours.note = ref.note
    assert_same_flight(ours, ref)
    assert ours.truncated_at is not None or "bytes after the last message" in ours.note


def test_random_bytes_named_bin_fail_quietly(tmp_path, capfd):
    path = tmp_path / "random.bin"
    path.write_bytes(np.random.default_rng(5).bytes(5000))
    capfd.readouterr()
    with pytest.raises(LogError, match="random.bin"):
        read_log(path)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # pymavlink's indexer prints a "bad header" line per byte


def test_simulated_tlog_with_one_imu_type_reads_as_the_reference_does(tmp_path):
    """SimVehicle's stream (HIGHRES_IMU the only IMU message: the bulk path's IMU choice is never made per
    message, unlike the shared tlogs') read by the columnar reader and by pymavlink: the same FlightLog."""
    from backend.sim import simulate
    from bench.logread import write_tlog

    path = tmp_path / "flight.tlog"
    write_tlog(simulate("static", seed=2, duration=30.0), path)
    ours = read_log(path)
    assert ours.sensors.imu_t.size > 5_000 and ours.vehicle.sysid is not None
    assert_same_flight(ours, read_log(path, reference=True))
