"""The replay API over a real server app (TestClient) and real files: the log list, opening a log of the log
directory, pause / resume / seek / speed, 409 on a link, bad names, uploads (kept, oversized, not a log),
the token, and the WebSocket's vehicle selection with two vehicles on one link. (The attacks on uploads and
on the live link: test_web_security.py.)"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from backend.link.decode import Heartbeat
from backend.link.spec import mavlink
from estimators.samples import GpsSample, ImuSample
from tests.backend.test_replay import write_tlog

LOG_NAME = "flight.tlog"
LOG_SECONDS = 4
IMU_HZ = 50
T0 = 1.0  # s, boot time of the log's first IMU sample
MAX_UPLOAD_MB = 0.05  # 52428 bytes: the generated log (~15 kB) fits, OVERSIZED does not
OVERSIZED = 100_000  # bytes
WAIT = 20.0  # s, longest wait for a state (a deadline, not a timing assertion)
TOKEN = "s3cret-token"  # the servers' API token (changes need it)
AUTH = {"authorization": f"Bearer {TOKEN}"}


def flight_messages() -> list:
    """LOG_SECONDS of a flapping-wing ArduPlane: HEARTBEAT 1 Hz, RAW_IMU 50 Hz, ATTITUDE 10 Hz."""
    msgs = []
    for i in range(LOG_SECONDS * IMU_HZ):
        ms = round(1000 * T0) + i * 1000 // IMU_HZ
        if i % IMU_HZ == 0:
            msgs.append(mavlink.MAVLink_heartbeat_message(16, 3, 0x81, 5, 4, 3))
        msgs.append(mavlink.MAVLink_raw_imu_message(ms * 1000, 0, 0, -1000, 0, 0, 0, 200, 0, -500))
        if i % 5 == 0:
            msgs.append(mavlink.MAVLink_attitude_message(ms, 0.1, -0.05, 0.0, 0, 0, 0))
    return msgs


@pytest.fixture(scope="module")
def log_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("gen") / LOG_NAME
    write_tlog(path, flight_messages())
    return path.read_bytes()


class TwoVehicles:
    """A link source on which two vehicles talk: sysid 3 (flapping wing, 4 GPS fixes) and sysid 5 (quad,
    2 fixes), each record belonging to the vehicle of the last heartbeat."""

    FIXES = {3: 4, 5: 2}

    def __init__(self, url: str, on_record) -> None:
        self.url, self.on_record = url, on_record
        self.done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        for k in range(max(self.FIXES.values())):
            for sysid, fixes in self.FIXES.items():
                t = float(k)
                self.on_record(Heartbeat(t, sysid, 1, 16 if sysid == 3 else 2, 3, 0x81, sysid, sysid == 3))
                self.on_record(ImuSample(t, np.zeros(3), np.array([0.0, 0.0, -9.80665])))
                if k < fixes:
                    self.on_record(GpsSample(t, 22.5 + sysid, 114.0, 50.0, np.zeros(3), 1.0, 1.5, 0.1))
        self.done.set()

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._thread.join(10.0)

    @property
    def health(self) -> dict:
        return {"state": "up", "url": self.url}


def make_settings(log_dir: Path, **kwargs) -> Settings:
    return Settings(log_dir=log_dir, max_upload_mb=MAX_UPLOAD_MB, ws_rate_hz=50.0, health_interval_s=0.05,
                    token=TOKEN, **kwargs)


@pytest.fixture(scope="module")
def log_dir(tmp_path_factory, log_bytes) -> Path:
    path = tmp_path_factory.mktemp("server") / "logs"  # created by the test, not by the server
    path.mkdir()
    (path / LOG_NAME).write_bytes(log_bytes)
    return path


@pytest.fixture(scope="module")
def client(log_dir):
    with TestClient(create_app(make_settings(log_dir), source_factory=TwoVehicles), headers=AUTH) as c:
        yield c


def wait_status(client: TestClient, done) -> dict:
    """GET /api/replay until ``done(status)`` (or the deadline: the last status)."""
    deadline = time.monotonic() + WAIT
    status = client.get("/api/replay").json()
    while not done(status) and time.monotonic() < deadline:
        time.sleep(0.02)
        status = client.get("/api/replay").json()
    return status


def part_files(log_dir: Path) -> list[str]:
    return [p.name for p in log_dir.iterdir() if p.name.startswith(".")]


# --------------------------------------------------------------------------- the log list
def test_logs_lists_replayable_files_newest_first(tmp_path):
    logs = tmp_path / "logs"
    with TestClient(create_app(make_settings(logs))) as c:
        assert c.get("/api/logs").json() == []  # no directory yet: nothing to list
        logs.mkdir()
        now = time.time()  # (the ages are from this instant: a loaded machine may take seconds over the loop)
        for name, age in [("a.tlog", 30), ("b.BIN.gz", 10), ("c.ulg", 20), ("notes.txt", 0), (".hidden.tlog", 0),
                          ("x.gz", 0)]:
            (logs / name).write_bytes(b"x" * len(name))
            os.utime(logs / name, (now - age, now - age))
        (logs / "dir.tlog").mkdir()
        listed = c.get("/api/logs").json()
    assert [f["name"] for f in listed] == ["b.BIN.gz", "c.ulg", "a.tlog"]
    assert listed[0]["size"] == len("b.BIN.gz") and listed[0]["modified"] == pytest.approx(now - 10, abs=0.01)


# --------------------------------------------------------------------------- open and control
def test_open_pause_seek_speed_and_resume(client):
    r = client.post("/api/replay", json={"name": LOG_NAME, "paused": True})
    assert r.status_code == 201, r.text
    status = wait_status(client, lambda s: s["state"] != "loading")
    assert status["state"] == "paused" and status["name"] == LOG_NAME and status["error"] is None
    assert status["t_start"] == pytest.approx(T0) and status["t_end"] == pytest.approx(T0 + LOG_SECONDS - 0.02)
    assert status["speed"] == 1.0 and status["emitted"] == 0 and status["total"] > LOG_SECONDS * IMU_HZ
    link = client.get("/api/links").json()["link"]
    assert link["kind"] == "log" and link["replay"]["name"] == LOG_NAME and link["replay"]["state"] == "paused"

    mid = T0 + LOG_SECONDS / 2
    r = client.patch("/api/replay", json={"t": mid})
    assert r.status_code == 200 and r.json()["t"] == mid and r.json()["state"] == "paused"
    assert client.patch("/api/replay", json={"speed": None}).json()["speed"] is None  # as fast as possible

    bad = client.patch("/api/replay", json={"speed": 1000.0})
    assert bad.status_code == 422 and "replay speed must be in" in bad.json()["detail"]
    outside = client.patch("/api/replay", json={"t": T0 + LOG_SECONDS + 10, "paused": False})
    assert outside.status_code == 409 and "outside the log" in outside.json()["detail"]
    assert client.get("/api/replay").json()["state"] == "paused"  # nothing of a refused change applied
    assert client.patch("/api/replay", json={"tee": 1.0}).status_code == 422

    r = client.patch("/api/replay", json={"paused": False})
    assert r.status_code == 200 and r.json()["state"] in ("playing", "finished")
    status = wait_status(client, lambda s: s["state"] == "finished")
    assert status["state"] == "finished" and 0 < status["emitted"] < status["total"]  # from mid on
    with client.websocket_connect("/ws/telemetry") as ws:
        frames = [ws.receive_json()]
        while frames[-1]["link"]["replay"]["state"] != "finished" and len(frames) < 1000:
            frames.append(ws.receive_json())  # until the store's copy of the health is refreshed
        frame = frames[-1]
    assert frame["link"]["kind"] == "log" and frame["link"]["replay"]["speed"] is None

    r = client.patch("/api/replay", json={"t": T0, "speed": 2.0, "paused": True})  # a finished replay plays again
    assert r.status_code == 200 and r.json()["speed"] == 2.0 and r.json()["state"] == "paused"


def test_open_at_full_speed_plays_to_the_end(client):
    r = client.post("/api/replay", json={"name": LOG_NAME, "speed": None})
    assert r.status_code == 201 and r.json()["speed"] is None
    status = wait_status(client, lambda s: s["state"] == "finished")
    assert status["state"] == "finished" and status["emitted"] == status["total"]
    assert client.get("/api/state").json()["vehicle"]["sysid"] == 1


@pytest.mark.parametrize("name, code", [
    ("../flight.tlog", 422), ("sub/flight.tlog", 422), ("..\\flight.tlog", 422), ("..", 422), (".flight.tlog", 422),
    ("/etc/passwd", 422), ("notes.txt", 422), ("missing.tlog", 404)])
def test_bad_or_missing_names_are_refused_and_keep_the_source(client, name, code):
    before = client.app.state.sources.source
    r = client.post("/api/replay", json={"name": name})
    assert r.status_code == code and r.headers["content-type"] == "application/problem+json"
    assert repr(name) in r.json()["detail"]
    assert client.app.state.sources.source is before
    assert client.post("/api/replay", json={"name": LOG_NAME, "speed": 0.0}).status_code == 422


def test_replay_routes_answer_409_on_a_link_or_without_a_source(client):
    assert client.post("/api/links", json={"url": "udpin:127.0.0.1:0"}).status_code == 201
    for r in (client.get("/api/replay"), client.patch("/api/replay", json={"paused": True})):
        assert r.status_code == 409 and "not a log replay (it is a link: udpin:127.0.0.1:0)" in r.json()["detail"]
    assert "replay" not in client.get("/api/links").json()["link"]
    client.delete("/api/links")
    assert "there is no source" in client.get("/api/replay").json()["detail"]


# --------------------------------------------------------------------------- uploads
def upload(client: TestClient, name: str, body: bytes, **headers):
    return client.post("/api/replay/upload", params={"name": name}, content=body,
                       headers={"content-type": "application/octet-stream", **headers})


def test_upload_is_saved_under_a_free_name_and_opened(client, log_dir, log_bytes):
    r = upload(client, LOG_NAME, log_bytes)  # flight.tlog exists: saved as flight-1.tlog
    assert r.status_code == 201, r.text
    assert r.json()["name"] == "flight-1.tlog" and r.json()["state"] in ("loading", "playing", "finished")
    assert (log_dir / "flight-1.tlog").read_bytes() == log_bytes and not part_files(log_dir)
    assert wait_status(client, lambda s: s["state"] == "finished")["name"] == "flight-1.tlog"
    assert "flight-1.tlog" in [f["name"] for f in client.get("/api/logs").json()]
    assert upload(client, "second.tlog.gz", b"").status_code == 422  # empty: not a log, not kept
    assert not (log_dir / "second.tlog.gz").exists()


def test_oversized_upload_is_a_413_and_leaves_no_file(client, log_dir):
    before = sorted(p.name for p in log_dir.iterdir())
    r = upload(client, "big.bin", os.urandom(OVERSIZED))
    assert r.status_code == 413 and r.headers["content-type"] == "application/problem+json"
    detail = r.json()["detail"]
    assert f"{OVERSIZED} bytes" in detail and f"{MAX_UPLOAD_MB:g} MiB ({int(MAX_UPLOAD_MB * 2**20)} bytes" in detail
    assert sorted(p.name for p in log_dir.iterdir()) == before  # neither big.bin nor its partial file


def test_upload_of_a_file_that_is_not_a_log_is_a_422_and_keeps_the_replay(client, log_dir):
    assert client.post("/api/replay", json={"name": LOG_NAME, "paused": True}).status_code == 201
    before = client.app.state.sources.source
    r = upload(client, "garbage.bin", np.random.default_rng(3).bytes(20_000))
    assert r.status_code == 422 and "garbage.bin" in r.json()["detail"]  # the reader's text, said at once
    assert client.app.state.sources.source is before  # read before it replaced anything
    status = client.get("/api/replay").json()
    assert status["name"] == LOG_NAME and status["state"] == "paused" and status["error"] is None
    assert not (log_dir / "garbage.bin").exists() and not part_files(log_dir)


def test_upload_with_a_wrong_extension_is_a_415(client, log_dir):
    r = upload(client, "flight.csv", b"t,x\n")
    assert r.status_code == 415 and ".tlog, .bin, .ulg" in r.json()["detail"]
    assert upload(client, "../up.tlog", b"x").status_code == 422
    assert not (log_dir / "flight.csv").exists() and not part_files(log_dir)


# --------------------------------------------------------------------------- the token
def test_changes_need_the_token_reads_do_not(tmp_path, log_bytes):
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / LOG_NAME).write_bytes(log_bytes)
    with TestClient(create_app(make_settings(logs))) as c:
        wrong = {"authorization": "Bearer not-the-token"}
        assert c.post("/api/replay", json={"name": LOG_NAME}).status_code == 401
        assert c.post("/api/replay", json={"name": LOG_NAME}, headers=wrong).status_code == 403
        assert upload(c, "up.tlog", log_bytes).status_code == 401 and not (logs / "up.tlog").exists()
        assert upload(c, "up.tlog", log_bytes, **wrong).status_code == 403 and not (logs / "up.tlog").exists()
        assert c.get("/api/logs").status_code == 200
        assert c.post("/api/replay", json={"name": LOG_NAME, "paused": True}, headers=AUTH).status_code == 201
        assert c.patch("/api/replay", json={"paused": False}).status_code == 401
        assert c.patch("/api/replay", json={"paused": False}, headers=wrong).status_code == 403
        assert c.get("/api/replay").json()["state"] == "paused"  # reads need no token; nothing was changed
        assert c.patch("/api/replay", json={"paused": False}, headers=AUTH).status_code == 200
        assert upload(c, "up.tlog", log_bytes, **AUTH).status_code == 201


# --------------------------------------------------------------------------- vehicles on the WebSocket
def test_websocket_sysid_selects_the_vehicle_and_lists_both(client):
    assert client.post("/api/links", json={"url": "udpin:127.0.0.1:0"}).status_code == 201
    assert client.app.state.sources.source.done.wait(WAIT)
    hub = client.app.state.hub
    with client.websocket_connect("/ws/telemetry?sysid=3") as a, \
            client.websocket_connect("/ws/telemetry?sysid=5") as b, \
            client.websocket_connect("/ws/telemetry?sysid=5") as b2, \
            client.websocket_connect("/ws/telemetry") as default:
        frames = {"a": a.receive_json(), "b": b.receive_json(), "b2": b2.receive_json(),
                  "default": default.receive_json()}
        assert hub.clients == 4 and set(hub._frames) <= {3, 5, None}  # one encoding per selection, not per client
    for frame in frames.values():
        assert [(v["sysid"], v["mav_type"], v["armed"]) for v in frame["vehicles"]] == [(3, 16, True), (5, 2, False)]
    assert frames["a"]["vehicle"]["sysid"] == 3 and frames["a"]["vehicle"]["heartbeat"]["mav_type"] == 16
    assert frames["b"]["vehicle"]["sysid"] == 5 == frames["b2"]["vehicle"]["sysid"]
    assert frames["default"]["vehicle"]["sysid"] == 3  # the first heard: a second vehicle never takes over
    for key, sysid in (("a", 3), ("b", 5), ("b2", 5)):
        points = frames[key]["trajectory"]
        assert points["sysid"] == sysid and len(points["points"]["gps"]["t"]) == TwoVehicles.FIXES[sysid]
        assert points["next_cursor"] == client.get("/api/trajectory", params={"sysid": sysid}).json()["total"]
    client.delete("/api/links")
