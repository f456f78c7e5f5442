"""The simulated vehicle over real sockets on 127.0.0.1: streams, units, commands, retries, link faults;
and the link URL parser it opens its link with."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from backend.calibration.ardupilot_params import compass_parameters
from backend.link.spec import LinkOpenError, LinkSpec, LinkSpecError, bound_port, open_link, parse_link
from backend.sim import ORIGIN_LLA, simulate
from backend.sim.vehicle import (
    MODE_NUMBERS,
    LinkFaults,
    SimVehicle,
    VehicleSettings,
    mavlink,
    run_vehicle,
)
from estimators import quaternion as quat
from tests.waiting import wait_until

ACCEPTED, FAILED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED
IN_PROGRESS, UNSUPPORTED = mavlink.MAV_RESULT_IN_PROGRESS, mavlink.MAV_RESULT_UNSUPPORTED
REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED


# --------------------------------------------------------------------------- fixtures and helpers
@pytest.fixture(scope="module")
def static():
    return simulate("static", seed=1, duration=60.0)


@pytest.fixture(scope="module")
def circuit():
    return simulate("circuit", seed=2, duration=100.0)


@pytest.fixture(scope="module")
def calibration():
    return simulate("calibration", seed=3)


@pytest.fixture
def gcs():
    """A GCS listening on a free UDP port of 127.0.0.1 (system 255, component 190)."""
    conn = open_link("udpin:127.0.0.1:0", 255, 190)
    yield conn
    conn.close()


@contextmanager
def flying(flight, gcs, start_at: float = 0.0, faults: LinkFaults | None = None,
           **settings) -> Iterator[SimVehicle]:
    """A vehicle sending to ``gcs``, fast-forwarded (unpaced) to ``start_at`` s, then paced in a thread."""
    vehicle = SimVehicle(flight, f"udpout:127.0.0.1:{bound_port(gcs)}", VehicleSettings(**settings),
                         faults or LinkFaults())
    try:
        vehicle.step_until(start_at)
        while gcs.recv_match(blocking=False) is not None:  # forget what the fast-forward sent
            pass
        vehicle.start()
        wait_for(gcs, "HEARTBEAT")  # the GCS learns where the vehicle is from what it hears
        yield vehicle
    finally:
        vehicle.close()


def wait_for(gcs, kind: str, condition: Callable = lambda m: True, timeout: float = 5.0,
             seen: list | None = None):
    """The first message of type ``kind`` satisfying ``condition`` (everything read goes to ``seen``)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = gcs.recv_match(blocking=True, timeout=0.05)
        if msg is None:
            continue
        if seen is not None:
            seen.append(msg)
        if msg.get_type() == kind and condition(msg):
            return msg
    raise AssertionError(f"no {kind} matching within {timeout} s")


def collect(gcs, seconds: float) -> list:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        msg = gcs.recv_match(blocking=True, timeout=0.05)
        if msg is not None:
            out.append(msg)
    return out


def command(gcs, cmd: int, *params: float, confirmation: int = 0) -> None:
    p = list(params) + [0.0] * (7 - len(params))
    gcs.mav.command_long_send(1, 1, cmd, confirmation, *p)


def ack_for(gcs, cmd: int, timeout: float = 5.0, final: bool = True, seen: list | None = None):
    return wait_for(gcs, "COMMAND_ACK", lambda m: m.command == cmd and (not final or m.result != IN_PROGRESS),
                    timeout, seen)


def texts(messages: list) -> list[str]:
    return [m.text for m in messages if m.get_type() == "STATUSTEXT"]


# --------------------------------------------------------------------------- link URLs
@pytest.mark.parametrize("url, kind", [
    ("udpin:0.0.0.0:14550", "udpin"), ("udpout:127.0.0.1:14550", "udpout"), ("tcp:127.0.0.1:5760", "tcp"),
    ("tcpin:0.0.0.0:5760", "tcpin"), ("/dev/ttyUSB0:57600", "serial"), ("udpin:localhost:0", "udpin")])
def test_link_urls_parse_and_round_trip(url, kind):
    spec = parse_link(url)
    assert spec.kind == kind
    assert spec.url == url
    assert parse_link(spec.url) == spec


def test_link_url_aliases_and_fields():
    assert parse_link("udp:0.0.0.0:14550").url == "udpin:0.0.0.0:14550"
    serial = parse_link("/dev/ttyACM0,115200")
    assert (serial.device, serial.baud, serial.url) == ("/dev/ttyACM0", 115200, "/dev/ttyACM0:115200")
    assert parse_link("tcp:10.0.0.2:5760") == LinkSpec("tcp", host="10.0.0.2", port=5760)


@pytest.mark.parametrize("url, words", [
    ("serial:/dev/ttyUSB0", "unknown link scheme"), ("/dev/ttyUSB0", "needs a baud"),
    ("/dev/ttyUSB0:fast", "baud rate"), ("udpin:0.0.0.0:70000", "0..65535"), ("udpout:127.0.0.1:0", "1..65535"),
    ("tcp:127.0.0.1:port", "decimal integer"), ("tcp:300.1.1.1:5760", "IPv4"), ("tcp::5760", "HOST:PORT"),
    ("", "empty"), ("localhost", "no scheme")])
def test_bad_link_urls_raise_clear_errors(url, words):
    with pytest.raises(LinkSpecError, match=words):
        parse_link(url)
    assert issubclass(LinkSpecError, ValueError)


def test_open_link_failures_are_typed():
    with pytest.raises(LinkOpenError, match="/dev/wingbeat-missing"):
        open_link("/dev/wingbeat-missing:57600", 255, 190)
    with pytest.raises(LinkSpecError, match="source_system"):
        open_link("udpin:127.0.0.1:0", 256, 190)


def test_udp_links_ask_for_a_large_receive_buffer():
    """A burst waits in the socket while the link thread is kept from the CPU (a loaded station lost 80 % of
    an 8x stream's IMU messages with the 208 KiB default). Linux caps the request at net.core.rmem_max and
    reports twice what it grants."""
    from backend.link.spec import UDP_RECEIVE_BUFFER
    rmem_max = int(Path("/proc/sys/net/core/rmem_max").read_text())
    for url in ("udpin:127.0.0.1:0", "udpout:127.0.0.1:9"):
        conn = open_link(url, 255, 190)
        try:
            assert conn.port.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= 2 * min(UDP_RECEIVE_BUFFER, rmem_max)
        finally:
            conn.close()


# --------------------------------------------------------------------------- streams
def test_streams_at_10x_heartbeat_imu_rate_gps_units_and_truth(circuit, gcs):
    with flying(circuit, gcs, start_at=20.0, speed=10.0):
        messages = collect(gcs, 2.0)
    by = {}
    for m in messages:
        by.setdefault(m.get_type(), []).append(m)
    hb = by["HEARTBEAT"][0]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (16, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, MODE_NUMBERS["AUTO"])
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # the circuit armed itself at throttle-up
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

    imu = by["HIGHRES_IMU"]
    t = np.array([m.time_usec for m in imu]) * 1e-6
    sim_rate = 1.0 / np.median(np.diff(t))  # the stream's own rate: UDP may drop some on a busy machine
    assert sim_rate == pytest.approx(200.0, rel=0.02)
    assert len(imu) > 0.5 * 200.0 * (t[-1] - t[0])  # most of it arrives
    assert len(imu) / 2.0 > 0.4 * 2000.0  # 10x real time, as far as a shared 2-core machine permits
    mag_new = np.mean([bool(m.fields_updated & (1 << 6)) for m in imu])
    assert mag_new == pytest.approx(0.5, abs=0.05)  # the 100 Hz magnetometer in a 200 Hz stream
    assert 900.0 < imu[0].abs_pressure < 1100.0
    baro_t = np.array([m.time_boot_ms for m in by["SCALED_PRESSURE"]]) * 1e-3
    assert 1.0 / np.median(np.diff(baro_t)) == pytest.approx(50.0, rel=0.05)

    gps = [m for m in by["GPS_RAW_INT"] if m.fix_type == 3]
    assert len(gps) >= 5
    g = gps[-1]
    assert abs(g.lat * 1e-7 - ORIGIN_LLA[0]) < 0.002 and abs(g.lon * 1e-7 - ORIGIN_LLA[1]) < 0.002
    assert 20.0 < g.alt * 1e-3 < 60.0  # mm MSL: origin 20 m + circuit height
    assert 100 < g.h_acc < 5000 and 100 < g.v_acc < 10000 and g.satellites_visible == 10
    assert 300 < g.vel < 1000  # cm/s: cruise about 6.5 m/s
    gps_t = np.array([m.time_usec for m in gps]) * 1e-6
    assert np.median(np.diff(gps_t)) == pytest.approx(0.2, abs=0.01)

    # SIMSTATE is truth; ATTITUDE the onboard estimate: close to it, not equal
    truth = circuit.truth
    sim = by["SIMSTATE"][-1]
    i = int(np.argmin(np.abs(truth.euler[:, 0] - sim.roll) + np.abs(truth.euler[:, 2] - sim.yaw)))
    assert sim.zacc == pytest.approx(truth.specific_force[i, 2], abs=0.05)
    assert abs(sim.lat * 1e-7 - ORIGIN_LLA[0]) < 0.002
    att = {m.time_boot_ms: m for m in by["ATTITUDE"]}
    errors = []
    for m in by["ATTITUDE"]:
        j = int(round(m.time_boot_ms * 1e-3 * 200.0))
        q_est = quat.from_euler(m.roll, m.pitch, m.yaw)
        errors.append(np.degrees(quat.angle_between(q_est, truth.q[j])))
    assert len(att) > 40
    assert 0.1 < np.median(errors) < 6.0
    pos = by["GLOBAL_POSITION_INT"][-1]
    j = int(round(pos.time_boot_ms * 1e-3 * 200.0))
    assert -pos.relative_alt * 1e-3 == pytest.approx(truth.pos_ned[j, 2], abs=8.0)


def test_message_interval_and_data_stream_requests(static, gcs):
    with flying(static, gcs, speed=10.0):
        command(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 20000)
        assert ack_for(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == ACCEPTED
        command(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_SIMSTATE, -1)
        assert ack_for(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == ACCEPTED
        gcs.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 5, 1)  # ATTITUDE (and SIMSTATE)
        command(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 100000)
        assert ack_for(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == FAILED  # not streamed
        time.sleep(0.2)
        messages = collect(gcs, 1.5)
    counts = Counter(m.get_type() for m in messages)
    sim_span = np.ptp([m.time_usec for m in messages if m.get_type() == "HIGHRES_IMU"]) * 1e-6
    assert counts["HIGHRES_IMU"] / sim_span == pytest.approx(50.0, rel=0.1)
    assert counts["ATTITUDE"] / sim_span == pytest.approx(5.0, rel=0.25)
    assert counts["SIMSTATE"] / sim_span == pytest.approx(5.0, rel=0.25)  # EXTRA1 turned it back on


# --------------------------------------------------------------------------- modes and arming
def test_modes_by_command_and_set_mode_message(static, gcs):
    with flying(static, gcs, speed=10.0) as vehicle:
        assert wait_for(gcs, "HEARTBEAT").custom_mode == MODE_NUMBERS["MANUAL"]
        command(gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, MODE_NUMBERS["LOITER"])
        assert ack_for(gcs, mavlink.MAV_CMD_DO_SET_MODE).result == ACCEPTED
        assert wait_for(gcs, "HEARTBEAT").custom_mode == MODE_NUMBERS["LOITER"]
        gcs.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_NUMBERS["STABILIZE"])
        assert ack_for(gcs, mavlink.MAV_CMD_DO_SET_MODE).result == ACCEPTED  # ArduPilot acks SET_MODE too
        assert wait_for(gcs, "HEARTBEAT").custom_mode == MODE_NUMBERS["STABILIZE"]
        command(gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, 99)
        assert ack_for(gcs, mavlink.MAV_CMD_DO_SET_MODE).result == FAILED  # ArduPilot: unknown mode
        command(gcs, mavlink.MAV_CMD_DO_SET_MODE, 0, MODE_NUMBERS["RTL"])
        assert ack_for(gcs, mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_DENIED
        seen: list = []
        command(gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, MODE_NUMBERS["AUTO"])  # no mission here: RTL
        assert ack_for(gcs, mavlink.MAV_CMD_DO_SET_MODE, seen=seen).result == ACCEPTED
        assert wait_for(gcs, "HEARTBEAT", seen=seen).custom_mode == MODE_NUMBERS["RTL"]
        assert "Mission complete, changing mode to RTL" in texts(seen)
        assert vehicle.mode == "RTL"


def test_unknown_command_is_unsupported(static, gcs):
    with flying(static, gcs, speed=10.0):
        command(gcs, mavlink.MAV_CMD_USER_1, 1.0)
        assert ack_for(gcs, mavlink.MAV_CMD_USER_1).result == UNSUPPORTED
        command(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 1)  # radio trim: not here
        assert ack_for(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION).result == UNSUPPORTED


def test_retried_command_is_acked_but_executed_once(static, gcs):
    with flying(static, gcs, speed=10.0) as vehicle:
        seen: list = []
        command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack_for(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, seen=seen).result == ACCEPTED
        command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, confirmation=1)  # the GCS retry
        assert ack_for(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, seen=seen).result == ACCEPTED
        hb = wait_for(gcs, "HEARTBEAT", seen=seen)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        # a running calibration retried: IN_PROGRESS for the retry, one final ACCEPTED, one execution
        command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        assert ack_for(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, seen=seen).result == ACCEPTED
        command(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 1)
        command(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 1, confirmation=1)
        assert ack_for(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, final=False, seen=seen).result == IN_PROGRESS
        assert ack_for(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, seen=seen).result == ACCEPTED
        seen += collect(gcs, 0.5)
        executed = Counter(r.command for r in vehicle.executed)
    assert texts(seen).count("Throttle armed") == 1
    assert executed[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] == 2  # arm + disarm, not the retry
    assert executed[mavlink.MAV_CMD_PREFLIGHT_CALIBRATION] == 1
    finals = [m for m in seen if m.get_type() == "COMMAND_ACK" and m.command == 241 and m.result != IN_PROGRESS]
    assert len(finals) == 1


# --------------------------------------------------------------------------- calibrations
def test_gyro_calibration_accepted_when_still_refused_when_armed(static, gcs):
    with flying(static, gcs, speed=10.0) as vehicle:
        command(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 1)
        assert ack_for(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION).result == ACCEPTED
        command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack_for(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == ACCEPTED
        command(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 1)
        assert ack_for(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION).result == REJECTED
        offset = np.array(vehicle.calibrations["gyro"]["offset"])
    assert np.max(np.abs(offset - static.truth.gyro_bias[0])) < 2e-3  # rad/s


def test_gyro_calibration_fails_while_moving(calibration, gcs):
    with flying(calibration, gcs, start_at=75.0, speed=10.0):  # the slow tumble
        seen: list = []
        command(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 1)
        assert ack_for(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, seen=seen).result == FAILED
        seen += collect(gcs, 0.2)
    assert any(text.startswith("Calibration failed") for text in texts(seen))


def test_baro_and_accel_calibrations_report_progress(static, gcs):
    with flying(static, gcs, speed=10.0) as vehicle:
        seen: list = []
        command(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 1)
        assert ack_for(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, seen=seen).result == ACCEPTED
        command(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 4)
        assert ack_for(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, seen=seen).result == ACCEPTED
        seen += collect(gcs, 0.2)
        calibrations = vehicle.calibrations
    progress = [m for m in seen if m.get_type() == "COMMAND_ACK" and m.result == IN_PROGRESS]
    assert len(progress) >= 4  # at once and each second, for each of the two
    assert {"Updating barometer calibration", "Barometer calibration complete",
            "Accel calibration complete"} <= set(texts(seen))
    assert calibrations["baro"]["ground_pressure"] == pytest.approx(static.sensors.pressure[:400].mean(), abs=3.0)
    assert np.linalg.norm(calibrations["accel"]["offset"]) < 2.0  # m/s^2


def test_mag_calibration_progress_and_report(calibration, gcs):
    with flying(calibration, gcs, start_at=65.0, speed=25.0):
        command(gcs, mavlink.MAV_CMD_DO_START_MAG_CAL, 0, 0, 1)
        assert ack_for(gcs, mavlink.MAV_CMD_DO_START_MAG_CAL).result == ACCEPTED
        seen: list = []
        report = wait_for(gcs, "MAG_CAL_REPORT", timeout=10.0, seen=seen)
    progress = [m for m in seen if m.get_type() == "MAG_CAL_PROGRESS"]
    imu_t = [m.time_usec * 1e-6 for m in seen if m.get_type() == "HIGHRES_IMU"]
    assert len(progress) / np.ptp(imu_t) == pytest.approx(10.0, rel=0.1)
    assert progress[-1].completion_pct > progress[0].completion_pct
    assert report.cal_status == mavlink.MAG_CAL_SUCCESS and report.autosaved == 1
    assert report.fitness < 16.0  # mG
    truth_ofs = -1000.0 * calibration.truth.mag_hard_iron  # ArduPilot's sign, mG
    assert np.allclose([report.ofs_x, report.ofs_y, report.ofs_z], truth_ofs, atol=10.0)


def test_a_compass_result_awaiting_the_gcs_is_resent_until_accepted(calibration, gcs):
    """MAVLink's MAG_CAL_REPORT is "sent until acknowledged": a fit not saved (autosave 0) comes every
    ``mag_report_interval`` s of sim time, so one lost on the link is not the operator's dead end; accepting it
    ends them."""
    with flying(calibration, gcs, start_at=65.0, speed=25.0):
        command(gcs, mavlink.MAV_CMD_DO_START_MAG_CAL, 0, 0, 0)
        assert ack_for(gcs, mavlink.MAV_CMD_DO_START_MAG_CAL).result == ACCEPTED
        seen: list = []
        first = wait_for(gcs, "MAG_CAL_REPORT", timeout=10.0)
        wait_for(gcs, "MAG_CAL_REPORT", timeout=10.0, seen=seen)
        wait_for(gcs, "MAG_CAL_REPORT", timeout=10.0, seen=seen)
        command(gcs, mavlink.MAV_CMD_DO_ACCEPT_MAG_CAL, 0)
        assert ack_for(gcs, mavlink.MAV_CMD_DO_ACCEPT_MAG_CAL).result == ACCEPTED
        after: list = []
        accepted_at = wait_for(gcs, "HIGHRES_IMU", seen=after).time_usec
        wait_for(gcs, "HIGHRES_IMU", lambda m: m.time_usec > accepted_at + 5e6, seen=after)  # 5 intervals on
    reports = [m for m in seen if m.get_type() == "MAG_CAL_REPORT"]
    assert first.cal_status == mavlink.MAG_CAL_SUCCESS and first.autosaved == 0
    assert all(m.to_dict() == first.to_dict() for m in reports)  # the same result each time
    imu_t = [m.time_usec * 1e-6 for m in seen if m.get_type() == "HIGHRES_IMU"]
    assert np.ptp(imu_t) == pytest.approx(2 * VehicleSettings().mag_report_interval, abs=0.1)  # 2 intervals
    assert not any(m.get_type() == "MAG_CAL_REPORT" for m in after)


def test_mag_calibration_without_rotation_stays_low_and_cancels(static, gcs):
    with flying(static, gcs, speed=10.0):
        command(gcs, mavlink.MAV_CMD_DO_START_MAG_CAL, 0)
        assert ack_for(gcs, mavlink.MAV_CMD_DO_START_MAG_CAL).result == ACCEPTED
        messages = collect(gcs, 0.5)
        command(gcs, mavlink.MAV_CMD_DO_CANCEL_MAG_CAL, 0)
        assert ack_for(gcs, mavlink.MAV_CMD_DO_CANCEL_MAG_CAL).result == ACCEPTED
        time.sleep(0.1)
        after = collect(gcs, 0.3)
    progress = [m for m in messages if m.get_type() == "MAG_CAL_PROGRESS"]
    assert len(progress) > 20 and max(m.completion_pct for m in progress) < 20
    assert not any(m.get_type() in ("MAG_CAL_PROGRESS", "MAG_CAL_REPORT") for m in after)


# --------------------------------------------------------------------------- link faults
def test_corrupted_packets_fail_crc_and_good_ones_still_arrive(static, gcs):
    with flying(static, gcs, speed=10.0, faults=LinkFaults(corrupt=0.1, seed=4), rates={"HIGHRES_IMU": 50.0}):
        messages = collect(gcs, 1.5)
    good = len(messages)
    errors = gcs.mav.total_receive_errors
    assert errors > 0
    assert errors / (errors + good) == pytest.approx(0.1, abs=0.04)
    assert any(m.get_type() == "HEARTBEAT" for m in messages)


def test_loss_measured_from_sequence_numbers(static, gcs):
    faults = LinkFaults(loss=0.2, duplicate=0.1, reorder=0.05, seed=5)
    with flying(static, gcs, speed=10.0, faults=faults, rates={"HIGHRES_IMU": 50.0}):
        messages = collect(gcs, 1.5)
    seq = np.array([m.get_seq() for m in messages])
    unwrapped = np.concatenate([[0], np.cumsum((np.diff(seq) + 128) % 256 - 128)])
    distinct = np.unique(unwrapped)
    sent = distinct[-1] - distinct[0] + 1
    assert 1.0 - distinct.size / sent == pytest.approx(0.2, abs=0.04)
    assert (len(seq) - distinct.size) / distinct.size == pytest.approx(0.1, abs=0.04)  # duplicates
    assert np.sum(np.diff(unwrapped) < 0) > 0  # some packets came out of order


# --------------------------------------------------------------------------- TCP and the CLI entry
def test_tcp_link_vehicle_listens_gcs_connects(static):
    vehicle = SimVehicle(static, "tcpin:127.0.0.1:0", VehicleSettings(speed=10.0))
    try:
        gcs = open_link(f"tcp:127.0.0.1:{vehicle.local_port}", 255, 190)
        vehicle.start()
        try:
            assert wait_for(gcs, "HEARTBEAT").type == 16
            command(gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, MODE_NUMBERS["LOITER"])
            assert ack_for(gcs, mavlink.MAV_CMD_DO_SET_MODE).result == ACCEPTED
            assert wait_for(gcs, "HEARTBEAT", lambda m: m.custom_mode == MODE_NUMBERS["LOITER"])
        finally:
            gcs.close()
    finally:
        vehicle.close()


def test_run_vehicle_streams_until_the_flight_ends_or_stop(gcs):
    url = f"udpout:127.0.0.1:{bound_port(gcs)}"
    thread = threading.Thread(target=run_vehicle, args=(url, 20.0, "static", 0, 2.0))  # ends by itself
    thread.start()
    messages = collect(gcs, 0.8)
    deadline = time.monotonic() + 60.0  # the flight takes 0.1 s at 20x; a loaded machine may take seconds
    while thread.is_alive() and time.monotonic() < deadline:
        messages += collect(gcs, 0.5)
    assert not thread.is_alive()  # it ended by itself
    messages += collect(gcs, 0.2)  # what the socket still holds
    imu = [m for m in messages if m.get_type() == "HIGHRES_IMU"]
    assert imu[-1].time_usec == pytest.approx(2.0e6, abs=1e4)

    stop = threading.Event()
    thread = threading.Thread(target=run_vehicle, args=(url, 1.0, "static", 0, 60.0, stop))
    thread.start()
    assert wait_for(gcs, "HEARTBEAT").type == 16
    stop.set()
    thread.join(2.0)
    assert not thread.is_alive()


def test_settings_are_validated():
    with pytest.raises(ValueError, match="speed"):
        VehicleSettings(speed=0.0)
    with pytest.raises(ValueError, match="unknown messages"):
        VehicleSettings(rates={"RAW_IMU": 10.0})
    with pytest.raises(ValueError, match="probability"):
        LinkFaults(loss=1.5)


def _field_norms(messages: list, spikes: np.ndarray) -> np.ndarray:
    """|field| (G) of the HIGHRES_IMU messages that carry a new magnetometer sample, but for the samples the
    simulator hit with a pulse (``spikes``: their times, s)."""
    imu = [m for m in messages if m.get_type() == "HIGHRES_IMU" and m.fields_updated & (0b111 << 6)]
    clean = [m for m in imu if np.abs(spikes - m.time_usec * 1e-6).min() > 1e-4]
    return np.array([np.linalg.norm([m.xmag, m.ymag, m.zmag]) for m in clean])


def test_calibration_parameters_set_over_the_link_correct_the_reported_field(calibration, gcs):
    """PARAM_SET of the injected hard and soft iron (as ArduPilot's COMPASS_* of our model) makes the field
    the simulator reports a constant norm over its turns; before, the injected error shows."""
    truth = compass_parameters(1000.0 * calibration.truth.mag_hard_iron, calibration.truth.mag_soft_iron)
    with flying(calibration, gcs, start_at=65.0, speed=10.0) as vehicle:
        before = _field_norms(collect(gcs, 2.0), calibration.truth.mag_spike_t)
        for name, value in truth.items():
            gcs.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
        last = list(truth)[-1]
        wait_for(gcs, "PARAM_VALUE", lambda m: m.param_id == last)
        after = _field_norms(collect(gcs, 2.0), calibration.truth.mag_spike_t)
        stored = dict(vehicle.params.values)
    assert {k: stored[k] for k in truth} == pytest.approx(truth, rel=1e-6, abs=1e-6)
    # the variation over the turns, not the sensor's 3 mG white noise: |field| averaged over 20 samples (0.2 s)
    smooth_before, smooth_after = (np.convolve(x, np.ones(20) / 20, mode="valid") for x in (before, after))
    assert np.ptp(smooth_before) / smooth_before.mean() > 0.1
    assert np.ptp(smooth_after) / smooth_after.mean() < 0.01, (np.ptp(smooth_after), smooth_after.mean())


def test_a_saved_compass_calibration_writes_its_parameters(calibration, gcs):
    with flying(calibration, gcs, start_at=65.0, speed=25.0) as vehicle:
        command(gcs, mavlink.MAV_CMD_DO_START_MAG_CAL, 0, 0, 1)
        report = wait_for(gcs, "MAG_CAL_REPORT", timeout=10.0)
        gcs.mav.param_request_read_send(1, 1, b"COMPASS_OFS_X", -1)
        ofs_x = wait_for(gcs, "PARAM_VALUE", lambda m: m.param_id == "COMPASS_OFS_X")
        dia_y = vehicle.params.values["COMPASS_DIA_Y"]
    assert report.autosaved == 1
    assert ofs_x.param_value == pytest.approx(report.ofs_x, rel=1e-6)
    assert dia_y == pytest.approx(report.diag_y, rel=1e-6)


def _accel_dialogue(gcs, answer: Callable[[int], int | None], timeout: float = 20.0) -> tuple[list, list[int]]:
    """Start the 6-position calibration and answer each pose the vehicle asks with ``answer(pose)`` (None: no
    answer); everything seen, and the ACK results of the answers, until the vehicle's result."""
    command(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 1)
    seen: list = []
    assert ack_for(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, seen=seen).result == ACCEPTED
    acks = []
    while True:
        ask = wait_for(gcs, "COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS,
                       timeout, seen)
        pose = int(ask.param1)
        if pose in (16777215, 16777216):
            return seen, acks
        reply = answer(pose)
        if reply is not None:
            command(gcs, mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS, reply)
            acks.append(ack_for(gcs, mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS, seen=seen).result)


def test_accel_six_position_dialogue_as_arduplane_runs_it(static, gcs):
    """The protocol of the recorded ArduPlane SITL sequence (tests/data/arduplane_accelcal_6pos.json), through
    to the end SITL cannot reach: the six poses asked in ArduPilot's order and words, each answer acked, success,
    and the fit's INS_ACC* parameters in force (what the vehicle reports is then calibrated)."""
    recorded = json.loads((Path(__file__).parents[1] / "data" / "arduplane_accelcal_6pos.json").read_text())["events"]
    sitl_asks = [int(e["param1"]) for e in recorded if e["kind"] == "COMMAND_LONG" and e["param1"] < 16777215]
    with flying(static, gcs, start_at=5.0, speed=5.0) as vehicle:
        seen, acks = _accel_dialogue(gcs, lambda pose: pose)
        asks = [int(m.param1) for m in seen if m.get_type() == "COMMAND_LONG"
                and m.command == mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS]
        assert wait_until(lambda: "accel" in vehicle.calibrations)
        reported = [m for m in collect(gcs, 1.0) if m.get_type() == "HIGHRES_IMU"]
    distinct = [a for k, a in enumerate(asks) if k == 0 or a != asks[k - 1]]
    assert distinct[:2] == sitl_asks  # LEVEL then LEFT: as ArduPlane asked them
    assert distinct == [1, 2, 3, 4, 5, 6, 16777215]
    assert acks == [ACCEPTED] * 6
    prompts = [t for t in texts(seen) if t.startswith("Place vehicle")]
    assert prompts[0] == "Place vehicle level and press any key."  # ArduPilot's words (the recording's)
    assert "Place vehicle on its LEFT side and press any key." in prompts and "Calibration successful" in texts(seen)
    params = vehicle.calibrations["accel"]["params"]
    truth = static.truth
    assert np.allclose([params[f"INS_ACCOFFS_{a}"] for a in "XYZ"], truth.accel_offset, atol=0.01)
    assert np.allclose([params[f"INS_ACCSCAL_{a}"] for a in "XYZ"], np.diag(truth.accel_matrix), atol=0.002)
    assert all(vehicle.params.values[name] == pytest.approx(value, rel=1e-6) for name, value in params.items())
    # level and calibrated it reads g down; the sensor's cross-axis terms remain (ArduPilot's INS_ACCSCAL holds
    # scales only), tilting the reading by a few hundredths of m/s^2 - its norm and z are right
    level = np.mean([[m.xacc, m.yacc, m.zacc] for m in reported], axis=0)
    assert abs(np.linalg.norm(level) - 9.80665) < 0.02 and abs(level[2] + 9.80665) < 0.02, level


def test_accel_dialogue_refuses_a_wrong_pose_and_arming_meanwhile(static, gcs):
    with flying(static, gcs, start_at=5.0, speed=5.0) as vehicle:
        command(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 1)
        assert ack_for(gcs, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION).result == ACCEPTED
        wait_for(gcs, "COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS and m.param1 == 1)
        command(gcs, mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS, 3)  # not the pose asked
        assert ack_for(gcs, mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS).result == FAILED
        seen: list = []
        command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack_for(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, seen=seen).result == FAILED
        assert "PreArm: Accel calibration running" in texts(seen + collect(gcs, 0.3))
        again = wait_for(gcs, "COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS)
        assert again.param1 == 1  # the question stands
        assert not vehicle.armed
