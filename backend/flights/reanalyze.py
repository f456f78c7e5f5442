"""Fleet re-analysis: re-estimate many flights of the library with one set of settings, in parallel, on a local
process pool or on a Ray cluster (issue 8 section 6).

    ids = select_flights(library, "format = 'tlog' AND duration_s > 60")     # ReanalyzeError for bad SQL
    overrides = load_settings(Path("P.json"))                                # ReanalyzeError
    check_settings(library, ids, overrides)                                  # SettingsError, per field
    results = reanalyze(library.data_dir, ids, overrides, workers=4)         # or ray_address="local" / "HOST:6379"

The command line is ``wingbeat flights reanalyze [--where SQL] [--settings P.json] [--workers N] [--ray
ADDRESS] [--json]`` (:mod:`backend.cli`).

**One per-flight function.** :func:`reanalyze_flight` (module level, so a worker process or a Ray worker imports
it by name; its arguments and its :class:`FlightResult` are small and picklable) opens the library of the data
directory it is given and calls :meth:`FlightLibrary.add_run <backend.flights.library.FlightLibrary.add_run>` -
the library's own re-estimation, not a copy of it - so a run made here is the same as one made from the review
page: its series and metrics under ``series/flight_id=<id>/run=<run id>/``, its row in ``runs`` with the
settings as given. It never raises: whatever goes wrong with one flight (its log gone or unreadable, the flight
deleted meanwhile, the estimators failing: then the run is kept as "failed", as add_run keeps it) comes back as
that flight's ``error``, and the other flights go on. The process pool (:class:`ProcessPoolExecutor`, "spawn"
workers: the parent has DuckDB's and tqdm's threads, which a fork would copy mid-state) and Ray both run this
same function.

**SQLite with several writers: the workers write, through WAL.** Each worker stores its own run, in the
library's one short write transaction per run (``BEGIN IMMEDIATE``: insert the row, rename the series folder
written beforehand under a temporary name, commit). The database is in WAL mode, so readers (the server, the
other workers reading flight rows) never wait for a writer, and writers queue on SQLite's lock for up to the
library's busy timeout (30 s) - against transactions that last milliseconds, while a run's estimation lasts
seconds, so N workers do not contend in practice. The alternative, workers computing and the parent writing,
would need the re-estimation split in two (compute, store) inside the library; calling add_run as it is keeps
one code path for the review page, the server and this module. A worker killed mid-run leaves no row and at
most a ``.tmp-*`` series folder, which the library removes once stale.

**Ray: a shared data directory, on one host.** Nothing is shipped but the data directory's path, the flight id
and the settings: the Ray workers open the library at that same absolute path, with the same environment
installed (``pip install 'wingbeat[cluster]'``, the same version). Every node must therefore see the data
directory at that path - the logs are read and the series written there as plain files, which a shared
filesystem (NFS, CephFS, Lustre, ...) serves to other machines. The database is the limit: SQLite's WAL index
is shared memory, coherent only between the processes of one host, and SQLite does not support a WAL database
on a network filesystem (writers on two hosts would each trust a stale index and overwrite each other's
frames). So every process that opens the database must run on one host: the process pool, ``--ray local``,
or a Ray cluster whose nodes all run on the machine that holds the data directory. A cluster with nodes on
other hosts is refused (exit 2, naming them) before any task starts, rather than risk the library. Spanning
machines needs the other design: workers that only compute (reading the log from the shared filesystem or
shipped to them) and send the run back for this process to store - which needs :meth:`add_run` split into
compute and store inside the library, left for when its re-estimation path settles.

``--ray local`` starts a Ray instance of ``--workers`` CPUs (default the CPU count) without the dashboard, for
this command only; ``--ray ADDRESS`` joins a running cluster (``ray start --head`` ...; ``auto``) and runs one
task of one CPU per flight, at most ``--workers`` at a time when that is given. Ray is imported only then;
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
from typing import Any, Literal

from backend.flights.settings_schema import SettingsError, settings_from
from backend.link.log_process import LogReader
from estimators.pipeline import PipelineSettings

ResultState = Literal["done", "failed", "error"]
LOCAL = "local"  # --ray local: a Ray instance started for this command
RAY_EXTRA_HINT = "pip install 'wingbeat[cluster]' (or pip install ray)"
RAY_LOCAL_OBJECT_STORE = 256 * 2**20  # bytes of Ray's object store on a local instance (results are small)
RAY_CONNECT_TIMEOUT_S = 5.0  # s for a cluster's address to accept a TCP connection before Ray is asked to join
RAY_LOCAL_ATTEMPTS = 2  # starts of a local instance tried (each bounded by Ray: ~30 s for its raylet)


class ReanalyzeError(ValueError):
    """A fleet re-analysis that cannot start: bad SQL, an unreadable settings file, Ray unavailable."""


@dataclass(frozen=True, slots=True)
class FlightResult:
    """One flight's outcome. state: "done" (run stored), "failed" (the estimators failed: the run is stored as
    failed, ``error`` says why) or "error" (no run stored: ``error`` says why); seconds: s of wall time in the
    worker; summary: the run's line of the comparison table (:func:`~backend.flights.library.comparison_row`:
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


# --------------------------------------------------------------------------------------- the per-flight function
def reanalyze_flight(data_dir: str | Path, flight_id: int, overrides: dict[str, Any],
                     reader: LogReader | None = None) -> FlightResult:
    """Re-estimate flight ``flight_id`` of the library in ``data_dir`` with ``overrides`` and store the run
    (:meth:`FlightLibrary.add_run`); returns its :class:`FlightResult`, never raises (module docstring).
    reader: the library's log reader (default: :func:`~backend.link.log_process.read_log_isolated`)."""
    started = time.perf_counter()
    host = socket.gethostname()
    try:
        from backend.flights.library import FlightLibrary, comparison_row

        run = FlightLibrary(Path(data_dir), reader=reader).add_run(int(flight_id), overrides)
    except Exception as exc:  # (whatever it is, it is this flight's: the others go on)
        return FlightResult(int(flight_id), None, "error", time.perf_counter() - started, None,
                            _error_text(exc), host)
    row = comparison_row(run)
    summary = {k: v for k, v in row.items() if k not in ("settings", "run", "state", "created", "seconds")}
    return FlightResult(run.flight_id, run.id, "done" if run.state == "done" else "failed",
                        time.perf_counter() - started, summary, run.message if run.state != "done" else None, host)


def _error_text(exc: BaseException) -> str:
    from backend.flights.library import FlightNotFound
    from backend.link.logs import LogError

    if isinstance(exc, LogError | SettingsError | FlightNotFound):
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
def reanalyze(data_dir: Path, flight_ids: Sequence[int], overrides: dict[str, Any], *, workers: int | None = None,
              ray_address: str | None = None, reader: LogReader | None = None,
              on_result: Callable[[FlightResult], None] | None = None) -> list[FlightResult]:
    """Run :func:`reanalyze_flight` for every flight of ``flight_ids``: on a process pool of ``workers``
    processes (default the CPU count), or on Ray when ``ray_address`` is given ("local": a local instance of
    ``workers`` CPUs). on_result: called in this process with each result as it comes. Returns the results by
    flight id. ReanalyzeError when Ray is not installed or cannot be reached, or when the cluster has nodes on
    other hosts (module docstring)."""
    data_dir = Path(data_dir).resolve()
    if workers is not None and workers < 1:
        raise ReanalyzeError(f"--workers must be at least 1, not {workers}")
    if not flight_ids:
        return []
    results: list[FlightResult] = []

    def got(result: FlightResult) -> None:
        results.append(result)
        if on_result is not None:
            on_result(result)

    args = [(str(data_dir), int(f), overrides, reader) for f in flight_ids]
    if ray_address is None:
        _on_processes(args, workers, got)
    else:
        _on_ray(ray_address, args, workers, got)
    return sorted(results, key=lambda r: r.flight_id)


def _lost(args: tuple, exc: BaseException, seconds: float) -> FlightResult:
    """The result of a flight whose worker died (or whose task was lost) before it answered."""
    return FlightResult(int(args[1]), None, "error", seconds, None,
                        f"its worker ended without an answer ({type(exc).__name__}: {exc})")


def _on_processes(args: list[tuple], workers: int | None, got: Callable[[FlightResult], None]) -> None:
    count = min(workers or os.cpu_count() or 1, len(args))
    with ProcessPoolExecutor(count, mp_context=multiprocessing.get_context("spawn")) as pool:
        started = time.perf_counter()
        pending: dict[Future, tuple] = {pool.submit(reanalyze_flight, *a): a for a in args}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    a = pending.pop(future)
                    try:
                        got(future.result())
                    except Exception as exc:  # BrokenProcessPool: a worker was killed (out of memory...)
                        got(_lost(a, exc, time.perf_counter() - started))
        except BaseException:  # Ctrl-C: the flights not started are not started; the running ones finish
            pool.shutdown(wait=True, cancel_futures=True)
            raise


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


def _other_hosts(ray: Any) -> list[str]:
    """The addresses of the cluster's alive nodes that are not on this host (Ray's address of this node, or
    one of this host's own)."""
    here = {"127.0.0.1", "localhost", ray.util.get_node_ip_address()}
    try:
        here.add(socket.gethostbyname(socket.gethostname()))
    except OSError:
        pass
    nodes = [n.get("NodeManagerAddress") for n in ray.nodes() if n.get("Alive")]
    return sorted({n for n in nodes if n and n not in here})


def _on_ray(address: str, args: list[tuple], workers: int | None, got: Callable[[FlightResult], None]) -> None:
    ray = _import_ray()
    _start_ray(ray, address, workers)
    try:
        if others := _other_hosts(ray):
            raise ReanalyzeError(
                f"the Ray cluster at {address} has nodes on other hosts ({', '.join(others)}): their workers would "
                f"write the library's SQLite database in {args[0][0]} from there, and SQLite's WAL is not safe "
                "across hosts; run on one host (--ray local, the process pool) - see backend/flights/reanalyze.py")
        task = ray.remote(num_cpus=1, max_retries=0)(reanalyze_flight)
        window = len(args) if workers is None or address == LOCAL else workers  # (local: its CPUs bound it)
        queue = list(args)
        pending: dict[Any, tuple] = {}
        started = time.perf_counter()
        while queue or pending:
            while queue and len(pending) < window:
                a = queue.pop(0)
                pending[task.remote(*a)] = a
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                a = pending.pop(ref)
                try:
                    got(ray.get(ref))
                except Exception as exc:  # a worker or node lost (reanalyze_flight itself never raises)
                    got(_lost(a, exc, time.perf_counter() - started))
    finally:
        ray.shutdown()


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


__all__ = ["FlightResult", "ReanalyzeError", "SUMMARY_COLUMNS", "check_settings", "load_settings", "reanalyze",
           "reanalyze_flight", "select_flights", "summary_row"]
