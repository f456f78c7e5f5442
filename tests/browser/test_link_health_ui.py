"""What the operator sees of a vehicle that will not stream fast enough, in real headless Chromium against
``wingbeat serve``: the simulated autopilot DENIES every rate over 5 Hz (as ArduPilot denies rates over its
scheduler's), the link steps its requests down to a rate it grants (200 Hz x 0.7^11 = 3.95 Hz), the Streams
list shows the grant and the measured rate, and the vehicle panel warns that the IMU is too slow for a
trustworthy attitude."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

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
