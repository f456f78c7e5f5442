"""Everything that goes into the flight library, one job at a time on one thread (off the link and request
threads): uploads from the browser, each live session's recording as it closes, at start the recordings a
previous run left out, and the re-estimations of flights with other settings (runs).

    intake = LibraryIntake(library, settings.recordings_dir)
    intake.start()                                   # + the recordings a crash or a stop left out
    job = intake.submit(upload_path, name="flight.bin", remove=True)   # an upload: followed by its job
    intake.job(job.id)   # ImportJob(state="importing", progress=0.42, ...) -> "added", flight_id=7
    intake.add_recording(path)                       # the recorder's ``on_closed``
    run = intake.submit_run(7, {"attitude": {"kp": 0.5}})   # kind "run": "running" -> "done", run_id=12
    intake.stop()

A job is "queued", "importing", then "added" (``flight_id``), "duplicate" (``flight_id`` of the flight it
duplicates), "refused" (``message``: what was wrong with the file, named as the user named it) or "failed" (an
error of the station's, e.g. a full disk). The latest ``keep`` jobs are kept. A recording the library refuses
(a session with no vehicle, too short for the estimators) gets a ``<file>.refused`` beside it saying why, so
that it is not tried again at every start; a recording still being written is left for its writer.

A run is computed in the intake's estimation process (:class:`~backend.flights.rerun.RunProcess`: the run's
memory is the child's, not the server's) and stored by this thread. A run job (``kind`` "run", ``flight_id`` the
flight re-estimated) is "queued", "running", then "done"
(``run_id``: :meth:`FlightLibrary.add_run`'s run), "refused" (``message``: settings the flight's log does not
take) or "failed" (the flight is gone, its log unreadable, or the estimators failed: ``message``; a run the
estimators failed on is kept, ``run_id``).
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from backend.flights.library import FlightLibrary, FlightNotFound, ImportRefused, Source
from backend.flights.recorder import recording_open
from backend.flights.rerun import RunProcess
from backend.flights.settings_schema import SettingsError
from backend.link.log_process import default_memory_limit
from backend.link.logs import LogError

log = logging.getLogger(__name__)

REFUSED_SUFFIX = ".refused"  # beside a recording the library refused: the reason
JobState = Literal["queued", "importing", "running", "added", "duplicate", "done", "refused", "failed"]
JobKind = Literal["import", "run"]


@dataclass(slots=True)
class ImportJob:
    """One file on its way into the library, or one re-estimation of a flight (``kind`` "run"; ``source``
    None); module docstring for ``state``; progress 0..1; created, finished: Unix s."""

    id: int
    name: str
    source: Source | None
    state: JobState = "queued"
    progress: float = 0.0
    flight_id: int | None = None
    message: str | None = None
    created: float = field(default_factory=time.time)
    finished: float | None = None
    kind: JobKind = "import"
    run_id: int | None = None

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(slots=True)
class _Work:
    job: ImportJob
    path: Path | None  # the file to import (None for a run)
    remove: bool  # delete ``path`` afterwards (an upload's temporary file)
    overrides: dict[str, Any] | None = None  # a run's settings overrides


class LibraryIntake:
    """The one import and re-estimation worker of a server (module docstring). Thread-safety: every method from
    any thread."""

    def __init__(self, library: FlightLibrary, recordings: Path, keep: int = 64,
                 run_memory: int | None = None) -> None:
        self.library = library
        self.recordings = recordings
        self.keep = keep
        #: the runs' estimation process; run_memory: its bytes of address space (default half the machine's memory)
        self.runs = RunProcess(default_memory_limit() if run_memory is None else run_memory)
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
        return self._enqueue(_Work(job, path, remove))

    def submit_run(self, flight_id: int, overrides: dict[str, Any]) -> ImportJob:
        """Queue a re-estimation of flight ``flight_id`` with the settings ``overrides`` (validate them first:
        :meth:`FlightLibrary.check_overrides`); a copy of its job (kind "run")."""
        job = ImportJob(next(self._ids), f"flight {flight_id}: re-estimation", None, flight_id=flight_id, kind="run")
        return self._enqueue(_Work(job, None, False, overrides))

    def _enqueue(self, work: _Work) -> ImportJob:
        with self._lock:
            self._jobs[work.job.id] = work.job
            while len(self._jobs) > self.keep:
                self._jobs.popitem(last=False)
            snapshot = dataclasses.replace(work.job)
        self._queue.put(work)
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
        self.runs.stop()
        while True:
            try:
                work = self._queue.get_nowait()
            except queue.Empty:
                break
            if work is not None:
                self._finish(work.job, "failed", message=f"the station stopped before this {work.job.kind}",
                             flight_id=work.job.flight_id)
                if work.remove and work.path is not None:
                    work.path.unlink(missing_ok=True)

    # ------------------------------------------------------------------ the worker
    def _run(self) -> None:
        # The estimation process starts (and warms: warm_up) now, not at the first run. This process is not warmed
        # for its imports: an import loads the batch kernels once (~0.5 s of CPU in a read of seconds), and a
        # warm-up here would compete with the requests of a server just started and hold the kernels' memory.
        self.runs.start()
        while (work := self._queue.get()) is not None:
            try:
                if work.path is None:
                    self._estimate(work)
                else:
                    self._import(work)
            finally:
                if work.remove and work.path is not None:
                    work.path.unlink(missing_ok=True)

    def _progress(self, job: ImportJob) -> Callable[[float], None]:
        def progress(fraction: float) -> None:
            with self._lock:
                job.progress = min(max(fraction, 0.0), 1.0)

        return progress

    def _estimate(self, work: _Work) -> None:
        job = work.job
        assert job.flight_id is not None and work.overrides is not None
        with self._lock:
            job.state = "running"
        try:
            run = self.library.add_run(job.flight_id, work.overrides, self._progress(job), self.runs.compute)
        except SettingsError as exc:
            self._finish(job, "refused", job.flight_id, str(exc))
        except (FlightNotFound, LogError) as exc:
            self._finish(job, "failed", job.flight_id, f"flight {job.flight_id} not re-estimated: {exc}")
        except Exception as exc:  # the station's fault (a full disk, a bug)
            log.exception("flight %d could not be re-estimated", job.flight_id)
            self._finish(job, "failed", job.flight_id,
                         f"flight {job.flight_id} not re-estimated: {type(exc).__name__}: {exc}")
        else:
            self._finish(job, run.state, job.flight_id, run.message, run.id)
            log.info("flight %d: run %d %s in %.2f s", job.flight_id, run.id, run.state, run.seconds or 0.0)

    def _import(self, work: _Work) -> None:
        job, path = work.job, work.path
        assert path is not None and job.source is not None
        with self._lock:
            job.state = "importing"
        try:
            result = self.library.import_file(path, job.source, self._progress(job), name=job.name)
        except ImportRefused as exc:
            message = str(exc).replace(str(path), job.name)  # the user's name, not a temporary one
            self._finish(job, "refused", message=message)
            log.info("%s not in the flight library: %s", path, message)
            if job.source == "recorded":
                try:
                    path.with_name(path.name + REFUSED_SUFFIX).write_text(f"{message}\n")
                except OSError as err:  # it is tried (and refused) again at the next start
                    log.warning("cannot mark %s as refused: %s", path, err)
        except Exception as exc:  # the station's fault (a full disk, a bug): a recording is tried again next start
            log.exception("%s could not be added to the flight library", path)
            self._finish(job, "failed", message=f"{job.name}: not imported: {type(exc).__name__}: {exc}")
        else:
            self._finish(job, "duplicate" if result.duplicate else "added", result.flight.id)
            log.info("%s is flight %d%s", path, result.flight.id, " (already in the library)" if result.duplicate
                     else "")

    def _finish(self, job: ImportJob, state: JobState, flight_id: int | None = None,
                message: str | None = None, run_id: int | None = None) -> None:
        with self._lock:
            job.state, job.flight_id, job.message, job.finished = state, flight_id, message, time.time()
            job.run_id = run_id
            if state in ("added", "duplicate", "done"):
                job.progress = 1.0


def warm_up() -> None:
    """Run the analysis once over a few seconds of a still, level vehicle, so that the numba kernels of the
    pipeline and of the comparisons (each loaded from numba's cache, or compiled, at its first call: ~0.5 s of
    CPU in all) and pyarrow's Parquet module are ready before the first re-estimation: the estimation process's
    start (:class:`~backend.flights.rerun.RunProcess`). Never raises."""
    try:
        import numpy as np
        import pyarrow.parquet  # noqa: F401  (the writers' module, imported once here)

        from backend.analysis import analyze_log
        from backend.flights.derived import derived_tables
        from backend.link.logs import FlightLog, StateColumns, VehicleInfo
        from estimators.samples import SensorLog

        def rows(n: int, row: tuple[float, ...]) -> np.ndarray:
            return np.tile(np.asarray(row, dtype=float), (n, 1))

        imu_t, mag_t, baro_t, gps_t, att_t = (np.arange(0.0, 4.0, dt) for dt in (0.005, 0.01, 0.02, 0.2, 0.04))
        lla = (47.0, 8.0, 400.0)
        sensors = SensorLog(imu_t, rows(imu_t.size, (0.0, 0.0, 0.0)), rows(imu_t.size, (0.0, 0.0, -9.80665)), mag_t,
                            rows(mag_t.size, (0.2, 0.0, 0.4)), baro_t, np.full(baro_t.size, 96_000.0),
                            np.full(baro_t.size, 15.0), gps_t, rows(gps_t.size, lla), rows(gps_t.size, (0.0, 0.0, 0.0)),
                            rows(gps_t.size, (1.0, 1.5, 0.3)))
        state = StateColumns(att_t, rows(att_t.size, (1.0, 0.0, 0.0, 0.0)), "ATTITUDE", gps_t, rows(gps_t.size, lla),
                             rows(gps_t.size, (0.0, 0.0, 0.0)), "GLOBAL_POSITION_INT")
        flight = FlightLog(source=Path("warm-up"), format="tlog", compressed=False, sensors=sensors, onboard=state,
                           truth=state, declination=None, params={}, sysids=[1], vehicle=VehicleInfo(1, 1),
                           messages={}, rejected={}, status=[], reboots=[])
        derived_tables(analyze_log(flight))
    except Exception:  # (a warm-up only: the first job compiles what this did not)
        log.exception("the estimators' warm-up failed")


__all__ = ["REFUSED_SUFFIX", "ImportJob", "JobKind", "JobState", "LibraryIntake", "warm_up"]
