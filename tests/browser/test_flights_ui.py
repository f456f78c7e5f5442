"""The dashboard's Flights view in real headless Chromium against ``wingbeat serve`` with its own flight
library (WINGBEAT_DATA_DIR): import a simulated flight through the page's file input and follow it to
"added" (again: "duplicate", naming the flight; a file that is no log: "refused" with the reason), open it
from the list, see every plot get rows, drag the timeline, type a time and click an event's mark and see
every plot's cursor follow, play, zoom one plot and see the others follow with that window re-requested,
reload its URL, see a missing flight's URL said so, edit notes and tags (persisted: GET /api/flights),
search, sort, and delete it after the confirmation."""

from __future__ import annotations

import json
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

from tests.backend.test_library import write_sim_tlog
from tests.browser.conftest import ServeServer

UI_TIMEOUT_MS = 60_000  # the 2-core machine is loaded: imports and first plots take a while
PLOTS = ("review-plot-attitude", "review-plot-attitude-error", "review-plot-altitude", "review-plot-velocity")
NOTE = "gusty; left wing flutter at 40 s"


@pytest.fixture(scope="module")
def sim_tlog(tmp_path_factory) -> Path:
    return write_sim_tlog(tmp_path_factory.mktemp("sim") / "circuit.tlog")


def api_flights(server: ServeServer) -> list[dict]:
    token = urllib.parse.parse_qs(urllib.parse.urlsplit(server.dashboard_url).query)["token"][0]
    req = urllib.request.Request(f"{server.url}/api/flights", headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(req, timeout=10) as resp:
        return json.load(resp)


def wait_js(page, expression: str, arg=None) -> None:
    page.wait_for_function(expression, arg=arg, timeout=UI_TIMEOUT_MS)


def dataset(page, selector: str) -> dict[str, str]:
    return page.eval_on_selector(selector, "e => ({...e.dataset})")


def import_file(page, path: Path, state: str) -> dict[str, str]:
    """Choose ``path`` in the import control; the status's data once the job ends in ``state``."""
    page.set_input_files("#flights-upload", str(path))
    wait_js(page, "s => ['added', 'duplicate', 'refused', 'failed', 'error']"
                  ".includes(document.querySelector('#flights-import-status').dataset.state)")
    status = dataset(page, "#flights-import-status")
    assert status["state"] == state, (status, page.text_content("#flights-import-status"))
    return status


def cursors_at(page, t: float) -> None:
    """Wait until every plot's cursor is at ``t`` (s, within 1 ms)."""
    wait_js(page, """([ids, t]) => ids.every(id => {
        const c = document.getElementById(id).dataset.cursorT;
        return c !== undefined && Math.abs(Number(c) - t) < 1e-3; })""", [list(PLOTS), t])


def drag(page, selector: str, x0: float, x1: float) -> None:
    """A mouse drag across ``selector`` from fraction ``x0`` to ``x1`` of its width, at half its height."""
    el = page.locator(selector)
    el.scroll_into_view_if_needed()
    box = el.bounding_box()
    assert box is not None
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + box["width"] * x0, y)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * x1, y, steps=12)
    page.mouse.up()


def test_import_review_edit_delete(server: ServeServer, page, sim_tlog: Path, tmp_path: Path) -> None:
    page.goto(server.dashboard_url)
    page.click("#nav-flights")
    wait_js(page, "location.hash === '#/flights' && !document.querySelector('#flights-view').hidden")
    assert page.is_hidden("#live-view")
    wait_js(page, "document.querySelector('#flights-table').dataset.rows === '0'")

    # import through the file input: uploaded, imported, the list refreshed
    status = import_file(page, sim_tlog, "added")
    flight_id = int(status["flightId"])
    row = f"#flights-table tr[data-id='{flight_id}']"
    wait_js(page, f"document.querySelector(\"{row}\") !== null")
    assert page.text_content(f"{row} td[data-col='file']") == sim_tlog.name
    assert page.text_content(f"{row} td[data-col='source']") == "imported"
    assert page.text_content(f"{row} td[data-col='duration']") != "--:--"
    assert page.text_content(f"{row} td[data-col='distance']").endswith("m")
    # the same bytes again: a duplicate naming the flight; a file that is no log: refused with the reason
    again = import_file(page, sim_tlog, "duplicate")
    assert int(again["flightId"]) == flight_id and f"flight {flight_id}" in page.text_content("#flights-import-status")
    bad = tmp_path / "noise.tlog"
    bad.write_bytes(bytes(range(256)) * 64)
    import_file(page, bad, "refused")
    assert "noise.tlog" in page.text_content("#flights-import-status")
    assert page.get_attribute("#flights-table", "data-rows") == "1"

    # open it from the list: summary, every plot gets rows
    page.click(f"{row} a.flight-open")
    wait_js(page, f"location.hash === '#/flights/{flight_id}'")
    wait_js(page, "document.querySelector('#review-view').dataset.state === 'ready'")
    assert sim_tlog.name in page.text_content("#review-title")
    wait_js(page, "ids => ids.every(id => Number(document.getElementById(id).dataset.rows) > 10)", list(PLOTS))
    t0 = float(page.get_attribute("#review-time-range", "min"))
    t1 = float(page.get_attribute("#review-time-range", "max"))
    assert t1 - t0 > 60.0, (t0, t1)  # the simulated circuit is 90 s
    cursors_at(page, t0)

    # drag the timeline: the cursors follow
    drag(page, "#review-time-range", 0.1, 0.6)
    t_drag = float(dataset(page, "#review-timeline")["t"])
    assert t0 + 0.4 * (t1 - t0) < t_drag < t0 + 0.8 * (t1 - t0), (t0, t_drag, t1)
    cursors_at(page, t_drag)
    # type a time
    t_typed = round(t0 + 0.25 * (t1 - t0), 2)
    page.fill("#review-time-input", str(t_typed))
    page.press("#review-time-input", "Enter")
    cursors_at(page, t_typed)
    # the flight's events are marked on the timeline; a click on one seeks there
    (flight,) = api_flights(server)
    inside = [e["t"] for e in flight["events"] if t0 <= e["t"] <= t1]
    assert page.get_attribute("#review-events", "data-events") == str(len(inside))
    if inside:
        page.click("#review-events .event-mark >> nth=0")
        cursors_at(page, inside[0])
    # the modes flown are bands under the timeline (the simulated autopilot's HEARTBEATs); a click seeks to one
    modes = [m for m in flight["modes"] if m["end"] >= t0 and m["start"] <= t1]
    assert modes and page.get_attribute("#review-modes", "data-modes") == str(len(modes))
    assert page.text_content("#review-modes .mode-band >> nth=0") == modes[0]["mode"]
    page.click(f"#review-modes .mode-band >> nth={len(modes) - 1}")
    cursors_at(page, max(modes[-1]["start"], t0))
    # play: the time moves on (every plot's cursor with it), pause: it stays
    page.click("#review-play")
    wait_js(page, "t => Number(document.querySelector('#review-timeline').dataset.t) > t + 0.5", t_typed)
    page.click("#review-play")
    wait_js(page, "document.querySelector('#review-timeline').dataset.playing === 'false'")
    cursors_at(page, float(dataset(page, "#review-timeline")["t"]))

    # zoom one plot: every plot shows that window, re-requested at full resolution
    drag(page, "#review-plot-attitude .u-over", 0.3, 0.5)
    wait_js(page, """ids => {
        const d = ids.map(id => document.getElementById(id).dataset);
        return d.every(x => x.xMin === d[0].xMin && x.xMax === d[0].xMax && x.t0 === x.xMin && x.t1 === x.xMax); }""",
            list(PLOTS))
    zoom = dataset(page, "#review-plot-velocity")
    z0, z1 = float(zoom["xMin"]), float(zoom["xMax"])
    assert t0 < z0 < z1 < t1 and 0.1 * (t1 - t0) < z1 - z0 < 0.3 * (t1 - t0), (t0, z0, z1, t1)
    assert int(zoom["rows"]) > 10
    # back to the whole flight
    page.click("#review-zoom-reset")
    wait_js(page, "([ids, t1]) => ids.every(id => Number(document.getElementById(id).dataset.xMax) === t1)",
            [list(PLOTS), t1])

    # the flight's own URL opens it on a reload
    page.reload()
    wait_js(page, "document.querySelector('#review-view').dataset.state === 'ready'")
    assert page.get_attribute("#review-view", "data-flight-id") == str(flight_id)
    wait_js(page, "ids => ids.every(id => Number(document.getElementById(id).dataset.rows) > 10)", list(PLOTS))

    # a flight that is not in the library: said so, nothing plotted
    page.goto(f"{server.url}/#/flights/{flight_id + 100}")
    wait_js(page, "document.querySelector('#review-view').dataset.state === 'error'")
    assert "404" in page.text_content("#review-error")
    assert page.get_attribute("#review-plot-attitude", "data-rows") is None

    # notes and tags edited in the list, persisted
    page.click("#nav-flights")
    wait_js(page, f"document.querySelector(\"{row}\") !== null")
    page.fill(f"{row} input.flight-notes", NOTE)
    page.press(f"{row} input.flight-notes", "Enter")
    wait_js(page, f"document.querySelector(\"{row} input.flight-notes\").dataset.save === 'saved'")
    page.fill(f"{row} input.flight-tags", "sim, circuit ,")
    page.press(f"{row} input.flight-tags", "Enter")
    wait_js(page, f"document.querySelector(\"{row} input.flight-tags\").dataset.save === 'saved'")
    (flight,) = api_flights(server)
    assert flight["notes"] == NOTE and flight["tags"] == ["sim", "circuit"]
    assert page.input_value(f"{row} input.flight-tags") == "sim, circuit"

    # server-side search, sorting by a header
    page.fill("#flights-search", "no such flight anywhere")
    wait_js(page, "document.querySelector('#flights-table').dataset.rows === '0'")
    page.fill("#flights-search", "flutter")
    wait_js(page, "document.querySelector('#flights-table').dataset.rows === '1'")
    page.click("#flights-table th button[data-key='duration']")
    assert page.get_attribute("#flights-table", "data-sort") == "duration:asc"
    page.click("#flights-table th button[data-key='duration']")
    assert page.get_attribute("#flights-table", "data-sort") == "duration:desc"

    # delete: cancelled keeps it, confirmed removes it
    page.click(f"{row} button.flight-delete")
    page.click("#flight-delete-cancel")
    assert len(api_flights(server)) == 1
    page.click(f"{row} button.flight-delete")
    page.click("#flight-delete-confirm")
    wait_js(page, "document.querySelector('#flights-table').dataset.rows === '0'")
    assert api_flights(server) == []

    # the live view is still there
    page.click("#nav-live")
    wait_js(page, "!document.querySelector('#live-view').hidden && document.querySelector('#flights-view').hidden")
