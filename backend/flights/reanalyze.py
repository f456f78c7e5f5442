"""Fleet re-analysis: re-estimate many flights of the library with one set of settings, in parallel, on a local
process pool or on a Ray cluster (issue 8 section 6).

    ids = select_flights(library, "format = 'tlog' AND duration_s > 60")     # ReanalyzeError for bad SQL
    overrides = load_settings(Path("P.json"))                                # ReanalyzeError
    check_settings(library, ids, overrides)                                  # SettingsError, per field
    results = reanalyze(library.data_dir, ids, overrides, workers=4)         # or ray_address="local" / "HOST:6379"

The command line is ``wingbeat flights reanalyze [--where SQL] [--settings P.json] [--workers N] [--ray
ADDRESS] [--json]`` (:mod:`backend.cli`).

**One per-flight function; the workers compute, this process stores.** Every flight is one call of
:func:`backend.flights.rerun.compute_run` - the function the server's own re-estimations run - in a worker: it
takes the flight's decoded log and the settings and returns the run's tables (Parquet bytes) and metrics,
touching neither the database nor the data directory. This process alone opens the library: for each flight it
gets the log ready (:meth:`FlightLibrary.run_source <backend.flights.library.FlightLibrary.run_source>`: the log
stored at import; a flight imported before the store has its log read here, once, and stored), hands it to a
worker, and stores each run as it comes back (:meth:`FlightLibrary.store_run
<backend.flights.library.FlightLibrary.store_run>`: its series under ``series/flight_id=<id>/run=<run id>/``,
its row in ``runs`` with the settings as given - the same run as one made from the review page). At most
``WINDOW_PER_WORKER`` flights per worker are outstanding at a time, so a fleet of long flights holds a bounded
number of logs and results in memory. Whatever goes wrong with one flight (its log gone or unreadable, the
flight deleted meanwhile, its worker lost; the estimators failing: then the run is kept as "failed") is that
flight's ``error``, and the other flights go on. The process pool (:class:`ProcessPoolExecutor`, "spawn"
workers: the parent has DuckDB's and tqdm's threads, which a fork would copy mid-state) gives its workers the
stored log's folder (they are on this host); Ray gives them the stored log's bytes
(:func:`~backend.flights.stored_log.pack_stored_log`, put into Ray's object store with ``ray.put``), so that a
Ray worker reads nothing but what it is sent: a cluster's nodes on other hosts need this program installed
(``pip install 'wingbeat[cluster]'``, the same version), not the data directory. The SQLite database (WAL: its
index is shared memory, coherent between the processes of one host only) is written by this process alone.

``--ray local`` starts a Ray instance of ``--workers`` CPUs (default the CPU count) without the dashboard, for
this command only; ``--ray ADDRESS`` joins a running cluster (``ray start --head`` ...; ``auto``) and runs one
task of one CPU per flight, at most ``WINDOW_PER_WORKER`` times ``--workers`` (default: the cluster's CPUs) of
them outstanding. Ray is imported only then;
without the ``cluster`` extra the command says how to install it.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import re
import socket
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

from backend.flights.rerun import RunOutput, RunSource, RunSourceError, compute_run
from backend.flights.settings_schema import SettingsError, settings_from
from backend.flights.stored_log import pack_stored_log
from backend.link.log_process import LogReader
from estimators.pipeline import PipelineSettings

ResultState = Literal["done", "failed", "error"]
LOCAL = "local"  # --ray local: a Ray instance started for this command
RAY_EXTRA_HINT = "pip install 'wingbeat[cluster]' (or pip install ray)"
RAY_LOCAL_OBJECT_STORE = 512 * 2**20  # bytes of Ray's object store on a local instance (logs and runs: ~0.2 GB
# per hour of flight outstanding; Ray spills to disk beyond it)
WINDOW_PER_WORKER = 2  # flights outstanding per worker: one computing, one ready for when it finishes
RAY_CONNECT_TIMEOUT_S = 5.0  # s for a cluster's address to accept a TCP connection before Ray is asked to join
RAY_LOCAL_ATTEMPTS = 2  # starts of a local instance tried (each bounded by Ray: ~30 s for its raylet)


class ReanalyzeError(ValueError):
    """A fleet re-analysis that cannot start: bad SQL, an unreadable settings file, Ray unavailable."""


@dataclass(frozen=True, slots=True)
class FlightResult:
    """One flight's outcome. state: "done" (run stored), "failed" (the estimators failed: the run is stored as
    failed, ``error`` says why) or "error" (no run stored: ``error`` says why); seconds: s of wall time from its
    log made ready here to its run stored; summary: the run's line of the comparison table
    (:func:`~backend.flights.library.comparison_row`:
    RMSE vs onboard and vs truth, NIS, height-source switches) without the settings; host: where it ran."""

    flight_id: int
    run_id: int | None
    state: ResultState
    seconds: float
    summary: dict[str, Any] | None
    error: str | None
    host: str | None = None

    @property
    def ok(self) -> bool:
        return self.state == "done"

    def to_json(self) -> dict[str, Any]:
        from backend.flights.library import finite_json

        return finite_json(asdict(self))


# --------------------------------------------------------------------------------------- one flight, stored here
def _stored(library: Any, flight_id: int, overrides: dict[str, Any], output: RunOutput, started: float,
            prepare_s: float) -> FlightResult:
    """Store a flight's computed run (:meth:`FlightLibrary.store_run`) and give its result; never raises."""
    try:
        run = library.store_run(flight_id, overrides, output, started, prepare_s)
    except Exception as exc:  # (the flight deleted meanwhile, a full disk: this flight's)
        return FlightResult(flight_id, None, "error", time.perf_counter() - started, None, _error_text(exc))
    from backend.flights.library import comparison_row

    row = comparison_row(run)
    summary = {k: v for k, v in row.items() if k not in ("settings", "run", "state", "created", "seconds")}
    host = ((output.metrics or {}).get("run_worker") or {}).get("host")
    return FlightResult(run.flight_id, run.id, "done" if run.state == "done" else "failed",
                        time.perf_counter() - started, summary, run.message if run.state != "done" else None, host)


def _error_text(exc: BaseException) -> str:
    from backend.flights.library import FlightNotFound
    from backend.link.logs import LogError

    if isinstance(exc, LogError | SettingsError | FlightNotFound | RunSourceError):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


# --------------------------------------------------------------------------------------- before any work
def select_flights(library: Any, where: str | None = None) -> list[int]:
    """The ids of the library's flights that ``where`` (an SQL condition over the columns of the ``flights``
    table, DuckDB's dialect; the ``states`` view may be used in a subquery) selects, by id; every flight when
    None. ReanalyzeError for a condition that is not valid SQL or not a condition."""
    where = None if where is None else re.sub(r"^\s*where\s+", "", where, flags=re.IGNORECASE)  # ("WHERE x" too)
    if where is None or not where.strip():
        return [f.id for f in library.list()]
    if ";" in where:
        raise ReanalyzeError(f"--where {where!r}: one condition, without ';'")
    try:
        table = library.query(f"SELECT id FROM flights WHERE ({where}) ORDER BY id")
    except ValueError as exc:
        raise ReanalyzeError(f"--where {where!r}: {exc}") from exc
    return [int(i) for i in table.column("id").to_pylist()]


def load_settings(path: Path | None) -> dict[str, Any]:
    """The overrides of a settings file: a JSON object of the form of
    :mod:`backend.flights.settings_schema` (``{}`` without a file). ReanalyzeError when unreadable."""
    if path is None:
        return {}
    try:
        value = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ReanalyzeError(f"{path}: cannot read the settings ({exc})") from exc
    except json.JSONDecodeError as exc:
        raise ReanalyzeError(f"{path}: not JSON ({exc})") from exc
    if not isinstance(value, dict):
        raise ReanalyzeError(f"{path}: the settings must be a JSON object (e.g. {{\"attitude\": {{\"kp\": 0.5}}}}), "
                             f"not {type(value).__name__}")
    return value


def check_settings(library: Any, flight_ids: Iterable[int], overrides: dict[str, Any]) -> None:
    """Validate ``overrides`` without reading any log: against the default settings, then against each
    selected flight's vehicle settings (:meth:`FlightLibrary.check_overrides`). Raises SettingsError with one
    message per bad field (a field bad for some flights only names them)."""
    settings_from(overrides, PipelineSettings())
    errors: dict[str, str] = {}
    bad_for: dict[str, list[int]] = {}
    for flight_id in flight_ids:
        try:
            library.check_overrides(flight_id, overrides)
        except SettingsError as exc:
            for field, message in exc.errors.items():
                errors.setdefault(field, message)
                bad_for.setdefault(field, []).append(flight_id)
    if errors:
        raise SettingsError({f: f"{m} (flight{'s' if len(bad_for[f]) > 1 else ''} "
                                f"{', '.join(map(str, bad_for[f]))})" for f, m in errors.items()})


# --------------------------------------------------------------------------------------- in parallel
class _Backend(Protocol):
    """Where the flights are computed: the process pool or Ray."""

    slots: int  # workers: WINDOW_PER_WORKER times this many flights outstanding at most

    def submit(self, source: RunSource, overrides: dict[str, Any], name: str) -> Any: ...

    def wait(self, handles: list[Any]) -> list[Any]: ...

    def result(self, handle: Any) -> RunOutput: ...


class _Processes:
    """A local pool of "spawn" processes; a worker is given the stored log's folder (it is on this host)."""

    def __init__(self, workers: int) -> None:
        self.slots = workers
        self.pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, source: RunSource, overrides: dict[str, Any], name: str) -> Future:
        return self.pool.submit(compute_run, source, overrides, name)

    def wait(self, handles: list[Future]) -> list[Future]:
        return list(wait(handles, return_when=FIRST_COMPLETED).done)

    def result(self, handle: Future) -> RunOutput:
        return handle.result()

    def close(self, interrupted: bool) -> None:
        """Shut the pool down; interrupted (Ctrl-C): the flights not started are not started, the running ones
        finish."""
        self.pool.shutdown(wait=True, cancel_futures=interrupted)


class _Ray:
    """Ray tasks of one CPU each; a task is given the stored log's bytes through the object store."""

    def __init__(self, ray: Any, slots: int) -> None:
        self.ray = ray
        self.slots = slots
        self.task = ray.remote(num_cpus=1, max_retries=0)(compute_run)

    def submit(self, source: RunSource, overrides: dict[str, Any], name: str) -> Any:
        if isinstance(source, Path):
            packed = pack_stored_log(source)
            if packed is None:
                raise RunSourceError(f"{source}: the stored log cannot be packed (cut short, or of another version)")
            source = packed
        return self.task.remote(self.ray.put(source), overrides, name)  # (the worker gets the bytes themselves)

    def wait(self, handles: list[Any]) -> list[Any]:
        done, _ = self.ray.wait(handles, num_returns=1)
        return done

    def result(self, handle: Any) -> RunOutput:
        return self.ray.get(handle)


def _drive(library: Any, flight_ids: Sequence[int], overrides: dict[str, Any], backend: _Backend,
           got: Callable[[FlightResult], None]) -> None:
    """Each flight's log made ready and submitted, at most ``WINDOW_PER_WORKER * backend.slots`` outstanding, and
    each run stored as it comes back (module docstring)."""
    queue = list(flight_ids)
    pending: dict[Any, tuple[int, float, float]] = {}  # handle -> (flight id, started, s to get its log ready)
    window = WINDOW_PER_WORKER * backend.slots
    while queue or pending:
        while queue and len(pending) < window:
            flight_id = int(queue.pop(0))
            started = time.perf_counter()
            try:
                source = library.run_source(flight_id)
                handle = backend.submit(source, overrides, str(library.get(flight_id).file))
            except Exception as exc:  # its log gone, the flight deleted, a broken pool: this flight's
                got(FlightResult(flight_id, None, "error", time.perf_counter() - started, None, _error_text(exc)))
                continue
            pending[handle] = (flight_id, started, time.perf_counter() - started)
        if not pending:
            continue
        for handle in backend.wait(list(pending)):
            flight_id, started, prepare_s = pending.pop(handle)
            try:
                output = backend.result(handle)
            except Exception as exc:  # the worker's error (RunSourceError...), or a worker or node lost
                got(FlightResult(flight_id, None, "error", time.perf_counter() - started, None, _lost(exc)))
                continue
            got(_stored(library, flight_id, overrides, output, started, prepare_s))


def reanalyze(data_dir: Path, flight_ids: Sequence[int], overrides: dict[str, Any], *, workers: int | None = None,
              ray_address: str | None = None, reader: LogReader | None = None,
              on_result: Callable[[FlightResult], None] | None = None) -> list[FlightResult]:
    """Re-estimate every flight of ``flight_ids`` with ``overrides`` and store the runs (module docstring): on a
    process pool of ``workers`` processes (default the CPU count), or on Ray when ``ray_address`` is given
    ("local": a local instance of ``workers`` CPUs). reader: the library's log reader, for a flight whose log
    must be read again (default: :func:`~backend.link.log_process.read_log_isolated`). on_result: called in
    this process with each result as it comes. Returns the results by flight id. ReanalyzeError when Ray is not
    installed or cannot be reached."""
    from backend.flights.library import FlightLibrary

    if workers is not None and workers < 1:
        raise ReanalyzeError(f"--workers must be at least 1, not {workers}")
    if not flight_ids:
        return []
    library = FlightLibrary(Path(data_dir).resolve(), reader=reader)
    results: list[FlightResult] = []

    def got(result: FlightResult) -> None:
        results.append(result)
        if on_result is not None:
            on_result(result)

    if ray_address is None:
        processes = _Processes(min(workers or os.cpu_count() or 1, len(flight_ids)))
        interrupted = False
        try:
            _drive(library, flight_ids, overrides, processes, got)
        except BaseException:
            interrupted = True
            raise
        finally:
            processes.close(interrupted)
    else:
        ray = _import_ray()
        _start_ray(ray, ray_address, workers)
        try:
            cpus = int(ray.cluster_resources().get("CPU", 1))
            slots = workers if workers is not None and ray_address != LOCAL else max(cpus, 1)
            _drive(library, flight_ids, overrides, _Ray(ray, slots), got)
        finally:
            ray.shutdown()
    return sorted(results, key=lambda r: r.flight_id)


def _lost(exc: BaseException) -> str:
    """The error of a flight whose worker failed or ended (or whose task was lost) before it answered."""
    if isinstance(exc, RunSourceError | SettingsError):
        return str(exc)
    return f"its worker ended without an answer ({type(exc).__name__}: {exc})"


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise ReanalyzeError(f"--ray needs Ray, which is not installed (the optional 'cluster' extra): "
                             f"{RAY_EXTRA_HINT}") from exc
    return ray


def _start_ray(ray: Any, address: str, workers: int | None) -> None:
    """Join the cluster at ``address``, or start a local instance ("local") of ``workers`` CPUs (default the
    CPU count), no dashboard, its workers' output not copied here. Ray bounds its own start (its raylet must
    register within 30 s); on a loaded machine a local start that timed out is tried once more."""
    common = {"log_to_driver": False, "configure_logging": False}
    where = "start a local Ray instance" if address == LOCAL else f"join the Ray cluster at {address}"
    attempts = RAY_LOCAL_ATTEMPTS if address == LOCAL else 1
    for attempt in range(1, attempts + 1):
        try:
            if address == LOCAL:
                os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # (an instance of our own: nothing reported)
                ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                         object_store_memory=RAY_LOCAL_OBJECT_STORE, **common)
            else:
                _check_reachable(address)
                ray.init(address=address, **common)
            return
        except ReanalyzeError:
            raise
        except Exception as exc:  # (ConnectionError, RuntimeError, ValueError...: Ray's own words say which)
            ray.shutdown()  # (whatever it had started)
            if attempt == attempts:
                raise ReanalyzeError(f"cannot {where}: {' '.join(str(exc).split())}") from exc


def _check_reachable(address: str) -> None:
    """For an address of the form ``[ray://]HOST:PORT``: ReanalyzeError unless something accepts a TCP
    connection there within RAY_CONNECT_TIMEOUT_S (Ray itself would wait for minutes); others ("auto") pass."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise ReanalyzeError(f"cannot reach the Ray cluster at {address} ({exc}); is it started (ray start "
                             "--head)?") from exc


# --------------------------------------------------------------------------------------- reporting
SUMMARY_COLUMNS = ("flight", "run", "state", "seconds", "attitude_rmse_deg", "horizontal_rmse_m", "error")


def summary_row(result: FlightResult) -> list[Any]:
    """A result's line of the summary table: flight, run, state, seconds, and ours vs onboard - the total
    attitude RMSE (deg) and the horizontal position RMSE (m) - or the error."""
    vs = (result.summary or {}).get("vs_onboard") or {}
    attitude = (vs.get("attitude_deg") or {}).get("total")
    horizontal = (vs.get("position_m") or {}).get("horizontal_rms")
    return [result.flight_id, result.run_id, result.state, round(result.seconds, 2), attitude, horizontal,
            result.error]


__all__ = ["FlightResult", "ReanalyzeError", "SUMMARY_COLUMNS", "WINDOW_PER_WORKER", "check_settings",
           "load_settings", "reanalyze", "select_flights", "summary_row"]
