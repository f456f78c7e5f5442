"""Exports of one library flight (issue 8 section 5): states as CSV, tracks as KML and GPX, a self-contained
HTML report, the original log.

    export_flight(library, 3, "gpx", Path("flight3.gpx"))      # -> the path written

Formats (:data:`FORMATS`):

* ``csv`` - the flight's states table (``series/flight_id=<id>/states.parquet``) with the columns and the
  writer of ``wingbeat analyze``'s states.csv (:func:`backend.tables.write_csv`): ours, then ``onboard_*``
  (empty where absent), then our gyro bias. t s on the log's boot clock; positions NED m about the origin
  (the first 3D GPS fix, ``metrics.json`` ``origin_lla``).
* ``kml`` / ``gpx`` - three tracks: ``ours``, ``onboard`` and ``gps``. GPS: every 3D fix of the log as the
  reader gives it (``sensors.gps_lla``: fix type >= 3, the library's ``gps_fixes``; one point each - the reader
  drops only a fix delivered out of time order, counted in ``FlightLog.rejected``); ours and onboard: the states rows
  with a finite position, thinned to at most :data:`STATE_TRACK_RATE_HZ` points per second (a one-hour 200 Hz
  flight would otherwise make a file no map viewer opens), placed back in WGS84 from NED about the origin with
  :func:`estimators.geodesy.ned_to_lla`. Coordinates: latitude / longitude deg (WGS84), altitude m as the
  log gives it (GPS: above mean sea level; ours: the origin fix's altitude minus pos_d). A flight without a
  GPS fix has no geographic position: its tracks are empty.

  Time: when the library knows the flight's start (``start_utc``: a .tlog's first arrival time, else the
  vehicle's UTC at the first IMU sample, :func:`backend.flights.summary.start_utc`) each point carries UTC
  ISO 8601 = start_utc + (t - the first IMU sample's t), good to the first IMU sample's delay after the first
  packet (about a message period). Every point also carries ``t_boot_s``, s on the log's boot clock, which is
  all a flight without GPS time has. KML (2.2, with the gx extension): a
  Document with one Placemark per track - a ``gx:Track`` (``when`` + ``gx:coord`` per point, ``t_boot_s`` as
  its ``gx:SimpleArrayData``) when the start is known, else a ``LineString`` with ``t_boot_s`` as a
  space-separated ExtendedData value. GPX 1.1: one ``<trk>`` per track, one ``<trkseg>``, ``<trkpt>`` with
  ``<ele>``, ``<time>`` (when the start is known) and ``<wb:t_boot_s>`` in ``<extensions>``
  (namespace :data:`WINGBEAT_NS`).
* ``html`` - one file that needs no network (no external script, font, style sheet or image): the library row
  (vehicle, start, duration, distance, altitude, modes and events where the log has them), the calibration in
  force, ``metrics.json``, the estimator settings of the import (recomputed from the log as the import chose
  them: :func:`backend.analysis.settings_for`) and the plots of ``report.png`` (:func:`backend.report.write_report`)
  as a base64 PNG.
* ``log`` - the kept log, byte for byte (``Flight.file``).

KML and GPX are built with :mod:`xml.etree.ElementTree`; the HTML as well (serialised with ``method="html"``),
so every text is escaped by the serialiser. Every export is written under a temporary name beside ``out_path``
and renamed into place (:func:`backend.tables.atomic_path`): a failure leaves no partial file.

The GPS track, the times and the settings need the log itself: it is read again with the library's reader
(a child process under the library's limits), which takes about as long as its import's read.
"""

from __future__ import annotations

import base64
import dataclasses
import datetime as dt
import json
import shutil
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from backend.analysis import settings_for
from backend.flights.library import Flight, FlightLibrary
from backend.link.logs import FlightLog
from backend.report import write_report
from backend.tables import atomic_path, write_csv

FORMATS = ("csv", "kml", "gpx", "html", "log")
STATE_TRACK_RATE_HZ = 10.0  # points per second at most in the ours / onboard tracks (GPS: every fix)
KML_NS = "http://www.opengis.net/kml/2.2"
GX_NS = "http://www.google.com/kml/ext/2.2"
GPX_NS = "http://www.topografix.com/GPX/1/1"
GPX_SCHEMA = "http://www.topografix.com/GPX/1/1/gpx.xsd"
XSI_NS = "http://www.w3.org/2001/XMLSchema-instance"
WINGBEAT_NS = "urn:wingbeat:export:1"
"""Namespace of Wingbeat's own GPX extension elements (``t_boot_s``)."""
TIME_FIELD = "t_boot_s"
TRACK_NAMES = ("ours", "onboard", "gps")
TRACK_DESCRIPTIONS = {
    "ours": "Wingbeat's estimate (the flight library's states)",
    "onboard": "the vehicle's onboard estimate (the flight library's states)",
    "gps": "every 3D GPS fix of the log",
}
KML_COLORS = {"ours": "ffb4771f", "onboard": "ff0e7fff", "gps": "ff999999"}  # aabbggrr, as report.png
LATLON_FMT, ALT_FMT, T_FMT = "%.8f", "%.3f", "%.6f"  # deg (~1 mm), m, s

# ElementTree cannot write a default namespace with unqualified attributes (lat="..."), and its prefix registry
# is process-global; so the documents are built with the tags as they are written: unprefixed (the root declares
# the default namespace) or with the prefixes the root declares (gx:, wb:, xsi:). A namespace-aware parser
# reads them in their namespaces.


@dataclass(frozen=True, slots=True)
class Track:
    """One exported track: t (N,) s on the log's boot clock; lla (N, 3) lat deg, lon deg, alt m (WGS84);
    utc: N ISO 8601 UTC times, or None when the flight's start is not known."""

    name: str
    t: np.ndarray
    lla: np.ndarray
    utc: list[str] | None


# --------------------------------------------------------------------------- the flight's stored series
def read_states(library: FlightLibrary, flight_id: int) -> dict[str, np.ndarray]:
    """The flight's states table (``states.parquet``) as 1-D arrays in the stored column order: numbers as
    float64 / int (NaN where absent), text (``height_source``) as a numpy string array."""
    import pyarrow as pa  # (imported here: only exports and queries read Parquet)
    import pyarrow.parquet as pq

    table = pq.read_table(library.series_dir(flight_id) / "states.parquet")
    columns: dict[str, np.ndarray] = {}
    for name in table.column_names:
        column = table.column(name)
        if pa.types.is_dictionary(column.type) or pa.types.is_string(column.type):
            columns[name] = np.asarray(column.cast(pa.string()).to_pylist(), dtype=str)
        else:
            columns[name] = column.to_numpy()
    return columns


def read_metrics(library: FlightLibrary, flight_id: int) -> dict:
    """The flight's ``metrics.json`` (:func:`backend.analysis.analyze_log`)."""
    return json.loads((library.series_dir(flight_id) / "metrics.json").read_text(encoding="utf-8"))


# --------------------------------------------------------------------------- tracks
def _thin(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of the first of ``t`` (s, increasing) in each 1 / rate_hz interval from t[0]."""
    if t.size == 0:
        return np.arange(0)
    bins = np.floor((t - t[0]) * rate_hz).astype(np.int64)
    return np.flatnonzero(np.r_[True, np.diff(bins) != 0])


def utc_times(start_utc: str | None, t0: float, t: np.ndarray) -> list[str] | None:
    """ISO 8601 UTC (ms, "Z") of boot-clock times ``t`` (s) for a flight whose boot time ``t0`` (s) was at
    ``start_utc``; None when the start is not known."""
    if start_utc is None:
        return None
    start = dt.datetime.fromisoformat(start_utc.replace("Z", "+00:00"))
    return [(start + dt.timedelta(seconds=float(s - t0))).isoformat(timespec="milliseconds").replace("+00:00", "Z")
            for s in t]


def flight_tracks(flight: Flight, states: dict[str, np.ndarray], metrics: dict, log: FlightLog,
                  rate_hz: float = STATE_TRACK_RATE_HZ) -> list[Track]:
    """The ours, onboard and GPS tracks of a flight (module docstring): ours / onboard from the states (NED m
    about ``metrics["origin_lla"]``) thinned to ``rate_hz``, GPS every 3D fix of ``log``; empty without an
    origin."""
    from estimators.geodesy import ned_to_lla

    origin = metrics.get("origin_lla")
    t0 = float(log.sensors.imu_t[0]) if log.sensors.imu_t.size else 0.0
    tracks = []
    for name, prefix in (("ours", ""), ("onboard", "onboard_")):
        t = states["t"]
        ned = np.column_stack([states[f"{prefix}pos_{axis}"] for axis in "ned"])
        keep = np.flatnonzero(np.all(np.isfinite(ned), axis=1)) if origin is not None else np.arange(0)
        keep = keep[_thin(t[keep], rate_hz)]
        lla = ned_to_lla(ned[keep], np.asarray(origin)).reshape(-1, 3) if keep.size else np.empty((0, 3))
        tracks.append(Track(name, t[keep], lla, utc_times(flight.start_utc, t0, t[keep])))
    gps_t = log.sensors.gps_t
    tracks.append(Track("gps", gps_t, log.sensors.gps_lla.reshape(-1, 3), utc_times(flight.start_utc, t0, gps_t)))
    return tracks


def _text(values: np.ndarray, fmt: str) -> list[str]:
    return np.char.mod(fmt, np.asarray(values, dtype=np.float64)).tolist() if len(values) else []


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrib: str) -> ET.Element:
    element = ET.SubElement(parent, tag, attrib)
    if text is not None:
        element.text = text
    return element


def _title(flight: Flight) -> str:
    return f"Wingbeat flight {flight.id}: {flight.original_name}"


def _time_note(flight: Flight) -> str:
    if flight.start_utc is None:
        return (f"{TIME_FIELD}: s on the log's boot clock (the log's start time is not known, so points carry "
                "no UTC time)")
    return (f"UTC times from the log's start {flight.start_utc}; {TIME_FIELD}: s on the log's boot clock")


def kml_document(flight: Flight, tracks: Iterable[Track]) -> ET.ElementTree:
    """A KML 2.2 document of ``tracks`` (module docstring): one styled Placemark each."""
    root = ET.Element("kml", {"xmlns": KML_NS, "xmlns:gx": GX_NS})
    doc = _sub(root, "Document")
    _sub(doc, "name", _title(flight))
    _sub(doc, "description", _time_note(flight))
    schema = _sub(doc, "Schema", id="wingbeat_time", name="wingbeat_time")
    array_field = _sub(schema, "gx:SimpleArrayField", name=TIME_FIELD, type="double")
    _sub(array_field, "displayName", "t (s, boot clock)")
    for name, color in KML_COLORS.items():
        style = _sub(doc, "Style", id=name)
        line = _sub(style, "LineStyle")
        _sub(line, "color", color)
        _sub(line, "width", "2")
    for track in tracks:
        placemark = _sub(doc, "Placemark")
        _sub(placemark, "name", track.name)
        _sub(placemark, "description", TRACK_DESCRIPTIONS[track.name])
        _sub(placemark, "styleUrl", f"#{track.name}")
        lat, lon, alt = (_text(track.lla[:, i], fmt) for i, fmt in enumerate((LATLON_FMT, LATLON_FMT, ALT_FMT)))
        seconds = _text(track.t, T_FMT)
        if track.utc is not None:
            gtrack = _sub(placemark, "gx:Track")
            _sub(gtrack, "altitudeMode", "absolute")
            for when in track.utc:
                _sub(gtrack, "when", when)
            for x, y, z in zip(lon, lat, alt, strict=True):
                _sub(gtrack, "gx:coord", f"{x} {y} {z}")
            data = _sub(_sub(gtrack, "ExtendedData"), "SchemaData", schemaUrl="#wingbeat_time")
            values = _sub(data, "gx:SimpleArrayData", name=TIME_FIELD)
            for s in seconds:
                _sub(values, "gx:value", s)
        else:
            extended = _sub(placemark, "ExtendedData")
            _sub(_sub(extended, "Data", name=TIME_FIELD), "value", " ".join(seconds))
            line_string = _sub(placemark, "LineString")
            _sub(line_string, "altitudeMode", "absolute")
            _sub(line_string, "coordinates", " ".join(f"{x},{y},{z}" for x, y, z in zip(lon, lat, alt,
                                                                                          strict=True)))
    return ET.ElementTree(root)


def gpx_document(flight: Flight, tracks: Iterable[Track]) -> ET.ElementTree:
    """A GPX 1.1 document of ``tracks`` (module docstring): one ``<trk>`` each."""
    root = ET.Element("gpx", {"xmlns": GPX_NS, "xmlns:wb": WINGBEAT_NS, "xmlns:xsi": XSI_NS, "version": "1.1",
                              "creator": "Wingbeat", "xsi:schemaLocation": f"{GPX_NS} {GPX_SCHEMA}"})
    metadata = _sub(root, "metadata")
    _sub(metadata, "name", _title(flight))
    _sub(metadata, "desc", _time_note(flight))
    if flight.start_utc is not None:
        _sub(metadata, "time", flight.start_utc)
    for track in tracks:
        trk = _sub(root, "trk")
        _sub(trk, "name", track.name)
        _sub(trk, "desc", TRACK_DESCRIPTIONS[track.name])
        segment = _sub(trk, "trkseg")
        lat, lon, alt = (_text(track.lla[:, i], fmt) for i, fmt in enumerate((LATLON_FMT, LATLON_FMT, ALT_FMT)))
        utc = track.utc if track.utc is not None else [None] * len(lat)
        for y, x, z, when, s in zip(lat, lon, alt, utc, _text(track.t, T_FMT), strict=True):
            point = _sub(segment, "trkpt", lat=y, lon=x)
            _sub(point, "ele", z)
            if when is not None:
                _sub(point, "time", when)
            _sub(_sub(point, "extensions"), f"wb:{TIME_FIELD}", s)
    return ET.ElementTree(root)


def _write_xml(path: Path, tree: ET.ElementTree) -> None:
    ET.indent(tree, space=" ")
    tree.write(path, encoding="utf-8", xml_declaration=True)


# --------------------------------------------------------------------------- the HTML report
STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
th { background: #f2f2f2; }
td.value { font-family: monospace; }
img { max-width: 100%; }
"""


def _cell(value: Any) -> str:
    """A value as a table cell: floats to 6 significant digits, None as "-", containers as compact JSON."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, np.ndarray):
        return json.dumps(np.round(value, 9).tolist())
    if isinstance(value, (list, dict)):
        return json.dumps(value, default=str)
    return str(value)


def flatten(value: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """Nested dicts (and dataclasses) as (dotted key, leaf value) pairs; lists and arrays are leaves."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        if not value and prefix:
            return [(prefix, value)]
        return [pair for key, item in value.items() for pair in flatten(item, f"{prefix}.{key}" if prefix else key)]
    return [(prefix, value)]


def _table(parent: ET.Element, header: Iterable[str], rows: Iterable[Iterable[Any]], table_id: str) -> None:
    table = _sub(parent, "table", id=table_id)
    head = _sub(table, "tr")
    for name in header:
        _sub(head, "th", name)
    for row in rows:
        tr = _sub(table, "tr")
        for i, value in enumerate(row):
            _sub(tr, "td", _cell(value), **({"class": "value"} if i else {}))


def _plots_png(flight: Flight, states: dict[str, np.ndarray], metrics: dict, log: FlightLog) -> bytes:
    """report.png of the flight (:func:`backend.report.write_report`) from its stored states: ours and onboard
    (q body -> NED, pos NED m about the origin) and the GPS fixes about the same origin."""
    from estimators.geodesy import lla_to_ned

    def estimate(prefix: str) -> tuple[np.ndarray, np.ndarray]:
        return (np.column_stack([states[f"{prefix}q{c}"] for c in "wxyz"]),
                np.column_stack([states[f"{prefix}pos_{c}"] for c in "ned"]))

    origin = metrics.get("origin_lla")
    gps = log.sensors.gps_lla.reshape(-1, 3)
    gps_ned = lla_to_ned(gps, np.asarray(origin)).reshape(-1, 3) if origin is not None and gps.size \
        else np.empty((0, 3))
    with tempfile.TemporaryDirectory(prefix="wingbeat-report-") as tmp:
        png = Path(tmp) / "report.png"
        write_report(png, f"{flight.original_name} ({flight.format}, {flight.duration_s:.0f} s)", states["t"],
                     {"ours": estimate(""), "onboard": estimate("onboard_")}, gps_ned)
        return png.read_bytes()


def report_html(flight: Flight, states: dict[str, np.ndarray], metrics: dict, log: FlightLog) -> ET.Element:
    """The self-contained HTML report of a flight (module docstring) as an ``<html>`` element."""
    html = ET.Element("html", lang="en")
    head = _sub(html, "head")
    _sub(head, "meta", charset="utf-8")
    _sub(head, "title", _title(flight))
    _sub(head, "style", STYLE)
    body = _sub(html, "body")
    _sub(body, "h1", _title(flight))
    _sub(body, "p", "Times t in s on the log's boot clock; positions NED m about the origin (the first 3D GPS "
                    "fix); distances m; altitudes m; attitude errors deg.")

    _sub(body, "h2", "Summary")
    vehicle = f"sysid {flight.sysid}, MAV_TYPE {flight.mav_type}, autopilot {flight.autopilot}, " \
              f"firmware {flight.firmware or 'unknown'}"
    _table(body, ("field", "value"), [
        ("flight", flight.id), ("source", flight.source), ("file", flight.original_name),
        ("format", flight.format + (" (gzip)" if flight.compressed else "")), ("vehicle", vehicle),
        ("start (UTC)", flight.start_utc or "not in the log"), ("duration (s)", flight.duration_s),
        ("distance flown (m)", flight.distance_m), ("max altitude above the first fix (m)", flight.max_alt_m),
        ("max altitude AMSL (m)", flight.max_alt_amsl_m), ("3D GPS fixes", flight.gps_fixes),
        ("imported (UTC)", flight.imported_at), ("notes", flight.notes or "-"), ("tags", flight.tags),
        ("reader's note", flight.note)], "summary")

    _sub(body, "h2", "Modes")
    if flight.modes:
        _table(body, ("start (s)", "end (s)", "mode", "duration (s)"),
               [(m["start"], m["end"], m["mode"], m["duration_s"]) for m in flight.modes], "modes")
    else:
        _sub(body, "p", "The log's mode history is not known.")
    _sub(body, "h2", "Events")
    if flight.events:
        _table(body, ("t (s)", "kind", "detail"),
               [(e.get("t"), e.get("kind"), {k: v for k, v in e.items() if k not in ("t", "kind")} or None)
                for e in flight.events], "events")
    else:
        _sub(body, "p", "No events (warnings, reboots, height-source switches).")
    if flight.calibration:
        _sub(body, "h2", "Calibration in force")
        _table(body, ("parameter", "value"), sorted(flight.calibration.items()), "calibration")

    _sub(body, "h2", "Plots")
    png = base64.b64encode(_plots_png(flight, states, metrics, log)).decode("ascii")
    _sub(body, "img", id="plots", src=f"data:image/png;base64,{png}",
         alt="attitude ours vs onboard, attitude error, height and horizontal track")

    _sub(body, "h2", "Metrics")
    _table(body, ("metric", "value"), flatten(metrics), "metrics")
    _sub(body, "h2", "Estimator settings")
    _sub(body, "p", "As the import chose them for this vehicle (units: see estimators' settings docstrings).")
    _table(body, ("setting", "value"), flatten(settings_for(log)), "settings")
    return html


def _write_html(path: Path, html: ET.Element) -> None:
    with path.open("w", encoding="utf-8") as f:
        f.write("<!DOCTYPE html>\n")
        f.write(ET.tostring(html, encoding="unicode", method="html"))


# --------------------------------------------------------------------------- the entry point
def export_flight(library: FlightLibrary, flight_id: int, fmt: str, out_path: Path) -> Path:
    """Write flight ``flight_id`` of ``library`` as ``fmt`` (one of :data:`FORMATS`, module docstring) to
    ``out_path``, atomically; returns ``out_path``. Raises ValueError for an unknown format (naming the formats),
    :class:`~backend.flights.library.FlightNotFound` for an unknown flight, LogError when the kept log can no
    longer be read (kml, gpx, html), OSError when it cannot be written."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    flight = library.get(flight_id)
    out_path = Path(out_path)
    if fmt == "csv":
        write_csv(out_path, read_states(library, flight_id))
        return out_path
    if fmt == "log":
        with atomic_path(out_path) as tmp:
            shutil.copyfile(flight.file, tmp)
        return out_path
    states, metrics = read_states(library, flight_id), read_metrics(library, flight_id)
    log = library.read_log(flight_id)
    writers: dict[str, Callable[[Path], None]] = {
        "kml": lambda p: _write_xml(p, kml_document(flight, flight_tracks(flight, states, metrics, log))),
        "gpx": lambda p: _write_xml(p, gpx_document(flight, flight_tracks(flight, states, metrics, log))),
        "html": lambda p: _write_html(p, report_html(flight, states, metrics, log)),
    }
    with atomic_path(out_path) as tmp:
        writers[fmt](tmp)
    return out_path


__all__ = ["FORMATS", "STATE_TRACK_RATE_HZ", "WINGBEAT_NS", "Track", "export_flight", "flatten", "flight_tracks",
           "gpx_document", "kml_document", "read_metrics", "read_states", "report_html", "utc_times"]
