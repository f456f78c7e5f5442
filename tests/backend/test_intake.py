"""Recordings into the flight library: those a previous run left out at start, each session's as it closes, a
refused one marked with why and not tried again."""

from __future__ import annotations

import os
from pathlib import Path

from backend.flights.intake import REFUSED_SUFFIX, LibraryIntake
from backend.flights.library import FlightLibrary
from backend.flights.recorder import MARKER_SUFFIX
from tests.backend.test_library import write_sim_tlog
from tests.waiting import wait_until


def test_recordings_left_out_are_added_refused_ones_marked_open_ones_left(tmp_path):
    recordings = tmp_path / "recordings"
    recordings.mkdir()
    flight = write_sim_tlog(recordings / "20261216T000000Z_udpin_127.0.0.1_14550.tlog")
    empty = recordings / "20261216T000100Z_udpin_127.0.0.1_14550.tlog"
    empty.write_bytes(b"")  # a session no packet reached
    writing = recordings / "20261216T000200Z_udpin_127.0.0.1_14550.tlog"
    writing.write_bytes(flight.read_bytes()[:4096])
    writing.with_name(writing.name + MARKER_SUFFIX).write_text(str(os.getpid()))  # its writer is alive
    library = FlightLibrary(tmp_path)
    intake = LibraryIntake(library, recordings)
    intake.start()
    try:
        assert wait_until(lambda: empty.with_name(empty.name + REFUSED_SUFFIX).exists() and library.list(), 120.0)
    finally:
        intake.stop()
    [added] = library.list()
    assert added.source == "recorded" and added.file == flight.resolve() and added.duration_s > 80.0
    assert "no such file" not in empty.with_name(empty.name + REFUSED_SUFFIX).read_text()
    assert not writing.with_name(writing.name + REFUSED_SUFFIX).exists()  # not touched while written

    again = LibraryIntake(library, recordings)  # the next start: nothing left to try
    again.start()
    again.stop()
    assert again._queue.empty() and len(library.list()) == 1


def test_a_closed_session_is_added_as_it_closes(tmp_path):
    recordings = tmp_path / "recordings"
    library = FlightLibrary(tmp_path)
    intake = LibraryIntake(library, recordings)
    intake.start()
    path = write_sim_tlog(Path(tmp_path / "session.tlog"))
    intake.add_recording(path)
    intake.stop(timeout=120.0)  # the import under way finishes
    assert [f.file for f in library.list()] == [path.resolve()]
