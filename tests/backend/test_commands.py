"""Commands to the vehicle: the command service over real UDP on 127.0.0.1 against the simulated autopilot
(modes, calibrations, denials, retries through a lossy relay, timeouts, a lost link), the REST API (token,
confirmation, 409 without a live link), and the lifecycle fed the REAL ArduPlane SITL answers."""

from __future__ import annotations

import ast
import json
import random
import re
import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import MappingProxyType, SimpleNamespace

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from backend.ingest import Ingest
from backend.link.commands import (
    CommandInvalid,
    CommandRecord,
    CommandRefused,
    CommandService,
    CommandSettings,
    NotOffered,
    mode_names,
)
from backend.link.decode import CommandAck, Heartbeat, MagCalProgress
from backend.link.live import LiveLink, LiveLinkSettings
from backend.link.params import ParamService, ParamSettings
from backend.link.spec import mavlink
from backend.sim import simulate
from backend.sim.vehicle import MODE_NUMBERS, SimVehicle, VehicleSettings
from backend.store import StateStore
from backend.warmup import warm_up
from tests.backend.test_replay import write_tlog
from tests.waiting import wait_until

RATES = {"HIGHRES_IMU": 10.0, "SCALED_PRESSURE": 5.0, "GPS_RAW_INT": 5.0, "ATTITUDE": 5.0,
         "GLOBAL_POSITION_INT": 5.0, "SIMSTATE": 5.0}  # asked of the vehicle: light on the ingest
WAIT = 20.0  # s, longest wait for a state (a deadline, not a timing assertion)
FAST = CommandSettings(retry_interval=1.0, calibration_timeout=10.0)
PARAMS = ParamSettings()  # its defaults: a loaded machine answers late
SET_MODE, PREFLIGHT = mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION


@pytest.fixture(scope="module")
def static():
    return simulate("static", seed=1, duration=900.0)  # long enough to outlast any test at 10x


@pytest.fixture(scope="module")
def calibration():
    """The calibration choreography (its tumble 71-119 s), then held still to 135 s: a vehicle that still
    answers when the operator accepts the fit (the 122 s choreography alone ended 3 s after the tumble)."""
    return simulate("calibration", seed=3, duration=135.0)


# --------------------------------------------------------------------------- a relay that loses one packet
def _packets(parser, data: bytes) -> list:
    try:
        return parser.parse_buffer(data) or []
    except mavlink.MAVError:
        return []


class LossyRelay:
    """UDP between the vehicle (sending to ``port``) and a listening link on ``link_port``, both ways;
    drops the FIRST packet of each direction that ``drop_up`` (link -> vehicle) / ``drop_down`` (vehicle ->
    link) match (a pymavlink message -> bool), or every one with ``first_only`` False. ``dropped`` lists
    what it dropped."""

    def __init__(self, link_port: int, drop_up: Callable | None = None, drop_down: Callable | None = None) -> None:
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.link_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.link_side.bind(("127.0.0.1", 0))
        self.port = self.vehicle_side.getsockname()[1]
        self.link_addr = ("127.0.0.1", link_port)
        self.rules = {"up": drop_up, "down": drop_down}
        self.first_only = True
        self.parsers = {"up": mavlink.MAVLink(None), "down": mavlink.MAVLink(None)}
        self.dropped: list = []
        self._vehicle_addr: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _drop(self, direction: str, data: bytes) -> bool:
        rule = self.rules[direction]
        if rule is None:
            return False
        for msg in _packets(self.parsers[direction], data):
            if rule(msg):
                if self.first_only:
                    self.rules[direction] = None
                self.dropped.append(msg)
                return True
        return False

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.vehicle_side, self.link_side], [], [], 0.05)
            for sock in ready:
                data, addr = sock.recvfrom(65535)
                if sock is self.vehicle_side:
                    self._vehicle_addr = addr
                    if not self._drop("down", data):
                        self.link_side.sendto(data, self.link_addr)
                elif self._vehicle_addr is not None and not self._drop("up", data):
                    self.vehicle_side.sendto(data, self._vehicle_addr)

    def __enter__(self) -> LossyRelay:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.vehicle_side.close()
        self.link_side.close()


# --------------------------------------------------------------------------- the vehicle, the link, the service
@dataclass
class Rig:
    link: LiveLink
    service: CommandService
    vehicle: SimVehicle
    store: StateStore
    relay: LossyRelay
    params: ParamService
    ingest: Ingest

    def wait(self, record: CommandRecord, condition: Callable[[CommandRecord], bool] = lambda r: r.state in
             ("accepted", "denied", "unsupported", "temporarily_rejected", "failed", "cancelled", "timed_out"),
             timeout: float = WAIT) -> CommandRecord:
        """The command's record once ``condition`` holds (default: a final state)."""
        assert wait_until(lambda: condition(self.service.get(record.id)), timeout), self.service.get(record.id)
        return self.service.get(record.id)

    def executed(self, command: int) -> int:
        return Counter(r.command for r in self.vehicle.executed)[command]


@contextmanager
def rig(flight, commands: CommandSettings = FAST, start_at: float = 0.0, speed: float = 10.0,
        lost_after: float = 3.5, drop_up: Callable | None = None, drop_down: Callable | None = None,
        params: ParamSettings = PARAMS, first_only: bool = True) -> Iterator[Rig]:
    """The simulated vehicle (fast-forwarded to ``start_at`` s) -> [a lossy relay] -> a LiveLink whose
    records go through the server's Ingest into a store, with a command and a parameter service fed by that
    ingest (``first_only`` False: the relay drops every packet its rules match)."""
    warm_up()  # as the server does: a kernel compiled in the link's thread would stall it (a fresh clone's cache)
    store = StateStore(60.0, 10.0)
    ingest = Ingest(store, history_rate_hz=10.0, trajectory_rate_hz=2.0)
    link = LiveLink("udpin:127.0.0.1:0", ingest.on_record, LiveLinkSettings(rates=RATES, lost_after=lost_after))
    with link:
        service = CommandService(link, commands, on_change=store.set_commands)
        ingest.commands = service
        ingest.params = param_service = ParamService(link, params)
        with LossyRelay(link.local_port, drop_up, drop_down) as relay:
            relay.first_only = first_only
            settings = VehicleSettings(speed=speed, rates={"HIGHRES_IMU": 10.0})
            with SimVehicle(flight, f"udpout:127.0.0.1:{relay.port}", settings) as vehicle:
                vehicle.step_until(start_at)
                vehicle.start()
                assert wait_until(lambda: link.health.state == "up" and any(
                    v["custom_mode"] is not None for v in store.vehicles())
                    and store.snapshot()["heartbeat"]["streaming"]), link.health  # booted: it streams
                yield Rig(link, service, vehicle, store, relay, param_service, ingest)


def random_loss(fraction: float, seed: int) -> Callable:
    """A relay rule dropping each packet with probability ``fraction`` (repeatable by ``seed``)."""
    rng = random.Random(seed)
    return lambda m: rng.random() < fraction


def is_command_long(command: int) -> Callable:
    return lambda m: m.get_type() == "COMMAND_LONG" and m.command == command


def is_ack(command: int) -> Callable:
    return lambda m: m.get_type() == "COMMAND_ACK" and m.command == command


# --------------------------------------------------------------------------- over UDP
def test_mode_change_accepted_and_the_heartbeat_shows_it(static):
    with rig(static) as r:
        record = r.service.submit_mode("loiter")
        assert record.state == "queued" and record.params == {"mode": "LOITER", "custom_mode": 12}
        done = r.wait(record, lambda x: x.confirmed is not None)
        assert done.state == "accepted" and done.confirmed is True, done
        assert done.result == "MAV_RESULT_ACCEPTED" and "HEARTBEAT shows LOITER (12)" in done.text
        assert r.vehicle.mode == "LOITER" and r.executed(SET_MODE) == 1
        assert wait_until(lambda: r.store.snapshot()["heartbeat"]["custom_mode"] == 12)
        # AUTO without a mission: accepted, and the heartbeat shows RTL - said so, not hidden
        auto = r.wait(r.service.submit_mode(MODE_NUMBERS["AUTO"]), lambda x: x.confirmed is not None)
    assert auto.state == "accepted" and auto.confirmed is False
    assert "RTL (11), not AUTO (10)" in auto.text
    published = r.store.commands()
    assert [c["id"] for c in published] == [auto.id, record.id]  # newest first, JSON-ready
    json.dumps(published)


def test_gyro_calibration_accepted(static):
    with rig(static) as r:
        done = r.wait(r.service.submit_calibration("gyro"))
        assert done.state == "accepted" and done.command == PREFLIGHT, done
        assert "gyro" in r.vehicle.calibrations and r.executed(PREFLIGHT) == 1


def test_baro_calibration_reports_progress_then_accepted(static):
    with rig(static, speed=2.0) as r:
        record = r.service.submit_calibration("baro")
        running = r.wait(record, lambda x: x.state == "in_progress")
        done = r.wait(record)
    assert running.result == "MAV_RESULT_IN_PROGRESS" and running.progress is not None
    assert done.state == "accepted" and done.attempts == 1  # IN_PROGRESS stops the retries


def test_mag_calibration_progress_then_report_and_accept(calibration):
    with rig(calibration, start_at=20.0, speed=10.0) as r:  # it turns (accel faces 5-71 s, tumble 71-119 s)
        record = r.service.submit_calibration("mag")
        running = r.wait(record, lambda x: x.state == "in_progress" and (x.progress or 0) > 0)
        with pytest.raises(CommandRefused, match="no compass fit waiting.*in progress"):
            r.service.accept_mag_cal()  # nothing to accept yet
        fitted = r.wait(record, lambda x: x.state == "fitted")  # the operator sees the fit before it is saved
        assert r.vehicle.calibrations.get("mag", {}).get("saved") is not True
        r.service.accept_mag_cal()
        done = r.wait(record)
        saved = r.vehicle.calibrations.get("mag")
    assert "fitness" in fitted.text and "accept to save it, or cancel" in fitted.text
    assert running.report is not None and "0" in running.report["progress"]
    assert done.state == "accepted", done
    compass = done.report["compasses"]["0"]
    assert compass["status"] == "SUCCESS" and compass["autosaved"] is False  # the service accepted it
    assert done.report["saved"] is True and done.command == mavlink.MAV_CMD_DO_ACCEPT_MAG_CAL
    assert compass["fitness_mgauss"] < 16.0 and len(compass["offsets_mgauss"]) == 3
    assert saved is not None and saved["saved"] is True
    assert "fitness" in done.text and "reboot" in done.text


def test_mag_calibration_one_at_a_time_and_cancel(static):
    with rig(static) as r:
        record = r.service.submit_calibration("mag")
        r.wait(record, lambda x: x.state == "in_progress")
        with pytest.raises(CommandRefused, match="one MAV_CMD_DO_START_MAG_CAL at a time"):
            r.service.submit_calibration("mag")
        cancel = r.wait(r.service.submit_cancel_mag_cal())
        cancelled = r.service.get(record.id)
    assert cancel.state == "accepted"
    assert cancelled.state == "cancelled" and f"command {cancel.id}" in cancelled.text
    assert cancelled.progress is not None and cancelled.progress < 20  # the static vehicle is not turned


def test_calibrations_refused_here_while_the_heartbeat_says_armed(static):
    with rig(static) as r:
        r.link.send_command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert wait_until(lambda: r.store.snapshot()["heartbeat"]["armed"])
        for sensor in ("gyro", "mag"):
            with pytest.raises(CommandRefused, match="vehicle 1 is armed.*disarm first"):
                r.service.submit_calibration(sensor)
        assert not r.service.records() and r.executed(PREFLIGHT) == 0  # nothing reached the vehicle


def test_the_vehicles_reason_after_its_ack_replaces_our_guess():
    """ArduPilot answers FAILED and says why in a STATUSTEXT just after the ACK: the result shows its words."""
    clock = [0.0]
    link = FakeLink((1, 1))
    service = CommandService(link, CommandSettings(text_window=1.0), clock=lambda: clock[0])
    service.on_heartbeat(Heartbeat(0.0, 1, 1, 1, 3, 1, 0, False))
    record = service.submit_calibration("gyro")
    link.tick(0.0)
    service.on_ack(CommandAck(0.1, 1, 1, PREFLIGHT, mavlink.MAV_RESULT_FAILED, 0, 0, 255, 190))
    assert "moved or was not level" in service.get(record.id).text  # our guess, until the vehicle speaks
    clock[0] = 0.5
    service.on_status(1, "Disarm to allow calibration")
    done = service.get(record.id)
    assert done.state == "failed" and done.text == "FAILED: the vehicle says Disarm to allow calibration"
    clock[0] = 2.0  # past the window: a later text belongs to nothing
    service.on_status(1, "Throttle armed")
    assert service.get(record.id).vehicle_text == ("Disarm to allow calibration",)


def test_unknown_mode_is_invalid(static):
    with rig(static) as r:
        with pytest.raises(CommandInvalid, match="unknown mode 'HOVER'.*ArduPlane.*LOITER"):
            r.service.submit_mode("HOVER")
        with pytest.raises(CommandInvalid, match="not a ArduPlane mode"):
            r.service.submit_mode(9)
        assert wait_until(lambda: r.service.modes.table(1) is not None)  # its own list (AVAILABLE_MODES) came
        with pytest.raises(NotOffered, match="unknown mode 'FBWA'.*one of MANUAL.*AUTOLAND"):
            r.service.submit_mode("FBWA")  # an ArduPlane mode its own list does not offer: refused before sending
        with pytest.raises(NotOffered, match="mode number 5 is not"):
            r.service.submit_mode(5)


def test_lost_command_long_is_resent_and_executed_once(static):
    with rig(static, drop_up=is_command_long(SET_MODE)) as r:
        done = r.wait(r.service.submit_mode("STABILIZE"))
        assert done.state == "accepted" and done.attempts == 2, done
        assert r.executed(SET_MODE) == 1 and r.vehicle.mode == "STABILIZE"


def test_lost_ack_is_resent_and_the_vehicle_does_not_run_it_twice(static):
    with rig(static, drop_down=is_ack(SET_MODE)) as r:
        done = r.wait(r.service.submit_mode("LOITER"))
        assert done.state == "accepted" and done.attempts == 2, done  # the resend got the answer
        assert r.executed(SET_MODE) == 1  # confirmation 1: a retry, answered from memory


def test_a_calibration_is_never_resent(static):
    """ArduPilot takes a resent calibration for a new one: without its ACK the station says so and stops."""
    with rig(static, CommandSettings(calibration_timeout=3.0), drop_down=is_ack(PREFLIGHT)) as r:
        done = r.wait(r.service.submit_calibration("gyro"))
        assert r.executed(PREFLIGHT) == 1
    assert done.state == "timed_out" and done.attempts == 1, done
    assert "not sent again" in done.text and "check the vehicle" in done.text


def test_no_answer_times_out_after_the_retries(static):
    with rig(static, CommandSettings(retry_interval=0.2, retries=2), lost_after=60.0) as r:
        r.vehicle.stop()  # still on the link (heard recently), but answering nothing
        done = r.wait(r.service.submit_mode("RTL"))
    assert done.state == "timed_out" and done.attempts == 3
    assert "no answer after 3 attempts" in done.text


def test_lost_link_times_the_command_out_with_that_reason(static):
    with rig(static, CommandSettings(retry_interval=30.0, lost_timeout=1.0), lost_after=1.0) as r:
        r.vehicle.stop()
        record = r.service.submit_calibration("baro")
        waiting = r.wait(record, lambda x: "link lost" in x.text)
        assert waiting.state == "sent" and "waiting up to 1 s" in waiting.text  # not given up at once
        done = r.wait(record)
        assert done.state == "timed_out" and "link lost" in done.text and "unknown" in done.text, done
        with pytest.raises(CommandRefused, match="lost"):
            r.service.submit_mode("RTL")


def test_a_command_open_when_the_link_recovers_is_reconciled(static):
    """A radio blackout (both ways) longer than the link-loss limit while a mode change is in flight: the
    command waits, and when the vehicle is heard again it is resent once and confirmed - not dropped."""
    blackout_until = [0.0]

    def blackout(_msg: object) -> bool:
        return time.monotonic() < blackout_until[0]

    with rig(static, CommandSettings(retry_interval=0.5, lost_timeout=30.0), lost_after=1.0) as r:
        r.relay.first_only = False
        r.relay.rules = {"up": blackout, "down": blackout}
        blackout_until[0] = time.monotonic() + 3.0
        record = r.service.submit_mode("LOITER")
        assert r.wait(record, lambda x: "link lost" in x.text).state == "sent"
        done = r.wait(record, lambda x: x.confirmed is not None)
        assert r.vehicle.mode == "LOITER"
    assert done.state == "accepted" and done.confirmed is True, done
    assert done.attempts >= 2 and done.result == "MAV_RESULT_ACCEPTED"


# --------------------------------------------------------------------------- REST
def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


TOKEN = "s3cret-token"
# read-only: other modules import it, and TestClient(headers=d) writes its own "user-agent" into d (a shared dict
# handed to one client once made every later request with headers=AUTH claim to be "testclient")
AUTH = MappingProxyType({"Authorization": f"Bearer {TOKEN}"})


def test_rest_commands_token_confirmation_results_and_frames(static):
    port = free_udp_port()
    settings = Settings(link=f"udpin:127.0.0.1:{port}", token=TOKEN, ws_rate_hz=20.0, health_interval_s=0.1)
    # a light stream (~60 msg/s): the vehicle shares this process, and on a slow machine a 5x stream overflowed
    # the station's socket, losing the one calibration ACK (never resent, by design)
    quiet = {"HIGHRES_IMU": 10.0, "SCALED_PRESSURE": 10.0, "ATTITUDE": 5.0, "SIMSTATE": 5.0}
    vehicle_settings = VehicleSettings(speed=2.0, rates=quiet)
    with TestClient(create_app(settings)) as c, SimVehicle(static, f"udpout:127.0.0.1:{port}", vehicle_settings) as v:
        v.start()
        assert wait_until(lambda: c.get("/api/modes").status_code == 200
                          and c.get("/api/modes").json()["current"] is not None)
        modes = c.get("/api/modes").json()
        assert modes["family"] == "ArduPlane" and (12, "LOITER") in [(m["number"], m["name"]) for m in modes["modes"]]
        assert modes["current"] == MODE_NUMBERS["MANUAL"]

        no_token = c.post("/api/commands", json={"kind": "mode", "mode": "LOITER", "confirm": True})
        assert no_token.status_code == 401 and no_token.json()["detail"].startswith("this server needs")
        unconfirmed = c.post("/api/commands", json={"kind": "calibrate", "sensor": "gyro"}, headers=AUTH)
        assert unconfirmed.status_code == 428
        assert "still and disarmed" in unconfirmed.json()["detail"] and "confirm" in unconfirmed.json()["detail"]
        bad = c.post("/api/commands", json={"kind": "calibrate", "sensor": "airspeed", "confirm": True}, headers=AUTH)
        assert bad.status_code == 422 and "sensor" in bad.json()["detail"]
        unconfirmed = c.post("/api/commands", json={"kind": "mode", "mode": "LOITER"}, headers=AUTH)
        assert unconfirmed.status_code == 428 and "confirm" in unconfirmed.json()["detail"]
        unknown = c.post("/api/commands", json={"kind": "mode", "mode": "HOVER", "confirm": True}, headers=AUTH)
        assert unknown.status_code == 409 and "LOITER" in unknown.json()["detail"]  # not this vehicle's mode

        created = c.post("/api/commands", json={"kind": "mode", "mode": "LOITER", "sysid": 1, "confirm": True},
                         headers=AUTH)
        assert created.status_code == 201, created.json()
        first = created.json()
        assert wait_until(lambda: c.get(f"/api/commands/{first['id']}").json()["state"] == "accepted"), \
            str(c.get(f"/api/commands/{first['id']}").json())
        assert wait_until(lambda: c.get(f"/api/commands/{first['id']}").json()["state"] == "accepted")
        cal = c.post("/api/commands", json={"kind": "calibrate", "sensor": "gyro", "confirm": True}, headers=AUTH)
        assert cal.status_code == 201
        assert wait_until(lambda: c.get(f"/api/commands/{cal.json()['id']}").json()["state"] == "accepted"), \
            (c.get(f"/api/commands/{cal.json()['id']}").json(), c.get("/api/state").json().get("link"))
        listed = c.get("/api/commands").json()
        assert [x["id"] for x in listed] == [cal.json()["id"], first["id"]]
        assert c.get("/api/commands/999").status_code == 404
        assert [x["id"] for x in c.get("/api/state").json()["commands"]] == [cal.json()["id"], first["id"]]
        with c.websocket_connect("/ws/telemetry") as ws:
            frame = ws.receive_json()
        assert frame["commands"][0]["state"] == "accepted" and frame["commands"][0]["attempts"] >= 1


def test_no_live_link_no_commands(tmp_path):
    log = tmp_path / "acks.tlog"
    imu = [mavlink.MAVLink_highres_imu_message(1_000_000 + 10_000 * k, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0,
                                               0.4, 1013.0, 0.0, 0.0, 20.0, 0x1FFF) for k in range(50)]
    write_tlog(log, [mavlink.MAVLink_heartbeat_message(16, 3, 0x81, 0, 3, 3),
                     mavlink.MAVLink_attitude_message(1000, 0.0, 0.0, 0.0, 0, 0, 0), *imu,
                     mavlink.MAVLink_command_ack_message(SET_MODE, 0, 0, 0, 255, 190)])
    body = {"kind": "calibrate", "sensor": "gyro", "confirm": True}
    auth = {"Authorization": "Bearer commands-test-token"}
    with TestClient(create_app(Settings(token="commands-test-token")), headers=auth) as c:
        none = c.post("/api/commands", json=body)
        assert none.status_code == 409 and "there is no source" in none.json()["detail"]
        assert c.get("/api/commands").json() == []
    with TestClient(create_app(Settings(log=log, token="commands-test-token")), headers=auth) as c:
        replay = c.post("/api/commands", json=body)
        assert replay.status_code == 409 and "log" in replay.json()["detail"], replay.json()
        assert c.get("/api/commands").json() == []  # a replayed COMMAND_ACK answers nothing


# --------------------------------------------------------------------------- the REAL ArduPlane's answers
class FakeLink:
    """The parts of a LiveLink the service uses, for feeding it recorded answers."""

    def __init__(self, target: tuple[int, int]) -> None:
        self.settings = SimpleNamespace(source_system=255, lost_after=3.5)
        self.router = SimpleNamespace(vehicles={target[0]: target})
        self.health = SimpleNamespace(vehicle=target, vehicles=(target[0],))
        self.sent: list[tuple] = []

    def add_tick_hook(self, hook: Callable[[float], None]) -> None:
        self.tick = hook

    def send_command_long(self, command: int, *params: float, confirmation: int = 0,
                          target: tuple[int, int] | None = None) -> None:
        self.sent.append((command, params, confirmation, target))


EVENT = re.compile(r"\[\s*([\d.]+)\] (.*)")


def test_real_arduplane_answers_through_the_lifecycle(shared_data):
    """Modes and calibrations as ArduPlane SITL answered them (``sitl/arduplane_sitl_flight.summary.json``):
    DO_SET_MODE ACKs then heartbeats (AUTO -> RTL without a mission), gyro ACCEPTED, baro IN_PROGRESS ...
    ACCEPTED, mag cal ACCEPTED with MAG_CAL_PROGRESS stuck at 0 % for three compasses, cancel ACCEPTED."""
    summary = json.loads((shared_data / "sitl" / "arduplane_sitl_flight.summary.json").read_text())
    first = summary["first_heartbeat"]
    target = (1, 0)  # the SITL's heartbeat came from component 0
    clock = [0.0]
    link = FakeLink(target)
    service = CommandService(link, CommandSettings(), clock=lambda: clock[0])

    def heartbeat(custom_mode: int) -> Heartbeat:
        return Heartbeat(clock[0], 1, 0, first["type"], first["autopilot"], first["base_mode"], custom_mode, False)

    def ack(command: int, result: int) -> CommandAck:
        return CommandAck(clock[0], 1, 0, command, result, 0, 0, 255, 190)

    # the first heartbeat is INITIALISING: a mode asked then is held until the vehicle has booted (MANUAL)
    service.on_heartbeat(heartbeat(first["custom_mode"]))
    names = mode_names(first["autopilot"], first["type"])
    assert names[first["custom_mode"]] == "INITIALISING"
    with pytest.raises(CommandInvalid, match="unknown mode 'INITIALISING'"):
        service.submit_mode("INITIALISING")  # shown, never asked for
    for i, step in enumerate(m for m in summary["modes"] if m["via"] == "DO_SET_MODE"):
        record = service.submit_mode(step["mode"])
        link.tick(clock[0])
        if i == 0:
            held = service.get(record.id)
            assert held.state == "queued" and "INITIALISING (16)" in held.text and not link.sent, held
            service.on_heartbeat(heartbeat(0))  # ArduPlane's RC switch mode once booted: MANUAL
            link.tick(clock[0])
        assert link.sent[-1][:2] == (SET_MODE, (1.0, float(step["num"]))) and link.sent[-1][3] == target
        service.on_ack(ack(SET_MODE, step["ack"]))
        service.on_heartbeat(heartbeat(step["hb_custom_mode"]))
        done = service.get(record.id)
        assert done.state == "accepted" and done.attempts == 1
        assert done.confirmed is (step["hb_custom_mode"] == step["num"]), done
        assert names[step["hb_custom_mode"]] == step["hb_mode_name"]
        assert f"shows {step['hb_mode_name']} ({step['hb_custom_mode']})" in done.text
        clock[0] += 1.0

    # the calibration block, in the order the SITL answered: each ACK goes to the command it answers
    plan = {PREFLIGHT: ["gyro", "baro"], mavlink.MAV_CMD_DO_START_MAG_CAL: ["mag"],
            mavlink.MAV_CMD_DO_CANCEL_MAG_CAL: ["cancel"]}
    records: dict[str, CommandRecord] = {}
    seen_states: dict[str, set[str]] = {}
    for line in summary["events"]:
        t, text = EVENT.match(line).groups()
        if not 36.0 <= float(t) <= 55.0:
            continue
        clock[0] = float(t)
        link.tick(clock[0])
        if text.startswith("COMMAND_ACK"):
            _, _, command, _, result = text.split()[:5]
            command, result = int(command), int(result)
            open_ = [r for r in service.records() if r.command == command and r.state in ("sent", "in_progress")]
            if not open_ and plan.get(command):
                name = plan[command].pop(0)
                records[name] = (service.submit_cancel_mag_cal() if name == "cancel"
                                 else service.submit_calibration(name))
                link.tick(clock[0])
            service.on_ack(ack(command, result))
        elif text.startswith("MAG_CAL_PROGRESS"):
            m = ast.literal_eval(text.removeprefix("MAG_CAL_PROGRESS "))
            service.on_mag_progress(1, MagCalProgress(clock[0], m["compass_id"], m["cal_status"], m["attempt"],
                                                      m["completion_pct"]))
        elif text.startswith("STATUSTEXT"):
            service.on_status(1, text.split(" ", 2)[2])
        for name, r in records.items():
            seen_states.setdefault(name, set()).add(service.get(r.id).state)
    final = {name: service.get(r.id) for name, r in records.items()}
    assert set(final) == {"gyro", "baro", "mag", "cancel"}
    assert final["gyro"].state == "accepted" and final["gyro"].attempts == 1
    assert "in_progress" in seen_states["baro"] and final["baro"].state == "accepted"
    assert final["baro"].attempts == 1  # IN_PROGRESS every second: never resent
    assert final["baro"].progress == 100.0  # its IN_PROGRESS said 0 %: done is 100 %
    mag = final["mag"]
    assert mag.state == "cancelled" and mag.progress == 0.0 and mag.attempts == 1
    assert set(mag.report["progress"]) == {"0", "1", "2"}  # three compasses, all at 0 %
    assert "PreArm: Compass calibration running" in mag.vehicle_text
    assert final["cancel"].state == "accepted"
    assert "refuses to arm until it is rebooted" in mag.text and "refuses to arm" in final["cancel"].text
    assert all(s[2] == 0 for s in link.sent)  # every command went out once: confirmation 0


def test_settings_are_validated():
    with pytest.raises(ValueError, match="retry_interval"):
        CommandSettings(retry_interval=0.0)
    with pytest.raises(ValueError, match="retries"):
        CommandSettings(retries=-1)
