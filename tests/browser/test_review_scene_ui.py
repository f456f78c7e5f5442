"""The review's 3D scene in real headless Chromium against ``wingbeat serve`` with its own flight library:
import the simulated flight, open it, see viser's review page (/viser-review/, real: this test is marked
``scene``) load in its iframe and the scene posed at the flight's start; drag the timeline and see the plots'
cursors and the scene's pose move (GET /api/review/scene: the states sample at or before where the drag
ended) while at most one pose request is out at a time (each made slow here, so that the drag outruns them)
and fewer are sent than the drag made moves; colour by the cross-check error and see its legend."""

from __future__ import annotations

import json
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

from tests.browser.conftest import SCENE_CANVAS, ServeServer, stub_scene
from tests.browser.test_flights_ui import (  # noqa: F401 (fixture)
    UI_TIMEOUT_MS,
    api_flights,
    cursors_at,
    dataset,
    drag,
    import_file,
    sim_tlog,
    wait_js,
)

PANEL = "#review-scene-panel"
SLOW_PUT_MS = 150  # each pose request waits this long before it is sent

# Every PUT /api/review/scene of the page is delayed and counted: how many, the most at once, the last body
COUNT_PUTS = """(() => {
  window.__scenePuts = { inFlight: 0, max: 0, sent: 0, last: null };
  const realFetch = window.fetch.bind(window);
  window.fetch = async (input, init) => {
    const url = typeof input === "string" ? input : input.url;
    if (url.endsWith("/api/review/scene") && init && init.method === "PUT") {
      const s = window.__scenePuts;
      s.inFlight++; s.sent++; s.max = Math.max(s.max, s.inFlight); s.last = JSON.parse(init.body);
      try {
        await new Promise((r) => setTimeout(r, DELAY_MS));
        return await realFetch(input, init);
      } finally { s.inFlight--; }
    }
    return realFetch(input, init);
  };
})();""".replace("DELAY_MS", str(SLOW_PUT_MS))


def scene_state(server: ServeServer) -> dict:
    token = urllib.parse.parse_qs(urllib.parse.urlsplit(server.dashboard_url).query)["token"][0]
    req = urllib.request.Request(f"{server.url}/api/review/scene", headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(req, timeout=10) as resp:
        return json.load(resp)


@pytest.mark.scene
def test_drag_the_timeline_and_the_scene_follows(server: ServeServer, page, sim_tlog: Path) -> None:  # noqa: F811
    stub_scene(page, "viser")  # the live scene is left out (it would share the renderer); the review's is real
    page.add_init_script(COUNT_PUTS)
    page.goto(server.dashboard_url)
    page.click("#nav-flights")
    wait_js(page, "document.querySelector('#flights-table').dataset.rows === '0'")
    flight_id = int(import_file(page, sim_tlog, "added")["flightId"])
    page.goto(f"{server.url}/#/flights/{flight_id}")
    wait_js(page, "document.querySelector('#review-view').dataset.state === 'ready'")
    assert page.get_attribute("iframe#review-scene", "src") == "/viser-review/"
    t0 = float(page.get_attribute("#review-time-range", "min"))
    t1 = float(page.get_attribute("#review-time-range", "max"))

    # posed at the flight's start, coloured by mode, with its legend; viser's review page loaded in the iframe
    wait_js(page, f"document.querySelector('{PANEL}').dataset.state === 'shown'")
    first = scene_state(server)
    assert first["flight_id"] == flight_id and first["pose"]["t"] == t0 and first["color_by"] == "mode"
    assert float(dataset(page, PANEL)["t"]) == t0
    (flight,) = api_flights(server)
    assert page.get_attribute("#review-scene-legend", "data-entries") == str(len({m["mode"] for m in flight["modes"]}))
    assert first["has_gps"] == (dataset(page, PANEL)["hasGps"] == "true")
    assert "GPS" in page.text_content("#review-scene-status")
    canvas = page.frame_locator("iframe#review-scene").locator(SCENE_CANVAS)
    canvas.wait_for(timeout=UI_TIMEOUT_MS)
    assert page.frame_locator("iframe#review-scene").locator("body").count() == 1

    # drag the timeline: the plots' cursors and the scene's pose follow; the last cursor is the one drawn
    page.evaluate("""() => { window.__moves = 0;
        document.querySelector('#review-time-range').addEventListener('input', () => window.__moves++); }""")
    sent_before = page.evaluate("window.__scenePuts.sent")
    drag(page, "#review-time-range", 0.1, 0.6)
    t_drag = float(dataset(page, "#review-timeline")["t"])
    assert t0 + 0.4 * (t1 - t0) < t_drag < t0 + 0.8 * (t1 - t0), (t0, t_drag, t1)
    cursors_at(page, t_drag)
    wait_js(page, f"t => Number(document.querySelector('{PANEL}').dataset.tRequested) === t", t_drag)
    moved = scene_state(server)
    pose = moved["pose"]
    assert pose["t_requested"] == t_drag and t_drag - 0.1 < pose["t"] <= t_drag, (pose, t_drag)
    assert pose["q"] != first["pose"]["q"] and pose["position_enu"] != first["pose"]["position_enu"]
    assert float(dataset(page, PANEL)["t"]) == pose["t"]
    puts = page.evaluate("window.__scenePuts")
    moves = page.evaluate("window.__moves")
    assert puts["max"] == 1, puts  # latest-wins: never two requests at once ...
    assert 1 <= puts["sent"] - sent_before < moves, (puts, moves)  # ... and moves made meanwhile coalesced
    assert puts["last"]["t"] == t_drag and puts["last"]["flight_id"] == flight_id

    # colour by the cross-check error: the scale's legend
    page.select_option("#review-color-by", "error")
    wait_js(page, f"document.querySelector('{PANEL}').dataset.colorBy === 'error'")
    state = scene_state(server)
    assert state["color_by"] == "error" and state["pose"]["t_requested"] == t_drag
    legend = page.text_content("#review-scene-legend")
    assert "deg" in legend and "(warning)" in legend and state["legend_title"] in legend
