"""Debian's Chromium for tests, driven by Playwright (never a browser download): where it is, its flags, and
why it cannot run here."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

CHROMIUM = Path(os.environ.get("WINGBEAT_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run", "--disable-quic"]


def chromium_skip_reason() -> str | None:
    """Why Chromium cannot be driven here, or None."""
    if not CHROMIUM.is_file():
        return f"{CHROMIUM} is absent (`make test` installs Debian's chromium; no browser is downloaded)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the Python package playwright is not installed (pip install -e '.[dev]')"
    return None


@contextmanager
def launched_chromium() -> Iterator[object]:
    """Headless Chromium driven by Playwright (the caller skips first when :func:`chromium_skip_reason` says so)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True)
        try:
            yield b
        finally:
            b.close()
