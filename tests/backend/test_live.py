"""The live link against the simulated autopilot over real UDP on 127.0.0.1: link state, streams
requested and acked, record rates, loss and CRC counters under link faults, lost and recovered, commands,
two vehicles and a GCS on one port."""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import pytest

from backend.link.decode import CommandAck, VehicleTag
from backend.link.live import LinkHealth, LiveLink, LiveLinkError, LiveLinkSettings
from backend.link.spec import mavlink, open_link
from backend.sim import simulate
from backend.sim.vehicle import LinkFaults, SimVehicle, VehicleSettings
from estimators.samples import ImuSample
from tests.waiting import wait_until

SPEED = 5.0
IMU_HZ = 40.0  # requested by the link; the vehicle starts at VEHICLE_IMU_HZ, so the request shows
VEHICLE_IMU_HZ = 10.0
RATES = {"HIGHRES_IMU": IMU_HZ, "SCALED_PRESSURE": 10.0, "GPS_RAW_INT": 5.0, "ATTITUDE": 5.0,
         "GLOBAL_POSITION_INT": 5.0, "SIMSTATE": 5.0}


@pytest.fixture(scope="module")
def flight():
    return simulate("static", seed=4, duration=120.0)


class Collector:
    """on_record: counts records by type, thread-safe; ImuSample arrival times (monotonic s)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.kinds: Counter[str] = Counter()
        self.imu_wall: list[float] = []

    def __call__(self, record: object) -> None:
        with self.lock:
            self.kinds[type(record).__name__] += 1
            if isinstance(record, ImuSample):
                self.imu_wall.append(time.monotonic())

    def imu_since(self, t: float) -> int:
        with self.lock:
            return sum(1 for w in self.imu_wall if w >= t)


@contextmanager
def live(on_record: Callable, **settings) -> Iterator[LiveLink]:
    link = LiveLink("udpin:127.0.0.1:0", on_record, LiveLinkSettings(rates=RATES, **settings))
    with link:
        yield link


@contextmanager
def vehicle_for(link: LiveLink, flight, faults: LinkFaults | None = None, system_id: int = 1) -> Iterator[SimVehicle]:
    settings = VehicleSettings(speed=SPEED, system_id=system_id, rates={"HIGHRES_IMU": VEHICLE_IMU_HZ})
    with SimVehicle(flight, f"udpout:127.0.0.1:{link.local_port}", settings, faults or LinkFaults()) as vehicle:
        vehicle.start()
        yield vehicle


def up(link: LiveLink) -> Callable[[], bool]:
    return lambda: link.health.state == "up"


# --------------------------------------------------------------------------- tests
def test_link_comes_up_requests_streams_and_records_flow(flight):
    records = Collector()
    with live(records) as link:
        assert link.health.state == "waiting" and not link.health.connected
        with vehicle_for(link, flight) as vehicle:
            assert wait_until(up(link)), link.health
            assert wait_until(lambda: link.health.stream_request == "interval"), link.health
            health = link.health
            assert health.vehicle == (1, 1) and health.acks == len(RATES)
            interval_cmds = [r for r in vehicle.executed if r.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
            assert len(interval_cmds) == len(RATES)
            assert all(r.result == mavlink.MAV_RESULT_ACCEPTED for r in interval_cmds)
            time.sleep(0.5)  # let the new rates settle
            t0 = time.monotonic()
            time.sleep(2.0)
            imu_rate = records.imu_since(t0) / (time.monotonic() - t0)
            health = link.health
            heard = vehicle.conn.sysid_state.get(255)  # what the vehicle's pymavlink heard from system 255
            gcs_heartbeat = None if heard is None else heard.messages.get("HEARTBEAT")
    expected = IMU_HZ * SPEED  # sim-time Hz x sim seconds per wall second
    assert 0.75 * expected < imu_rate < 1.2 * expected, imu_rate  # not the vehicle's own 10 Hz x 5
    for kind in ("MagSample", "BaroSample", "GpsSample", "OnboardAttitude", "TruthState", "Heartbeat"):
        assert records.kinds[kind] > 0, records.kinds
    assert health.connected and health.lost == 0 and health.crc_errors == 0
    assert health.messages_per_s > expected  # IMU plus everything else
    assert health.last_heartbeat_age_s is not None and health.last_heartbeat_age_s < 1.0
    assert gcs_heartbeat is not None and gcs_heartbeat.get_srcSystem() == 255
    assert gcs_heartbeat.type == mavlink.MAV_TYPE_GCS and gcs_heartbeat.autopilot == mavlink.MAV_AUTOPILOT_INVALID


@pytest.mark.parametrize("answer", [None, mavlink.MAV_RESULT_UNSUPPORTED])
def test_falls_back_to_request_data_stream(answer):
    """An autopilot that never acks SET_MESSAGE_INTERVAL, or answers UNSUPPORTED, gets REQUEST_DATA_STREAM."""
    with live(lambda r: None, ack_timeout=0.3, ack_retries=2) as link:
        fake = open_link(f"udpout:127.0.0.1:{link.local_port}", 1, 1)
        try:
            seen: list = []
            start = time.monotonic()
            next_beat = 0.0
            while time.monotonic() - start < 5.0 and not any(m.get_type() == "REQUEST_DATA_STREAM" for m in seen):
                if time.monotonic() >= next_beat:
                    next_beat = time.monotonic() + 0.2
                    fake.mav.heartbeat_send(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                            0, 0, mavlink.MAV_STATE_STANDBY)
                msg = fake.recv_match(blocking=True, timeout=0.02)
                if msg is None:
                    continue
                seen.append(msg)
                if msg.get_type() == "COMMAND_LONG" and answer is not None:
                    fake.mav.command_ack_send(msg.command, answer, 0, 0, 255, 190)
            health = link.health
        finally:
            fake.close()
    kinds = Counter(m.get_type() for m in seen)
    assert kinds["HEARTBEAT"] >= 1, kinds
    commands = [m for m in seen if m.get_type() == "COMMAND_LONG"]
    assert all(m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL for m in commands)
    # unanswered: the first message asked for 1 + ack_retries times, then the fallback; UNSUPPORTED: at once
    expected = [0, 1, 2] if answer is None else [0]
    assert [m.confirmation for m in commands] == expected
    assert commands[0].param1 == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU and commands[0].param2 == 1e6 / IMU_HZ
    streams = {m.req_stream_id: m.req_message_rate for m in seen if m.get_type() == "REQUEST_DATA_STREAM"}
    assert mavlink.MAV_DATA_STREAM_ALL in streams, kinds
    assert health.stream_request == "data_stream" and health.state == "up"


def test_loss_fraction_measures_dropped_packets(flight):
    with live(lambda r: None) as link, vehicle_for(link, flight, LinkFaults(loss=0.2, seed=7)):
        assert wait_until(up(link)), link.health
        assert wait_until(lambda: link.health.received > 1500), link.health
        health = link.health
    assert 0.15 < health.loss_fraction < 0.25, health
    assert health.crc_errors == 0


def test_corrupt_packets_count_as_crc_errors_and_records_still_flow(flight):
    records = Collector()
    with live(records) as link, vehicle_for(link, flight, LinkFaults(corrupt=0.1, seed=8)):
        assert wait_until(up(link)), link.health
        assert wait_until(lambda: link.health.received > 1000 and records.kinds["ImuSample"] > 500), \
            (link.health, records.kinds)
        health = link.health
    assert health.crc_errors > 20, health  # ~10 % of > 1000 packets


def test_link_lost_after_heartbeats_stop_and_up_again_with_a_new_vehicle(flight):
    records = Collector()
    with live(records) as link:
        with vehicle_for(link, flight):
            assert wait_until(up(link)), link.health
            assert wait_until(lambda: link.health.stream_request == "interval"), link.health
        stopped = time.monotonic()
        assert wait_until(lambda: link.health.state == "lost"), link.health
        lost_after = time.monotonic() - stopped
        lost = link.health
        assert not lost.connected and lost.last_heartbeat_age_s > 3.5  # never before 3.5 s of silence
        assert lost_after > 3.0, lost_after  # (the last heartbeat came <= 0.5 s before the stop; no upper
        # bound asserted: a loaded machine only delays the check, which the wait above bounds)
        with vehicle_for(link, flight) as vehicle:
            assert wait_until(up(link)), link.health
            assert wait_until(lambda: link.health.stream_request == "interval"), link.health
            t0 = time.monotonic()
            assert wait_until(lambda: records.imu_since(t0) > 50), records.kinds
            requested = [r for r in vehicle.executed if r.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
            health = link.health
    assert len(requested) == len(RATES)  # asked again after the link came back
    assert health.connected and health.lost == 0, health  # the new sequence is not counted as a gap


def test_callback_errors_are_counted_and_commands_reach_the_vehicle(flight):
    calls = Counter()

    def failing(record: object) -> None:
        calls["n"] += 1
        if calls["n"] % 2:
            raise RuntimeError("consumer bug")

    with live(failing) as link:
        with pytest.raises(LiveLinkError):
            link.send_command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        with vehicle_for(link, flight) as vehicle:
            assert wait_until(up(link)), link.health
            link.send_command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            assert wait_until(lambda: vehicle.armed)
            link.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                           0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            assert wait_until(lambda: not vehicle.armed)
            n = calls["n"]
            assert wait_until(lambda: calls["n"] > n + 20)  # the thread survived its callback
            health = link.health
    assert health.callback_errors >= 10 and health.callback_errors == pytest.approx(calls["n"] / 2, abs=1)


def test_stop_closes_the_socket_and_bad_settings_raise():
    link = LiveLink("udpin:127.0.0.1:0", lambda r: None)
    link.start()
    port = link.local_port
    assert port
    with pytest.raises(LiveLinkError):
        link.start()
    link.stop()
    link.stop()  # idempotent
    assert link._thread is not None and not link._thread.is_alive()
    again = open_link(f"udpin:127.0.0.1:{port}", 255, 190)  # the port is free again
    again.close()
    health = link.health  # still readable after stop
    assert isinstance(health, LinkHealth) and health.state == "waiting" and health.vehicle is None
    for bad in ({"lost_after": 0.0}, {"ack_timeout": float("nan")}, {"rates": {"NOT_A_MESSAGE": 5.0}},
                {"rates": {"HIGHRES_IMU": -1.0}}, {"ack_retries": -1}):
        with pytest.raises(ValueError):
            LiveLinkSettings(**bad)
    with pytest.raises(TypeError):
        link.send("not a message")


# --------------------------------------------------------------------------- several vehicles on one port
class TaggedCollector:
    """on_record of several vehicles: ImuSamples counted per vehicle, the vehicle being the last VehicleTag's."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.sysid: int | None = None
        self.imu: Counter[int | None] = Counter()

    def __call__(self, record: object) -> None:
        with self.lock:
            if isinstance(record, VehicleTag):
                self.sysid = record.sysid
            elif isinstance(record, ImuSample):
                self.imu[self.sysid] += 1

    def imu_of(self, sysid: int) -> int:
        with self.lock:
            return self.imu[sysid]


@contextmanager
def bystander_gcs(port: int, sysid: int = 250) -> Iterator[list]:
    """Another GCS on the link's port: HEARTBEATs (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) and a STATUSTEXT
    every 0.1 s from its own thread; yields the messages it receives (appended by that thread)."""
    conn = open_link(f"udpout:127.0.0.1:{port}", sysid, 190)
    heard: list = []
    stop = threading.Event()

    def run() -> None:
        while not stop.is_set():
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
            conn.mav.statustext_send(mavlink.MAV_SEVERITY_INFO, b"another ground station")
            end = time.monotonic() + 0.1
            while time.monotonic() < end:
                msg = conn.recv_match(blocking=True, timeout=0.02)
                if msg is not None:
                    heard.append(msg)

    thread = threading.Thread(target=run, name="bystander-gcs", daemon=True)
    thread.start()
    try:
        yield heard
    finally:
        stop.set()
        thread.join(5.0)
        conn.close()


def interval_requests(vehicle: SimVehicle) -> list:
    return [r for r in vehicle.executed if r.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]


def test_two_allowed_vehicles_on_one_port_each_get_their_streams_and_a_gcs_is_not_answered(flight):
    """Two vehicles on one udpin port, each from its own address: with both system ids allowed each locks
    its own address and gets its streams; another GCS on the port is neither a vehicle nor answered."""
    records = TaggedCollector()
    with live(records, lost_after=1.0, allowed_sysids=frozenset({1, 2})) as link, \
            bystander_gcs(link.local_port) as gcs_heard:
        with vehicle_for(link, flight, system_id=1) as one:
            with vehicle_for(link, flight, system_id=2) as two:
                assert wait_until(lambda: sorted(link.health.vehicles) == [1, 2]), link.health
                for vehicle in (one, two):  # each asked for every stream, each answered every request
                    assert wait_until(lambda v=vehicle: len(interval_requests(v)) == len(RATES))
                    assert all(r.result == mavlink.MAV_RESULT_ACCEPTED for r in interval_requests(vehicle))
                n1, n2 = records.imu_of(1), records.imu_of(2)
                assert wait_until(lambda: records.imu_of(1) > n1 + 50 and records.imu_of(2) > n2 + 50)
                locked = link.health.locked
            # vehicle 2 is gone: lost on its own (its address released), the link stays up on vehicle 1
            assert wait_until(lambda: link.health.vehicles == (1,)), link.health
            assert link.health.state == "up" and set(link.health.locked) == {1}
            with vehicle_for(link, flight, system_id=2) as two_again:  # back, from a new address: asked again
                assert wait_until(lambda: sorted(link.health.vehicles) == [1, 2]), link.health
                assert wait_until(lambda: len(interval_requests(two_again)) == len(RATES))
                again = len(interval_requests(one))
        assert again == len(RATES)  # vehicle 1, never lost, was not asked again
        health = link.health
        decoders = set(link.router.decoders)
    assert set(locked) == {1, 2} and locked[1] != locked[2]
    assert health.vehicle in ((1, 1), (2, 1)) and health.lost == 0 and health.callback_errors == 0
    assert decoders == {1, 2}
    assert any(f.claimed_sysid == 250 and f.datagrams > 10 for f in health.foreign), health.foreign
    assert not [m for m in gcs_heard if m.get_type() == "COMMAND_LONG"]  # nothing for the vehicles reached it


def test_udp_locks_onto_the_vehicle_and_a_spoofed_ack_from_elsewhere_changes_nothing(flight):
    """Seen: one datagram from anyone made the station send it all GCS traffic, and a COMMAND_ACK spoofed
    from there closed a command. After the vehicle's first heartbeat only its address is heard and answered."""
    records: list = []
    with live(records.append) as link, bystander_gcs(link.local_port) as gcs_heard:
        with vehicle_for(link, flight, system_id=1):
            assert wait_until(lambda: 1 in link.health.locked), link.health
            before = len(gcs_heard)
            spoofer = open_link(f"udpout:127.0.0.1:{link.local_port}", 1, 1)  # claims to be the vehicle
            try:
                sent, end = 0, time.monotonic() + 1.5  # longer than the station's heartbeat interval
                while time.monotonic() < end:
                    spoofer.mav.command_ack_send(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_DENIED)
                    spoofer.mav.heartbeat_send(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                               0, 0, mavlink.MAV_STATE_ACTIVE)
                    sent += 2
                    spoofer.recv_match(blocking=True, timeout=0.01)
                spoofed = f"127.0.0.1:{spoofer.port.getsockname()[1]}"
                assert wait_until(lambda: any(f.address == spoofed and f.datagrams == sent and f.claimed_sysid == 1
                                              for f in link.health.foreign), 5.0), link.health.foreign
                assert spoofer.recv_match(blocking=False) is None  # nothing was sent to it
            finally:
                spoofer.close()
            health = link.health
            to_gcs = [m.get_type() for m in gcs_heard[before:]]
    acks = [r for r in records if isinstance(r, CommandAck)]
    assert acks and all(a.result == mavlink.MAV_RESULT_ACCEPTED for a in acks)  # the vehicle's, none spoofed
    assert "HEARTBEAT" not in to_gcs  # the station's heartbeats go to the vehicle only
    assert health.state == "up" and len(health.locked) == 1


def test_a_vehicle_outside_the_allow_list_is_never_heard(flight):
    records: list = []
    with live(records.append, allowed_sysids=frozenset({7})) as link:
        with vehicle_for(link, flight, system_id=1):
            assert wait_until(lambda: link.health.not_allowed > 100), link.health
            health = link.health
    assert health.vehicles == () and health.state == "waiting" and not records


def test_a_denied_rate_is_asked_again_slower_until_granted(flight):
    """ArduPilot DENIES rates faster than its scheduler ("Increase SCHED_LOOP_RATE"): the link steps the rate
    down by ``rate_step`` per refusal and ends on one the vehicle grants; one it refuses even at ``min_rate``
    is given up, the others still asked for."""
    rates = {"HIGHRES_IMU": 200.0, "SCALED_PRESSURE": 10.0}
    records = Collector()
    link = LiveLink("udpin:127.0.0.1:0", records, LiveLinkSettings(rates=rates, rate_step=0.7, min_rate=1.0,
                                                                   ack_timeout=2.0, ack_retries=3))  # a busy machine
    with link:
        settings = VehicleSettings(speed=SPEED, rates={"HIGHRES_IMU": VEHICLE_IMU_HZ}, max_stream_rate=50.0)
        with SimVehicle(flight, f"udpout:127.0.0.1:{link.local_port}", settings) as vehicle:
            vehicle.start()
            assert wait_until(lambda: link.health.stream_request == "interval"), link.health
            streams = {s.name: s for s in link.health.streams[1]}
            results = [r.result for r in vehicle.executed if r.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
            assert wait_until(lambda: {s.name: s for s in link.health.streams[1]}["HIGHRES_IMU"].rate_hz
                              > 0.8 * 200.0 * 0.7 ** 4 * SPEED, 10.0), link.health.streams
    # HIGHRES_IMU at 200, 140, 98, 68.6 Hz: DENIED; at 48.02 Hz: ACCEPTED; then SCALED_PRESSURE at once
    assert results == [mavlink.MAV_RESULT_DENIED] * 4 + [mavlink.MAV_RESULT_ACCEPTED] * 2
    imu = streams["HIGHRES_IMU"]
    assert imu.state == "granted" and imu.granted_hz == pytest.approx(48.02) and imu.wanted_hz == 200.0
    assert streams["SCALED_PRESSURE"].state == "granted" and streams["SCALED_PRESSURE"].granted_hz == 10.0


def test_a_rate_refused_down_to_the_floor_is_given_up():
    rates = {"HIGHRES_IMU": 4.0, "SCALED_PRESSURE": 2.0}
    link = LiveLink("udpin:127.0.0.1:0", lambda r: None, LiveLinkSettings(rates=rates, rate_step=0.5, min_rate=1.0,
                                                                          ack_timeout=2.0, ack_retries=3))
    with link:
        flight = simulate("static", seed=4, duration=30.0)
        settings = VehicleSettings(speed=SPEED, max_stream_rate=0.5)
        with SimVehicle(flight, f"udpout:127.0.0.1:{link.local_port}", settings) as vehicle:
            vehicle.start()
            assert wait_until(lambda: link.health.stream_request == "interval"), link.health
            streams = {s.name: s for s in link.health.streams[1]}
    assert streams["HIGHRES_IMU"].state == "refused" and streams["HIGHRES_IMU"].asked_hz == 1.0  # 4, 2, 1 Hz
    assert streams["SCALED_PRESSURE"].state == "refused" and streams["SCALED_PRESSURE"].granted_hz is None
