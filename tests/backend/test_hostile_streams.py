"""Issue 10 section 3, written as the attacks: a link that names every system id, and a flood of datagrams
from another address beside the real vehicle. Real UDP on 127.0.0.1; the flood comes from another process."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from backend.ingest import Ingest
from backend.link.decode import MavlinkDecoderSettings
from backend.link.live import LiveLink, LiveLinkSettings
from backend.link.signing import signing_key
from backend.link.spec import mavlink, open_link
from backend.sim import simulate
from backend.sim.vehicle import SimVehicle, VehicleSettings
from backend.store import TRAJECTORY_CHUNK, StateStore, Trajectory
from tests.waiting import wait_until

RATES = {"HIGHRES_IMU": 50.0, "SCALED_PRESSURE": 10.0, "GPS_RAW_INT": 5.0, "ATTITUDE": 10.0}
FLOOD_HZ = 30_000  # datagrams/s of the flood (the figure)

FLOODER = """
import socket, sys, time
port, rate, seconds = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
junk = bytes(range(256)) * 2  # 512 bytes, starting 00 01 02 ...: never a MAVLink header
start = time.monotonic(); sent = 0
while (now := time.monotonic()) < start + seconds:
    due = int((now - start) * rate)
    while sent < due:
        sock.sendto(junk, ("127.0.0.1", port)); sent += 1
    time.sleep(0.001)
print(sent)
"""


def test_a_link_naming_254_system_ids_keeps_a_bounded_amount():
    """Seen: each unidentified sysid held up to 20,000 messages, each identified one a history ring. Now at
    most ``max_systems`` systems are decoded (``max_unidentified`` of them unidentified), the rest counted."""
    store = StateStore()
    decoder = MavlinkDecoderSettings()
    with LiveLink("udpin:127.0.0.1:0", Ingest(store).on_record, LiveLinkSettings(rates=RATES)) as link:
        sender = open_link(f"udpout:127.0.0.1:{link.local_port}", 1, 1)
        try:
            sent = 0
            for boot_ms in (1000, 2000, 3000):
                for sysid in range(1, 255):
                    sender.mav.srcSystem = sysid
                    if sysid % 2:  # half of them say they are autopilots, half never do
                        sender.mav.heartbeat_send(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                  0, 0, mavlink.MAV_STATE_ACTIVE)
                        sent += 1
                    for k in range(10):
                        sender.mav.highres_imu_send(boot_ms * 1000 + k * 5000, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0,
                                                    0.2, 0.0, 0.4, 1013.0, 0.0, 0.0, 20.0, 0x1FFF)
                        sent += 1
                    # paced by what the link has taken: a loaded machine must not drop any in the kernel
                    assert wait_until(lambda n=sent: link.health.received >= n - 200), (link.health.received, sent)
            assert wait_until(lambda: link.health.received >= sent), (link.health.received, sent)
        finally:
            sender.close()
        ignored, decoders = link.router.ignored, dict(link.router.decoders)
        health = link.health
    assert len(decoders) <= decoder.max_systems
    assert sum(1 for d in decoders.values() if d.vehicle is None) <= decoder.max_unidentified
    assert sum(d.pending for d in decoders.values()) <= decoder.max_unidentified * decoder.max_pending
    assert len(store.sysids()) <= decoder.max_systems
    assert len(ignored) >= 254 - decoder.max_systems  # every other system id counted, not kept
    assert health.callback_errors == 0 and health.failures == 0


@contextmanager
def flood(port: int, seconds: float) -> Iterator[subprocess.Popen]:
    proc = subprocess.Popen([sys.executable, "-c", FLOODER, str(port), str(FLOOD_HZ), str(seconds)],
                            stdout=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait()


def test_a_flood_from_another_address_never_loses_the_vehicle():
    """Seen: 37k junk datagrams/s made the real vehicle's link "lost". Once the vehicle's address is locked,
    a flood from another is counted and dropped before parsing: the vehicle stays up and at least half of
    its messages get through (its rate during the flood against its rate just before, same run)."""
    seconds = 4.0
    flight = simulate("static", seed=4, duration=300.0)
    records: list = []
    with LiveLink("udpin:127.0.0.1:0", records.append, LiveLinkSettings(rates=RATES)) as link, \
            SimVehicle(flight, f"udpout:127.0.0.1:{link.local_port}", VehicleSettings(speed=1.0)) as vehicle:
        vehicle.start()
        assert wait_until(lambda: link.health.stream_request == "interval" and 1 in link.health.locked), link.health
        received_before, t_before = link.health.received, time.monotonic()
        assert wait_until(lambda: time.monotonic() - t_before >= seconds)  # a baseline as long as the flood
        baseline = (link.health.received - received_before) / (time.monotonic() - t_before)
        states, flooded = [], 0
        with flood(link.local_port, seconds) as proc:
            received_start, t_start = link.health.received, time.monotonic()
            while proc.poll() is None:
                states.append(link.health.state)
                time.sleep(0.05)
            rate = (link.health.received - received_start) / (time.monotonic() - t_start)
            flooded = int(proc.stdout.read())
        health = link.health
    dropped = sum(f.datagrams for f in health.foreign)  # counted (the kernel may have dropped more)
    print(f"vehicle messages/s: {baseline:.0f} before, {rate:.0f} during a flood of {flooded / seconds:.0f}/s "
          f"({dropped} of {flooded} counted as foreign)")
    assert flooded > 0.5 * FLOOD_HZ * seconds and dropped > 0.5 * flooded  # the flood happened, reached us
    assert set(states) == {"up"}, states
    assert rate >= 0.5 * baseline, (rate, baseline)
    assert health.crc_errors == 0 and health.vehicles == (1,)


def test_the_trajectory_is_thinned_beyond_its_bound_and_cursors_stay_valid():
    """Seen: the trajectory grew without end. Past ``max_rows`` stored rows the older half is thinned; row
    numbers are kept, so a reader that keeps up misses nothing and a new reader gets the whole track."""
    track = Trajectory(max_rows=4 * TRAJECTORY_CHUNK)
    follower, seen = 0, []
    for i in range(40 * TRAJECTORY_CHUNK):
        track.append(0, i * 0.1, np.array([float(i), 0.0, 0.0]))
        if i % 1000 == 999:
            rows, follower = track.since(follower, 10_000)
            seen.append(rows[:, 2])
    rows, follower = track.since(follower, 10_000)
    seen.append(rows[:, 2])
    assert len(track) == 40 * TRAJECTORY_CHUNK and track.stored <= 4 * TRAJECTORY_CHUNK
    np.testing.assert_array_equal(np.concatenate(seen), np.arange(40 * TRAJECTORY_CHUNK))  # nothing missed
    fresh, cursor = [], 0
    while cursor < len(track):
        rows, cursor = track.since(cursor, 1000)
        fresh.append(rows[:, 2])
    whole = np.concatenate(fresh)
    assert whole.size == track.stored and np.all(np.diff(whole) > 0)  # in order, thinned
    assert whole[0] == 0.0 and whole[-1] == 40 * TRAJECTORY_CHUNK - 1  # from the launch to now
    recent = 2 * TRAJECTORY_CHUNK  # the newer half of max_rows is always at full density
    np.testing.assert_array_equal(whole[-recent:], np.arange(40 * TRAJECTORY_CHUNK - recent, 40 * TRAJECTORY_CHUNK))


KEY = signing_key("wingbeat field kit 7")


def signed_pair(station_key: bytes | None, vehicle_key: bytes | None):
    flight = simulate("static", seed=5, duration=300.0)
    link = LiveLink("udpin:127.0.0.1:0", lambda r: None, LiveLinkSettings(rates=RATES, signing_key=station_key))
    link.start()
    vehicle = SimVehicle(flight, f"udpout:127.0.0.1:{link.local_port}",
                         VehicleSettings(speed=2.0, signing_key=vehicle_key))
    vehicle.start()
    return link, vehicle


def test_a_signed_link_talks_to_a_vehicle_with_the_same_key():
    link, vehicle = signed_pair(KEY, KEY)
    try:
        assert wait_until(lambda: link.health.stream_request == "interval"), link.health
        health = link.health
    finally:
        vehicle.close()
        link.stop()
    assert health.signing and health.signature_rejects == 0 and health.vehicles == (1,)
    assert len([r for r in vehicle.executed if r.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]) == len(RATES)


def test_a_signed_vehicle_ignores_an_unsigned_station():
    """What reaches a vehicle that signs must be signed: the station's unsigned stream requests (commands
    and REQUEST_DATA_STREAM) change nothing there."""
    link, vehicle = signed_pair(None, KEY)
    try:
        assert wait_until(lambda: link.health.stream_request == "data_stream"), link.health  # no acks came
        assert wait_until(lambda: vehicle.conn.mav.signing.reject_count > 10)  # our packets, refused there
        executed = list(vehicle.executed)
    finally:
        vehicle.close()
        link.stop()
    assert executed == []


def test_a_station_with_another_key_hears_no_vehicle():
    link, vehicle = signed_pair(signing_key("0" * 64), KEY)
    try:
        assert wait_until(lambda: link.health.signature_rejects > 100), link.health
        health = link.health
    finally:
        vehicle.close()
        link.stop()
    assert health.vehicles == () and health.state == "waiting" and vehicle.executed == []


def test_the_server_settings_reach_the_live_link(monkeypatch):
    """WINGBEAT_SYSIDS and WINGBEAT_SIGNING_KEY configure the server's live link."""
    from backend.app import link_settings
    from backend.config import Settings

    monkeypatch.setenv("WINGBEAT_SYSIDS", "1, 7")
    monkeypatch.setenv("WINGBEAT_SIGNING_KEY", "wingbeat field kit 7")
    settings = link_settings(Settings())
    assert settings.allowed_sysids == frozenset({1, 7}) and settings.signing_key == KEY
    assert "field kit" not in repr(Settings())  # the passphrase is never printed
    monkeypatch.delenv("WINGBEAT_SYSIDS")
    monkeypatch.delenv("WINGBEAT_SIGNING_KEY")
    assert link_settings(Settings()) == LiveLinkSettings()
    with pytest.raises(ValueError, match="sysids"):
        Settings(sysids=(0,))


def test_an_exception_in_the_link_thread_is_shown_and_the_link_restarted(caplog):
    """A surprise anywhere in a pass of the loop (here the decoder, on one message) must not leave the link
    silently dead: it is logged with its traceback, counted, shown as the reason, and the link reopened."""
    flight = simulate("static", seed=6, duration=300.0)
    with LiveLink("udpin:127.0.0.1:0", lambda r: None, LiveLinkSettings(rates=RATES)) as link:
        decode, calls = link.router.decode, {"n": 0}

        def fails_once(msg):
            calls["n"] += 1
            if calls["n"] == 200:
                raise RuntimeError("a decoder surprise")
            return decode(msg)

        link.router.decode = fails_once
        with SimVehicle(flight, f"udpout:127.0.0.1:{link.local_port}", VehicleSettings(speed=2.0)) as vehicle:
            vehicle.start()
            assert wait_until(lambda: link.health.failures == 1), link.health
            assert wait_until(lambda: link.health.reopens == 1 and link.health.state == "up"), link.health
            received = link.health.received
            assert wait_until(lambda: link.health.received > received + 100), link.health  # flowing again
            health = link.health
    assert health.link_error is None and health.failures == 1
    assert any("a decoder surprise" in r.exc_text for r in caplog.records if r.exc_text), caplog.text


def test_a_link_asking_for_no_streams_takes_the_vehicle_as_it_is():
    """Found by the fuzz campaign: rates={} raised IndexError on every loop pass."""
    flight = simulate("static", seed=7, duration=300.0)
    with LiveLink("udpin:127.0.0.1:0", lambda r: None, LiveLinkSettings(rates={})) as link, \
            SimVehicle(flight, f"udpout:127.0.0.1:{link.local_port}", VehicleSettings(speed=2.0)) as vehicle:
        vehicle.start()
        assert wait_until(lambda: link.health.stream_request == "interval"), link.health
        health = link.health
    assert health.failures == 0 and health.state == "up" and vehicle.executed == []
