"""Everything that goes into the flight library, one import at a time on one thread (off the link and request
threads): uploads from the browser, each live session's recording as it closes, and at start the recordings a
previous run left out.

    intake = LibraryIntake(library, settings.recordings_dir)
    intake.start()                                   # + the recordings a crash or a stop left out
    job = intake.submit(upload_path, name="flight.bin", remove=True)   # an upload: followed by its job
    intake.job(job.id)   # ImportJob(state="importing", progress=0.42, ...) -> "added", flight_id=7
    intake.add_recording(path)                       # the recorder's ``on_closed``
    intake.stop()

A job is "queued", "importing", then "added" (``flight_id``), "duplicate" (``flight_id`` of the flight it
duplicates), "refused" (``message``: what was wrong with the file, named as the user named it) or "failed" (an
error of the station's, e.g. a full disk). The latest ``keep`` jobs are kept. A recording the library refuses
(a session with no vehicle, too short for the estimators) gets a ``<file>.refused`` beside it saying why, so
that it is not tried again at every start; a recording still being written is left for its writer.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import queue
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from backend.flights.library import FlightLibrary, ImportRefused, Source
from backend.flights.recorder import recording_open

log = logging.getLogger(__name__)

REFUSED_SUFFIX = ".refused"  # beside a recording the library refused: the reason
JobState = Literal["queued", "importing", "added", "duplicate", "refused", "failed"]


@dataclass(slots=True)
class ImportJob:
    """One file on its way into the library (module docstring for ``state``); progress 0..1; created,
    finished: Unix s."""

    id: int
    name: str
    source: Source
    state: JobState = "queued"
    progress: float = 0.0
    flight_id: int | None = None
    message: str | None = None
    created: float = field(default_factory=time.time)
    finished: float | None = None

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(slots=True)
class _Work:
    job: ImportJob
    path: Path
    remove: bool  # delete ``path`` afterwards (an upload's temporary file)


class LibraryIntake:
    """The one import worker of a server (module docstring). Thread-safety: every method from any thread."""

    def __init__(self, library: FlightLibrary, recordings: Path, keep: int = 64) -> None:
        self.library = library
        self.recordings = recordings
        self.keep = keep
        self._queue: queue.SimpleQueue[_Work | None] = queue.SimpleQueue()
        self._jobs: OrderedDict[int, ImportJob] = OrderedDict()
        self._ids = itertools.count(1)
        self._lock = threading.Lock()  # guards _jobs and every job's fields
        self._thread = threading.Thread(target=self._run, name="library-intake", daemon=True)

    def start(self) -> None:
        """Start the worker; queue every recording not in the library, not refused before and not being written."""
        self._thread.start()
        if not self.recordings.is_dir():
            return
        known = {flight.file.resolve() for flight in self.library.list()}
        for path in sorted(self.recordings.glob("*.tlog")):
            refused = path.with_name(path.name + REFUSED_SUFFIX)
            if path.resolve() not in known and not refused.exists() and not recording_open(path):
                self.add_recording(path)

    def submit(self, path: Path, source: Source = "imported", name: str | None = None,
               remove: bool = False) -> ImportJob:
        """Queue ``path`` for import (``name``: what the user calls it, by default its file name; ``remove``:
        delete ``path`` once done, as for an upload's temporary copy); a copy of its job."""
        job = ImportJob(next(self._ids), name or path.name, source)
        with self._lock:
            self._jobs[job.id] = job
            while len(self._jobs) > self.keep:
                self._jobs.popitem(last=False)
            snapshot = dataclasses.replace(job)
        self._queue.put(_Work(job, path, remove))
        return snapshot

    def add_recording(self, path: Path) -> None:
        """Queue a closed recording of a live session (source "recorded")."""
        self.submit(path, "recorded")

    def job(self, job_id: int) -> ImportJob | None:
        """A copy of job ``job_id`` (None when unknown or forgotten)."""
        with self._lock:
            job = self._jobs.get(job_id)
            return None if job is None else dataclasses.replace(job)

    def jobs(self) -> list[ImportJob]:
        """Copies of the jobs kept, newest first."""
        with self._lock:
            return [dataclasses.replace(j) for j in reversed(self._jobs.values())]

    def stop(self, timeout: float = 10.0) -> None:
        """Let the import under way finish (up to ``timeout`` s); recordings still queued wait for the next start,
        uploads still queued are dropped (their jobs say so)."""
        self._queue.put(None)
        if self._thread.is_alive():
            self._thread.join(timeout)
        while True:
            try:
                work = self._queue.get_nowait()
            except queue.Empty:
                break
            if work is not None:
                self._finish(work.job, "failed", message="the station stopped before this import")
                if work.remove:
                    work.path.unlink(missing_ok=True)

    # ------------------------------------------------------------------ the worker
    def _run(self) -> None:
        while (work := self._queue.get()) is not None:
            try:
                self._import(work)
            finally:
                if work.remove:
                    work.path.unlink(missing_ok=True)

    def _import(self, work: _Work) -> None:
        job, path = work.job, work.path
        with self._lock:
            job.state = "importing"

        def progress(fraction: float) -> None:
            with self._lock:
                job.progress = min(max(fraction, 0.0), 1.0)

        try:
            result = self.library.import_file(path, job.source, progress, name=job.name)
        except ImportRefused as exc:
            message = str(exc).replace(str(path), job.name)  # the user's name, not a temporary one
            self._finish(job, "refused", message=message)
            log.info("%s not in the flight library: %s", path, message)
            if job.source == "recorded":
                try:
                    path.with_name(path.name + REFUSED_SUFFIX).write_text(f"{message}\n")
                except OSError:
                    pass
        except Exception as exc:  # the station's fault (a full disk, a bug): a recording is tried again next start
            log.exception("%s could not be added to the flight library", path)
            self._finish(job, "failed", message=f"{job.name}: not imported: {type(exc).__name__}: {exc}")
        else:
            self._finish(job, "duplicate" if result.duplicate else "added", result.flight.id)
            log.info("%s is flight %d%s", path, result.flight.id, " (already in the library)" if result.duplicate
                     else "")

    def _finish(self, job: ImportJob, state: JobState, flight_id: int | None = None,
                message: str | None = None) -> None:
        with self._lock:
            job.state, job.flight_id, job.message, job.finished = state, flight_id, message, time.time()
            if state in ("added", "duplicate"):
                job.progress = 1.0


__all__ = ["REFUSED_SUFFIX", "ImportJob", "JobState", "LibraryIntake"]
