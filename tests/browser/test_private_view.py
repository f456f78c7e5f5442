"""A private view (WINGBEAT_PRIVATE_VIEW; the default beyond loopback) in real headless Chromium against
``wingbeat serve``: without the token only the dashboard's own files are served; opened with the URL the
server printed, the dashboard streams (its WebSocket carries the viewing cookie, as no header can be set
on a browser's WebSocket) and shows viser's scene (its iframe, refused before the cookie was set, is
loaded again with it)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.browser.conftest import ServeServer, free_tcp_port

UI_TIMEOUT_MS = 45_000


@pytest.fixture(scope="module")
def private_server(tmp_path_factory) -> Iterator[ServeServer]:
    logs: Path = tmp_path_factory.mktemp("logs")
    server = ServeServer(free_tcp_port(), logs, {"WINGBEAT_PRIVATE_VIEW": "true"})
    server.start()
    try:
        yield server
    finally:
        server.stop()


def test_without_the_token_nothing_but_the_dashboards_files(private_server: ServeServer, page) -> None:
    assert private_server.status("/") == 200
    assert private_server.status("/api/health") == 401 and private_server.status("/viser/") == 401
    page.goto(private_server.url + "/")
    page.wait_for_function("document.querySelector('#ws-state').dataset.state === 'closed'", timeout=UI_TIMEOUT_MS)


@pytest.mark.scene
def test_the_printed_url_opens_a_private_view(private_server: ServeServer, page) -> None:
    page.goto(private_server.dashboard_url)
    page.wait_for_function("document.querySelector('#ws-state').dataset.state === 'open'", timeout=UI_TIMEOUT_MS)
    page.wait_for_function("document.querySelector('#scene').contentDocument?.title === 'Viser'",
                           timeout=UI_TIMEOUT_MS)  # viser's page, not the problem body of the first load
    assert page.url == private_server.url + "/"
