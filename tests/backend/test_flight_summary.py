"""Modes flown and arming, from a MAVLink log's HEARTBEATs and a DataFlash log's MODE / EV / ARM records,
checked against pymavlink reading the same logs."""

from __future__ import annotations

from pathlib import Path

import pytest

from backend.flights.summary import arming_events, flight_modes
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


def test_a_ulog_has_no_modes_yet(shared_data):
    log = read_log(shared_data / "logs" / "px4-quad-realflight-cubeorange-hop.ulg")
    assert flight_modes(log) is None and arming_events(log) == []
