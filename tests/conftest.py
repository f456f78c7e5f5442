"""Shared fixtures: where the project's shared data lives, and a skip when a user's clone has none."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("WINGBEAT_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))
# The review map's tiles from a loopback port that refuses (no test reaches for a tile server beyond this machine:
# the map shows its offline note); a test that wants another sets its own
os.environ.setdefault("WINGBEAT_MAP_TILES_URL", "http://127.0.0.1:9/tiles/{z}/{x}/{y}.png")
# The servers the tests start (in process or not) record their live sessions here, not in the clone's data/
if "WINGBEAT_DATA_DIR" not in os.environ:
    _TEST_DATA = os.environ["WINGBEAT_DATA_DIR"] = tempfile.mkdtemp(prefix="wingbeat-test-data-")


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Remove the test servers' data directory made above."""
    if "_TEST_DATA" in globals():
        shutil.rmtree(_TEST_DATA, ignore_errors=True)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path to ``../shared/data`` (override with WINGBEAT_SHARED_DATA); skips the test when absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found at {SHARED_DATA} (set WINGBEAT_SHARED_DATA to run this test)")
    return SHARED_DATA
