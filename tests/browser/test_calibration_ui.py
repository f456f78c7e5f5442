"""The calibration wizard in real headless Chromium against ``wingbeat serve`` and a simulated vehicle over real UDP on
127.0.0.1, resting on its table until turned: read the parameters, start the compass calibration (the vehicle's own,
DO_START_MAG_CAL, shown beside it), turn the vehicle through the tumble, see the coverage grow in the wizard and the
3D scene's point cloud and filled bins grow with it (GET /api/calibration/mag/scene: what the live viser scene
draws; and the real /viser/ page, in a page of its own, drawing them: its canvas' pixels), the fit accepted with its
verdict and fitness, applied to the station's estimators, then Accept and upload behind its confirmation and see
every COMPASS_* set confirmed by the vehicle, which now holds the fit's values; restore the previous ones
(confirmed, read back); cancel, and the scene's calibration is gone. Then the vehicle's 6-position accelerometer
dialogue driven from the wizard, and the "Turn the simulated vehicle for me" button against ``wingbeat demo``."""

from __future__ import annotations

import json
import time
import urllib.parse
import urllib.request
from collections.abc import Iterator

import numpy as np
import pytest
from playwright.sync_api import TimeoutError as PlaywrightTimeout

from backend.sim import simulate
from backend.sim.vehicle import SimVehicle, VehicleSettings
from tests.browser.conftest import ARTIFACTS, SCENE_CANVAS, DemoServer, ServeServer, free_tcp_port, free_udp_port
from tests.browser.test_commands_ui import LIVE_TIMEOUT_MS, RESULT_TIMEOUT_MS
from tests.browser.test_dashboard import element_picture, pixels
from tests.browser.test_params_ui import wait_for_parameter_list
from tests.waiting import wait_until

SPEED = 1.0  # sim s per wall s: a real vehicle's rate (at 2x, beside two CPU-bound processes and the SwiftShader
# scene, a PARAM_SET went unanswered for 9 s: the station or this process's vehicle had fallen behind)
RIG_S = 1500.0  # s of sim time the vehicle rests on its table, turned by itself when a test asks: every test of
# the module runs within it (1500 s wall) however loaded the machine, and nothing happens before a test asks
FIT_TIMEOUT_MS = 240_000  # the tumble (96 s sim) at SPEED on a loaded machine: a deadline, not a timing
SCENE_TIMEOUT_S = 90.0  # viser's page loaded and drawn by SwiftShader on a loaded machine
MIN_PIXELS = 300  # the cloud (about 700 points of 6 cm, 3 m about the vehicle) and the bins cover thousands


@pytest.fixture(scope="module")
def rig(tmp_path_factory) -> Iterator[tuple[ServeServer, SimVehicle]]:
    """``wingbeat serve`` listening on a UDP port, and a vehicle resting on its table (the calibration run's sensors:
    seed 3's hard and soft iron) sending to it once it serves; a test turns it (SimVehicle.turn) when it needs to."""
    udp = free_udp_port()
    server = ServeServer(free_tcp_port(), tmp_path_factory.mktemp("logs"),
                         {"WINGBEAT_DATA_DIR": str(tmp_path_factory.mktemp("data"))}, link=f"udpin:127.0.0.1:{udp}")
    flight = simulate("static", seed=3, duration=RIG_S)
    server.start()
    try:
        with SimVehicle(flight, f"udpout:127.0.0.1:{udp}", VehicleSettings(speed=SPEED)) as vehicle:
            vehicle.start()
            yield server, vehicle
    finally:
        server.stop()


def scene_state(server: ServeServer) -> dict:
    """GET /api/calibration/mag/scene with the server's token."""
    token = urllib.parse.parse_qs(urllib.parse.urlsplit(server.dashboard_url).query)["token"][0]
    req = urllib.request.Request(f"{server.url}/api/calibration/mag/scene",
                                 headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(req, timeout=10) as resp:
        return json.load(resp)


def purple(img: np.ndarray) -> int:
    """Pixels of ``img`` (H, W, 3) of the cloud's purple (``POINT_COLOR``, shaded): blue and red well over green."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.count_nonzero((b - g > 60) & (r - g > 30)))


def teal(img: np.ndarray) -> int:
    """Pixels of the filled bins' teal (``BIN_COLOR``, half transparent on the light background): green and blue
    alike, both well over red (not the GPS track's green, the ghost's blue or the grey grid)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.count_nonzero((g - r > 40) & (b - r > 40) & (np.abs(g - b) < 40)))


def scene_pixels(browser, server: ServeServer) -> dict[str, list[int]]:
    """The live scene (/viser/, real) in a page of its own: its canvas' pixels of the point cloud's and the filled
    bins' colours, screenshot each second until both show or the deadline (kept as artifacts/scene-calibration.png)."""
    context = browser.new_context(viewport={"width": 900, "height": 700})
    try:
        page = context.new_page()
        page.goto(server.url + "/viser/")
        canvas = page.locator(SCENE_CANVAS)
        canvas.wait_for(timeout=SCENE_TIMEOUT_S * 1000)
        ARTIFACTS.mkdir(exist_ok=True)
        counts: dict[str, list[int]] = {"points": [], "bins": []}
        deadline = time.monotonic() + SCENE_TIMEOUT_S
        while True:  # until the cloud and the bins are drawn, or the deadline (then the caller's assert fails)
            img = pixels(element_picture(page, canvas, ARTIFACTS / "scene-calibration.png"))
            counts["points"].append(purple(img))
            counts["bins"].append(teal(img))
            if min(counts["points"][-1], counts["bins"][-1]) >= MIN_PIXELS or time.monotonic() > deadline:
                return counts
            time.sleep(1.0)
    finally:
        context.close()


def js(page, expression: str):
    return page.evaluate(f"() => {expression}")


def test_the_compass_wizard_to_accept_and_upload(rig, page, browser) -> None:
    server, vehicle = rig
    dialogs: list[str] = []

    def on_dialog(dialog) -> None:
        dialogs.append(dialog.message)
        dialog.accept()

    page.on("dialog", on_dialog)
    page.goto(server.dashboard_url)
    page.wait_for_function("!document.querySelector('#params-controls').disabled"
                           " && !document.querySelector('#calib-controls').disabled", timeout=LIVE_TIMEOUT_MS)
    assert page.text_content("#calib-target") == "vehicle 1"
    ids = page.eval_on_selector_all("[id]", "els => els.map(e => e.id)")
    assert len(ids) == len(set(ids)), sorted(i for i in ids if ids.count(i) > 1)  # no id taken twice on the page
    assert page.get_attribute("#calibration-panel", "data-state") == "idle"
    page.wait_for_function("document.querySelector('#calib-sim-turn').dataset.sim === 'absent'",
                           timeout=RESULT_TIMEOUT_MS)
    assert page.is_hidden("#calib-sim-turn")  # wingbeat serve hosts no simulated vehicle (GET /api/sim: 404)
    page.click("#calib-mag-start")  # before the parameter list is read: the station refuses, saying why
    page.wait_for_function("document.querySelector('#calib-error').textContent.includes('read its parameter list')",
                           timeout=RESULT_TIMEOUT_MS)
    page.click("#params-refresh")
    wait_for_parameter_list(page)

    page.check("#calib-mag-onboard")
    page.click("#calib-mag-start")
    page.wait_for_function("document.querySelector('#calibration-panel').dataset.state === 'collecting'",
                           timeout=RESULT_TIMEOUT_MS)
    assert any("compass calibration of vehicle 1 itself" in d for d in dialogs), dialogs
    vehicle.turn("mag")  # the operator turns the vehicle through the tumble once the session collects

    # the coverage grows in the wizard and the scene's cloud and bins grow with it, until the fit
    coverage: list[float] = []
    drawn: list[dict] = []
    page.wait_for_function("Number(document.querySelector('#calib-mag-bins').dataset.coverage) > 0.1",
                           timeout=FIT_TIMEOUT_MS)
    for _ in range(2):
        coverage.append(float(page.get_attribute("#calib-mag-bins", "data-coverage")))
        drawn.append(scene_state(server))
        page.wait_for_function(f"Number(document.querySelector('#calib-mag-bins').dataset.coverage) > {coverage[-1]}"
                               " || document.querySelector('#calibration-panel').dataset.state !== 'collecting'",
                               timeout=FIT_TIMEOUT_MS)
    page.wait_for_function("document.querySelector('#calibration-panel').dataset.state === 'fitted'",
                           timeout=FIT_TIMEOUT_MS)
    coverage.append(float(page.get_attribute("#calib-mag-bins", "data-coverage")))
    page.wait_for_function("document.querySelector('#calib-mag-verdict').dataset.verdict === 'accepted'",
                           timeout=RESULT_TIMEOUT_MS)
    assert wait_until(lambda: scene_state(server)["ellipsoid"]), scene_state(server)  # the scene's next tick
    drawn.append(scene_state(server))
    assert coverage == sorted(coverage) and coverage[-1] >= 0.7 > coverage[0], coverage
    assert all(d["sysid"] == 1 for d in drawn), drawn
    points = [d["points"] for d in drawn]
    bins = [d["bins_filled"] for d in drawn]
    assert points == sorted(points) and points[-1] > points[0] and bins == sorted(bins) and bins[-1] > bins[0], drawn
    assert int(page.get_attribute("#calib-mag-bins", "data-filled")) == bins[-1]  # the wizard's grid = the scene's
    assert page.locator("#calib-mag-bins td[data-filled='true']").count() == bins[-1]
    verdict = page.text_content("#calib-mag-verdict")
    assert verdict.startswith("Accepted: fitness") and "<= 16 mG" in verdict, verdict
    assert page.get_attribute("#calib-plot-residual", "data-samples") not in (None, "0")
    drawn_pixels = scene_pixels(browser, server)  # and the viser page draws them
    assert min(drawn_pixels["points"][-1], drawn_pixels["bins"][-1]) >= MIN_PIXELS, drawn_pixels
    # the vehicle's own calibration beside the station's fit (its MAG_CAL_PROGRESS here: the simulator's own fit,
    # without the station's outlier rejection, fails on this run's pulses and starts again)
    page.wait_for_function("document.querySelector('#calib-mag-fits tr').textContent.includes('vehicle')",
                           timeout=RESULT_TIMEOUT_MS)
    fits = page.text_content("#calib-mag-fits")
    assert "station" in fits and "fitness (mG)" in fits and "verdict" in fits, fits

    page.click("#calib-mag-apply")  # the station's estimators first
    page.wait_for_function("document.querySelector('#calib-mag-apply').dataset.applied === 'true'",
                           timeout=RESULT_TIMEOUT_MS)
    assert page.text_content("#calib-mag-apply").startswith("Stop applying")

    page.click("#calib-mag-upload")
    page.wait_for_function("document.querySelector('#calib-mag-sets').dataset.done !== undefined",
                           timeout=RESULT_TIMEOUT_MS)
    upload = dialogs[-1]
    assert upload.startswith("Upload this compass calibration to vehicle 1?") and "COMPASS_OFS_X" in upload, upload
    states = page.eval_on_selector_all("#calib-mag-sets li",
                                       "lis => lis.map(li => [li.dataset.name, li.dataset.state])")
    assert len(states) == 9 and all(s == "confirmed" for _, s in states), states
    assert page.get_attribute("#calib-mag-sets", "data-done") == "confirmed"
    page.wait_for_function("document.querySelector('#calibration-panel').dataset.state === 'accepted'",
                           timeout=RESULT_TIMEOUT_MS)
    fit = json.loads(js(page, "fetch('/api/calibration/mag?sysid=1').then(r => r.text())"))["fit"]
    for name, value in fit["params"].items():
        assert vehicle.params.values[name] == pytest.approx(value, rel=1e-6, abs=1e-6), name  # read back
    assert page.get_attribute("#calib-mag-apply", "data-applied") == "false"  # the vehicle corrects its field now

    page.click("#calib-mag-restore")  # the values in force at the start, behind a confirmation
    page.wait_for_function("document.querySelector('#calib-mag-sets').dataset.what === 'restore'"
                           " && document.querySelector('#calib-mag-sets').dataset.done !== undefined",
                           timeout=RESULT_TIMEOUT_MS)
    assert dialogs[-1].startswith("Restore the compass parameters vehicle 1 had"), dialogs[-1]
    states = page.eval_on_selector_all("#calib-mag-sets li",
                                       "lis => lis.map(li => [li.dataset.name, li.dataset.state, li.textContent])")
    assert page.get_attribute("#calib-mag-sets", "data-done") == "confirmed", states
    previous = json.loads(js(page, "fetch('/api/calibration/mag?sysid=1').then(r => r.text())"))["previous_params"]
    for name, value in previous.items():
        assert vehicle.params.values[name] == pytest.approx(value, rel=1e-6, abs=1e-6), name

    page.click("#calib-mag-cancel")
    page.wait_for_function("document.querySelector('#calibration-panel').dataset.state === 'idle'",
                           timeout=RESULT_TIMEOUT_MS)
    assert wait_until(lambda: scene_state(server)["sysid"] is None), scene_state(server)  # the scene's next tick
    assert scene_state(server)["points"] == 0 and not scene_state(server)["ellipsoid"]


def test_the_vehicles_six_position_accelerometer_dialogue(rig, page) -> None:
    """Accelerometer: the vehicle asks for each position (MAV_CMD_ACCELCAL_VEHICLE_POS), the wizard shows it as a
    picture and by name, "Vehicle is in position" answers it, through the six to the vehicle's result."""
    server, vehicle = rig
    dialogs: list[str] = []

    def on_dialog(dialog) -> None:
        dialogs.append(dialog.message)
        dialog.accept()

    page.on("dialog", on_dialog)
    page.goto(server.dashboard_url)
    page.wait_for_function("!document.querySelector('#calib-controls').disabled", timeout=LIVE_TIMEOUT_MS)
    page.select_option("#calib-sensor", "accel")
    assert page.is_visible("#calib-accel-start") and not page.is_visible("#calib-mag-start")
    assert page.locator("#calib-accel-poses li svg").count() == 6  # the six positions, each pictured
    page.click("#calib-accel-start")
    asked: list[str] = []
    for position in range(1, 7):  # ArduPilot asks LEVEL, LEFT, RIGHT, NOSEDOWN, NOSEUP, BACK in turn
        try:
            page.wait_for_function(f"document.querySelector('#calib-accel-asked').dataset.position === '{position}'"
                                   " && !document.querySelector('#calib-accel-confirm').disabled",
                                   timeout=RESULT_TIMEOUT_MS)
        except PlaywrightTimeout:
            shown = {k: page.text_content(k) for k in ("#calib-accel-asked", "#calib-accel-result", "#calib-error")}
            raise AssertionError(f"position {position} never asked: the wizard shows {shown}; the vehicle executed "
                                 f"{[(r.t, r.command, r.result) for r in vehicle.executed]}") from None
        assert page.get_attribute("#calib-accel-picture svg", "data-position") == str(position)
        assert page.get_attribute(f"#calib-accel-poses li[data-position='{position}']", "data-state") == "asked"
        asked.append(page.text_content("#calib-accel-asked"))
        page.click("#calib-accel-confirm")
    page.wait_for_function("document.querySelector('#calib-accel-result').dataset.state === 'accepted'",
                           timeout=RESULT_TIMEOUT_MS)
    assert dialogs and dialogs[0].startswith("Calibrate the accelerometers of vehicle 1 in six positions?"), dialogs
    assert asked[0].startswith("Place vehicle level") and "on its LEFT side" in asked[1] and "on its BACK" in asked[5]
    states = page.eval_on_selector_all("#calib-accel-poses li", "lis => lis.map(li => li.dataset.state)")
    assert states == ["done"] * 6, states
    assert page.text_content("#calib-accel-result").startswith("accepted: 6 / 6 positions")
    assert all(vehicle.params.values[f"INS_ACCSCAL_{a}"] != 1.0 for a in "XYZ")  # the vehicle saved its fit


def test_the_turn_button_follows_the_demos_simulated_vehicle(demo_server: DemoServer, page) -> None:
    """``wingbeat demo`` hosts its simulated vehicle (GET /api/sim): the wizard offers "Turn the simulated vehicle
    for me", held back while the vehicle flies (it turns itself only disarmed on the ground); ``wingbeat serve``
    hosts none and the button stays hidden (above)."""
    page.goto(demo_server.dashboard_url)
    page.wait_for_function("!document.querySelector('#calib-sim-turn').hidden", timeout=LIVE_TIMEOUT_MS)
    page.wait_for_function("document.querySelector('#armed').textContent === 'ARMED'", timeout=RESULT_TIMEOUT_MS)
    page.wait_for_function("document.querySelector('#calib-sim-turn').disabled", timeout=RESULT_TIMEOUT_MS)
    assert "disarmed on the ground" in page.get_attribute("#calib-sim-turn", "title")
    assert page.get_attribute("#calib-sim-turn", "data-motion") == "mag"
    page.select_option("#calib-sensor", "accel")
    page.wait_for_function("document.querySelector('#calib-sim-turn').dataset.motion === 'accel'",
                           timeout=RESULT_TIMEOUT_MS)
