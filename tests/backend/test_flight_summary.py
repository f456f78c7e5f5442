"""Modes flown and arming, from a MAVLink log's HEARTBEATs, a DataFlash log's MODE / EV / ARM records and a
ULog's vehicle_status, checked against pymavlink reading the same logs (and PX4's nav_state names)."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from backend.flights.summary import arming_events, flight_modes
from backend.link.decode import AUTOPILOT_PX4, PX4_NAVIGATION_STATES, mode_name
from backend.link.logs import read_log
from backend.link.spec import mavlink, mavutil

TLOGS = ["sitl/arduplane_sitl_flight.tlog", "logs/ardupilot-copter-realflight-ubc-mission2.tlog"]
BINS = ["logs/ardupilot-copter-realflight-dronekit-log171.bin", "logs/ardupilot-plane-realflight-erle-pxf-20141205.bin"]


def pymavlink_heartbeats(path: Path) -> list:
    """The autopilot's HEARTBEATs (sysid 1, compid 1) as pymavlink reads them."""
    conn = mavutil.mavlink_connection(str(path))
    out = []
    while (msg := conn.recv_match(type="HEARTBEAT")) is not None:
        if msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1 and msg.type != mavlink.MAV_TYPE_GCS:
            out.append(msg)
    conn.close()
    return out


def changes(values: list) -> list:
    return [v for k, v in enumerate(values) if k == 0 or v != values[k - 1]]


def check_spans(log, modes: list[dict]) -> None:
    assert all(m["end"] >= m["start"] and m["duration_s"] == m["end"] - m["start"] for m in modes)
    assert all(a["end"] == b["start"] for a, b in zip(modes, modes[1:], strict=False))  # contiguous
    assert modes[-1]["end"] == pytest.approx(float(log.sensors.imu_t[-1]))
    assert not any(m["mode"].startswith("mode ") for m in modes)  # every ArduPilot mode named


@pytest.mark.parametrize("name", TLOGS)
def test_modes_and_arming_follow_the_vehicles_heartbeats(shared_data, name):
    path = shared_data / name
    log = read_log(path)
    beats = pymavlink_heartbeats(path)
    modes = flight_modes(log)
    assert [m["custom_mode"] for m in modes] == changes([b.custom_mode for b in beats])
    check_spans(log, modes)
    armed = [bool(b.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) for b in beats]
    flips = len(changes([False, *armed])) - 1
    events = arming_events(log)
    assert len(events) == flips and flips >= 2 and [e["kind"] for e in events][:2] == ["armed", "disarmed"]


@pytest.mark.parametrize("name", BINS)
def test_modes_and_arming_follow_the_dataflash_records(shared_data, name):
    from pymavlink import DFReader

    path = shared_data / name
    log = read_log(path)
    reader = DFReader.DFReader_binary(str(path))
    modes_ref, arming_ref = [], []
    while (msg := reader.recv_match(type=["MODE", "EV", "ARM"])) is not None:
        if msg.get_type() == "MODE":
            modes_ref.append(int(getattr(msg, "ModeNum", msg.Mode)))
        elif msg.get_type() == "EV" and msg.Id in (10, 11):
            arming_ref.append(msg.Id == 10)
        elif msg.get_type() == "ARM":
            arming_ref.append(bool(msg.ArmState))
    modes = flight_modes(log)
    if not modes_ref:
        assert modes is None
    else:
        assert [m["custom_mode"] for m in modes] == changes(modes_ref)
        check_spans(log, modes)
    assert [e["kind"] == "armed" for e in arming_events(log)] == changes([False, *arming_ref])[1:]


def test_a_ulogs_modes_and_arming_are_its_vehicle_status_nav_states(shared_data):
    log = read_log(shared_data / "logs" / "px4-quad-realflight-cubeorange-hop.ulg")
    modes = flight_modes(log)
    assert [(m["mode"], m["custom_mode"], round(m["start"], 2)) for m in modes] == [
        ("AUTO_TAKEOFF", 17, 1093.39), ("AUTO_LOITER", 4, 1104.71), ("AUTO_LAND", 18, 1110.16),
        ("AUTO_LOITER", 4, 1125.73)]
    check_spans(log, modes)
    assert [(e["kind"], round(e["t"], 2)) for e in arming_events(log)] == [("armed", 1093.39), ("disarmed", 1125.73)]


def test_px4_nav_state_names_are_those_of_vehicle_status_msg():
    assert [PX4_NAVIGATION_STATES[k] for k in (0, 1, 2, 3, 4, 5, 10, 12, 13, 14, 15, 17, 18, 19, 20, 21, 22)] == [
        "MANUAL", "ALTCTL", "POSCTL", "AUTO_MISSION", "AUTO_LOITER", "AUTO_RTL", "ACRO", "DESCEND", "TERMINATION",
        "OFFBOARD", "STAB", "AUTO_TAKEOFF", "AUTO_LAND", "AUTO_FOLLOW_TARGET", "AUTO_PRECLAND", "ORBIT",
        "AUTO_VTOL_TAKEOFF"]
    assert mode_name(AUTOPILOT_PX4, 2, 11, nav_state=True) == "mode 11"  # a free slot


def test_a_px4_tlogs_heartbeat_modes_are_named_by_pymavlink(tmp_path):
    """A PX4 HEARTBEAT's custom_mode is main mode << 16 | sub mode << 24: every mode of pymavlink's px4_map is
    named as pymavlink names it, in a tlog's modes as in mode_name."""
    custom = {name: main << 16 | sub << 24 for name, (_base, main, sub) in mavutil.px4_map.items()}
    assert all(mode_name(AUTOPILOT_PX4, 2, c) == name for name, c in custom.items())
    assert mode_name(AUTOPILOT_PX4, 2, 99 << 16) == f"mode {99 << 16}"
    flown = ["POSCTL", "TAKEOFF", "LOITER", "MISSION", "RTL", "LAND"]
    messages = []
    for k, name in enumerate(flown):
        messages.append(mavlink.MAVLink_heartbeat_message(2, AUTOPILOT_PX4, 29, custom[name], 4, 3))
        messages += [mavlink.MAVLink_highres_imu_message(1_000_000 * k + 10_000 * i, 0, 0, -9.8, 0, 0, 0, 0.2, 0,
                                                         -0.4, 1013, 0, 0, 25, 0b111111111) for i in range(3)]
    path = tmp_path / "px4.tlog"
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with path.open("wb") as f:
        for i, msg in enumerate(messages):
            f.write(struct.pack(">Q", 1_700_000_000_000_000 + i * 100_000) + msg.pack(mav))
    modes = flight_modes(read_log(path))
    assert [m["mode"] for m in modes] == flown
