"""The dashboard in real headless Chromium against ``wingbeat demo``: live link state, numbers that
change, the embedded 3D scene, and a screenshot that is not blank (checked by pixels)."""

from __future__ import annotations

import io
import time

import numpy as np
import pytest
from PIL import Image

from tests.browser.conftest import ARTIFACTS, DemoServer

LIVE_TIMEOUT_MS = 45_000  # the simulated vehicle needs a few s to be heard and aligned
SCENE_RENDER_S = 5.0  # SwiftShader WebGL needs a few s to draw viser's first frame


def pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64)


def test_dashboard_goes_live(demo_server: DemoServer, page) -> None:
    page.goto(demo_server.url + "/")
    page.wait_for_function("document.querySelector('#link-state').textContent === 'up'", timeout=LIVE_TIMEOUT_MS)
    page.wait_for_function("document.querySelector('#ws-state').dataset.state === 'open'")
    page.wait_for_function("document.querySelector('#roll-ours').textContent !== '-'", timeout=LIVE_TIMEOUT_MS)

    roll = [page.text_content("#roll-ours")]
    for _ in range(20):  # up to 2 s for the number to change
        time.sleep(0.1)
        roll.append(page.text_content("#roll-ours"))
        if roll[-1] != roll[0]:
            break
    assert roll[-1] != roll[0], f"#roll-ours did not change over 2 s: {roll}"
    assert all(abs(float(r)) <= 180.0 for r in roll), f"roll not in degrees: {roll}"
    assert page.text_content("#roll-onboard") != "-"
    assert float(page.text_content("#msg-rate")) > 10.0
    assert page.text_content("#height-source") in {"baro", "gps"}
    assert page.text_content("#crosscheck").endswith(" deg")
    assert page.get_attribute("#crosscheck", "data-level") in {"ok", "warn"}

    assert page.locator("iframe#scene").count() == 1
    assert page.get_attribute("iframe#scene", "src") == "/viser/"
    assert page.locator("#plot-attitude canvas").count() >= 1

    ARTIFACTS.mkdir(exist_ok=True)
    png = page.screenshot(path=str(ARTIFACTS / "dashboard.png"), full_page=True)
    img = pixels(png)
    assert img.std() > 10.0, "the dashboard screenshot is blank"
    assert len(np.unique(img.reshape(-1, 3)[::97], axis=0)) > 20, "the dashboard screenshot has almost no colours"


def test_link_form_shows_problem_detail(demo_server: DemoServer, page) -> None:
    page.goto(demo_server.url + "/")
    page.fill("#link-url", "bogus")
    page.click("#link-connect")
    page.wait_for_function("document.querySelector('#link-error').dataset.kind === 'error'")
    text = page.text_content("#link-error")
    assert text.startswith("422"), text
    assert "no scheme" in text, text


def test_scene_iframe_renders(demo_server: DemoServer, page) -> None:
    if demo_server.status("/viser/") == 404:
        pytest.skip("/viser/ answers 404: the viser scene is not served by this server")
    page.goto(demo_server.url + "/")
    canvas = page.frame_locator("iframe#scene").locator("canvas").first
    canvas.wait_for(timeout=LIVE_TIMEOUT_MS)
    time.sleep(SCENE_RENDER_S)
    ARTIFACTS.mkdir(exist_ok=True)
    png = canvas.screenshot(path=str(ARTIFACTS / "scene.png"))
    img = pixels(png)
    assert img.std(axis=(0, 1)).max() > 5.0, "the /viser/ scene area is uniform (nothing rendered)"


def test_websocket_reconnects_after_server_restart(demo_server: DemoServer, page) -> None:
    page.goto(demo_server.url + "/")
    page.wait_for_function("document.querySelector('#link-state').textContent === 'up'", timeout=LIVE_TIMEOUT_MS)
    demo_server.stop()
    page.wait_for_function("document.querySelector('#ws-state').dataset.state === 'closed'", timeout=10_000)
    assert page.text_content("#link-state") == "no server"
    demo_server.start()  # same port
    page.wait_for_function("document.querySelector('#ws-state').dataset.state === 'open'", timeout=30_000)
    page.wait_for_function("document.querySelector('#link-state').textContent === 'up'", timeout=LIVE_TIMEOUT_MS)
