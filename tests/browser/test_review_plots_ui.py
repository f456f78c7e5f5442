"""The review's plots and map (issue 8 section 3) in real headless Chromium against ``wingbeat serve`` with its
own flight library: the simulated flight (with the simulator's truth) and one re-estimation of it; the new plots
fill (position with the GPS fixes, altitude by source, innovations, test ratios, wingbeat frequency, truth in the
attitude plot), the phase-averaged view fills its 36 bins, the map draws the tracks and - the tiles being
unreachable here (WINGBEAT_MAP_TILES_URL on a loopback port that refuses) - says so with no error, the cursor
moves the map's marker along our track, and overlaying the run adds its series to every plot."""

from __future__ import annotations

import json
import os
import time
import urllib.parse
import urllib.request
from pathlib import Path

from tests.browser.conftest import ServeServer
from tests.browser.test_flights_ui import dataset, sim_tlog, wait_js  # noqa: F401 (fixture)
from tests.browser.test_reestimate_ui import api

FILLED = {  # plot -> series that must have values in the whole-flight window
    "review-plot-attitude": {"roll", "onboard_roll", "truth_roll", "yaw", "truth_yaw"},
    "review-plot-attitude-error": {"attitude_error", "truth_attitude_error"},
    "review-plot-position": {"pos_n", "pos_e", "onboard_pos_n", "gps_pos_n", "gps_pos_e"},
    "review-plot-altitude": {"alt", "onboard_alt", "alt_gps", "alt_baro"},  # (SIMSTATE has no altitude: no truth_alt)
    "review-plot-innovations": {"innov_gps_n", "innov_gps_e", "innov_baro"},
    "review-plot-test-ratios": {"test_ratio_gps_n", "test_ratio_baro"},
    "review-plot-wingbeat": {"wingbeat_hz"},
}


def upload(server: ServeServer, path: Path) -> int:
    """Import ``path`` through POST /api/flights/import; the flight's id once the job is done."""
    token = urllib.parse.parse_qs(urllib.parse.urlsplit(server.dashboard_url).query)["token"][0]
    req = urllib.request.Request(f"{server.url}/api/flights/import?name={path.name}", data=path.read_bytes(),
                                 method="POST", headers={"Authorization": f"Bearer {token}",
                                                         "Content-Type": "application/octet-stream"})
    with urllib.request.urlopen(req, timeout=60) as resp:
        job = json.load(resp)
    return follow(server, job)["flight_id"]


def follow(server: ServeServer, job: dict) -> dict:
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        _, job = api(server, "GET", f"/api/flights/imports/{job['id']}")
        if job["state"] not in ("queued", "importing", "running"):
            assert job["state"] in ("added", "done"), job
            return job
        time.sleep(0.5)
    raise AssertionError(f"job {job} not done in 300 s")


def test_plots_map_cursor_and_overlay(server: ServeServer, page, sim_tlog: Path) -> None:  # noqa: F811
    flight_id = upload(server, sim_tlog)
    status, job = api(server, "POST", f"/api/flights/{flight_id}/runs", {"settings": {"attitude": {"kp": 3.0}}})
    assert status == 202
    run_id = follow(server, job)["run_id"]
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{server.dashboard_url}#/flights/{flight_id}")
    wait_js(page, "document.querySelector('#review-view').dataset.state === 'ready'")

    # every new plot fills with its series (from the derived tables), nothing said absent
    try:
        wait_js(page, """plots => Object.entries(plots).every(([id, names]) => {
            const d = document.getElementById(id).dataset;
            const filled = (d.filled || '').split(',');
            return Number(d.rows) > 0 && names.every(n => filled.includes(n)); })""",
                {k: sorted(v) for k, v in FILLED.items()})
    except Exception as exc:
        shown = {k: dataset(page, f"#{k}") for k in FILLED}
        raise AssertionError(f"plots not filled: {shown}; error: {page.text_content('#review-error')}") from exc
    for plot_id in FILLED:
        assert dataset(page, f"#{plot_id}")["absent"] == "", plot_id

    # the phase-averaged view: 36 bins of the measured heave, our model and the residual
    wait_js(page, "document.querySelector('#review-plot-phase').dataset.bins === '36'")
    phase = dataset(page, "#review-plot-phase")
    assert set(phase["filled"].split(",")) == {"fuselage", "estimate", "residual"} and int(phase["samples"]) > 1000
    assert "Hz" in page.text_content("#review-plot-phase .review-phase-note")

    # the map: tracks drawn, the tiles unreachable said so on a plain background, no error
    wait_js(page, "document.querySelector('#review-map').dataset.state === 'ready'")
    wait_js(page, "document.querySelector('#review-map').dataset.tiles === 'unavailable'")
    points = dict(p.split(":") for p in dataset(page, "#review-map")["points"].split(","))
    assert int(points["ours"]) > 100 and int(points["onboard"]) > 100 and int(points["gps"]) > 100
    assert page.is_visible("#review-map-note")
    assert "Map tiles unavailable" in page.text_content("#review-map-note")
    assert page.locator("#review-map canvas").count() >= 1  # (the tracks and the marker, drawn on a canvas)
    assert page.text_content("#review-error") == "" and errors == []

    # the timeline's cursor moves the marker along our track (to ours at or before the time typed)
    _, tracks = api(server, "GET", f"/api/flights/{flight_id}/track")
    ours = tracks["tracks"]["ours"]
    before = dataset(page, "#review-map")
    for t in (30.0, 70.0):
        page.fill("#review-time-input", str(t))
        page.press("#review-time-input", "Enter")
        wait_js(page, "t => Math.abs(Number(document.querySelector('#review-map').dataset.cursorT) - t) < 1e-3", t)
        i = max(k for k, v in enumerate(ours["t"]) if v <= t)
        marker = dataset(page, "#review-map")
        assert (float(marker["markerLat"]), float(marker["markerLon"])) == (ours["lat"][i], ours["lon"][i])
    assert (marker["markerLat"], marker["markerLon"]) != (before["markerLat"], before["markerLon"])
    if shot := os.environ.get("WINGBEAT_REVIEW_SCREENSHOT"):  # (to look at it: a PNG of the whole page)
        page.screenshot(path=shot, full_page=True)

    # overlaying the run adds its estimate to every plot
    page.click("#review-overlay summary")
    box = f"#review-overlay-runs input[data-run='{run_id}']"
    page.wait_for_selector(box, timeout=60_000)
    page.check(box)
    wait_js(page, "r => document.querySelector('#review-overlay').dataset.overlaid === String(r)", run_id)
    wait_js(page, """r => ['review-plot-attitude', 'review-plot-altitude', 'review-plot-wingbeat'].every(id => {
        const d = document.getElementById(id).dataset;
        return (d.series || '').split(',').some(n => n.endsWith('@' + r))
            && (d.filled || '').split(',').some(n => n.endsWith('@' + r)); })""", run_id)
    attitude = dataset(page, "#review-plot-attitude")
    assert f"roll@{run_id}" in attitude["filled"].split(",") and f"onboard_roll@{run_id}" not in attitude["series"]
    altitude = dataset(page, "#review-plot-altitude")
    assert f"alt@{run_id}" in altitude["filled"].split(",")
    page.uncheck(box)
    wait_js(page, "document.querySelector('#review-overlay').dataset.overlaid === ''")
    wait_js(page, "r => !(document.querySelector('#review-plot-altitude').dataset.series || '').includes('@' + r)",
            run_id)
    assert errors == []
