"""The review's re-estimation in real headless Chromium against ``wingbeat serve`` with its own flight library:
import the simulated flight, open it, see the settings form generated from GET /api/estimator-settings and
run 0 alone in the runs and comparison tables; change one attitude gain, re-run, follow the job to "done" and
see the second row in the comparison table (its settings: only the changed gain); a negative gain: the
server's own per-field message beside that input, and no run added."""

from __future__ import annotations

import json
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from tests.browser.conftest import ServeServer
from tests.browser.test_flights_ui import dataset, import_file, sim_tlog, wait_js  # noqa: F401 (fixture)

KP = "#reestimate-fields input[data-path='attitude.kp']"
KP_ERROR = "#reestimate-fields .field-error[data-field='attitude.kp']"


def api(server: ServeServer, method: str, path: str, body: dict | None = None) -> tuple[int, object]:
    token = urllib.parse.parse_qs(urllib.parse.urlsplit(server.dashboard_url).query)["token"][0]
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(f"{server.url}{path}", data=data, method=method,
                                 headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=30) as resp:
            return resp.status, json.load(resp)
    except urllib.error.HTTPError as exc:
        return exc.code, json.load(exc)


def test_change_gain_rerun_compare(server: ServeServer, page, sim_tlog: Path) -> None:  # noqa: F811
    page.goto(server.dashboard_url)
    page.click("#nav-flights")
    wait_js(page, "document.querySelector('#flights-table').dataset.rows === '0'")
    flight_id = int(import_file(page, sim_tlog, "added")["flightId"])
    page.goto(f"{server.url}/#/flights/{flight_id}")
    wait_js(page, "document.querySelector('#review-view').dataset.state === 'ready'")

    # the form, from the schema: grouped, the flight's defaults shown; run 0 alone in both tables
    wait_js(page, "document.querySelector('#reestimate-form').dataset.state === 'ready'")
    _, schema = api(server, "GET", f"/api/estimator-settings?flight={flight_id}")
    kp_default = schema["fields"]["attitude"]["fields"]["kp"]["default"]
    assert float(page.input_value(KP)) == kp_default
    assert page.get_attribute(KP, "placeholder") is not None
    assert page.locator("#reestimate-fields fieldset[data-group='attitude']").count() == 1
    if schema["fields"]["periodic"].get("optional"):
        assert page.locator("#reestimate-fields input.group-on[data-path='periodic']").count() == 1
    wait_js(page, "document.querySelector('#reestimate-compare').dataset.runs === '1'")
    assert page.get_attribute("#reestimate-runs", "data-rows") == "1"

    # a bad value: the server's own message beside the input, nothing run
    status, problem = api(server, "POST", f"/api/flights/{flight_id}/runs", {"settings": {"attitude": {"kp": -1}}})
    assert status == 422
    (expected,) = [p["message"] for p in problem["detail"] if p["field"] == "attitude.kp"]
    page.fill(KP, "-1")
    page.click("#reestimate-run")
    wait_js(page, "document.querySelector('#reestimate-form').dataset.state === 'invalid'")
    assert page.text_content(KP_ERROR) == expected
    assert page.get_attribute(KP, "aria-invalid") == "true"
    assert page.get_attribute("#reestimate-status", "data-state") == "invalid"
    _, runs = api(server, "GET", f"/api/flights/{flight_id}/runs")
    assert len(runs) == 1

    # one gain changed: re-run, followed to "done", the second run in the comparison table
    new_kp = kp_default / 2
    page.fill(KP, str(new_kp))
    page.click("#reestimate-run")
    wait_js(page, "['done', 'failed', 'error'].includes(document.querySelector('#reestimate-status').dataset.state)")
    assert page.get_attribute("#reestimate-status", "data-state") == "done", page.text_content("#reestimate-status")
    assert page.text_content(KP_ERROR) == ""
    run_id = int(dataset(page, "#reestimate-status")["runId"])
    wait_js(page, "document.querySelector('#reestimate-compare').dataset.runs === '2'")
    assert page.locator(f"#reestimate-compare tr[data-run='{run_id}']").count() == 1
    assert page.get_attribute("#reestimate-runs", "data-rows") == "2"
    _, runs = api(server, "GET", f"/api/flights/{flight_id}/runs")
    (run,) = [r for r in runs if r["id"] == run_id]
    assert run["settings"] == {"attitude": {"kp": new_kp}}  # only the changed field was sent
    # its metrics are in its row (RMSE against onboard)
    cells = page.locator(f"#reestimate-compare tr[data-run='{run_id}'] td[data-col^='vs_onboard']")
    assert cells.count() > 0 and any(t != "-" for t in cells.all_text_contents())
