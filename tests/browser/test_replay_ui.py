"""The dashboard's replay controls in real headless Chromium against ``wingbeat serve`` (a live link no
vehicle talks to, and a log directory holding a generated .tlog): the transport is disabled on a live
link; open the log from the list, see it play and its time move, pause, seek with the timeline, change
the speed; upload a garbage file, an oversized one and a real log, and see what the server said."""

from __future__ import annotations

import json
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from backend.link.spec import mavlink
from tests.backend.test_replay import write_tlog
from tests.browser.conftest import ARTIFACTS, ServeServer, free_tcp_port
from tests.browser.test_dashboard import element_picture

LOG_NAME = "flight.tlog"
LOG_SECONDS = 120  # long enough that 1x playing and seeking are visible in mm:ss
IMU_HZ = 50
MAX_UPLOAD_MB = 1.0  # the server's upload limit in this test (the generated log is far smaller)
UI_TIMEOUT_MS = 20_000


def flight_messages() -> list:
    """LOG_SECONDS of an ArduPlane flapping wing: RAW_IMU 50 Hz, baro 10 Hz, ATTITUDE and
    GLOBAL_POSITION_INT 5 Hz, HEARTBEAT 1 Hz."""
    msgs = []
    for i in range(LOG_SECONDS * IMU_HZ):
        ms = 1000 + i * 1000 // IMU_HZ
        if i % IMU_HZ == 0:
            msgs.append(mavlink.MAVLink_heartbeat_message(16, 3, 0x81, 5, 4, 3))
        msgs.append(mavlink.MAVLink_raw_imu_message(ms * 1000, 0, 0, -1000, 0, 0, 0, 200, 0, -500))
        if i % 5 == 0:
            msgs.append(mavlink.MAVLink_scaled_pressure_message(ms, 1013.0 - 0.001 * i, 0.0, 2000))
        if i % 10 == 0:
            msgs.append(mavlink.MAVLink_attitude_message(ms, 0.1, -0.05, 0.0, 0, 0, 0))
            msgs.append(mavlink.MAVLink_global_position_int_message(ms, 473_977_000 + i, 85_455_000, 500_000,
                                                                    1000, 100, 0, 0, 0))
    return msgs


@pytest.fixture(scope="module")
def log_dir(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("logs")
    write_tlog(path / LOG_NAME, flight_messages())
    return path


@pytest.fixture(scope="module")
def serve_server(log_dir: Path) -> Iterator[ServeServer]:
    server = ServeServer(free_tcp_port(), log_dir, {"WINGBEAT_MAX_UPLOAD_MB": str(MAX_UPLOAD_MB)})
    server.start()
    try:
        yield server
    finally:
        server.stop()


def wait_status(server: ServeServer, ok: Callable[[dict], bool]) -> dict:
    """The replay status once ``ok`` holds for it (polled; fails after UI_TIMEOUT_MS)."""
    deadline = time.monotonic() + UI_TIMEOUT_MS / 1000
    while not ok(status := replay_status(server)):
        assert time.monotonic() < deadline, status
        time.sleep(0.1)
    return status


def replay_status(server: ServeServer) -> dict:
    with urllib.request.urlopen(f"{server.url}/api/replay", timeout=5) as resp:
        return json.load(resp)


def wait_state(page, state: str) -> None:
    page.wait_for_function(f"document.querySelector('#replay-state').dataset.state === '{state}'",
                           timeout=UI_TIMEOUT_MS)


def test_replay_open_play_pause_seek_speed(serve_server: ServeServer, page) -> None:
    page.goto(serve_server.dashboard_url)
    page.wait_for_function(f"[...document.querySelectorAll('#replay-log option')].some(o => o.value === '{LOG_NAME}')",
                           timeout=UI_TIMEOUT_MS)
    page.wait_for_function("document.querySelector('#replay-state').textContent === 'live link'",
                           timeout=UI_TIMEOUT_MS)
    assert page.locator("#replay-play").is_disabled() and page.locator("#replay-timeline").is_disabled(), \
        "transport controls enabled on a live link"

    page.select_option("#replay-log", LOG_NAME)
    page.click("#replay-open")
    wait_state(page, "playing")
    assert LOG_NAME in page.text_content("#replay-state")
    assert page.locator("#replay-timeline").is_enabled()
    assert page.text_content("#replay-time").endswith(" / 01:59"), page.text_content("#replay-time")
    first = page.text_content("#replay-time")
    page.wait_for_function(f"document.querySelector('#replay-time').textContent !== {json.dumps(first)}",
                           timeout=UI_TIMEOUT_MS)  # log time moves at 1x

    page.click("#replay-play")
    wait_state(page, "paused")
    page.wait_for_function("document.querySelector('#replay-play').textContent === 'Play'")

    box = page.locator("#replay-timeline").bounding_box()
    assert box is not None
    page.mouse.click(box["x"] + 0.75 * box["width"], box["y"] + box["height"] / 2)  # seek to ~3/4
    page.wait_for_function("(() => { const t = document.querySelector('#replay-time').textContent;"
                           " return t.startsWith('01:2') || t.startsWith('01:3'); })()", timeout=UI_TIMEOUT_MS)
    # the server applies each change once its PATCH lands (the time label and the select are the UI's own)
    status = wait_status(serve_server, lambda s: abs(s["t"] - s["t_start"] - 0.75 * (s["t_end"] - s["t_start"]))
                         < 0.1 * (s["t_end"] - s["t_start"]))
    assert status["state"] == "paused", status

    page.select_option("#replay-speed", "max")
    wait_status(serve_server, lambda s: s["speed"] is None)
    page.select_option("#replay-speed", "10")
    page.click("#replay-play")
    wait_state(page, "playing")
    wait_status(serve_server, lambda s: s["speed"] == 10.0 and s["state"] == "playing")
    assert page.text_content("#replay-error") == ""
    ARTIFACTS.mkdir(exist_ok=True)
    element_picture(page, page.locator("#replay-panel"), ARTIFACTS / "replay-panel.png")


def test_upload_errors_show_the_server_problem(serve_server: ServeServer, page, tmp_path: Path) -> None:
    page.goto(serve_server.dashboard_url)
    page.wait_for_selector("#replay-upload")

    page.set_input_files("#replay-upload", files=[
        {"name": "garbage.tlog", "mimeType": "application/octet-stream", "buffer": b"this is not a log\n" * 64}])
    page.wait_for_function("document.querySelector('#replay-error').dataset.kind === 'error'", timeout=UI_TIMEOUT_MS)
    text = page.text_content("#replay-error")
    assert "garbage" in text, text

    too_big = b"\0" * int(1.5 * MAX_UPLOAD_MB * 1_000_000)
    page.set_input_files("#replay-upload", files=[
        {"name": "huge.tlog", "mimeType": "application/octet-stream", "buffer": too_big}])
    page.wait_for_function("document.querySelector('#replay-error').textContent.startsWith('413')",
                           timeout=UI_TIMEOUT_MS)
    assert page.locator("#replay-upload-progress").is_hidden()


def test_upload_of_a_log_opens_it(serve_server: ServeServer, log_dir: Path, page) -> None:
    page.goto(serve_server.dashboard_url)
    page.wait_for_selector("#replay-upload")
    page.set_input_files("#replay-upload", files=[
        {"name": "uploaded.tlog", "mimeType": "application/octet-stream", "buffer": (log_dir / LOG_NAME).read_bytes()}])
    page.wait_for_function("document.querySelector('#replay-state').textContent.includes('uploaded')",
                           timeout=UI_TIMEOUT_MS)
    wait_state(page, "playing")
    name = replay_status(serve_server)["name"]
    page.wait_for_function(f"document.querySelector('#replay-log').value === {name!r}", timeout=UI_TIMEOUT_MS)
    assert page.text_content("#replay-error") == ""
