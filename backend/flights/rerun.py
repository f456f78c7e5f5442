"""A re-estimation computed apart from the library: the run's tables and metrics from a flight's decoded log.

    output = compute_run(pack_stored_log(folder), overrides, name=flight.file)   # the bytes shipped to a worker
    run = library.store_run(7, overrides, output, started)                       # where the library is
    output = compute_run(library.stored_log_dir(7), overrides, out_dir=spool)    # or on the library's host

:func:`compute_run` is the one per-flight function of every re-estimation: the server's (in its estimation
process, :class:`RunProcess`), the fleet's process pool's and Ray's (:mod:`backend.flights.reanalyze`). It opens
no database and writes no file, so it runs on any host with this program installed: it reads the decoded log it
is given - a stored log's folder (memory-mapped, :func:`~backend.flights.stored_log.read_stored_log`), the bytes
of :func:`~backend.flights.stored_log.pack_stored_log`, or a FlightLog in memory - estimates it with the
vehicle's settings (:func:`~backend.analysis.settings_for`) changed by the overrides, and returns a
:class:`RunOutput`: the run's tables as Parquet files in bytes (``states.parquet`` and the derived tables of
:mod:`backend.flights.derived`: the columns the import writes; or, on the library's host, those files written
into a folder the caller names, which the library renames into place) and its metrics (``metrics.json``:
:func:`~backend.analysis.analyze_log`'s, with ``run_timing_s`` - read, estimate, encode, s - and
``run_worker``: the host, process id and peak resident memory (MB) of the process that computed it).

A run's tables are kept lighter than the import's (:func:`narrowed`): every float column is float32 except the
times (``t``: float64, microseconds over days) and the GPS latitudes and longitudes (float64: float32 would
round them to ~1 m). float32's 24-bit significand keeps a quaternion component to 6e-8 (an attitude to ~1e-5
deg), a position or height to 6e-8 of its value (6 um at 100 m, 0.6 mm at 10 km), a velocity, bias, NIS or
wingbeat figure to 7 significant digits: far below what the estimates themselves resolve, and the metrics are
computed before, in float64. The files are LZ4-compressed (``RUN_COMPRESSION``; the import's are zstd, written
once and read often): for an hour at 200 Hz the states take half the bytes (45 vs 86-90 MB) and ~0.6x the time of
float64 zstd to encode (0.40 vs 0.67 s, one loaded 2-core run of both). The states are encoded while a
second thread derives the other tables and encodes them (pyarrow releases the GIL); text columns (the height
source, the innovations' component) go from their integer codes (:class:`~backend.tables.CodedText`).
:meth:`FlightLibrary.store_run <backend.flights.library.FlightLibrary.store_run>` writes them and the run's row.

:class:`RunProcess` keeps one child process for the server's re-estimations, started with the server and warmed
(the estimators' kernels loaded), so that a run's ~1 GB of tracks, references and encodings is the child's,
never the server's; the child's address space is bounded (RLIMIT_AS), and a child that dies (over its bound) is
replaced for the next run.

What a run's settings do not change is not done again, nor kept twice. Given the flight's folder
(``flight_dir``: the library's runs), a run leaves out the tables and columns that are the flight's - the GPS
fixes, and at the flight's own times the onboard and truth references (``onboard_*`` states columns,
``truth.parquet``) - and says so (``RunOutput.shared_tables``, ``shared_columns``; kept as ``shared.json``:
:mod:`backend.flights.run_tables`). The estimation process keeps the last flight's mapped log and sampled
references between runs (:class:`RunCache`): a second run of a flight neither maps its log nor samples its
references again.
"""

from __future__ import annotations

import multiprocessing
import os
import resource
import socket
import threading
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from backend.analysis import Analysis, References, analyze_log, settings_for
from backend.config import MIB
from backend.flights.derived import derived_tables
from backend.flights.settings_schema import settings_from
from backend.flights.stored_log import INDEX_NAME, read_stored_log, unpack_stored_log
from backend.link.logs import FlightLog
from backend.tables import parquet_bytes, write_parquet

RunSource = Path | bytes | FlightLog
"""What a run is computed from: a stored log's folder, the bytes of ``pack_stored_log``, or the log itself."""
RUN_COMPRESSION = "lz4"  # Parquet codec of a run's tables (the import's are zstd: written once, read often)
WIDE_COLUMNS = frozenset({"t", "lat_deg", "lon_deg"})  # a run's float64 columns kept float64 (the others: float32)
NARROW_CHUNK = 131_072  # rows of every column cast to float32 at a time (narrowed)


class RunSourceError(ValueError):
    """A source that holds no usable decoded log (a store cut short, of another version, bytes of something else)."""


@dataclass(frozen=True, slots=True)
class RunOutput:
    """A computed run. tables: file name (``states.parquet``, ``gps.parquet``, ...) -> the Parquet file's bytes
    (empty when they were written into the caller's folder); written: the names of the tables written there;
    metrics: its ``metrics.json`` (None when it failed); failed: why the estimators failed on it (None when
    done); shared_tables, shared_columns: the derived tables and states columns left out because they are the
    flight's (:mod:`backend.flights.run_tables`; none unless ``compute_run`` was given the flight's folder)."""

    tables: dict[str, bytes]
    written: tuple[str, ...]
    metrics: dict[str, Any] | None
    failed: str | None
    shared_tables: tuple[str, ...] = ()
    shared_columns: tuple[str, ...] = ()


class RunCache:
    """What a process that computes runs one after another keeps of the last flight (one at a time): its stored
    log (mapped once), the references of its last analysis (``Analysis.references``: sampled once while the runs'
    times stay the same) and the times of the flight's own states table (run 0's, read once). A run of another
    flight, or of a store rebuilt since, replaces them. Not thread-safe: one run at a time."""

    def __init__(self) -> None:
        self._key: tuple[str, int, int] | None = None
        self.log: FlightLog | None = None
        self.references: References | None = None
        self.flight_t: dict[Path, np.ndarray] = {}

    def log_of(self, folder: Path) -> FlightLog:
        """The log stored in ``folder`` (:func:`_log_of`), mapped at the first run of it; a new folder, or one
        whose index changed, drops what was kept."""
        index = (Path(folder) / INDEX_NAME).resolve()
        try:
            stat = index.stat()
            key = (str(index), stat.st_ino, stat.st_mtime_ns)
        except OSError:
            key = None
        if key is None or key != self._key or self.log is None:
            self._key, self.log, self.references, self.flight_t = None, None, None, {}
            self.log = _log_of(Path(folder))
            self._key = key
        return self.log

    def times_of(self, flight_dir: Path) -> np.ndarray | None:
        """The times (s) of the flight's states table in ``flight_dir`` (None without one)."""
        if flight_dir not in self.flight_t:
            times = _flight_times(flight_dir)
            if times is None:
                return None
            self.flight_t[flight_dir] = times
        return self.flight_t[flight_dir]


def _log_of(source: RunSource) -> FlightLog:
    if isinstance(source, FlightLog):
        return source
    if isinstance(source, bytes | bytearray | memoryview):
        log = unpack_stored_log(bytes(source))
        what = "the bytes shipped"
    else:
        log = read_stored_log(Path(source))
        what = str(source)
    if log is None:
        raise RunSourceError(f"{what}: not a usable stored log (cut short, of another version, or not one)")
    return log


def narrowed(table: dict[str, Any]) -> dict[str, Any]:
    """A run's table as it is kept: every float64 column as float32 but the times and the latitudes and longitudes
    (``WIDE_COLUMNS``), which keep float64 (module docstring: the precision this keeps). The float32 columns are
    rows of one array, filled ``NARROW_CHUNK`` rows of every column at a time: the states' columns are strided
    views of (N, 3) and (N, 4) blocks, whose rows then stay in cache (an hour at 200 Hz: ~20 ms, not ~75 ms a
    column at a time)."""
    names = [name for name, values in table.items()
             if isinstance(values, np.ndarray) and values.dtype == np.float64 and name not in WIDE_COLUMNS]
    lengths = {table[name].shape[0] for name in names}
    if len(lengths) > 1:
        raise ValueError(f"columns differ in length: {sorted(lengths)}")
    rows = lengths.pop() if lengths else 0
    out = np.empty((len(names), rows), dtype=np.float32)
    for lo in range(0, rows, NARROW_CHUNK):
        for k, name in enumerate(names):
            out[k, lo:lo + NARROW_CHUNK] = table[name][lo:lo + NARROW_CHUNK]
    cast = dict(zip(names, out, strict=True))
    return {name: cast.get(name, values) for name, values in table.items()}


def _encoded(analysis: Analysis, shared: tuple[tuple[str, ...], tuple[str, ...]],
             out_dir: Path | None) -> tuple[dict[str, bytes], tuple[str, ...]]:
    """The run's tables as Parquet files, less what it shares with the flight (``shared``: the tables and the
    states columns of :func:`_shared`): (their bytes, or none when written into ``out_dir``; the names of those
    written there). The states are encoded in this thread while a second derives the other tables
    (:func:`~backend.flights.derived.derived_tables`) and encodes them (pyarrow releases the GIL)."""
    shared_tables, shared_columns = shared
    states = {name: values for name, values in analysis.columns.items() if name not in shared_columns}

    def encode(name: str, table: dict[str, Any]) -> dict[str, bytes]:
        if out_dir is None:
            return {f"{name}.parquet": parquet_bytes(narrowed(table), compression=RUN_COMPRESSION)}
        write_parquet(out_dir / f"{name}.parquet", narrowed(table), compression=RUN_COMPRESSION)
        return {}

    def derived() -> tuple[list[str], dict[str, bytes]]:
        tables = {name: table for name, table in derived_tables(analysis).items() if name not in shared_tables}
        files = {file: data for name, table in tables.items() for file, data in encode(name, table).items()}
        return list(tables), files

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="run-tables") as pool:
        others = pool.submit(derived)
        data = encode("states", states)
        names, more = others.result()
    return {**data, **more}, () if out_dir is None else tuple(f"{n}.parquet" for n in ("states", *names))


def _flight_times(flight_dir: Path) -> np.ndarray | None:
    """The ``t`` column of the flight's ``states.parquet`` in ``flight_dir`` (None when it cannot be read)."""
    import pyarrow.parquet as pq

    try:
        return pq.read_table(Path(flight_dir) / "states.parquet", columns=["t"]).column("t").to_numpy()
    except (OSError, KeyError, ValueError):
        return None


def _shared(analysis: Analysis, flight_dir: Path, flight_t: np.ndarray | None
            ) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The derived tables and states columns of a run that are the flight's (in ``flight_dir``): the GPS fixes
    (every run has them, placed about the origin, the first fix, whatever the settings) when the flight has them,
    and - when the run's references are the flight's (the flight's times, none placed by our track:
    ``References.reusable``) - the ``onboard_*`` states columns and the truth table (a log with truth)."""
    tables = [name for name in ("gps",) if (flight_dir / f"{name}.parquet").is_file()]
    columns: tuple[str, ...] = ()
    refs = analysis.references
    if flight_t is not None and refs is not None and refs.reusable(flight_t):
        columns = tuple(name for name in analysis.columns if name.startswith("onboard_"))
        if "truth" in analysis.estimates and (flight_dir / "truth.parquet").is_file():
            tables.append("truth")
    return tuple(tables), columns


def peak_rss_mb() -> float:
    """This process's peak resident memory so far, MB (Linux's ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def compute_run(source: RunSource, overrides: dict[str, Any], name: str | Path | None = None,
                out_dir: Path | None = None, flight_dir: Path | None = None,
                cache: RunCache | None = None) -> RunOutput:
    """Estimate the log of ``source`` with the vehicle's settings changed by ``overrides`` (module docstring);
    ``name``: the flight's file, as its metrics name the log (default: the file the log was read from);
    ``out_dir``: a folder (made if missing) to write the tables into instead of returning their bytes - for a
    process on the library's host, which saves moving ~100 MB per hour of flight between processes;
    ``flight_dir``: the flight's own series folder (run 0's), for a run kept beside it: the tables and columns
    that are the flight's are then left out (:func:`_shared`, ``RunOutput.shared_tables``); ``cache``: what a
    process computing run after run keeps between them (:class:`RunCache`; the source must then be a stored
    log's folder). Raises RunSourceError for a source without a usable log, SettingsError for overrides it does
    not take; an estimation that fails is a RunOutput with ``failed`` (no tables)."""
    started = time.perf_counter()
    cached = cache is not None and isinstance(source, Path)
    log = cache.log_of(source) if cached else _log_of(source)
    if name is not None:
        log.source = Path(name)
    read_s = time.perf_counter() - started
    settings = settings_from(overrides, settings_for(log))
    try:
        analysis = analyze_log(log, settings, cache.references if cached else None)
    except Exception as exc:  # settings the estimators cannot run with on this log (the log is short...)
        why = str(exc) if isinstance(exc, ValueError) else f"the estimators failed ({type(exc).__name__}: {exc})"
        return RunOutput({}, (), None, why)
    if cached:
        cache.references = analysis.references
    estimate_s = time.perf_counter() - started - read_s
    shared: tuple[tuple[str, ...], tuple[str, ...]] = ((), ())
    if flight_dir is not None:
        flight_t = cache.times_of(Path(flight_dir)) if cached else _flight_times(Path(flight_dir))
        shared = _shared(analysis, Path(flight_dir), flight_t)
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    tables, written = _encoded(analysis, shared, None if out_dir is None else Path(out_dir))
    encode_s = time.perf_counter() - started - read_s - estimate_s
    metrics = {**analysis.metrics, "run_timing_s": {"read": read_s, "estimate": estimate_s, "encode": encode_s},
               "run_worker": {"host": socket.gethostname(), "pid": os.getpid(), "peak_rss_mb": peak_rss_mb()}}
    return RunOutput(tables, written, metrics, None, *shared)


_CHILD_CACHE: RunCache | None = None  # a RunProcess child's (set by _start_child; None in any other process)


def _compute_in_child(source: RunSource, overrides: dict[str, Any], name: str | Path | None,
                      out_dir: Path | None, flight_dir: Path | None) -> RunOutput:
    """:func:`compute_run` in a RunProcess child, with the child's cache."""
    return compute_run(source, overrides, name, out_dir, flight_dir, _CHILD_CACHE)


def _start_child(memory: int | None) -> None:
    """A RunProcess child's start: its address space bounded, the estimators warmed."""
    from backend.flights.intake import warm_up  # (intake imports this module)

    global _CHILD_CACHE
    if memory is not None:
        _, hard = resource.getrlimit(resource.RLIMIT_AS)
        resource.setrlimit(resource.RLIMIT_AS, (memory, hard))
    _CHILD_CACHE = RunCache()
    warm_up()


class RunProcessDied(RuntimeError):
    """The estimation process ended without an answer (killed, or over its memory bound)."""


class RunProcess:
    """The server's estimation process (module docstring): :meth:`compute` is :func:`compute_run` in it.
    memory: bytes of address space of the child (None: unbounded). Thread-safe; one run at a time."""

    def __init__(self, memory: int | None = None) -> None:
        self.memory = memory
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    def _started(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                                 initializer=_start_child, initargs=(self.memory,))
                self._pool.submit(peak_rss_mb)  # (starts the child and its warm-up now, not at the first run)
            return self._pool

    def start(self) -> None:
        """Start the child (and its warm-up) now rather than at the first run."""
        self._started()

    def compute(self, source: RunSource, overrides: dict[str, Any], name: str | Path | None = None,
                out_dir: Path | None = None, flight_dir: Path | None = None) -> RunOutput:
        """:func:`compute_run` in the child, with its :class:`RunCache`; RunProcessDied when the child ended first
        (the next run gets a new one); the child's exceptions (RunSourceError, SettingsError) are raised here."""
        pool = self._started()
        try:  # (submit raises for a broken pool too)
            return pool.submit(_compute_in_child, source, overrides, name, out_dir, flight_dir).result()
        except BrokenProcessPool as exc:
            with self._lock:
                if self._pool is pool:
                    self._pool = None
            pool.shutdown(wait=False, cancel_futures=True)
            bound = "" if self.memory is None else f" (over its {self.memory / MIB:.0f} MiB of memory?)"
            raise RunProcessDied(f"the estimation process ended without an answer{bound}") from exc

    def stop(self) -> None:
        """End the child, once a run under way has finished."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


__all__ = ["RUN_COMPRESSION", "RunCache", "RunOutput", "RunProcess", "RunProcessDied", "RunSource", "RunSourceError",
           "compute_run", "peak_rss_mb"]
