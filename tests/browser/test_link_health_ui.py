"""What the operator sees of a vehicle that will not stream fast enough, in real headless Chromium against
``wingbeat serve``: the simulated autopilot DENIES every rate over 5 Hz (as ArduPilot denies rates over its
scheduler's), the link steps its requests down to a rate it grants (200 Hz x 0.7^11 = 3.95 Hz), the Streams
list shows the grant and the measured rate, and the vehicle panel warns that the IMU is too slow for a
trustworthy attitude."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from backend.link.spec import mavlink, open_link
from backend.sim import simulate
from backend.sim.vehicle import SimVehicle, VehicleSettings
from tests.browser.conftest import ARTIFACTS, ServeServer, free_tcp_port
from tests.browser.test_dashboard import element_picture

UI_TIMEOUT_MS = 60_000


@pytest.fixture(scope="module")
def slow_vehicle_server(tmp_path_factory) -> Iterator[ServeServer]:
    logs: Path = tmp_path_factory.mktemp("logs")
    server = ServeServer(free_tcp_port(), logs)
    server.start()
    port = int(server.link.rsplit(":", 1)[1])
    flight = simulate("static", seed=2, duration=600.0)
    settings = VehicleSettings(speed=1.0, rates={"HIGHRES_IMU": 2.0}, max_stream_rate=5.0)
    try:
        with SimVehicle(flight, f"udpout:127.0.0.1:{port}", settings) as vehicle:
            vehicle.start()
            yield server
    finally:
        server.stop()


def test_a_slow_imu_is_warned_and_the_granted_rate_shown(slow_vehicle_server: ServeServer, page) -> None:
    page.goto(slow_vehicle_server.dashboard_url)
    page.wait_for_function("document.querySelector('#link-state').textContent === 'up'", timeout=UI_TIMEOUT_MS)
    page.wait_for_function("[...document.querySelectorAll('#stream-rates li')].some("
                           "li => /^HIGHRES_IMU .* Hz \\(granted 4\\.0 of 200\\)$/.test(li.textContent))",
                           timeout=UI_TIMEOUT_MS)
    page.wait_for_function("!document.querySelector('#input-warnings').hidden && "
                           "document.querySelector('#input-warnings').textContent.includes('below 20 Hz')",
                           timeout=UI_TIMEOUT_MS)
    warning = page.text_content("#input-warnings")
    assert warning.startswith("IMU at 3.") or warning.startswith("IMU at 4."), warning  # 200 x 0.7^11 = 3.95 Hz
    ARTIFACTS.mkdir(exist_ok=True)
    element_picture(page, page.locator("#panel-vehicle"), ARTIFACTS / "input-warnings.png")


def test_a_sender_beside_the_vehicle_is_shown_ignored(slow_vehicle_server: ServeServer, page) -> None:
    """Once the vehicle's address is locked, a spoofer claiming to be the vehicle is listed as ignored and the
    panel names the address the vehicle speaks from."""
    page.goto(slow_vehicle_server.dashboard_url)
    page.wait_for_function("/^1 @ 127\\.0\\.0\\.1:\\d+$/.test(document.querySelector('#link-locked').textContent)",
                           timeout=UI_TIMEOUT_MS)
    port = int(slow_vehicle_server.link.rsplit(":", 1)[1])
    spoofer = open_link(f"udpout:127.0.0.1:{port}", 1, 1)
    try:
        for _ in range(5):
            spoofer.mav.heartbeat_send(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                       mavlink.MAV_STATE_ACTIVE)
        address = f"127.0.0.1:{spoofer.port.getsockname()[1]}"
        page.wait_for_function(f"document.querySelector('#link-ignored').textContent.includes("
                               f"'ignored {address}: 5 datagrams, says sysid 1')", timeout=UI_TIMEOUT_MS)
    finally:
        spoofer.close()
    assert page.is_visible("#link-ignored") and page.text_content("#link-signing") == "off"
    assert page.text_content("#link-locked") != f"1 @ {address}"
    element_picture(page, page.locator("#panel-link"), ARTIFACTS / "link-ignored.png")


def test_the_recording_is_shown_and_why_it_stopped(slow_vehicle_server: ServeServer, page, tmp_path) -> None:
    """The Link panel names the session's .tlog as it grows; a server whose disk is "nearly full" (a free-space
    reserve larger than any disk) says that recording stopped and why, in red, while the link goes on."""
    page.goto(slow_vehicle_server.dashboard_url)
    page.wait_for_function("/^\\d{8}T\\d{6}Z_udpin_127\\.0\\.0\\.1_\\d+\\.tlog, [1-9]\\d* packets, [\\d.]+ MiB$/"
                           ".test(document.querySelector('#link-recording').textContent)", timeout=UI_TIMEOUT_MS)
    assert page.get_attribute("#link-recording", "data-state") == "recording"
    full = ServeServer(free_tcp_port(), tmp_path / "logs", {"WINGBEAT_RECORD_MIN_FREE_MB": str(2.0**40)})
    full.start()
    try:
        page.goto(full.dashboard_url)
        page.wait_for_function("document.querySelector('#link-recording').textContent.startsWith("
                               "'stopped: the disk is nearly full')", timeout=UI_TIMEOUT_MS)
        assert page.get_attribute("#link-recording", "data-state") == "stopped"
        color = page.eval_on_selector("#link-recording", "el => getComputedStyle(el).color")
        assert color == "rgb(221, 51, 51)", color
        assert page.text_content("#link-state") in ("waiting", "up")  # the link itself goes on
    finally:
        full.stop()
