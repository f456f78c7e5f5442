"""The flight library: every flight recorded or imported, one SQLite row each, its derived series as Parquet.

    library = FlightLibrary(settings.data_dir, reader=log_reader_for(settings))
    result = library.import_file(Path("flight.tlog.gz"), progress=print)   # added, or a duplicate
    library.query("SELECT id, duration_s FROM flights")                    # DuckDB over rows and series

Layout under ``data_dir``:

* ``library.sqlite`` - the ``flights`` table (WAL journal; ``PRAGMA user_version`` is the schema version, the
  ordered ``MIGRATIONS`` are applied at open). One row per flight: the file's sha256 (unique: a second import
  of the same bytes is a duplicate naming the first), source ("recorded" | "imported"), file (relative to
  ``data_dir`` when inside it), format and the :class:`~backend.flights.summary.FlightSummary` (JSON columns:
  modes, events, calibration, tags), notes, imported_at (UTC ISO 8601).
* ``library.sqlite`` also holds the ``calibrations`` table: every station-side calibration (issue 12; written
  as its session moves by :class:`~backend.calibration.service.StationCalibrations`): id, sysid, sensor ("mag" |
  "accel"), started / ended (UTC), state, who (client address, User-Agent, operator name: the API token's holder
  cannot be named), previous (the parameters in force), fit (JSON: offset, matrix, fitness or residual, coverage
  or poses), verdict and reason, params (the fit's vehicle parameters), applied / unapplied (when), uploaded (when)
  with upload_sets (each set's outcome), restored (when) with restore_sets. DuckDB sees it as ``calibrations``.
* ``imports/`` - imported logs, copied byte for byte as ``<sha256 prefix>_<name>``; a recording is not
  copied (its file stays where the recorder wrote it).
* ``series/flight_id=<id>/states.parquet`` - the states table of :func:`backend.analysis.analyze_log` (ours
  and the onboard estimate at our times: the columns of ``wingbeat analyze``'s states.csv) and
  ``metrics.json`` beside it. The hive layout lets DuckDB, Spark or any Arrow engine read the whole archive
  with ``flight_id`` as a column. This is the import's analysis: run 0 of the flight. Beside it the derived
  tables of :mod:`backend.flights.derived` (``gps``, ``baro``, ``innovations``, ``wingbeat``, ``truth``).
* ``series/flight_id=<id>/log/`` - the flight's decoded log (sensor streams, onboard estimate, truth: ``.npy``
  arrays, float32 where lossless, and ``log.json``; :mod:`backend.flights.stored_log`), written at import so
  that a re-estimation maps it instead of reading the log again; built by the first run of a flight imported
  before it existed.
* ``series/flight_id=<id>/run=<run_id>/states.parquet``, its derived tables and ``metrics.json`` - a
  re-estimation of the flight with other settings (:meth:`FlightLibrary.add_run`: computed by
  :func:`~backend.flights.rerun.compute_run`, anywhere - float32 but for times and latitudes/longitudes, LZ4 -
  and kept by :meth:`FlightLibrary.store_run`, in this process only; what does not depend on its settings - the
  GPS fixes, and at the flight's own times the onboard and truth references - is the flight's, named by its
  ``shared.json``: :mod:`backend.flights.run_tables`), one row of the ``runs``
  table each (id, flight_id, created UTC, settings: the overrides as given, metrics, seconds, state "done" |
  "failed", message). Run ids are unique across flights and never reused; 0 is the import's analysis.

An import is all or nothing. The log is read by ``reader`` (by default in a killable child process under
memory and decompression limits: :func:`backend.link.log_process.read_log_isolated`), analysed, its series
written and its copy made under temporary names (``.tmp-*``) in the data directory, then the row is inserted
and the temporary names renamed into place in one write transaction. A file that cannot be imported raises
:class:`ImportRefused` (naming the file and what was wrong) after removing whatever it had written. A log cut
short is imported with what it holds (``note`` says where it was cut): a crash-left recording is one.

Import, analysis and re-estimation take seconds: call them off a request thread. Each call opens its own SQLite
connection, so one library may be used from several threads, and the server and the CLI may share a data directory.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import functools
import hashlib
import json
import logging
import os
import shutil
import sqlite3
import time
import uuid
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from backend.analysis import Analysis, analyze_log
from backend.calibration.service import Requester
from backend.config import MIB, Settings
from backend.flights.derived import TABLES as DERIVED_TABLES
from backend.flights.derived import write_derived
from backend.flights.rerun import RunOutput, RunSource, compute_run
from backend.flights.run_tables import SharedError, check_shared, write_shared
from backend.flights.settings_schema import settings_from
from backend.flights.stored_log import (
    STORED_LOG_DIR,
    StoredLogError,
    build_stored_log,
    stored_log_usable,
    write_stored_log,
)
from backend.flights.summary import summarize
from backend.link.log_process import LogReader, read_log_isolated
from backend.link.logs import FlightLog, LogError, ReadLimits
from backend.tables import write_json, write_parquet
from backend.vehicle_types import pipeline_settings_for
from estimators.pipeline import PipelineSettings

_log = logging.getLogger(__name__)
Progress = Callable[[float], None]
#: how a run is computed: as compute_run (source, overrides, name, out_dir, flight_dir)
Compute = Callable[[RunSource, dict[str, Any], Path, Path, Path], RunOutput]
Source = Literal["recorded", "imported"]
DB_NAME = "library.sqlite"
TEMP_PREFIX = ".tmp-"
STALE_TEMP_S = 6 * 3600.0  # s: a temporary name older than this was left by a process that died mid-import
HASH_CHUNK = 1 << 20  # bytes read at a time while hashing or copying
BUSY_TIMEOUT_MS = 30_000  # another process's write transaction is waited for this long
READ_SHARE = 0.6  # of an import's progress bar: reading the log; the rest is the analysis and the writes
RUN_READ_SHARE = 0.5  # of a run's progress bar: reading the log again (only when its stored log is missing)
RUN_ESTIMATE_SHARE = 0.9  # ... up to the end of the estimation; the rest is the writes

MIGRATIONS: tuple[str, ...] = (
    """
    CREATE TABLE flights (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        sha256 TEXT NOT NULL UNIQUE,
        source TEXT NOT NULL CHECK (source IN ('recorded', 'imported')),
        file TEXT NOT NULL,
        original_name TEXT NOT NULL,
        size_bytes INTEGER NOT NULL,
        format TEXT NOT NULL,
        compressed INTEGER NOT NULL,
        sysid INTEGER,
        mav_type INTEGER,
        autopilot INTEGER,
        firmware TEXT,
        start_utc TEXT,
        duration_s REAL NOT NULL,
        distance_m REAL,
        max_alt_m REAL,
        max_alt_amsl_m REAL,
        gps_fixes INTEGER NOT NULL,
        modes TEXT,
        events TEXT NOT NULL,
        calibration TEXT NOT NULL,
        note TEXT,
        notes TEXT NOT NULL DEFAULT '',
        tags TEXT NOT NULL DEFAULT '[]',
        imported_at TEXT NOT NULL
    );
    """,
    """
    CREATE TABLE runs (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        flight_id INTEGER NOT NULL REFERENCES flights (id),
        created TEXT NOT NULL,
        settings TEXT NOT NULL,
        metrics TEXT,
        seconds REAL,
        state TEXT NOT NULL CHECK (state IN ('done', 'failed')),
        message TEXT
    );
    CREATE INDEX runs_by_flight ON runs (flight_id);
    """,
    """
    CREATE TABLE calibrations (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        sysid INTEGER NOT NULL,
        sensor TEXT NOT NULL CHECK (sensor IN ('mag', 'accel')),
        started TEXT NOT NULL,
        ended TEXT,
        state TEXT NOT NULL,
        client TEXT,
        user_agent TEXT,
        operator TEXT,
        previous TEXT,
        fit TEXT,
        verdict TEXT CHECK (verdict IN ('accepted', 'refused')),
        reason TEXT,
        params TEXT,
        applied TEXT,
        unapplied TEXT,
        uploaded TEXT,
        upload_sets TEXT,
        restored TEXT,
        restore_sets TEXT
    );
    CREATE INDEX calibrations_by_vehicle ON calibrations (sysid, sensor, id);
    """,
)
"""The schema, one script per version: version n is reached by applying ``MIGRATIONS[:n]`` in order (never
edit one that shipped; append). Statements are separated by ";" (none inside a literal)."""
JSON_COLUMNS = ("modes", "events", "calibration", "tags")
CALIBRATION_JSON_COLUMNS = ("previous", "fit", "params", "upload_sets", "restore_sets")
CALIBRATION_UPDATES = frozenset({"ended", "state", "fit", "verdict", "reason", "params", "applied", "unapplied",
                                 "uploaded", "upload_sets", "restored", "restore_sets"})
"""The columns of a calibration record that change as its session moves (the rest are written at its start)."""


RunState = Literal["done", "failed"]


class ImportRefused(ValueError):
    """A file that was not imported; the message names the file and what was wrong. Nothing was left behind."""


class FlightNotFound(KeyError):
    """No flight with that id."""

    def __str__(self) -> str:
        return f"no flight {self.args[0]} in the library"


@dataclass(frozen=True, slots=True)
class Flight:
    """One row of the library. file: the kept log (absolute); duration_s s; distance_m m horizontal over the
    3D GPS fixes; max_alt_m m above the first 3D fix (max_alt_amsl_m above mean sea level); start_utc ISO 8601
    or None; modes, events, calibration: see :mod:`backend.flights.summary`; imported_at UTC ISO 8601."""

    id: int
    sha256: str
    source: Source
    file: Path
    original_name: str
    size_bytes: int
    format: str
    compressed: bool
    sysid: int | None
    mav_type: int | None
    autopilot: int | None
    firmware: str | None
    start_utc: str | None
    duration_s: float
    distance_m: float | None
    max_alt_m: float | None
    max_alt_amsl_m: float | None
    gps_fixes: int
    modes: list[dict] | None
    events: list[dict]
    calibration: dict[str, float]
    note: str | None
    notes: str
    tags: list[str]
    imported_at: str

    @property
    def vehicle(self) -> dict[str, Any]:
        """sysid, MAV_TYPE, MAV_AUTOPILOT and firmware (None where the log does not say)."""
        return {"sysid": self.sysid, "mav_type": self.mav_type, "autopilot": self.autopilot,
                "firmware": self.firmware}

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict of every field, with ``vehicle`` grouped and ``file`` as text."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["file"] = str(self.file)
        out["vehicle"] = self.vehicle
        return out


class RunNotFound(KeyError):
    """No run with that id of that flight (args: flight id, run id)."""

    def __str__(self) -> str:
        return f"no run {self.args[1]} of flight {self.args[0]}"


@dataclass(frozen=True, slots=True)
class Run:
    """One estimation of a flight: run 0 is the import's analysis, the others re-estimations with other
    settings. settings: the overrides of the vehicle's settings (``{}`` for run 0; the form:
    :mod:`backend.flights.settings_schema`); metrics: the ``metrics.json`` of
    :func:`backend.analysis.analyze_log` (None for a failed run); seconds: s of wall time the run took (reading
    the log again if it had to, estimating, writing; None for run 0); created: UTC ISO 8601; state "done" or
    "failed" (message: why)."""

    id: int
    flight_id: int
    created: str
    settings: dict[str, Any]
    metrics: dict[str, Any] | None
    seconds: float | None
    state: RunState
    message: str | None

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict of every field (metrics may hold NaN: see :func:`finite_json`)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclass(frozen=True, slots=True)
class ImportResult:
    """The outcome of an import: the flight added, or the one already in the library with the same bytes."""

    flight: Flight
    duplicate: bool

    @property
    def added(self) -> bool:
        return not self.duplicate


def log_reader_for(settings: Settings) -> LogReader:
    """The reader the server opens logs with, bound to the settings' limits (decompressed size, memory,
    temporary directory): a child process per log (:func:`read_log_isolated`)."""
    limits = ReadLimits(max_unpacked=int(settings.max_unpacked_mb * MIB), temp_dir=settings.temp_dir)
    return functools.partial(read_log_isolated, limits=limits, memory=settings.log_memory_bytes)


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes, read HASH_CHUNK bytes at a time."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as f:
        while chunk := f.read(HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def _copy_hashing(src: Path, dst: Path) -> str:
    """Copy ``src`` to ``dst`` (fsynced) and return the hex sha256 of the bytes copied."""
    digest = hashlib.sha256()
    with src.open("rb") as f, dst.open("wb") as out:
        while chunk := f.read(HASH_CHUNK):
            digest.update(chunk)
            out.write(chunk)
        out.flush()
        os.fsync(out.fileno())
    return digest.hexdigest()


def _utc_now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


def finite_json(value: Any) -> Any:
    """``value`` (nested dicts, lists, numbers) with every non-finite float as None: strict JSON."""
    if isinstance(value, float):
        return value if value == value and value not in (float("inf"), float("-inf")) else None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v) for v in value]
    return value


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _store_log(folder: Path, log: FlightLog) -> None:
    """Store an imported flight's decoded log for its runs; a log the store cannot keep is only logged (its runs
    read it again). An OSError (a full disk) fails the import like any other write."""
    try:
        write_stored_log(folder, log)
    except StoredLogError as exc:
        _remove(folder)
        _log.warning("%s: its log is not stored for its runs: %s", log.source, exc)


def _scaled(progress: Progress | None, lo: float, hi: float) -> Progress | None:
    return None if progress is None else (lambda fraction: progress(lo + (hi - lo) * fraction))


class FlightLibrary:
    """The flights under ``data_dir`` (module docstring). reader: (path, progress, stop) -> FlightLog, by
    default :func:`read_log_isolated` with default limits (the server's: :func:`log_reader_for`);
    max_bytes: largest log accepted (None: any)."""

    def __init__(self, data_dir: Path, reader: LogReader | None = None, max_bytes: int | None = None) -> None:
        self.data_dir = Path(data_dir).resolve()
        self.db_path = self.data_dir / DB_NAME
        self.imports_dir = self.data_dir / "imports"
        self.series_root = self.data_dir / "series"
        self._reader: LogReader = reader if reader is not None else read_log_isolated
        self.max_bytes = max_bytes
        for d in (self.data_dir, self.imports_dir, self.series_root):
            d.mkdir(parents=True, exist_ok=True)
        self._migrate()
        self._remove_stale_temps()

    # ------------------------------------------------------------------ the database
    @contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        """A connection of its own (autocommit off: ``with conn`` commits or rolls back), closed after."""
        conn = sqlite3.connect(self.db_path, timeout=BUSY_TIMEOUT_MS / 1000)
        conn.row_factory = sqlite3.Row
        try:
            conn.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
            yield conn
        finally:
            conn.close()

    def _migrate(self) -> None:
        """Bring the schema to ``len(MIGRATIONS)``: WAL journal, then each missing migration in its own
        transaction with its version."""
        with self._connect() as conn:
            conn.execute("PRAGMA journal_mode = WAL")
            conn.isolation_level = None  # explicit transactions: a migration and its version bump together
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            if version > len(MIGRATIONS):
                raise RuntimeError(f"{self.db_path}: schema version {version} is newer than this program's "
                                   f"{len(MIGRATIONS)}")
            for number in range(version, len(MIGRATIONS)):
                conn.execute("BEGIN IMMEDIATE")
                try:
                    if conn.execute("PRAGMA user_version").fetchone()[0] != number:  # another process did it
                        conn.execute("ROLLBACK")
                        continue
                    for statement in MIGRATIONS[number].split(";"):
                        if statement.strip():
                            conn.execute(statement)
                    conn.execute(f"PRAGMA user_version = {number + 1}")
                    conn.execute("COMMIT")
                except BaseException:
                    conn.execute("ROLLBACK")
                    raise

    @property
    def schema_version(self) -> int:
        """``PRAGMA user_version`` of the database."""
        with self._connect() as conn:
            return int(conn.execute("PRAGMA user_version").fetchone()[0])

    def _flight(self, row: sqlite3.Row) -> Flight:
        values = dict(row)
        for name in JSON_COLUMNS:
            values[name] = None if values[name] is None else json.loads(values[name])
        values["file"] = self.data_dir / values["file"]  # (an absolute path stays as it is)
        values["compressed"] = bool(values["compressed"])
        return Flight(**values)

    def _by_hash(self, conn: sqlite3.Connection, sha256: str) -> Flight | None:
        row = conn.execute("SELECT * FROM flights WHERE sha256 = ?", (sha256,)).fetchone()
        return None if row is None else self._flight(row)

    def _stored_path(self, path: Path) -> str:
        """How a file is named in its row: relative to the data directory when inside it, else absolute."""
        path = path.resolve()
        try:
            return str(path.relative_to(self.data_dir.resolve()))
        except ValueError:
            return str(path)

    def _remove_stale_temps(self) -> None:
        """Remove temporary names left by a process that died mid-import (older than STALE_TEMP_S)."""
        cutoff = time.time() - STALE_TEMP_S
        for parent in (self.imports_dir, self.series_root):
            for path in parent.glob(f"{TEMP_PREFIX}*"):
                try:
                    if path.lstat().st_mtime < cutoff:
                        _remove(path)
                except FileNotFoundError:  # removed meanwhile by the process that made it
                    pass

    # ------------------------------------------------------------------ reading
    def list(self) -> list[Flight]:
        """Every flight, by id."""
        with self._connect() as conn:
            return [self._flight(r) for r in conn.execute("SELECT * FROM flights ORDER BY id")]

    def get(self, flight_id: int) -> Flight:
        """The flight ``flight_id``; FlightNotFound if there is none."""
        if not _sql_integer(flight_id):
            raise FlightNotFound(flight_id)
        with self._connect() as conn:
            row = conn.execute("SELECT * FROM flights WHERE id = ?", (flight_id,)).fetchone()
        if row is None:
            raise FlightNotFound(flight_id)
        return self._flight(row)

    def series_dir(self, flight_id: int) -> Path:
        """The folder of a flight's derived series (``series/flight_id=<id>``)."""
        return self.series_root / f"flight_id={flight_id}"

    def run_dir(self, flight_id: int, run_id: int) -> Path:
        """The folder of a run's series: the flight's own for run 0, ``series/flight_id=<id>/run=<run_id>``."""
        return self.series_dir(flight_id) if run_id == 0 else self.series_dir(flight_id) / f"run={run_id}"

    def _run0(self, flight: Flight) -> Run:
        path = self.series_dir(flight.id) / "metrics.json"
        metrics = json.loads(path.read_text()) if path.is_file() else None
        return Run(0, flight.id, flight.imported_at, {}, metrics, None, "done", "the import's analysis")

    @staticmethod
    def _run(row: sqlite3.Row) -> Run:
        values = dict(row)
        values["settings"] = json.loads(values["settings"])
        values["metrics"] = None if values["metrics"] is None else json.loads(values["metrics"])
        return Run(**values)

    def list_runs(self, flight_id: int) -> list[Run]:
        """The runs of a flight by id, run 0 (the import's analysis) first; FlightNotFound."""
        flight = self.get(flight_id)
        with self._connect() as conn:
            rows = conn.execute("SELECT * FROM runs WHERE flight_id = ? ORDER BY id", (flight_id,)).fetchall()
        return [self._run0(flight), *(self._run(r) for r in rows)]

    def get_run(self, flight_id: int, run_id: int) -> Run:
        """Run ``run_id`` of flight ``flight_id`` (0: the import's analysis); FlightNotFound, RunNotFound."""
        flight = self.get(flight_id)
        if run_id == 0:
            return self._run0(flight)
        if not _sql_integer(run_id):
            raise RunNotFound(flight_id, run_id)
        with self._connect() as conn:
            row = conn.execute("SELECT * FROM runs WHERE id = ? AND flight_id = ?", (run_id, flight_id)).fetchone()
        if row is None:
            raise RunNotFound(flight_id, run_id)
        return self._run(row)

    def vehicle_settings(self, flight_id: int) -> PipelineSettings:
        """The settings of the flight's vehicle type (:func:`~backend.vehicle_types.pipeline_settings_for`),
        read without the log: a run's settings are these with the log's declination (``settings_for``) and the
        run's overrides. FlightNotFound."""
        return pipeline_settings_for(self.get(flight_id).mav_type)

    def check_overrides(self, flight_id: int, overrides: dict[str, Any]) -> PipelineSettings:
        """Validate a run's overrides without reading the log (on :meth:`vehicle_settings`); raises
        SettingsError (per field), FlightNotFound."""
        return settings_from(overrides, self.vehicle_settings(flight_id))

    def stored_log_dir(self, flight_id: int) -> Path:
        """The folder of a flight's decoded log, kept for its runs (:mod:`backend.flights.stored_log`)."""
        return self.series_dir(flight_id) / STORED_LOG_DIR

    def run_source(self, flight_id: int, progress: Progress | None = None) -> RunSource:
        """What a run of the flight is computed from (:func:`~backend.flights.rerun.compute_run`): the folder of
        its decoded log stored beside its series; for a flight imported before the store (or a store older than the
        reader's classes) the log is read again here, once, and stored for the next runs - or given itself when
        the store cannot keep it. FlightNotFound; LogError when the log must be read and cannot be."""
        flight = self.get(flight_id)
        folder = self.stored_log_dir(flight.id)
        if stored_log_usable(folder):
            return folder
        log = self._reader(flight.file, progress, None)
        if self.series_dir(flight.id).is_dir():  # (not for a flight deleted meanwhile)
            try:
                _remove(folder)  # (a stale store: a run reading it has it mapped, unaffected)
                build_stored_log(folder, log, self.series_root, TEMP_PREFIX)  # (a stale temp name: removed)
            except (OSError, StoredLogError) as exc:  # the next run reads the log again
                _log.warning("flight %d: its log is not stored for the next runs: %s", flight.id, exc)
        return folder if stored_log_usable(folder) else log

    def add_run(self, flight_id: int, overrides: dict[str, Any], progress: Progress | None = None,
                compute: Compute | None = None) -> Run:
        """Re-estimate a flight with the vehicle's settings (:func:`~backend.analysis.settings_for`) changed by
        ``overrides`` (:func:`~backend.flights.settings_schema.settings_from`) and keep the run
        (:meth:`store_run`). The log is not read again: its decoded samples stored at import are (a flight
        imported before they were is read once and stored: :meth:`run_source`). compute: how the run is computed
        from that source, by default :func:`~backend.flights.rerun.compute_run` in this process (the server's:
        in its estimation process, :class:`~backend.flights.rerun.RunProcess`). progress: 0..1 as it goes.
        Raises SettingsError (nothing kept), FlightNotFound, LogError (the log has to be read and its file is
        gone or unreadable); a run the estimators fail on is kept as "failed" (message)."""
        started = time.perf_counter()
        flight = self.get(flight_id)
        self.check_overrides(flight_id, overrides)  # (bad fields: before any work)
        source = self.run_source(flight_id, _scaled(progress, 0.0, RUN_READ_SHARE))
        prepare_s = time.perf_counter() - started
        if progress is not None:
            progress(RUN_READ_SHARE)
        spool = self.series_root / f"{TEMP_PREFIX}{uuid.uuid4().hex}"  # (the tables written there, then renamed)
        try:
            output = (compute or compute_run)(source, overrides, flight.file, spool, self.series_dir(flight_id))
            if progress is not None:
                progress(RUN_ESTIMATE_SHARE)
            run = self.store_run(flight_id, overrides, output, started, prepare_s, spool)
        finally:
            _remove(spool)
        if progress is not None:
            progress(1.0)
        return run

    def store_run(self, flight_id: int, overrides: dict[str, Any], output: RunOutput, started: float,
                  prepare_s: float = 0.0, spool: Path | None = None) -> Run:
        """Keep a computed run (:class:`~backend.flights.rerun.RunOutput`, from this process or another host):
        its tables, ``metrics.json`` and, when it shares tables or states columns with the flight
        (``RunOutput.shared_tables``), ``shared.json`` (:mod:`backend.flights.run_tables`) written under a
        temporary name in the series folder (or, for tables the
        computation wrote there itself, ``spool``: such a folder), renamed into place as :meth:`run_dir` with its
        row's insert (id, the settings as given, metrics, seconds, state); a failed output is kept as a "failed"
        row (its message) without series. started: ``time.perf_counter()`` when the run began here (its
        ``seconds`` count from then); prepare_s: s spent here getting its log ready (added to the metrics'
        ``run_timing_s.read``). ValueError for a table name that is not a plain ``*.parquet`` or a run without
        ``states.parquet``, SharedError (a ValueError) for shared tables the flight does not have; FlightNotFound
        when the flight was deleted meanwhile."""
        if output.failed is not None or output.metrics is None:
            return self._insert_run(flight_id, overrides, None, time.perf_counter() - started, "failed",
                                    output.failed or "the run has no metrics", None)
        names = [*output.tables, *output.written]
        bad = [n for n in names if Path(n).name != n or not n.endswith(".parquet") or n.startswith(".")]
        if bad or "states.parquet" not in names or (output.written and spool is None):
            raise ValueError(f"a run's tables must be plain *.parquet names with states.parquet (and a folder for "
                             f"those written), not {sorted(names)}")
        flight_dir = self.series_dir(flight_id)
        missing = [n for n in output.shared_tables if not (flight_dir / f"{n}.parquet").is_file()]
        check_shared(output.shared_tables, output.shared_columns)
        if missing:
            raise SharedError(f"a run shares tables the flight does not have: {', '.join(missing)}")
        metrics = dict(output.metrics)
        timing = dict(metrics.get("run_timing_s") or {})
        timing["read"] = timing.get("read", 0.0) + prepare_s
        metrics["run_timing_s"] = timing
        series_tmp = spool if spool is not None else self.series_root / f"{TEMP_PREFIX}{uuid.uuid4().hex}"
        try:
            series_tmp.mkdir(exist_ok=True)
            for name, data in output.tables.items():
                (series_tmp / name).write_bytes(data)
            if output.shared_tables or output.shared_columns:
                write_shared(series_tmp, output.shared_tables, output.shared_columns)
            write_json(series_tmp / "metrics.json", metrics)
            return self._insert_run(flight_id, overrides, metrics, time.perf_counter() - started, "done", None,
                                    series_tmp)
        finally:
            _remove(series_tmp)

    def _insert_run(self, flight_id: int, overrides: dict[str, Any], metrics: dict | None, seconds: float,
                    state: RunState, message: str | None, series_tmp: Path | None) -> Run:
        """Insert a run's row and rename its series folder into place in one write transaction."""
        with self._connect() as conn:
            conn.isolation_level = None
            conn.execute("BEGIN IMMEDIATE")
            placed: Path | None = None
            try:
                if conn.execute("SELECT 1 FROM flights WHERE id = ?", (flight_id,)).fetchone() is None:
                    raise FlightNotFound(flight_id)  # deleted while it was re-estimated
                cursor = conn.execute(
                    "INSERT INTO runs (flight_id, created, settings, metrics, seconds, state, message) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (flight_id, _utc_now(), json.dumps(overrides), None if metrics is None else json.dumps(metrics),
                     seconds, state, message))
                run_id = int(cursor.lastrowid)
                if series_tmp is not None:
                    placed = self.run_dir(flight_id, run_id)
                    placed.parent.mkdir(parents=True, exist_ok=True)
                    _remove(placed)  # a folder of this id not committed by a process that died here
                    series_tmp.rename(placed)
                conn.execute("COMMIT")
            except BaseException:
                conn.execute("ROLLBACK")
                if placed is not None:
                    _remove(placed)
                raise
            return self._run(conn.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone())

    def delete_run(self, flight_id: int, run_id: int) -> None:
        """Remove a re-estimation: its row and series. Run 0 is the import's analysis: ValueError (delete the
        flight instead); FlightNotFound, RunNotFound."""
        if run_id == 0:
            raise ValueError("run 0 is the import's analysis: it goes with the flight")
        self.get_run(flight_id, run_id)
        with self._connect() as conn, conn:
            conn.execute("DELETE FROM runs WHERE id = ? AND flight_id = ?", (run_id, flight_id))
        _remove(self.run_dir(flight_id, run_id))

    # ------------------------------------------------------------------ changes
    def update(self, flight_id: int, notes: str | None = None, tags: list[str] | None = None) -> Flight:
        """Replace a flight's notes and/or tags (None: unchanged); returns the flight."""
        if tags is not None and not (isinstance(tags, list) and all(isinstance(t, str) for t in tags)):
            raise ValueError(f"tags must be a list of strings, not {tags!r}")
        if notes is not None and not isinstance(notes, str):
            raise ValueError(f"notes must be text, not {notes!r}")
        with self._connect() as conn, conn:
            if conn.execute("SELECT 1 FROM flights WHERE id = ?", (flight_id,)).fetchone() is None:
                raise FlightNotFound(flight_id)
            if notes is not None:
                conn.execute("UPDATE flights SET notes = ? WHERE id = ?", (notes, flight_id))
            if tags is not None:
                conn.execute("UPDATE flights SET tags = ? WHERE id = ?", (json.dumps(tags), flight_id))
        return self.get(flight_id)

    def delete(self, flight_id: int) -> None:
        """Remove a flight: its row, its runs, its series and (if imported) its copied log; a recording's file
        stays."""
        flight = self.get(flight_id)
        with self._connect() as conn, conn:
            conn.execute("DELETE FROM runs WHERE flight_id = ?", (flight_id,))
            conn.execute("DELETE FROM flights WHERE id = ?", (flight_id,))
        _remove(self.series_dir(flight_id))
        if flight.source == "imported" and flight.file.parent.resolve() == self.imports_dir.resolve():
            flight.file.unlink(missing_ok=True)

    def read_log(self, flight_id: int) -> FlightLog:
        """Flight ``flight_id``'s log read again in full, by the reader the library imports with (FlightNotFound;
        LogError when its file is gone or unreadable)."""
        return self._reader(self.get(flight_id).file, None, None)

    def add_recording(self, path: Path, progress: Progress | None = None) -> ImportResult:
        """Add a live session's recording (source "recorded"): the file stays where it is."""
        return self.import_file(path, source="recorded", progress=progress)

    def import_file(self, path: Path, source: Source = "imported", progress: Progress | None = None,
                    name: str | None = None) -> ImportResult:
        """Import a .tlog / .bin / .ulg (or a .gz of one): hash it, return the flight it duplicates if any,
        else read and analyse it, write its series, copy it into ``imports/`` (source "imported"; a
        "recorded" file stays where it is) and add its row. progress: called with 0..1 as it goes. Raises
        ImportRefused (nothing left behind) for a file that is missing, over ``max_bytes``, not a readable
        log, or that the estimators fail on. ``name``: the file's own name when ``path`` is a temporary copy (an
        upload): kept as its original name and in the name of its copy."""
        if source not in ("recorded", "imported"):
            raise ValueError(f"source must be 'recorded' or 'imported', not {source!r}")
        path = Path(path)
        if not path.is_file():
            raise ImportRefused(f"{path}: no such file")
        size = path.stat().st_size
        if self.max_bytes is not None and size > self.max_bytes:
            raise ImportRefused(f"{path}: refused: {size} bytes is over the limit of {self.max_bytes} bytes")
        sha256 = file_sha256(path)
        with self._connect() as conn:
            existing = self._by_hash(conn, sha256)
        if existing is not None:
            if progress is not None:
                progress(1.0)
            return ImportResult(existing, duplicate=True)
        try:
            log = self._reader(path, _scaled(progress, 0.0, READ_SHARE), None)
        except LogError as exc:
            raise ImportRefused(str(exc)) from exc
        try:
            analysis = analyze_log(log)
        except Exception as exc:  # a log that reads but that the estimators cannot use (too short...)
            why = str(exc) if isinstance(exc, ValueError) else \
                f"the estimators failed on it ({type(exc).__name__}: {exc})"
            raise ImportRefused(f"{path}: refused: {why}" + (f" ({log.note})" if log.note else "")) from exc
        summary = summarize(log, analysis)
        if progress is not None:
            progress(0.9)
        flight = self._commit(path, name or path.name, source, sha256, size, analysis.columns, analysis.metrics,
                              summary, analysis)
        if progress is not None:
            progress(1.0)
        return flight

    def _commit(self, path: Path, original_name: str, source: Source, sha256: str, size: int, columns: dict,
                metrics: dict, summary: Any, analysis: Analysis | None = None) -> ImportResult:
        """Write the series and the copy under temporary names, then insert the row and rename them into place
        in one write transaction; on any failure remove everything written."""
        token = uuid.uuid4().hex
        series_tmp = self.series_root / f"{TEMP_PREFIX}{token}"
        copy_tmp = self.imports_dir / f"{TEMP_PREFIX}{token}"
        placed: list[Path] = []
        try:
            series_tmp.mkdir()
            write_parquet(series_tmp / "states.parquet", columns)
            if analysis is not None:
                write_derived(series_tmp, analysis)
                _store_log(series_tmp / STORED_LOG_DIR, analysis.log)  # (for the runs: stored_log)
            write_json(series_tmp / "metrics.json", metrics)
            if source == "imported":
                kept = self.imports_dir / f"{sha256[:16]}_{original_name}"
                if _copy_hashing(path, copy_tmp) != sha256:
                    raise ImportRefused(f"{path}: refused: the file changed while it was imported")
            else:
                kept = path
            with self._connect() as conn:
                conn.isolation_level = None
                conn.execute("BEGIN IMMEDIATE")  # one writer from here to COMMIT: the id below stays ours
                try:
                    if (existing := self._by_hash(conn, sha256)) is not None:  # imported meanwhile elsewhere
                        conn.execute("ROLLBACK")
                        return ImportResult(existing, duplicate=True)
                    row = {**dataclasses.asdict(summary), "sha256": sha256, "source": source,
                           "file": self._stored_path(kept), "original_name": original_name, "size_bytes": size,
                           "imported_at": _utc_now()}
                    for name in ("modes", "events", "calibration"):
                        row[name] = None if row[name] is None else json.dumps(row[name])
                    names = ", ".join(row)
                    cursor = conn.execute(f"INSERT INTO flights ({names}) VALUES ({', '.join('?' * len(row))})",
                                          tuple(row.values()))
                    flight_id = int(cursor.lastrowid)
                    series = self.series_dir(flight_id)
                    _remove(series)  # a folder of this id not committed by a process that died here
                    series_tmp.rename(series)
                    placed.append(series)
                    if source == "imported":
                        copy_tmp.replace(kept)
                        placed.append(kept)
                    conn.execute("COMMIT")
                except BaseException:
                    conn.execute("ROLLBACK")
                    raise
                flight = self._flight(conn.execute("SELECT * FROM flights WHERE id = ?", (flight_id,)).fetchone())
            return ImportResult(flight, duplicate=False)
        except BaseException:
            for p in placed:
                _remove(p)
            raise
        finally:
            _remove(series_tmp)
            _remove(copy_tmp)

    # ------------------------------------------------------------------ SQL over the archive
    def query(self, sql: str) -> Any:
        """Run ``sql`` in DuckDB over the view ``flights`` (the library's rows; JSON columns as text, ``file``
        absolute) and, once a flight has series, ``states`` (every ``series/flight_id=*/states.parquet``,
        with the column ``flight_id``) and each derived table some flight has (``gps``, ``baro``,
        ``innovations``, ``wingbeat``, ``truth``: :mod:`backend.flights.derived`, the import's analysis of
        each flight), and ``calibrations`` (the calibration history; JSON columns as text). Returns a pyarrow
        Table; raises ValueError for a bad query."""
        import duckdb  # (imported here: only queries need it)
        import pyarrow as pa

        con = duckdb.connect()
        try:
            con.register("flights", self._flights_table())
            con.register("calibrations", self._table_of("calibrations"))
            for name in ("states", *DERIVED_TABLES):
                pattern = self.series_root / "flight_id=*" / f"{name}.parquet"
                if any(self.series_root.glob(f"flight_id=*/{name}.parquet")):
                    con.execute(f"CREATE VIEW {name} AS SELECT * FROM read_parquet('{_sql_text(pattern)}', "
                                "hive_partitioning = true, union_by_name = true)")
            try:
                relation = con.sql(sql)  # (None for a statement without a result)
                if relation is None:
                    return pa.table({})
                # (duckdb 2 names it to_arrow_table; duckdb 1 arrow)
                return relation.to_arrow_table() if hasattr(relation, "to_arrow_table") else relation.arrow()
            except duckdb.Error as exc:
                raise ValueError(f"query failed: {' '.join(str(exc).split())}") from exc
        finally:
            con.close()

    def _flights_table(self) -> Any:
        """The flights table as a pyarrow Table with the SQLite columns' types (text, int64, float64)."""
        import pyarrow as pa

        table = self._table_of("flights")
        files = [str(self.data_dir / f) for f in table.column("file").to_pylist()]
        return table.set_column(table.schema.get_field_index("file"), "file", pa.array(files, pa.string()))

    # ------------------------------------------------------------------ the calibration history
    def _table_of(self, table: str) -> Any:
        """An SQLite table as a pyarrow Table with its columns' types (text, int64, float64)."""
        import pyarrow as pa

        types = {"INTEGER": pa.int64(), "REAL": pa.float64(), "TEXT": pa.string()}
        with self._connect() as conn:
            schema = pa.schema([(r["name"], types[r["type"]]) for r in conn.execute(f"PRAGMA table_info({table})")])
            rows = [dict(r) for r in conn.execute(f"SELECT * FROM {table} ORDER BY id")]
        return pa.Table.from_pylist(rows, schema=schema)

    def add_calibration(self, sysid: int, sensor: str, who: Requester,
                        previous: Mapping[str, float] | None) -> int:
        """A new calibration record (state "collecting", started now, UTC) of vehicle ``sysid``'s ``sensor``
        ("mag" | "accel"), requested by ``who``, with the parameters in force; its id."""
        with self._connect() as conn, conn:
            cursor = conn.execute(
                "INSERT INTO calibrations (sysid, sensor, started, state, client, user_agent, operator, previous) "
                "VALUES (?, ?, ?, 'collecting', ?, ?, ?, ?)",
                (sysid, sensor, _utc_now_ms(), who.client, who.user_agent, who.operator,
                 None if previous is None else json.dumps(finite_json(dict(previous)))))
            return int(cursor.lastrowid)

    def update_calibration(self, calibration_id: int, **fields: Any) -> None:
        """Set columns of calibration record ``calibration_id`` (:data:`CALIBRATION_UPDATES`; the JSON ones as
        values, times as UTC ISO 8601). KeyError for another column or an unknown record."""
        unknown = set(fields) - CALIBRATION_UPDATES
        if unknown or not fields:
            raise KeyError(f"calibration columns that cannot be set: {sorted(unknown) or 'none given'}")
        names = sorted(fields)
        values = [json.dumps(finite_json(fields[n])) if n in CALIBRATION_JSON_COLUMNS and fields[n] is not None
                  else fields[n] for n in names]
        with self._connect() as conn, conn:
            changed = conn.execute(f"UPDATE calibrations SET {', '.join(f'{n} = ?' for n in names)} WHERE id = ?",
                                   (*values, calibration_id)).rowcount
        if not changed:
            raise KeyError(f"no calibration {calibration_id} in the library")

    def calibrations(self, sysid: int | None = None, sensor: str | None = None,
                     limit: int | None = None) -> list[dict[str, Any]]:
        """The calibration records, newest first (of vehicle ``sysid``, of ``sensor``; at most ``limit``), each a
        dict of its columns with the JSON ones decoded."""
        where, args = [], []
        for column, value in (("sysid", sysid), ("sensor", sensor)):
            if value is not None:
                where.append(f"{column} = ?")
                args.append(value)
        sql = "SELECT * FROM calibrations" + (f" WHERE {' AND '.join(where)}" if where else "") + " ORDER BY id DESC"
        if limit is not None:
            sql += " LIMIT ?"
            args.append(limit)
        with self._connect() as conn:
            rows = [dict(r) for r in conn.execute(sql, args)]
        for row in rows:
            for name in CALIBRATION_JSON_COLUMNS:
                row[name] = None if row[name] is None else json.loads(row[name])
        return rows

    def calibration_in_force(self, flight_id: int) -> int | None:
        """The calibration record whose uploaded parameters the flight flew with: the newest record of its
        vehicle, uploaded before the flight was kept, every set of its upload confirmed and each of those values
        the flight's own (its summary's ``calibration``, as float32); None when none is."""
        flight = self.get(flight_id)
        if flight.sysid is None or not flight.calibration:
            return None
        for record in self.calibrations(sysid=flight.sysid):
            sets = record["upload_sets"] or []
            if record["uploaded"] is None or record["uploaded"] > (flight.start_utc or flight.imported_at):
                continue
            if sets and all(s["state"] == "confirmed" and s["name"] in flight.calibration
                            and _same_float32(flight.calibration[s["name"]], s["stored"]) for s in sets):
                return int(record["id"])
        return None


def _utc_now_ms() -> str:
    """Now as UTC ISO 8601 to the millisecond (calibration records)."""
    return dt.datetime.now(dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _same_float32(a: float, b: float | None) -> bool:
    """Whether two values are the same once stored as float32 (ArduPilot's parameters)."""
    return b is not None and bool(np.float32(a) == np.float32(b))


COMPARED = ("attitude_deg", "euler_deg", "position_m", "velocity_rms_mps")  # of a run's metrics vs a reference


def comparison_row(run: Run) -> dict[str, Any]:
    """A run's line of the comparison table: its settings and seconds; ``vs_onboard`` and ``vs_truth`` (None
    where the log has no truth): the RMSE of :func:`backend.analysis.compare` (attitude_deg total / heading /
    inclination and euler_deg roll / pitch / yaw in degrees, position_m in m, velocity_rms_mps in m/s);
    ``nis``: the innovation summary per measurement component (None for a run older than it);
    ``height_source_switches``: how many times the height source switched."""
    m = run.metrics or {}

    def against(key: str) -> dict[str, Any] | None:
        ref = m.get(key)
        return None if ref is None else {k: ref[k] for k in COMPARED if k in ref}

    switches = m.get("height_source_switches")
    return {"run": run.id, "state": run.state, "created": run.created, "settings": run.settings,
            "seconds": run.seconds, "periodic_correction": m.get("periodic_correction"),
            "vs_onboard": against("vs_onboard"), "vs_truth": against("vs_truth"), "nis": m.get("nis"),
            "height_source_switches": None if switches is None else len(switches)}


def _sql_integer(value: int) -> bool:
    """Whether ``value`` fits an SQLite INTEGER (a larger id from a request names no row)."""
    return -(2**63) <= value < 2**63


def _sql_text(path: Path) -> str:
    """A path as the body of an SQL string literal."""
    return str(path).replace("'", "''")


__all__ = ["MIGRATIONS", "Flight", "FlightLibrary", "FlightNotFound", "ImportRefused", "ImportResult", "Run",
           "RunNotFound", "RunState", "comparison_row", "file_sha256", "finite_json", "log_reader_for"]
