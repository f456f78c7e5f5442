"""The Commands panel in real headless Chromium against ``wingbeat demo``: set a flight mode behind its
confirmation (naming the vehicle) and see the log say accepted (and the vehicle panel show it), a mode the
vehicle's own list (AVAILABLE_MODES) names, the simulator flying it, and a calibration behind its confirmation dialog
(dismissed: nothing sent; accepted: refused by the station, since the demo vehicle flies armed)."""

from __future__ import annotations

import numpy as np
from playwright.sync_api import TimeoutError as PlaywrightTimeout

from tests.browser.conftest import DemoServer
from tests.waiting import wait_until

LIVE_TIMEOUT_MS = 45_000  # the simulated vehicle needs a few s to be heard
RESULT_TIMEOUT_MS = 60_000  # a command's final state (a deadline, not a timing assertion; a loaded machine)


def wait_for_log_entry(page, what: str, states: list[str]) -> None:
    """Wait until some #command-log entry names ``what`` and is in one of ``states``; else fail showing the log."""
    try:
        page.wait_for_function(f"[...document.querySelectorAll('#command-log li')].some(li => li.textContent"
                               f".includes({what!r}) && {states!r}.includes(li.dataset.state))",
                               timeout=RESULT_TIMEOUT_MS)
    except PlaywrightTimeout:
        log = page.eval_on_selector_all("#command-log li", "lis => lis.map(li => [li.dataset.state, li.textContent])")
        raise AssertionError(f"no command-log entry {what!r} in {states} within {RESULT_TIMEOUT_MS} ms: {log}") \
            from None


def test_set_mode_and_calibrate_from_the_dashboard(demo_server: DemoServer, page) -> None:
    answers: list[bool] = [False, True]  # the first calibration's confirmation is dismissed, the second accepted
    dialogs: list[str] = []
    mode_dialogs: list[str] = []

    def on_dialog(dialog) -> None:
        if dialog.message.startswith("Set vehicle"):
            mode_dialogs.append(dialog.message)
            dialog.accept()
            return
        dialogs.append(dialog.message)
        if answers.pop(0):
            dialog.accept()
        else:
            dialog.dismiss()

    page.on("dialog", on_dialog)
    page.goto(demo_server.dashboard_url)
    page.wait_for_function("document.querySelector('#link-state').textContent === 'up'", timeout=LIVE_TIMEOUT_MS)
    page.wait_for_function("!document.querySelector('#commands-controls').disabled"
                           " && document.querySelectorAll('#mode-select option').length > 3", timeout=LIVE_TIMEOUT_MS)
    assert page.get_attribute("#mode-select", "data-family") == "ArduPlane"

    page.select_option("#mode-select", "LOITER")
    page.click("#mode-set")
    wait_for_log_entry(page, "mode LOITER", ["accepted"])
    wait_for_log_entry(page, "HEARTBEAT shows LOITER (12)", ["accepted"])
    page.wait_for_function("document.querySelector('#mode').textContent.startsWith('LOITER')",
                           timeout=RESULT_TIMEOUT_MS)
    assert "sent" in page.text_content("#command-error")
    assert mode_dialogs[0].startswith("Set vehicle 1 to LOITER?"), mode_dialogs
    assert page.text_content("#command-target") == "to vehicle 1"

    # the names come from the vehicle's own list (AVAILABLE_MODES), which has no FBWA (ArduPlane's, not flown here)
    page.wait_for_function("document.querySelector('#mode-select').dataset.source === 'vehicle'",
                           timeout=RESULT_TIMEOUT_MS)
    names = page.eval_on_selector_all("#mode-select option", "os => os.map(o => o.value)")
    assert "AUTOLAND" in names and "FBWA" not in names, names
    page.wait_for_function("document.querySelector('#mode-source').textContent"
                           " === 'LOITER now; names from the vehicle'", timeout=RESULT_TIMEOUT_MS)
    # and the simulator flies it: once in the air it leaves the circuit's script for a loiter circle
    sim = "fetch('/api/sim').then(r => r.json())"
    assert wait_until(lambda: page.evaluate(sim)["activity"] == "LOITER", RESULT_TIMEOUT_MS / 1000.0), \
        page.evaluate(sim)
    # seen as the dashboard sees it: the station's own estimate of the track (GET /api/trajectory, "ours", NED m)
    # from the moment the simulator flies LOITER
    cursor = [page.evaluate("fetch('/api/trajectory?limit=1').then(r => r.json())")["total"]]  # rows of every kind
    track: list[list[float]] = []

    def circled() -> bool:
        points = page.evaluate(f"fetch('/api/trajectory?cursor={cursor[0]}').then(r => r.json())")
        cursor[0] = points["next_cursor"]
        track.extend(p[:2] for p in points["points"]["ours"]["ned"])
        if len(track) < 3:
            return False
        step = np.diff(np.array(track), axis=0)
        step = step[np.hypot(step[:, 0], step[:, 1]) > 0.5]  # moved: a track direction
        turned = np.degrees(np.abs(np.diff(np.unwrap(np.arctan2(step[:, 1], step[:, 0]))).sum())) if len(step) else 0.0
        span = np.ptp(np.array(track), axis=0)
        return bool(turned >= 360.0 and span.max() < 2.0 * 25.0 + 15.0)  # a full turn inside a loiter's circle

    assert wait_until(circled, RESULT_TIMEOUT_MS / 1000.0), track[-5:]  # the circuit's full turn spans 158 m

    # the demo's vehicle waits on the ground, disarmed, for its first seconds: the refusal below needs it flying
    page.wait_for_function("document.querySelector('#armed').textContent === 'ARMED'", timeout=RESULT_TIMEOUT_MS)
    page.click("#cal-gyro")  # dismissed: nothing is sent
    page.click("#cal-gyro")  # accepted: the demo vehicle flies (armed), so the station refuses it with the reason
    page.wait_for_function("document.querySelector('#command-error').dataset.kind === 'error'"
                           " && document.querySelector('#command-error').textContent.startsWith('409')",
                           timeout=RESULT_TIMEOUT_MS)
    assert "is armed" in page.text_content("#command-error") and "disarm" in page.text_content("#command-error")
    assert len(dialogs) == 2 and all("still and disarmed" in d for d in dialogs), dialogs
    assert page.locator("#command-log li", has_text="calibrate gyro").count() == 0  # nothing reached the vehicle
    assert page.locator("#mag-cal-progress").count() == 1 and page.locator("#cal-mag-cancel").is_enabled()
