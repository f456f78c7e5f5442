"""Benchmarks run by ``make bench``: each prints its figures with ratios against anchors run alongside."""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def shared_data() -> Path | None:
    """``../shared/data`` beside the repository (or $WINGBEAT_SHARED_DATA), None when absent."""
    path = Path(os.environ.get("WINGBEAT_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))
    return path if path.is_dir() else None
