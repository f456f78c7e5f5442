"""The Parameters panel and arming in real headless Chromium against ``wingbeat demo``: read the simulated
vehicle's parameters (the progress reaches complete), search them, set one through the set dialog (its
explicit "Set NAME on vehicle N" is the confirmation) and see "confirmed", set an integer one to a fraction and
see "rounded to"; arm behind its confirmation and see the HEARTBEAT confirm it; a forced disarm asks a second
time, and dismissing that second question sends nothing."""

from __future__ import annotations

from playwright.sync_api import TimeoutError as PlaywrightTimeout

from tests.browser.conftest import DemoServer
from tests.browser.test_commands_ui import LIVE_TIMEOUT_MS, RESULT_TIMEOUT_MS, wait_for_log_entry


def wait_for_parameter_list(page) -> str:
    """Wait until the Parameters panel's list is complete and return its progress text; else fail showing it."""
    try:
        page.wait_for_function("document.querySelector('#params-progress').dataset.state === 'complete'",
                               timeout=RESULT_TIMEOUT_MS)
    except PlaywrightTimeout:
        raise AssertionError(f"the parameter list did not complete within {RESULT_TIMEOUT_MS} ms: "
                             f"{page.text_content('#params-progress')!r}") from None
    return page.text_content("#params-progress")


def set_in_dialog(page, name: str, value: str) -> str:
    """Open ``name``'s set dialog from the table, set ``value``, and return the final answer shown."""
    page.fill("#params-search", name)
    page.wait_for_function(f"document.querySelector('#params-table tr[data-name=\"{name}\"]') !== null",
                           timeout=RESULT_TIMEOUT_MS)
    page.click(f"#params-table tr[data-name=\"{name}\"]")
    assert page.is_visible("#param-dialog")
    assert page.text_content("#param-dialog-set") == f"Set {name} on vehicle 1"
    page.fill("#param-dialog-value", value)
    page.click("#param-dialog-set")
    page.wait_for_function("['confirmed', 'rounded', 'refused', 'timed_out', 'error'].includes("
                           "document.querySelector('#param-dialog-result').dataset.state)", timeout=RESULT_TIMEOUT_MS)
    answer = page.text_content("#param-dialog-result")
    page.click("#param-dialog-close")
    return answer


def test_read_search_and_set_parameters_then_arm(demo_server: DemoServer, page) -> None:
    dialogs: list[str] = []

    def on_dialog(dialog) -> None:
        dialogs.append(dialog.message)
        if dialog.message.startswith("FORCE"):
            dialog.dismiss()  # the second, explicit question of a forced command: not this time
        else:
            dialog.accept()

    page.on("dialog", on_dialog)
    page.goto(demo_server.dashboard_url)
    page.wait_for_function("!document.querySelector('#params-controls').disabled", timeout=LIVE_TIMEOUT_MS)
    page.click("#params-refresh")
    progress = wait_for_parameter_list(page)
    assert progress.startswith("complete: ") and progress.split(": ")[1].split(" / ")[0] == \
        progress.split(" / ")[1].split(" ")[0], progress  # received == total

    page.fill("#params-search", "compass_ofs")
    page.wait_for_function("document.querySelectorAll('#params-table tr').length === 3", timeout=RESULT_TIMEOUT_MS)
    assert [r.get_attribute("data-name") for r in page.query_selector_all("#params-table tr")] == [
        "COMPASS_OFS_X", "COMPASS_OFS_Y", "COMPASS_OFS_Z"]

    answer = set_in_dialog(page, "COMPASS_OFS_X", "12.5")
    assert answer == "confirmed: COMPASS_OFS_X = 12.5 (was 0)", answer
    page.wait_for_function("document.querySelector('#params-table tr[data-name=\"COMPASS_OFS_X\"] td:nth-child(2)')"
                           ".textContent === '12.5'", timeout=RESULT_TIMEOUT_MS)
    answer = set_in_dialog(page, "COMPASS_USE", "0.6")
    assert answer == "rounded to 0, not 0.6 (INT8 parameter)", answer
    assert not dialogs  # the dialog's own Set button was the confirmation

    page.click("#arm")
    wait_for_log_entry(page, "HEARTBEAT shows it armed", ["accepted"])
    assert dialogs == ["Arm vehicle 1?\n\nThe motors may start."], dialogs
    page.check("#arm-force")
    page.click("#disarm")  # confirmed once, the FORCE question dismissed: nothing is sent
    assert dialogs[1:] == ["Disarm vehicle 1?\n\nA flying vehicle falls.",
                           "FORCE: disarm vehicle 1 even though it may be flying?"], dialogs
    assert page.locator("#command-log li", has_text="disarm").count() == 0
