"""Browser-test fixtures: the built dashboard, a ``wingbeat demo`` server on a free port (a bounded
subprocess, killed at the end) and Debian's Chromium driven by Python Playwright (never a browser
download: ``executable_path=/usr/bin/chromium``).

Every test here skips, with the reason, when Chromium, Playwright or the dashboard build is absent;
``make test`` installs Chromium and builds the dashboard first, so CI runs these tests.
"""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest

from tests.chromium import chromium_skip_reason, launched_chromium
from tests.servers import ARTIFACTS, REPO_ROOT, DemoServer, ServeServer, free_tcp_port, free_udp_port

__all__ = ["ARTIFACTS", "DemoServer", "ServeServer", "free_tcp_port", "free_udp_port"]

DASHBOARD_INDEX = REPO_ROOT / "frontend" / "dist" / "index.html"


def skip_reason() -> str | None:
    """Why the browser tests cannot run here, or None."""
    if (reason := chromium_skip_reason()) is not None:
        return reason
    if not DASHBOARD_INDEX.is_file():
        return f"{DASHBOARD_INDEX} is not built (`make test` or `npm ci && npm run build` in frontend/)"
    return None


@pytest.fixture(scope="session", autouse=True)
def _browser_prerequisites() -> None:
    """Skip every browser test, with the reason, when Chromium, Playwright or the build is missing."""
    reason = skip_reason()
    if reason is not None:
        pytest.skip(reason)


@pytest.fixture(scope="module")
def demo_server() -> Iterator[DemoServer]:
    server = DemoServer(free_tcp_port())
    server.start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def server(tmp_path_factory) -> Iterator[ServeServer]:
    """``wingbeat serve`` with a flight library of its own (WINGBEAT_DATA_DIR), for the Flights view's tests."""
    data = tmp_path_factory.mktemp("data")
    server = ServeServer(free_tcp_port(), tmp_path_factory.mktemp("logs"), {"WINGBEAT_DATA_DIR": str(data)})
    server.start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    with launched_chromium() as b:
        yield b


SCENE_CANVAS = "canvas[data-engine^='three.js']"
"""The canvas a viser page draws its 3D scene on (three.js marks it). Not the page's first canvas: viser lays
out another, empty one before it, whose box is at times a 13 px strip."""

SCENE_STUB = "<!doctype html><title>scene left out</title><p>the 3D scene is left out of this test</p>"
SCENES = r"viser(-review)?"
"""The scenes' URL prefixes (a regular expression): the live scene's ``viser``, the review's ``viser-review``."""


def stub_scene(page: object, prefix: str) -> None:
    """Answer the pages under ``/<prefix>/`` (a regular expression, e.g. ``viser``: the live scene only) with
    ``SCENE_STUB``."""
    page.route(re.compile(rf".*/{prefix}(/.*)?$"),  # type: ignore[attr-defined]
               lambda route: route.fulfill(status=200, content_type="text/html", body=SCENE_STUB))


@pytest.fixture
def page(browser: object, request: pytest.FixtureRequest) -> Iterator[object]:
    """A fresh page. Unless the test is marked ``scene``, the 3D scenes (/viser/ the live one, /viser-review/
    the flight review's) are answered by a stub: viser draws by software WebGL here (SwiftShader), on the
    same renderer thread as the dashboard (same origin), and on a loaded 2-core machine that starves the page
    of the tests of its panels for tens of seconds. A ``scene`` test may stub the one it does not need with
    :func:`stub_scene`."""
    context = browser.new_context(viewport={"width": 1280, "height": 1400})  # type: ignore[attr-defined]
    pg = context.new_page()
    if request.node.get_closest_marker("scene") is None:
        stub_scene(pg, SCENES)
    try:
        yield pg
    finally:
        context.close()

