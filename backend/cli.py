"""The ``wingbeat`` command line (DESIGN.md "Interfaces"): offline estimation, calibration, simulation, flights.

The flight library commands (``wingbeat import``, ``wingbeat flights``) work on ``WINGBEAT_DATA_DIR``, which
the server shares.

Every command validates its input first and writes nothing when it fails; errors go to stderr as one
line naming the file and what was wrong, with exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sqlite3
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from backend.tables import TableError, read_numeric_csv, write_csv, write_json

if TYPE_CHECKING:
    from backend.flights.library import FlightLibrary

EXIT_USAGE = 2

ATTITUDE_COLUMNS = ("t", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z", "mag_x", "mag_y", "mag_z")
CALIBRATION_COLUMNS = {
    "gyro": ("t", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z"),
    "accel": ("t", "acc_x", "acc_y", "acc_z"),
    "mag": ("t", "mag_x", "mag_y", "mag_z"),
}


class CliError(Exception):
    """A user-facing failure: printed as one line, exit status 2."""


def _vectors(table: dict[str, np.ndarray], prefix: str) -> np.ndarray:
    return np.column_stack([table[f"{prefix}_{axis}"] for axis in "xyz"])


def _check_time(path: Path, t: np.ndarray) -> None:
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        lines = ", ".join(str(i + 3) for i in bad[:10])
        raise CliError(f"{path}: time t must increase strictly; it does not at line(s) {lines}")


def _load_settings(cls: type, path: Path | None) -> object:
    """A settings dataclass with the fields given in a JSON file overriding the defaults."""
    if path is None:
        return cls()
    try:
        overrides = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise CliError(f"{path}: cannot read parameters ({exc})") from exc
    if not isinstance(overrides, dict):
        raise CliError(f"{path}: parameters must be a JSON object of setting names to values")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise CliError(f"{path}: unknown parameter(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    try:
        return cls(**overrides)
    except (TypeError, ValueError) as exc:
        raise CliError(f"{path}: invalid parameters ({exc})") from exc


def cmd_estimate_attitude(args: argparse.Namespace) -> None:
    """``wingbeat estimate attitude IN.csv -o OUT.csv [--params P.json]``."""
    from estimators.attitude import AttitudeSettings, estimate_attitude

    settings = _load_settings(AttitudeSettings, args.params)
    table = read_numeric_csv(args.input, ATTITUDE_COLUMNS)
    _check_time(args.input, table["t"])
    q = estimate_attitude(table["t"], _vectors(table, "gyro"), _vectors(table, "acc"),
                          _vectors(table, "mag"), settings=settings)
    write_csv(args.output, {"t": table["t"], "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2],
                                    "qz": q[:, 3]})
    print(f"wrote {len(q)} attitudes to {args.output}")


def cmd_calibrate(args: argparse.Namespace) -> None:
    """``wingbeat calibrate {gyro,accel,mag} SAMPLES.csv -o PARAMS.json``."""
    from estimators import calibration

    table = read_numeric_csv(args.samples, CALIBRATION_COLUMNS[args.sensor])
    _check_time(args.samples, table["t"])
    if args.sensor == "gyro":
        result = calibration.calibrate_gyro(table["t"], _vectors(table, "gyro"), _vectors(table, "acc"))
    elif args.sensor == "accel":
        result = calibration.calibrate_accel(_vectors(table, "acc"), t=table["t"])
    else:
        result = calibration.calibrate_mag(_vectors(table, "mag"), units=args.units)
    write_json(args.output, result.to_json_dict())
    verdict = "accepted" if result.accepted else f"REFUSED: {result.reason}"
    print(f"{args.sensor} calibration: fitness {result.fitness:.4g} {result.units}, {verdict}")
    print(f"wrote {args.output}")


def cmd_sim(args: argparse.Namespace) -> None:
    """``wingbeat sim --scenario NAME [--duration S] [--seed N] (-o DIR | --link URL [--speed X])``:
    sensor streams and truth as CSV, or the vehicle as a MAVLink endpoint."""
    from backend.sim import SCENARIOS, simulate, write_csv

    if args.scenario not in SCENARIOS:
        raise CliError(f"unknown scenario {args.scenario!r}; choose one of {', '.join(sorted(SCENARIOS))}")
    if args.link is not None:
        from backend.link.spec import LinkSpecError, parse_link
        from backend.sim.vehicle import run_vehicle

        try:
            parse_link(args.link)
        except LinkSpecError as exc:
            raise CliError(str(exc)) from exc
        print(f"simulated flapping-wing vehicle ({args.scenario}, seed {args.seed}) on {args.link} "
              f"at {args.speed}x; Ctrl-C stops it", flush=True)
        try:
            run_vehicle(args.link, args.speed, args.scenario, args.seed, args.duration)
        except KeyboardInterrupt:
            print("stopped")
        return
    if args.output is None:
        raise CliError("give -o DIR (CSV files) or --link URL (a live MAVLink vehicle)")
    result = simulate(args.scenario, seed=args.seed, duration=args.duration)
    for path in write_csv(result, args.output):
        print(f"wrote {path}")


def cmd_evaluate(args: argparse.Namespace) -> None:
    """``wingbeat evaluate [--scenario circuit]``: fly a simulated scenario through the pipeline, print
    the accuracy table against the simulator's truth."""
    from backend.evaluation import evaluate, format_report
    from backend.sim import simulate

    print(f"simulating {args.scenario!r} (seed {args.seed}) ...", flush=True)
    result = simulate(args.scenario, seed=args.seed, duration=args.duration)
    print(format_report(evaluate(result)))


def cmd_analyze(args: argparse.Namespace) -> None:
    """``wingbeat analyze LOG -o DIR``: the whole pipeline over a .tlog/.bin/.ulg (gzip allowed)."""
    from tqdm import tqdm

    from backend.analysis import analyze
    from backend.link.logs import LogError

    with tqdm(total=100, unit="%", desc=f"reading {args.log.name}", bar_format="{l_bar}{bar}| {n:.0f}%") as bar:
        def progress(fraction: float) -> None:
            bar.update(100 * fraction - bar.n)

        try:
            metrics = analyze(args.log, args.output, progress)
        except LogError as exc:
            raise CliError(str(exc)) from exc
    vs = metrics["vs_onboard"]
    att = vs.get("attitude_deg")
    print(f"{metrics['format']} log, {metrics['duration_s']:.0f} s; ours vs onboard: "
          + (f"attitude {att['total']:.2f} deg total RMS" if att else "no onboard attitude")
          + (f", horizontal {vs['position_m']['horizontal_rms']:.2f} m RMS"
             if vs["position_m"]["horizontal_rms"] is not None else ""))
    if "vs_truth" in metrics and metrics["vs_truth"].get("attitude_deg"):
        print(f"ours vs truth: attitude {metrics['vs_truth']['attitude_deg']['total']:.2f} deg total RMS")
    for warning in metrics["warnings"]:
        print(f"note: {warning}")
    print(f"wrote {args.output / 'states.csv'}, {args.output / 'metrics.json'} and {args.output / 'report.png'}")


def cmd_serve(args: argparse.Namespace) -> None:
    """``wingbeat serve --link URL | --log FILE [--host H] [--port P]``: the ground station server."""
    from backend.config import Settings
    from backend.link.spec import LinkSpecError, parse_link
    from backend.server import dashboard_url, serve

    if (args.link is None) == (args.log is None):
        raise CliError("give exactly one of --link URL or --log FILE")
    if args.link is not None:
        try:
            parse_link(args.link)
        except LinkSpecError as exc:
            raise CliError(str(exc)) from exc
    if args.log is not None and not args.log.is_file():
        raise CliError(f"{args.log}: no such log file")
    settings = Settings(host=args.host, port=args.port, link=args.link, log=args.log)
    print(f"Wingbeat: dashboard at {dashboard_url(settings)} (API docs at /docs; changes need the token)", flush=True)
    serve(settings)


def cmd_demo(args: argparse.Namespace) -> None:
    """``wingbeat demo [--host H] [--port P] [--speed X]``: server plus the simulated vehicle over UDP."""
    from backend.server import demo

    demo(args.host, args.port, args.speed)


def _library() -> FlightLibrary:
    """The flight library of ``WINGBEAT_DATA_DIR`` (Settings), reading logs under the server's limits."""
    from pydantic import ValidationError

    from backend.config import MIB, Settings
    from backend.flights.library import FlightLibrary, log_reader_for

    try:
        settings = Settings()
    except ValidationError as exc:
        raise CliError(f"invalid WINGBEAT_* settings: {' '.join(str(exc).split())}") from exc
    try:
        return FlightLibrary(settings.data_dir, reader=log_reader_for(settings),
                             max_bytes=int(settings.max_upload_mb * MIB))
    except (OSError, sqlite3.Error, RuntimeError) as exc:
        raise CliError(f"{settings.data_dir}: cannot open the flight library ({exc})") from exc


def _print_table(names: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    """Rows as aligned text columns under a header (floats to 6 significant digits, None as empty)."""
    def cell(value: object) -> str:
        if value is None:
            return ""
        return f"{value:.6g}" if isinstance(value, float) else str(value)

    cells = [[cell(v) for v in row] for row in rows]
    widths = [max([len(n), *(len(r[i]) for r in cells)]) for i, n in enumerate(names)]
    for row in [list(names), *cells]:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())


def cmd_import(args: argparse.Namespace) -> None:
    """``wingbeat import FILES...``: each log into the flight library (a progress bar each); a duplicate is
    named with the flight it duplicates; a refused file is reported on stderr and the others still imported
    (exit status 2 when any was refused)."""
    from tqdm import tqdm

    from backend.flights.library import ImportRefused

    library = _library()
    refused = 0
    for path in args.files:
        with tqdm(total=100, unit="%", desc=f"importing {path.name}", bar_format="{l_bar}{bar}| {n:.0f}%",
                  leave=False) as bar:
            def progress(fraction: float, bar: tqdm = bar) -> None:
                bar.update(100 * fraction - bar.n)

            try:
                result = library.import_file(path, progress=progress)
            except ImportRefused as exc:
                result, message = None, str(exc)
            except OSError as exc:  # not the file's fault (a full disk...), but this file is not in the library
                result, message = None, f"{path}: not imported: {exc}"
        if result is None:
            refused += 1
            print(f"wingbeat: error: {message}", file=sys.stderr)
        elif result.duplicate:
            print(f"duplicate: {path} is already flight {result.flight.id} ({result.flight.file})")
        else:
            f = result.flight
            distance = "no GPS fix" if f.distance_m is None else f"{f.distance_m:.0f} m flown"
            print(f"added flight {f.id}: {path} ({f.format}, {f.duration_s:.0f} s, {distance})")
    if refused:
        raise CliError(f"{refused} of {len(args.files)} files refused (the others are in the library)")


def cmd_flights_list(args: argparse.Namespace) -> None:
    """``wingbeat flights list [--json]``: every flight in the library."""
    flights = _library().list()
    if args.json:
        print(json.dumps([f.to_json() for f in flights], indent=2))
        return
    _print_table(["id", "source", "format", "start_utc", "duration_s", "distance_m", "max_alt_m", "vehicle", "file"],
                 [[f.id, f.source, f.format, f.start_utc, f.duration_s, f.distance_m, f.max_alt_m,
                   f.firmware or f"MAV_TYPE {f.mav_type}", f.file.name] for f in flights])


def cmd_flights_query(args: argparse.Namespace) -> None:
    """``wingbeat flights query "SQL" [--json]``: DuckDB over the views ``flights`` and ``states``."""
    try:
        table = _library().query(args.sql)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    if args.json:
        print(json.dumps(table.to_pylist(), indent=2, default=str))
        return
    _print_table(table.column_names, [list(r.values()) for r in table.to_pylist()])


def cmd_flights_export(args: argparse.Namespace) -> None:
    """``wingbeat flights export ID --format csv|kml|gpx|html|log -o FILE``: one flight as states CSV, tracks
    (KML, GPX), a self-contained HTML report or its original log (:mod:`backend.flights.export`)."""
    from backend.flights.export import export_flight
    from backend.flights.library import FlightNotFound

    library = _library()
    try:
        path = export_flight(library, args.id, args.format, args.output)
    except (FlightNotFound, ValueError) as exc:  # no such flight; an unknown format; a kept log unreadable now
        raise CliError(str(exc)) from exc
    except OSError as exc:
        raise CliError(f"{args.output}: not written: {exc}") from exc
    print(f"wrote flight {args.id} as {args.format} to {path}")


def cmd_flights_reanalyze(args: argparse.Namespace) -> None:
    """``wingbeat flights reanalyze [--where SQL] [--settings P.json] [--workers N] [--ray ADDRESS] [--json]``:
    re-estimate the selected flights in parallel (:mod:`backend.flights.reanalyze`), a progress bar, then a
    summary table; exit status 2 when any flight failed (the others' runs are stored)."""
    from tqdm import tqdm

    from backend.config import Settings
    from backend.flights import reanalyze as fleet
    from backend.flights.library import log_reader_for
    from backend.flights.settings_schema import SettingsError

    library = _library()
    try:
        overrides = fleet.load_settings(args.settings)
        ids = fleet.select_flights(library, args.where)
        fleet.check_settings(library, ids, overrides)
    except SettingsError as exc:
        raise CliError(f"{args.settings}: invalid settings: {exc}") from exc
    except fleet.ReanalyzeError as exc:
        raise CliError(str(exc)) from exc
    if not ids:
        print("no flight selected" + (f" by --where {args.where!r}" if args.where else " (the library is empty)"),
              file=sys.stderr)
    with tqdm(total=len(ids), unit="flight", desc="re-estimating", disable=not ids) as bar:
        def done(result: object) -> None:
            bar.update(1)

        try:
            results = fleet.reanalyze(library.data_dir, ids, overrides, workers=args.workers, ray_address=args.ray,
                                      reader=log_reader_for(Settings()), on_result=done)
        except fleet.ReanalyzeError as exc:
            raise CliError(str(exc)) from exc
    if args.json:
        print(json.dumps({"settings": overrides, "backend": "ray" if args.ray else "processes",
                          "results": [r.to_json() for r in results]}, indent=2))
    elif results:
        _print_table(fleet.SUMMARY_COLUMNS, [fleet.summary_row(r) for r in results])
    failed = [r for r in results if not r.ok]
    if failed:
        raise CliError(f"{len(failed)} of {len(results)} flights failed ("
                       + ", ".join(f"flight {r.flight_id}" for r in failed)
                       + "); the others' runs are stored")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every ``wingbeat`` command."""
    parser = argparse.ArgumentParser(prog="wingbeat", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    estimate = sub.add_parser("estimate", help="offline estimation from CSV")
    estimate_sub = estimate.add_subparsers(dest="what", required=True)
    att = estimate_sub.add_parser("attitude", help="attitude (body -> NED quaternion) from IMU + mag CSV")
    att.add_argument("input", type=Path, help="CSV: " + ",".join(ATTITUDE_COLUMNS))
    att.add_argument("-o", "--output", type=Path, required=True, help="CSV: t,qw,qx,qy,qz")
    att.add_argument("--params", type=Path, help="JSON object overriding AttitudeSettings fields")
    att.set_defaults(func=cmd_estimate_attitude)

    cal = sub.add_parser("calibrate", help="fit a sensor calibration from recorded samples")
    cal.add_argument("sensor", choices=sorted(CALIBRATION_COLUMNS))
    cal.add_argument("samples", type=Path)
    cal.add_argument("-o", "--output", type=Path, required=True, help="PARAMS.json")
    cal.add_argument("--units", default="gauss", choices=["gauss", "mgauss", "uT"],
                     help="magnetometer field unit (mag only)")
    cal.set_defaults(func=cmd_calibrate)

    sim = sub.add_parser("sim", help="simulate the flapping-wing vehicle and write its sensors and truth")
    sim.add_argument("--scenario", default="circuit")
    sim.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's own)")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("-o", "--output", type=Path, help="output folder for the CSV files")
    sim.add_argument("--link", help="stream as a MAVLink vehicle instead, e.g. udpout:127.0.0.1:14550")
    sim.add_argument("--speed", type=float, default=1.0, help="sim-time speed factor with --link")
    sim.set_defaults(func=cmd_sim)

    an = sub.add_parser("analyze", help="run the estimators over a flight log, beside the onboard estimate")
    an.add_argument("log", type=Path, help=".tlog, .bin or .ulg (optionally .gz)")
    an.add_argument("-o", "--output", type=Path, required=True, help="folder for states.csv, metrics.json")
    an.set_defaults(func=cmd_analyze)

    srv = sub.add_parser("serve", help="the ground station server on a live link or a log replay")
    srv.add_argument("--link", help="MAVLink URL, e.g. udpin:0.0.0.0:14550, tcp:127.0.0.1:5760")
    srv.add_argument("--log", type=Path, help="a .tlog/.bin/.ulg to replay")
    srv.add_argument("--host", default="127.0.0.1")
    srv.add_argument("--port", type=int, default=8000)
    srv.set_defaults(func=cmd_serve)

    dm = sub.add_parser("demo", help="the server with the built-in simulated flapping-wing vehicle")
    dm.add_argument("--host", default="127.0.0.1")
    dm.add_argument("--port", type=int, default=8000)
    dm.add_argument("--speed", type=float, default=1.0, help="sim-time speed factor")
    dm.set_defaults(func=cmd_demo)

    imp = sub.add_parser("import", help="import flight logs into the flight library (WINGBEAT_DATA_DIR)")
    imp.add_argument("files", type=Path, nargs="+", help=".tlog, .bin or .ulg (optionally .gz)")
    imp.set_defaults(func=cmd_import)

    fl = sub.add_parser("flights", help="the flight library: list, query, export, reanalyze")
    fl_sub = fl.add_subparsers(dest="what", required=True)
    fl_list = fl_sub.add_parser("list", help="every flight in the library")
    fl_list.add_argument("--json", action="store_true", help="a JSON list of objects instead of a table")
    fl_list.set_defaults(func=cmd_flights_list)
    fl_query = fl_sub.add_parser("query", help="SQL (DuckDB) over the views flights and states")
    fl_query.add_argument("sql", help='e.g. "SELECT id, duration_s FROM flights"')
    fl_query.add_argument("--json", action="store_true", help="a JSON list of row objects instead of a table")
    fl_query.set_defaults(func=cmd_flights_query)
    fl_export = fl_sub.add_parser("export", help="one flight as CSV, KML, GPX, an HTML report or its original log")
    fl_export.add_argument("id", type=int, help="the flight's id (wingbeat flights list)")
    fl_export.add_argument("--format", required=True, help="csv | kml | gpx | html | log")
    fl_export.add_argument("-o", "--output", type=Path, required=True, help="the file to write")
    fl_export.set_defaults(func=cmd_flights_export)

    fl_re = fl_sub.add_parser("reanalyze", help="re-estimate many flights with one set of settings, in parallel")
    fl_re.add_argument("--where", help="an SQL condition over the flights table, e.g. \"format = 'tlog'\" "
                                       "(default: every flight)")
    fl_re.add_argument("--settings", type=Path, help="JSON object of setting overrides, as the review page's "
                                                     "form (default: the vehicle's own)")
    fl_re.add_argument("--workers", type=int, help="flights at once (default: the CPU count; with --ray local "
                                                   "its CPUs)")
    fl_re.add_argument("--ray", metavar="ADDRESS", help="run on a Ray cluster (ADDRESS, e.g. auto or "
                                                        "HOST:6379; 'local': a local instance); needs the cluster "
                                                        "extra")
    fl_re.add_argument("--json", action="store_true", help="the results as JSON instead of a table")
    fl_re.set_defaults(func=cmd_flights_reanalyze)

    ev = sub.add_parser("evaluate", help="fly a simulated scenario through the estimators, print accuracy")
    ev.add_argument("--scenario", default="circuit")
    ev.add_argument("--duration", type=float, default=None)
    ev.add_argument("--seed", type=int, default=0)
    ev.set_defaults(func=cmd_evaluate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``wingbeat`` console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    func: Callable[[argparse.Namespace], None] = args.func
    try:
        func(args)
    except (CliError, TableError) as exc:
        print(f"wingbeat: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return 0


if __name__ == "__main__":
    sys.exit(main())
