"""The 3D scene shows the vehicle: /viser/ in real headless Chromium against ``wingbeat demo``, its canvas
screenshot (kept as ``artifacts/scene-vehicle.png``) must hold the vehicle's own wing colour near the
image centre, where camera follow keeps it. Checked by pixels, so it fails when the model is hidden,
too small or left out of the view."""

from __future__ import annotations

import time

import numpy as np
import pytest

from backend.scene.model import WING_COLOR
from tests.browser.conftest import ARTIFACTS, SCENE_CANVAS, DemoServer
from tests.browser.test_dashboard import element_picture, pixels

VEHICLE_TIMEOUT_S = 60.0  # the simulated vehicle must be heard and aligned, SwiftShader must draw it
HUE_TOLERANCE_DEG = 10.0  # lighting shifts the wing's hue a few degrees (orange 32 deg, lit ~37 deg)
MIN_SATURATION = 0.25  # excludes the white background and the grey grid, body and labels
MIN_WING_PIXELS = 400  # two 1.0 m x 0.4 m wings about 7 m away cover thousands of pixels at this size


def hue_deg(rgb: np.ndarray) -> np.ndarray:
    """HSV hue (deg) of pixels (..., 3) whose red is the largest channel (NaN elsewhere)."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    low = np.minimum(g, b)
    with np.errstate(invalid="ignore", divide="ignore"):
        hue = 60.0 * (g - b) / (r - low)
    return np.where((r >= g) & (r >= b) & (r > low), hue, np.nan)


def wing_pixels(img: np.ndarray) -> int:
    """Pixels of the wing colour (``WING_COLOR``'s hue, saturated) in the central half (each axis) of
    ``img`` (H, W, 3): not the red track (hue ~6 deg), the yellow home (48 deg) or anything grey."""
    h, w = img.shape[:2]
    centre = img[h // 4:3 * h // 4, w // 4:3 * w // 4]
    target = hue_deg(np.array(WING_COLOR, dtype=np.float64))
    saturation = (centre.max(axis=-1) - centre.min(axis=-1)) / np.maximum(centre.max(axis=-1), 1.0)
    with np.errstate(invalid="ignore"):
        wing = (np.abs(hue_deg(centre) - target) < HUE_TOLERANCE_DEG) & (saturation > MIN_SATURATION)
    return int(np.count_nonzero(wing))


@pytest.mark.scene
def test_scene_shows_vehicle(demo_server: DemoServer, page) -> None:
    if demo_server.status("/viser/") == 404:
        pytest.skip("/viser/ answers 404: the viser scene is not served by this server")
    page.goto(demo_server.url + "/viser/")
    canvas = page.locator(SCENE_CANVAS)
    canvas.wait_for(timeout=VEHICLE_TIMEOUT_S * 1000)
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / "scene-vehicle.png"
    deadline = time.monotonic() + VEHICLE_TIMEOUT_S
    counts = []
    while True:  # until the vehicle is drawn near the centre, or the deadline (then the assert fails)
        counts.append(wing_pixels(pixels(element_picture(page, canvas, path))))
        if counts[-1] >= MIN_WING_PIXELS or time.monotonic() > deadline:
            break
        time.sleep(1.0)
    assert counts[-1] >= MIN_WING_PIXELS, (
        f"the vehicle's wing colour {WING_COLOR} covers too few pixels near the centre of {path}: {counts}")
