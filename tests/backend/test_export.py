"""Flight exports (issue 8 section 5, "What it must show"): KML and GPX parse with a standard XML parser and hold
three tracks, the GPS one with exactly as many points as the log has 3D fixes (counted here with pymavlink, not
through our reader); the CSV round-trips to the stored states; the HTML report opens in real headless Chromium
with every network request refused, and shows its plots; the log is the original bytes; errors and the CLI's
exit codes. Flights: a simulated circuit recorded as a .tlog and, where the shared data exists, one shared
.tlog and one .bin."""

from __future__ import annotations

import csv
import functools
import hashlib
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import DFReader, mavutil  # noqa: E402

from backend.analysis import BIAS_NAMES, STATE_NAMES  # noqa: E402
from backend.flights import export  # noqa: E402
from backend.flights.export import FORMATS, WINGBEAT_NS, export_flight  # noqa: E402
from backend.flights.library import Flight, FlightLibrary, FlightNotFound  # noqa: E402
from backend.link.log_process import read_log_isolated  # noqa: E402
from backend.link.logs import ReadLimits  # noqa: E402
from estimators.geodesy import lla_to_ned  # noqa: E402
from tests.backend.test_library import write_sim_tlog  # noqa: E402
from tests.chromium import chromium_skip_reason, launched_chromium  # noqa: E402
from tests.conftest import REPO_ROOT  # noqa: E402

KML_NS = {"k": "http://www.opengis.net/kml/2.2", "gx": "http://www.google.com/kml/ext/2.2"}
GPX_NS = {"g": "http://www.topografix.com/GPX/1/1", "wb": WINGBEAT_NS}
SHARED = {"shared-tlog": "logs/ardupilot-quadplane-sitl-uavlogviewer-vtol.tlog",
          "shared-bin": "logs/ardupilot-plane-realflight-erle-pxf-20141205.bin"}
CASES = ["sim", *SHARED]
TRACKS = ["ours", "onboard", "gps"]
FIX_DEG = 1e-7  # deg: a fix as written (8 decimals) against the log's own (1e-7 deg integers)
NED_ATOL = 0.01  # m: a track point placed back in NED against the stored state (8 decimals of a degree ~ 1 mm)
CSV_RTOL = 1e-8  # the CSV's 9 significant digits


# --------------------------------------------------------------------------- independent reference
def count_fixes(path: Path) -> tuple[int, int, tuple[float, float] | None]:
    """(3D fixes in the log, those of them in time order, (lat, lon) deg of the first) of a .tlog or .bin read
    with pymavlink: every GPS_RAW_INT of the vehicle (the system whose HEARTBEAT names an autopilot) / DataFlash
    GPS instance 0 with fix type >= 3. "In time order": later (time_usec / TimeUS) than every fix before it -
    a fix that arrives late over the link (the shared SITL .tlog has one) is not in our reader's GPS stream."""
    fixes: list[tuple[float, float, float]] = []  # (s, lat deg, lon deg)
    if path.suffix.lower() == ".bin":
        reader = DFReader.DFReader_binary(str(path))
        while (m := reader.recv_match(type="GPS")) is not None:
            if getattr(m, "I", 0) == 0 and m.Status >= 3:
                fixes.append((m.TimeUS * 1e-6 if hasattr(m, "TimeUS") else m.T * 1e-3, m.Lat, m.Lng))
    else:
        conn = mavutil.mavlink_connection(str(path))
        sysid = {}  # by system: whether its HEARTBEAT names an autopilot
        by_system: dict[int, list[tuple[float, float, float]]] = {}
        while (m := conn.recv_match(type=["HEARTBEAT", "GPS_RAW_INT"])) is not None:
            if m.get_type() == "HEARTBEAT":
                sysid.setdefault(m.get_srcSystem(), m.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID)
            elif m.fix_type >= 3:
                by_system.setdefault(m.get_srcSystem(), []).append((m.time_usec * 1e-6, m.lat * 1e-7, m.lon * 1e-7))
        conn.close()
        (vehicle,) = [s for s, autopilot in sysid.items() if autopilot]
        fixes = by_system.get(vehicle, [])
    t = np.array([f[0] for f in fixes])
    in_order = int(np.sum(t > np.maximum.accumulate(np.r_[-np.inf, t[:-1]]))) if t.size else 0
    return len(fixes), in_order, (fixes[0][1:] if fixes else None)


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def library(tmp_path_factory) -> FlightLibrary:
    reader = functools.partial(read_log_isolated, limits=ReadLimits(temp_dir=tmp_path_factory.mktemp("reader")))
    return FlightLibrary(tmp_path_factory.mktemp("library"), reader=reader)


@pytest.fixture(scope="module")
def sim_flight(library, tmp_path_factory) -> tuple[Flight, Path]:
    path = write_sim_tlog(tmp_path_factory.mktemp("sim") / "circuit.tlog")
    return library.import_file(path).flight, path


@pytest.fixture(params=CASES)
def case(request, library, sim_flight) -> tuple[Flight, Path]:
    """(flight in the library, the log it was imported from): the simulated one, or a shared log (skipped
    without the shared data; importing it again is answered by the first import, a duplicate)."""
    if request.param == "sim":
        return sim_flight
    path = request.getfixturevalue("shared_data") / SHARED[request.param]
    return library.import_file(path).flight, path


@pytest.fixture(scope="module")
def states_of(library):
    return lambda flight: pq.read_table(library.series_dir(flight.id) / "states.parquet")


# --------------------------------------------------------------------------- KML and GPX
def kml_tracks(path: Path) -> dict[str, tuple[np.ndarray, list[str] | None, np.ndarray]]:
    """By Placemark name: (lon, lat, alt) points (N, 3), the UTC ``when``s (None for a LineString) and t_boot_s."""
    root = ET.parse(path).getroot()
    assert root.tag == f"{{{KML_NS['k']}}}kml"
    (document,) = root.findall("k:Document", KML_NS)
    out = {}
    for placemark in document.findall("k:Placemark", KML_NS):
        name = placemark.findtext("k:name", namespaces=KML_NS)
        track = placemark.find("gx:Track", KML_NS)
        if track is not None:
            points = [c.text.split() for c in track.findall("gx:coord", KML_NS)]
            when = [w.text for w in track.findall("k:when", KML_NS)]
            t = [v.text for v in track.findall("k:ExtendedData/k:SchemaData/gx:SimpleArrayData/gx:value", KML_NS)]
        else:
            text = placemark.findtext("k:LineString/k:coordinates", namespaces=KML_NS) or ""
            points = [p.split(",") for p in text.split()]
            when = None
            t = (placemark.findtext("k:ExtendedData/k:Data[@name='t_boot_s']/k:value", namespaces=KML_NS)
                 or "").split()
        out[name] = np.array(points, dtype=float).reshape(-1, 3), when, np.array(t, dtype=float)
    return out


def gpx_tracks(path: Path) -> dict[str, tuple[np.ndarray, list[str | None], np.ndarray]]:
    """By trk name: (lat, lon, ele) points (N, 3), each point's time (None without), t_boot_s."""
    root = ET.parse(path).getroot()
    assert root.tag == f"{{{GPX_NS['g']}}}gpx" and root.get("version") == "1.1"
    out = {}
    for trk in root.findall("g:trk", GPX_NS):
        (segment,) = trk.findall("g:trkseg", GPX_NS)
        pts = segment.findall("g:trkpt", GPX_NS)
        lla = np.array([(p.get("lat"), p.get("lon"), p.findtext("g:ele", namespaces=GPX_NS)) for p in pts],
                       dtype=float).reshape(-1, 3)
        times = [p.findtext("g:time", namespaces=GPX_NS) for p in pts]
        t = np.array([p.findtext("g:extensions/wb:t_boot_s", namespaces=GPX_NS) for p in pts], dtype=float)
        out[trk.findtext("g:name", namespaces=GPX_NS)] = lla, times, t
    return out


@pytest.mark.parametrize("fmt", ["kml", "gpx"])
def test_tracks_hold_every_fix_and_the_states(case, fmt, library, states_of, tmp_path):
    flight, source = case
    out = export_flight(library, flight.id, fmt, tmp_path / f"flight.{fmt}")
    tracks = kml_tracks(out) if fmt == "kml" else gpx_tracks(out)
    assert list(tracks) == TRACKS
    fixes, in_order, first = count_fixes(source)
    assert fixes > 0, source.name  # (every log of this test has fixes)
    as_lla = {name: (pts[:, [1, 0, 2]] if fmt == "kml" else pts) for name, (pts, _, _) in tracks.items()}
    assert len(as_lla["gps"]) == in_order == flight.gps_fixes, (source.name, fixes)
    assert fixes - in_order <= 1, source.name  # (the shared .tlog: one fix delivered late; the others: none)
    assert as_lla["gps"][0, :2] == pytest.approx(first, abs=FIX_DEG)
    for name, (pts, when, t) in tracks.items():
        assert len(t) == len(pts), name
        assert np.all(np.diff(t) >= 0), name
        if flight.start_utc is None:
            assert when is None or all(w is None for w in when), name
        else:
            assert when is not None and len(when) == len(pts) and all(w.endswith("Z") for w in when), name
            assert when == sorted(when)

    # ours and onboard: the stored states (NED about the origin) placed in WGS84, back in NED where they were
    states = states_of(flight).to_pydict()
    origin = export.read_metrics(library, flight.id)["origin_lla"]
    state_t = np.asarray(states["t"])
    for name, prefix in (("ours", ""), ("onboard", "onboard_")):
        t = tracks[name][2]
        assert 0 < t.size <= export.STATE_TRACK_RATE_HZ * (state_t[-1] - state_t[0]) + 1, name  # thinned
        rows = np.searchsorted(state_t, t - 5e-7)
        assert np.allclose(state_t[rows], t, atol=1e-6), name
        stored = np.column_stack([np.asarray(states[f"{prefix}pos_{c}"])[rows] for c in "ned"])
        np.testing.assert_allclose(lla_to_ned(as_lla[name], origin), stored, atol=NED_ATOL, err_msg=name)


# --------------------------------------------------------------------------- CSV
def test_csv_round_trips(case, library, states_of, tmp_path):
    flight, _ = case
    out = export_flight(library, flight.id, "csv", tmp_path / "states.csv")
    table = states_of(flight)
    with out.open(newline="", encoding="utf-8") as f:
        header, *rows = list(csv.reader(f))
    assert header == table.column_names
    assert header == ["t", *STATE_NAMES, "height_source", *(f"onboard_{n}" for n in STATE_NAMES), *BIAS_NAMES]
    assert len(rows) == table.num_rows
    cells = dict(zip(header, zip(*rows, strict=True), strict=True))
    for name in header:
        stored = table.column(name)
        if name == "height_source":
            assert list(cells[name]) == [str(v) for v in stored.to_pylist()]
            continue
        back = np.array([float(c) if c else np.nan for c in cells[name]])
        np.testing.assert_allclose(back, stored.to_numpy(), rtol=CSV_RTOL, atol=1e-300, equal_nan=True,
                                   err_msg=name)


# --------------------------------------------------------------------------- the original log
def test_log_is_the_original_bytes(case, library, tmp_path):
    flight, source = case
    out = export_flight(library, flight.id, "log", tmp_path / source.name)
    assert out.read_bytes() == source.read_bytes()
    assert hashlib.sha256(out.read_bytes()).hexdigest() == flight.sha256


# --------------------------------------------------------------------------- HTML in Chromium, network off
@pytest.fixture(scope="module")
def browser():
    reason = chromium_skip_reason()
    if reason is not None:
        pytest.skip(reason)
    with launched_chromium() as b:
        yield b


def test_html_report_opens_offline_in_chromium(case, library, browser, tmp_path):
    flight, _ = case
    out = export_flight(library, flight.id, "html", tmp_path / "report.html")
    text = out.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    for external in ("<script", "<link", "@import", "url(", 'src="http', "href="):
        assert external not in text, external

    context = browser.new_context(offline=True)
    page = context.new_page()
    attempted: list[str] = []  # everything but the file itself and its data: URLs, each aborted

    def route(r) -> None:
        url = r.request.url
        if url.startswith(("file://", "data:")):
            r.continue_()
        else:
            attempted.append(url)
            r.abort()

    requested: list[str] = []
    page.on("request", lambda request: requested.append(request.url))
    page.route("**/*", route)
    try:
        page.goto(out.as_uri(), wait_until="load")
        assert page.title() == f"Wingbeat flight {flight.id}: {flight.original_name}"
        plots = page.locator("img#plots")
        assert plots.count() == 1
        size = plots.evaluate("img => [img.complete, img.naturalWidth, img.naturalHeight]")
        assert size[0] and size[1] > 500 and size[2] > 400, size  # the PNG decoded: report.png's panels
        for table in ("summary", "metrics", "settings"):
            assert page.locator(f"table#{table} tr").count() > 3, table
        summary = page.locator("table#summary").inner_text()
        assert flight.original_name in summary and f"{flight.duration_s:.6g}" in summary
        if flight.events:
            assert page.locator("table#events tr").count() == len(flight.events) + 1
    finally:
        context.close()
    assert attempted == []
    assert all(u.startswith(("file://", "data:")) for u in requested), requested


# --------------------------------------------------------------------------- errors, atomic writes
def test_unknown_flight_and_format(library, sim_flight, tmp_path):
    flight, _ = sim_flight
    with pytest.raises(FlightNotFound):
        export_flight(library, 10_000, "csv", tmp_path / "x.csv")
    with pytest.raises(ValueError) as error:
        export_flight(library, flight.id, "shp", tmp_path / "x.shp")
    assert all(name in str(error.value) for name in FORMATS)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fmt", ["kml", "html", "csv"])
def test_a_failed_export_leaves_no_partial_file(library, sim_flight, tmp_path, monkeypatch, fmt):
    """A write failing half-way (a full disk): the previous file at the name stays, and nothing else is left."""
    import backend.tables

    flight, _ = sim_flight
    out = tmp_path / f"flight.{fmt}"
    out.write_text("the previous export")

    def half_then_full(path: Path, *args) -> None:
        Path(path).write_text("half a file")
        raise OSError(28, "No space left on device")

    def full(*args) -> None:  # (the CSV writer's cells, formatted after its header is written)
        raise OSError(28, "No space left on device")

    if fmt == "csv":
        monkeypatch.setattr(backend.tables, "_cells", full)
    else:
        monkeypatch.setattr(export, "_write_xml" if fmt == "kml" else "_write_html", half_then_full)
    with pytest.raises(OSError):
        export_flight(library, flight.id, fmt, out)
    assert out.read_text() == "the previous export"
    assert [p.name for p in tmp_path.iterdir()] == [out.name]


# --------------------------------------------------------------------------- the CLI
def run_cli(library: FlightLibrary, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "WINGBEAT_DATA_DIR": str(library.data_dir)}
    return subprocess.run([sys.executable, "-m", "backend.cli", "flights", "export", *args], cwd=REPO_ROOT,
                          env=env, capture_output=True, text=True, timeout=300)


def test_cli_exit_codes(library, sim_flight, tmp_path):
    flight, source = sim_flight
    out = tmp_path / "flight.gpx"
    done = run_cli(library, str(flight.id), "--format", "gpx", "-o", str(out))
    assert done.returncode == 0, done.stderr
    assert len(gpx_tracks(out)["gps"][0]) == flight.gps_fixes
    done = run_cli(library, str(flight.id), "--format", "log", "-o", str(tmp_path / "copy.tlog"))
    assert done.returncode == 0 and (tmp_path / "copy.tlog").read_bytes() == source.read_bytes()

    for args, words in (([str(10_000), "--format", "csv"], "no flight 10000"),
                        ([str(flight.id), "--format", "shp"], "csv, kml, gpx, html, log")):
        target = tmp_path / "refused.out"
        done = run_cli(library, *args, "-o", str(target))
        assert done.returncode == 2, done
        assert len(done.stderr.strip().splitlines()) == 1 and words in done.stderr, done.stderr
        assert not target.exists()
