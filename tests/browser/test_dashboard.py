"""The dashboard in real headless Chromium against ``wingbeat demo``: live link state, numbers that
change, the embedded 3D scene, and a screenshot that is not blank (checked by pixels)."""

from __future__ import annotations

import io
import json
import time

import numpy as np
import pytest
from PIL import Image

from tests.browser.conftest import ARTIFACTS, SCENE_CANVAS, DemoServer

LIVE_TIMEOUT_MS = 45_000  # the simulated vehicle needs a few s to be heard and aligned
SCREENSHOT_TIMEOUT_MS = 120_000  # a frame of a live 3D scene by SwiftShader on a loaded machine (a deadline)
SCENE_RENDER_TIMEOUT_S = 60.0  # SwiftShader WebGL needs a few s to draw viser's first frame (more when loaded)


def pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64)


def element_picture(page, element, path) -> bytes:
    """A PNG of ``element``'s area (in the page or one of its frames), saved at ``path``: a page screenshot
    clipped to its box, not ``Locator.screenshot``, which waits for the element to be "stable" - and viser
    keeps resizing its canvas while it lowers its pixel ratio on a slow machine ("[Performance] Setting DPR
    to 0.75"), a live panel changes every frame. The element is scrolled into the middle of the viewport first
    (by the DOM, again with no wait for "stable"): a screenshot holds only what the viewport shows."""
    element.evaluate("e => e.scrollIntoView({block: 'center', inline: 'center'})", timeout=SCREENSHOT_TIMEOUT_MS)
    deadline = time.monotonic() + SCREENSHOT_TIMEOUT_MS / 1000.0
    while True:  # until laid out (a canvas has no area before its first resize), or the deadline
        box = element.bounding_box(timeout=SCREENSHOT_TIMEOUT_MS)  # a busy page answers late on a loaded machine
        if (box is not None and box["width"] > 0 and box["height"] > 0) or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert box is not None and box["width"] > 0 and box["height"] > 0, f"the element has no area: {box}"
    png = page.screenshot(path=str(path), clip=box, timeout=SCREENSHOT_TIMEOUT_MS)
    width, height = Image.open(io.BytesIO(png)).size
    assert abs(width - box["width"]) <= 1 and abs(height - box["height"]) <= 1, \
        f"only {width} x {height} px of the element's {box} is in the viewport"
    return png


def test_dashboard_goes_live(demo_server: DemoServer, page) -> None:
    page.goto(demo_server.dashboard_url)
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
    # the streams the link negotiated, each with its measured rate
    page.wait_for_function("[...document.querySelectorAll('#stream-rates li')].some("
                           "li => li.textContent.startsWith('HIGHRES_IMU') && li.textContent.includes('granted'))",
                           timeout=LIVE_TIMEOUT_MS)
    assert page.text_content("#crosscheck").endswith(" deg")
    assert page.get_attribute("#crosscheck", "data-level") in {"ok", "warn"}

    assert page.locator("iframe#scene").count() == 1
    assert page.get_attribute("iframe#scene", "src") == "/viser/"
    assert page.locator("#plot-attitude canvas").count() >= 1

    ARTIFACTS.mkdir(exist_ok=True)
    png = page.screenshot(path=str(ARTIFACTS / "dashboard.png"), full_page=True, timeout=SCREENSHOT_TIMEOUT_MS)
    img = pixels(png)
    assert img.std() > 10.0, "the dashboard screenshot is blank"
    assert len(np.unique(img.reshape(-1, 3)[::97], axis=0)) > 20, "the dashboard screenshot has almost no colours"


def test_the_printed_urls_token_is_kept_and_leaves_the_address_bar(demo_server: DemoServer, page) -> None:
    """The token is handed over as Jupyter does it: the printed URL carries it, the dashboard keeps it (its
    field, localStorage, the viewing cookie of this port) and takes it out of the address bar."""
    token = demo_server.dashboard_url.partition("?token=")[2]
    assert len(token) >= 40
    page.goto(demo_server.dashboard_url)
    page.wait_for_function("location.search === ''")
    assert page.url == demo_server.url + "/"
    assert page.evaluate("localStorage.getItem('wingbeat.token')") == token
    assert page.input_value("#api-token") == token
    cookies = {c["name"]: c for c in page.context.cookies()}
    assert cookies[f"wingbeat-token-{demo_server.port}"]["value"] == token
    assert cookies[f"wingbeat-token-{demo_server.port}"]["sameSite"] == "Strict"
    page.goto(demo_server.url + "/")  # a later visit needs no token in the URL
    assert page.input_value("#api-token") == token


def test_link_form_shows_problem_detail(demo_server: DemoServer, page) -> None:
    page.goto(demo_server.dashboard_url)
    page.fill("#link-url", "bogus")
    page.click("#link-connect")
    page.wait_for_function("document.querySelector('#link-error').dataset.kind === 'error'")
    text = page.text_content("#link-error")
    assert text.startswith("422"), text
    assert "no scheme" in text, text


@pytest.mark.scene
def test_scene_iframe_renders(demo_server: DemoServer, page) -> None:
    if demo_server.status("/viser/") == 404:
        pytest.skip("/viser/ answers 404: the viser scene is not served by this server")
    page.goto(demo_server.dashboard_url)
    canvas = page.frame_locator("iframe#scene").locator(SCENE_CANVAS)
    canvas.wait_for(timeout=LIVE_TIMEOUT_MS)
    ARTIFACTS.mkdir(exist_ok=True)
    deadline = time.monotonic() + SCENE_RENDER_TIMEOUT_S
    while True:  # until something is drawn, or the deadline (then the assert fails)
        img = pixels(element_picture(page, canvas, ARTIFACTS / "scene.png"))
        height, width = img.shape[:2]  # the lower middle: the ground, clear of viser's notices and its panel
        spread = img[height // 2:, width // 4: 3 * width // 4].std(axis=(0, 1)).max()
        if spread > 5.0 or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert spread > 5.0, "the /viser/ scene's ground is uniform (nothing rendered)"


def test_websocket_reconnects_after_server_restart(demo_server: DemoServer, page) -> None:
    page.goto(demo_server.dashboard_url)
    page.wait_for_function("document.querySelector('#link-state').textContent === 'up'", timeout=LIVE_TIMEOUT_MS)
    demo_server.stop()
    page.wait_for_function("document.querySelector('#ws-state').dataset.state === 'closed'", timeout=10_000)
    assert page.text_content("#link-state") == "no server"
    demo_server.start()  # same port
    page.wait_for_function("document.querySelector('#ws-state').dataset.state === 'open'", timeout=30_000)
    page.wait_for_function("document.querySelector('#link-state').textContent === 'up'", timeout=LIVE_TIMEOUT_MS)


def test_plots_fill_from_frames_and_history(demo_server: DemoServer, page) -> None:
    """Every live plot gets rows; the altitude-by-source plot has ours, onboard, GPS and baro; the wingbeat
    plot has our frequency; the innovations plot the server's test ratios; mode and armed show the
    heartbeat's; the picker lists the one vehicle."""
    page.goto(demo_server.dashboard_url)
    page.wait_for_function("document.querySelector('#link-state').textContent === 'up'", timeout=LIVE_TIMEOUT_MS)
    for plot in ("attitude", "velocity", "height-sources", "wingbeat"):
        page.wait_for_function(f"Number(document.querySelector('#plot-{plot}').dataset.rows) > 10",
                               timeout=LIVE_TIMEOUT_MS)
        assert page.locator(f"#plot-{plot} canvas").count() >= 1
    page.wait_for_function("document.querySelector('#plot-height-sources').dataset.filled"
                           " === 'ours (AMSL),onboard (AMSL),GPS (AMSL),baro (pressure alt)'", timeout=LIVE_TIMEOUT_MS)
    page.wait_for_function("document.querySelector('#plot-wingbeat').dataset.filled === 'ours'",
                           timeout=LIVE_TIMEOUT_MS)
    page.wait_for_function("(document.querySelector('#plot-innovations').dataset.filled || '').includes('baro')",
                           timeout=LIVE_TIMEOUT_MS)  # the server's test ratios, GPS and baro
    assert "gps_n" in page.get_attribute("#plot-innovations", "data-filled")
    # the demo's vehicle waits on the ground, disarmed, before its launch (a restarted demo starts again)
    page.wait_for_function("document.querySelector('#armed').textContent === 'ARMED'", timeout=LIVE_TIMEOUT_MS)
    assert page.text_content("#mode") == "AUTO (10)"  # the simulator flies ArduPlane AUTO (custom_mode 10)
    assert page.get_attribute("#armed", "data-armed") == "true"
    page.wait_for_function("document.querySelector('#vehicle-select').options.length === 2")  # auto + sysid 1
    assert page.text_content("#vehicle-select option[value='1']") == "1: flapping wing, armed"


def frame(seq: int, t: float, sysid: int, custom_mode: int, armed: bool) -> str:
    """A /ws/telemetry frame of vehicle ``sysid`` at vehicle time ``t`` with innovations, beside a second
    vehicle in ``vehicles``."""
    vehicle = {
        "sysid": sysid, "crosscheck_deg": 1.0, "height_source": "baro", "status": [], "trajectory_points": 0,
        "ours": {"t": t, "aligned": True, "q": [1, 0, 0, 0], "euler": [0.1, 0.2, 0.3], "pos_ned": [0, 0, -5],
                 "vel_ned": [1, 2, 0], "height_source": "baro", "origin_lla": [47.4, 8.5, 500.0],
                 "wingbeat_freq": 5.0},
        "onboard": {"attitude": None, "position": None},
        "heartbeat": {"t": t, "mav_type": 16, "autopilot": 3, "base_mode": 129, "custom_mode": custom_mode,
                      "mode": {5: "FBWA (5)", 0: "MANUAL (0)"}[custom_mode],
                      "armed": armed},
        "innovations": {"baro": 0.5 * seq, "gps_n": 1.0},
    }
    vehicles = [{"sysid": 1, "mav_type": 16, "custom_mode": 5, "armed": True, "t": t},
                {"sysid": 2, "mav_type": 1, "custom_mode": 0, "armed": False, "t": t}]
    return json.dumps({"type": "telemetry", "seq": seq, "dropped": 0, "time": 0.0,
                       "link": {"kind": "link", "target": "udpin:0.0.0.0:14550", "source": {"state": "up"},
                                "ingest": None},
                       "vehicle": vehicle, "vehicles": vehicles, "trajectory": None})


def test_vehicle_picker_switches_the_socket(demo_server: DemoServer, page) -> None:
    """Frames of two vehicles (served to the page by Playwright instead of the server's socket): the
    picker lists both; picking 2 reconnects with ?sysid=2, clears the plots (history reads answer 404),
    shows vehicle 2's mode and armed state; the innovations plot fills from the frames' innovations."""
    urls: list[str] = []

    def serve(ws) -> None:
        urls.append(ws.url)
        if "sysid=2" in ws.url:  # one row, older than vehicle 1's last: kept only if the plots were cleared
            ws.send(frame(1, 11.5, 2, 0, False))
        else:
            for seq in (1, 2):
                ws.send(frame(seq, 10.0 + seq, 1, 5, True))

    page.route_web_socket("**/ws/telemetry*", serve)
    page.route("**/api/history*", lambda route: route.fulfill(
        status=404, content_type="application/problem+json",
        body=json.dumps({"status": 404, "title": "Not Found", "detail": "no history"})))
    page.goto(demo_server.dashboard_url)
    page.wait_for_function("document.querySelector('#vehicle-select').options.length === 3")
    assert page.text_content("#mode") == "FBWA (5)"
    assert page.text_content("#armed") == "ARMED"
    page.wait_for_function("document.querySelector('#plot-innovations').dataset.filled === 'baro,gps_n'")
    page.wait_for_function("document.querySelector('#plot-attitude').dataset.rows === '2'")

    page.select_option("#vehicle-select", "2")
    page.wait_for_function("document.querySelector('#sysid').textContent === '2'")
    assert "sysid=2" in urls[-1], urls
    assert page.text_content("#mode") == "MANUAL (0)"
    assert page.text_content("#armed") == "disarmed"
    page.wait_for_function("document.querySelector('#plot-attitude').dataset.rows === '1'")
    assert page.input_value("#vehicle-select") == "2"
