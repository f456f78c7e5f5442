"""Temporary and partial files that say which process made them, so that a later start removes the stale ones.

    path = scratch_path(temp_dir, ".tlog")      # temp_dir/wingbeat-<pid>-<random>.tlog (temp_dir created)
    part = scratch_path(log_dir, ".part", hidden=True)   # log_dir/.wingbeat-<pid>-<random>.part
    remove_stale(temp_dir)                      # removes those of processes no longer running

The name carries the process id of its maker: :func:`remove_stale` removes only the files of processes that
are gone (a server killed while it unpacked a log, a reader process killed when its log was replaced), never
those of a process still running (another server, a CLI reading a log on the same machine). A process id
reused by a new process keeps its old files until that process is gone too.
"""

from __future__ import annotations

import os
import re
import secrets
import tempfile
from pathlib import Path

PREFIX = "wingbeat-"
TEMP_DIR_NAME = "wingbeat-tmp"
NAME_PATTERN = re.compile(r"^\.?" + re.escape(PREFIX) + r"(\d+)-[0-9a-f]+")


def default_temp_dir() -> Path:
    """The one directory of the station's temporary files: ``wingbeat-tmp`` in the system's temp directory."""
    return Path(tempfile.gettempdir()) / TEMP_DIR_NAME


def scratch_path(directory: Path, suffix: str = "", hidden: bool = False) -> Path:
    """A fresh file name in ``directory`` (created when missing) that names this process as its maker:
    ``[.]wingbeat-<pid>-<16 hex><suffix>``. The file itself is not created."""
    directory.mkdir(parents=True, exist_ok=True)
    return directory / f"{'.' if hidden else ''}{PREFIX}{os.getpid()}-{secrets.token_hex(8)}{suffix}"


def process_running(pid: int) -> bool:
    """Whether process ``pid`` exists (another user's counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale(directory: Path) -> list[Path]:
    """Remove the files of ``directory`` named by :func:`scratch_path` whose process is no longer running;
    the paths removed (none when the directory does not exist)."""
    if not directory.is_dir():
        return []
    removed = []
    for entry in os.scandir(directory):
        match = NAME_PATTERN.match(entry.name)
        if match is not None and entry.is_file(follow_symlinks=False) and not process_running(int(match.group(1))):
            Path(entry.path).unlink(missing_ok=True)
            removed.append(Path(entry.path))
    return removed


__all__ = ["PREFIX", "default_temp_dir", "process_running", "remove_stale", "scratch_path"]
