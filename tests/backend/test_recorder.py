"""Every live session recorded: a .tlog of the packets both ways, written off the link thread, that survives
a SIGKILL (issue 8 section 1), and says so when it has to stop."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from backend.flights.library import FlightLibrary
from backend.flights.recorder import (
    MARKER_SUFFIX,
    RecorderSettings,
    TlogRecorder,
    complete_length,
    recording_name,
    recover_recordings,
)
from backend.link.live import GCS_SYSTEM_ID, LiveLink, LiveLinkSettings
from backend.link.spec import mavlink, mavutil
from backend.link.tlog_columns import read_tlog
from backend.sim import simulate
from backend.sim.vehicle import SimVehicle, VehicleSettings
from tests.servers import ServeServer, free_tcp_port, free_udp_port
from tests.waiting import wait_until

RATES = {"HIGHRES_IMU": 50.0, "SCALED_PRESSURE": 10.0, "GPS_RAW_INT": 5.0, "ATTITUDE": 10.0}
RUN_BEFORE_KILL_S = 20.0  # the "about a minute in", shortened for the suite (measured at 60 s: README)


@pytest.fixture(scope="module")
def static():
    return simulate("static", seed=4, duration=300.0)


def tlog_messages(path: Path) -> list:
    """Every message pymavlink reads from the .tlog at ``path`` (BAD_DATA included)."""
    conn = mavutil.mavlink_connection(str(path))
    out = []
    while (msg := conn.recv_msg()) is not None:
        out.append(msg)
    conn.close()
    return out


def heartbeat_packet(seq: int = 0) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.seq = seq % 256
    msg = mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)
    return bytes(msg.pack(mav))


def test_a_live_session_is_recorded_both_ways_and_pymavlink_reads_it(tmp_path, static):
    recorder = TlogRecorder.create(tmp_path, "udpin:127.0.0.1:0", RecorderSettings(flush_interval=0.2))
    marker = recorder.path.with_name(recorder.path.name + MARKER_SUFFIX)
    with LiveLink("udpin:127.0.0.1:0", lambda _record: None, LiveLinkSettings(rates=RATES), recorder) as link, \
            SimVehicle(static, f"udpout:127.0.0.1:{link.local_port}", VehicleSettings(speed=2.0)) as vehicle:
        vehicle.start()
        assert wait_until(lambda: link.health.stream_request == "interval" and link.health.received >= 300), link.health
        assert marker.read_text() == str(os.getpid())
        assert wait_until(lambda: recorder.status.packets > 0)  # written while the session runs
        assert link.health.recording.state == "recording"
    received = link.health.received
    status = recorder.status
    assert status.state == "closed" and status.lost == 0 and status.reason is None
    assert not marker.exists()
    messages = tlog_messages(recorder.path)
    assert not [m for m in messages if m.get_type() == "BAD_DATA"]
    assert len(messages) == status.packets and recorder.path.stat().st_size == status.bytes
    from_vehicle = [m for m in messages if m.get_srcSystem() == 1]
    ours = [m for m in messages if m.get_srcSystem() == GCS_SYSTEM_ID]
    assert len(from_vehicle) == received  # every message the link decoded
    assert {"HEARTBEAT", "HIGHRES_IMU", "ATTITUDE", "COMMAND_ACK"} <= {m.get_type() for m in from_vehicle}
    asked = [m for m in ours if m.get_type() == "COMMAND_LONG"]
    assert {m.get_type() for m in ours} >= {"HEARTBEAT", "COMMAND_LONG"}  # what the station sent, too
    assert all(m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL for m in asked)
    stamps = [m._timestamp for m in messages]
    assert recorder.started - 1.0 <= stamps[0] and stamps[-1] <= time.time()
    assert all(b >= a - 0.01 for a, b in zip(stamps, stamps[1:], strict=False))  # in the order they passed
    frames = read_tlog(recorder.path)  # our columnar reader agrees
    assert "BAD_DATA" not in frames.counts() and sum(frames.counts().values()) == len(messages)


def test_a_nearly_full_disk_stops_the_recording_not_the_link(tmp_path, static):
    """A flood of packets, or a disk filling for any reason, cannot take the station's last free space."""
    settings = RecorderSettings(flush_interval=0.1, min_free_bytes=2**62)  # more than any disk has
    recorder = TlogRecorder.create(tmp_path, "udpin:127.0.0.1:0", settings)
    with LiveLink("udpin:127.0.0.1:0", lambda _record: None, LiveLinkSettings(rates=RATES), recorder) as link, \
            SimVehicle(static, f"udpout:127.0.0.1:{link.local_port}", VehicleSettings(speed=2.0)) as vehicle:
        vehicle.start()
        assert wait_until(lambda: recorder.status.state == "stopped"), recorder.status
        before = link.health.received
        assert wait_until(lambda: link.health.received > before + 50 and link.health.state == "up")
        status = link.health.recording
    assert "the disk is nearly full" in status.reason and "MiB kept free" in status.reason
    assert status.lost > 0 and status.packets == 0
    assert recorder.status.state == "stopped"  # closing does not hide why it stopped
    assert recorder.path.stat().st_size == 0 and tlog_messages(recorder.path) == []


def test_a_writer_behind_the_link_stops_recording_and_keeps_what_was_queued(tmp_path):
    recorder = TlogRecorder(tmp_path / "x.tlog", RecorderSettings(flush_interval=60.0, max_queued=10))
    for seq in range(12):
        recorder.packet(heartbeat_packet(seq), 1_800_000_000.0 + seq)
    status = recorder.status
    assert status.state == "stopped" and "10 packets were waiting" in status.reason and status.lost == 2
    recorder.close()
    messages = tlog_messages(recorder.path)
    assert [m.get_seq() for m in messages] == list(range(10))
    assert [round(m._timestamp) for m in messages] == [1_800_000_000 + k for k in range(10)]
    assert recorder.status.packets == 10


def test_a_recording_that_cannot_be_created_says_why(tmp_path):
    (tmp_path / "recordings").write_text("a file where the directory should be")
    recorder = TlogRecorder.create(tmp_path / "recordings", "udpin:0.0.0.0:14550")
    recorder.packet(heartbeat_packet(), time.time())
    recorder.close()
    status = recorder.status
    assert status.state == "stopped" and status.reason.startswith("cannot create") and status.lost == 1


def test_names_say_when_and_which_link():
    assert recording_name("udpin:0.0.0.0:14550", 1_797_460_000.0) == "20261216T222640Z_udpin_0.0.0.0_14550.tlog"
    assert recording_name("/dev/ttyUSB0:57600", 0.0) == "19700101T000000Z_dev_ttyUSB0_57600.tlog"


def test_recovery_cuts_a_torn_batch_and_leaves_live_recordings_alone(tmp_path):
    whole = b"".join(int(1_800_000_000e6 + k).to_bytes(8, "big") + heartbeat_packet(k) for k in range(3))
    crashed = tmp_path / "crashed.tlog"
    crashed.write_bytes(whole + int(1_800_000_003e6).to_bytes(8, "big") + heartbeat_packet(3)[:7])  # cut short
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                          check=True).stdout.strip()  # a process id that has ended
    (tmp_path / f"crashed.tlog{MARKER_SUFFIX}").write_text(dead)
    live = tmp_path / "live.tlog"
    live.write_bytes(whole)
    with subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"]) as writer:
        try:
            (tmp_path / f"live.tlog{MARKER_SUFFIX}").write_text(str(writer.pid))
            assert complete_length(crashed) == len(whole)
            assert recover_recordings(tmp_path) == [crashed]
            assert (tmp_path / f"live.tlog{MARKER_SUFFIX}").exists()  # its writer runs: not touched
        finally:
            writer.kill()
    assert crashed.read_bytes() == whole and not (tmp_path / f"crashed.tlog{MARKER_SUFFIX}").exists()
    assert [m.get_seq() for m in tlog_messages(crashed)] == [0, 1, 2]


def _link_source(server: ServeServer) -> dict:
    with urllib.request.urlopen(f"{server.url}/api/state", timeout=5) as resp:
        return json.load(resp)["link"]["source"]


def test_a_server_killed_mid_flight_keeps_all_but_the_last_second(tmp_path, static):
    """The issue's bar: a simulated flight recorded live, the server SIGKILLed, restarted: the .tlog holds
    every message the server had received more than a second before the kill, pymavlink reads it without
    error, and the restarted server recovers it (its crash marker removed) into the flight library and
    records a new session."""
    data_dir = tmp_path / "data"
    udp = free_udp_port()
    server = ServeServer(free_tcp_port(), tmp_path / "logs", {"WINGBEAT_DATA_DIR": str(data_dir)},
                         link=f"udpin:127.0.0.1:{udp}")
    server.start()
    try:
        with SimVehicle(static, f"udpout:127.0.0.1:{udp}", VehicleSettings(speed=1.0)) as vehicle:
            vehicle.start()
            assert wait_until(lambda: (_link_source(server).get("recording") or {}).get("packets", 0) > 0, 60.0)
            started = time.monotonic()
            assert wait_until(lambda: time.monotonic() - started >= RUN_BEFORE_KILL_S, RUN_BEFORE_KILL_S + 10)
            source = _link_source(server)
            received = source["received"]  # had reached the server by now
            assert wait_until(lambda: time.monotonic() - started >= RUN_BEFORE_KILL_S + 1.5)
            killed_at = time.time()
            server.kill()
        recordings = sorted((data_dir / "recordings").glob("*.tlog"))
        assert len(recordings) == 1 and recordings[0].name == Path(source["recording"]["file"]).name
        path = recordings[0]
        assert path.with_name(path.name + MARKER_SUFFIX).exists()  # left open by the crash
        messages = tlog_messages(path)
        assert messages and not [m for m in messages if m.get_type() == "BAD_DATA"]
        from_vehicle = sum(1 for m in messages if m.get_srcSystem() == 1)
        assert from_vehicle >= received, (from_vehicle, received)  # all it had 1.5 s before the kill
        assert messages[-1]._timestamp >= killed_at - 2.0  # written until about a second before it
        size = path.stat().st_size

        server.start()  # the same data directory
        assert not path.with_name(path.name + MARKER_SUFFIX).exists()  # recovered
        assert path.stat().st_size == size and len(tlog_messages(path)) == len(messages)
        assert len(list((data_dir / "recordings").glob("*.tlog"))) == 2  # the new session's
        library = FlightLibrary(data_dir)
        assert wait_until(lambda: any(f.file.name == path.name for f in library.list()), 60.0), library.list()
        flight = next(f for f in library.list() if f.file.name == path.name)
        assert flight.source == "recorded" and flight.duration_s >= RUN_BEFORE_KILL_S, flight
    finally:
        server.stop()
