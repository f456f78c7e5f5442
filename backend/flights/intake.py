"""The station's recordings into the flight library, one at a time, off the link and request threads.

    intake = RecordingIntake(library, settings.recordings_dir)
    intake.start()            # the recordings a previous run left out: a crash's, or one closed as it stopped
    intake.add(path)          # a session's recording as it closes (the recorder's ``on_closed``)
    intake.stop()

A recording the library refuses (a session with no vehicle, too short for the estimators) gets a
``<file>.refused`` beside it saying why, so that it is not tried again at every start; a recording still
being written (its marker's process alive) is left for its writer.
"""

from __future__ import annotations

import logging
import queue
import threading
from pathlib import Path

from backend.flights.library import FlightLibrary, ImportRefused
from backend.flights.recorder import recording_open

log = logging.getLogger(__name__)

REFUSED_SUFFIX = ".refused"  # beside a recording the library refused: the reason


class RecordingIntake:
    """Imports recordings of ``directory`` into ``library`` on its own thread (module docstring)."""

    def __init__(self, library: FlightLibrary, directory: Path) -> None:
        self.library = library
        self.directory = directory
        self._queue: queue.SimpleQueue[Path | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="recording-intake", daemon=True)

    def start(self) -> None:
        """Start the thread; queue every recording of the directory not in the library, not refused before and
        not being written."""
        self._thread.start()
        if not self.directory.is_dir():
            return
        known = {flight.file.resolve() for flight in self.library.list()}
        for path in sorted(self.directory.glob("*.tlog")):
            refused = path.with_name(path.name + REFUSED_SUFFIX)
            if path.resolve() not in known and not refused.exists() and not recording_open(path):
                self.add(path)

    def add(self, path: Path) -> None:
        """Queue a closed recording (any thread)."""
        self._queue.put(path)

    def stop(self, timeout: float = 10.0) -> None:
        """Let the import under way finish (up to ``timeout`` s); those still queued wait for the next start."""
        self._queue.put(None)
        if self._thread.is_alive():
            self._thread.join(timeout)

    def _run(self) -> None:
        while (path := self._queue.get()) is not None:
            try:
                result = self.library.add_recording(path)
            except ImportRefused as exc:
                log.info("recording %s not in the flight library: %s", path, exc)
                try:
                    path.with_name(path.name + REFUSED_SUFFIX).write_text(f"{exc}\n")
                except OSError:
                    pass
            except Exception:  # a bug or a full disk: logged; the recording is tried again at the next start
                log.exception("recording %s could not be added to the flight library", path)
            else:
                log.info("recording %s is flight %d%s", path, result.flight.id,
                         " (already in the library)" if result.duplicate else "")


__all__ = ["REFUSED_SUFFIX", "RecordingIntake"]
