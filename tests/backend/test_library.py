"""The flight library (issue 8 section 2): every shared log imports with its duration and distance (computed
here from the GPS fixes read with pymavlink / pyulog, not through our reader), duplicates are named, bad files
are refused leaving the data directory as it was, DuckDB queries the archive, and the CLI's exit codes."""

from __future__ import annotations

import functools
import gzip
import json
import math
import os
import shutil
import sqlite3
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import DFReader, mavutil  # noqa: E402
from pyulog import ULog  # noqa: E402

from backend.analysis import STATE_NAMES  # noqa: E402
from backend.cli import main  # noqa: E402
from backend.flights.library import DB_NAME, MIGRATIONS, FlightLibrary, FlightNotFound, ImportRefused  # noqa: E402
from backend.link.log_process import read_log_isolated  # noqa: E402
from backend.link.logs import ReadLimits, read_log  # noqa: E402
from backend.sim import simulate  # noqa: E402
from backend.sim.vehicle import SimVehicle  # noqa: E402
from tests.conftest import REPO_ROOT  # noqa: E402

SHARED_LOGS = ["logs/ardupilot-copter-realflight-dronekit-log171.bin",
               "logs/ardupilot-copter-realflight-ubc-mission2.tlog",
               "logs/ardupilot-plane-realflight-erle-pxf-20141205.bin",
               "logs/ardupilot-quadplane-sitl-uavlogviewer-vtol.tlog", "logs/ardupilot-sub-realdive-ardusub-small.bin",
               "logs/px4-quad-realflight-cubeorange-hop.ulg", "sitl/arduplane_sitl_flight.BIN.gz",
               "sitl/arduplane_sitl_flight.tlog", "sitl/arduplane_sitl_takeoff_speedup.tlog.gz"]  # every shared log
EARTH_RADIUS_M = 6_371_008.8  # mean radius: the haversine below is a sphere's, ours the WGS84 tangent plane
DISTANCE_RTOL, DISTANCE_ATOL = 0.005, 1.0  # m: a sphere against the ellipsoid (measured <= 0.2 %)
DURATION_ATOL = 1.5  # s: the IMU stream's span against the boot clock's (a message period or two)
SIM_SECONDS = 90.0  # the shortest circuit the simulator flies
TLOG_T0_US = 1_750_000_000_000_000  # the generated tlog's first arrival time: 2025-06-15T15:06:40Z
BOMB_MIB = 64  # zeros gzipped: ~64 KiB that would expand 1000x (refused past 100x its size)


# --------------------------------------------------------------------------- independent reference values
def _haversine_path(lat: np.ndarray, lon: np.ndarray) -> float:
    """Horizontal path length (m) over fixes in degrees, on a sphere."""
    p, q = np.radians(lat), np.radians(lon)
    a = np.sin(np.diff(p) / 2) ** 2 + np.cos(p[:-1]) * np.cos(p[1:]) * np.sin(np.diff(q) / 2) ** 2
    return float(2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(a)).sum())


def _segments_span(t: np.ndarray, arrival: np.ndarray | None = None) -> float:
    """s covered by a clock that may restart (a reboot): the spans between its backward steps, summed, plus
    (where ``arrival`` times of the same samples are given: a tlog's) the arrival time each restart took."""
    if t.size == 0:
        return 0.0
    cuts = np.flatnonzero(np.diff(t) < 0) + 1
    gaps = 0.0 if arrival is None else float(sum(arrival[c] - arrival[c - 1] for c in cuts))
    return float(sum(seg[-1] - seg[0] for seg in np.split(t, cuts) if seg.size)) + gaps


def reference(path: Path, tmp: Path) -> tuple[float, float | None]:
    """(duration s, distance m) of a log read with pymavlink / pyulog: the span of the vehicle's IMU clock and
    the horizontal path over its 3D fixes (fix type >= 3; None without any)."""
    if path.suffix == ".gz":
        inner = tmp / path.stem
        with gzip.open(path) as src, inner.open("wb") as dst:
            shutil.copyfileobj(src, dst)
        path = inner
    suffix = path.suffix.lower()
    fixes: list[tuple[float, float]] = []
    arrival = None
    if suffix == ".ulg":
        ulog = ULog(str(path), ["sensor_combined", "vehicle_gps_position"])
        data = {d.name: d.data for d in ulog.data_list if d.multi_id == 0}
        imu_t = data["sensor_combined"]["timestamp"] * 1e-6
        gps = data.get("vehicle_gps_position", {})
        if gps:
            lat = gps["latitude_deg"] if "latitude_deg" in gps else gps["lat"] * 1e-7
            lon = gps["longitude_deg"] if "longitude_deg" in gps else gps["lon"] * 1e-7
            fixes = [(a, b) for a, b, k in zip(lat, lon, gps["fix_type"], strict=True) if k >= 3]
    elif suffix == ".bin":
        reader = DFReader.DFReader_binary(str(path))
        times: list[float] = []
        while (m := reader.recv_match(type=["IMU", "GPS"])) is not None:
            if getattr(m, "I", 0) != 0:
                continue  # instance 0 of each sensor
            if m.get_type() == "IMU":
                times.append(m.TimeUS * 1e-6 if hasattr(m, "TimeUS") else m.TimeMS * 1e-3)
            elif m.Status >= 3:
                fixes.append((m.Lat, m.Lng))
        imu_t = np.array(times)
    else:
        conn = mavutil.mavlink_connection(str(path))
        vehicle, imu = None, {"RAW_IMU": [], "SCALED_IMU": [], "HIGHRES_IMU": []}
        while (m := conn.recv_match(type=["HEARTBEAT", "GPS_RAW_INT", *imu])) is not None:
            sysid = m.get_srcSystem()
            if m.get_type() == "HEARTBEAT":
                if vehicle is None and m.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID:
                    vehicle = sysid
            elif sysid != vehicle:
                continue
            elif m.get_type() == "GPS_RAW_INT":
                if m.fix_type >= 3:
                    fixes.append((m.lat * 1e-7, m.lon * 1e-7))
            elif getattr(m, "id", 0) == 0:
                boot = m.time_usec * 1e-6 if hasattr(m, "time_usec") else m.time_boot_ms * 1e-3
                imu[m.get_type()].append((boot, m._timestamp))  # (s, s: the tlog's arrival time)
        conn.close()
        imu_t, arrival = np.array(max(imu.values(), key=len)).reshape(-1, 2).T
    distance = _haversine_path(*np.array(fixes).T) if fixes else None
    return _segments_span(imu_t, arrival), distance


def assert_matches_reference(flight, path: Path, tmp: Path) -> None:
    duration, distance = reference(path, tmp)
    assert flight.duration_s == pytest.approx(duration, abs=DURATION_ATOL), path.name
    if distance is None:
        assert flight.distance_m is None and flight.max_alt_m is None, path.name
    else:
        assert flight.distance_m == pytest.approx(distance, rel=DISTANCE_RTOL, abs=DISTANCE_ATOL), path.name


# --------------------------------------------------------------------------- fixtures
def write_sim_tlog(path: Path, seed: int = 1, duration: float = SIM_SECONDS) -> Path:
    """A simulated flapping-wing circuit as the station would record it: every packet the simulated autopilot
    sends (HEARTBEAT, HIGHRES_IMU, SCALED_PRESSURE, GPS_RAW_INT, ATTITUDE, GLOBAL_POSITION_INT, SIMSTATE,
    STATUSTEXT) behind its 8-byte big-endian arrival time (us, sim time from TLOG_T0_US)."""
    flight = simulate("circuit", seed=seed, duration=duration)
    vehicle = SimVehicle(flight, "udpout:127.0.0.1:9")  # (nothing is sent there: the packets go to the file)
    with path.open("wb") as f:
        class Tlog:
            def write(self, buf: bytes) -> None:
                f.write(struct.pack(">Q", TLOG_T0_US + round(vehicle.sim_time * 1e6)) + buf)

        vehicle.conn.mav.file = Tlog()  # pymavlink's MAVLink.send writes each packet to .file
        try:
            vehicle.step_until(float(flight.sensors.imu_t[-1]) + 1.0)
        finally:
            vehicle.close()
    return path


@pytest.fixture(scope="module")
def sim_tlog(tmp_path_factory) -> Path:
    return write_sim_tlog(tmp_path_factory.mktemp("sim") / "circuit.tlog")


@pytest.fixture(scope="module")
def temp_dir(tmp_path_factory) -> Path:
    """The readers' temporary directory (a .gz is decompressed there): checked empty after a refusal."""
    return tmp_path_factory.mktemp("reader-temp")


@pytest.fixture(scope="module")
def reader(temp_dir):
    return functools.partial(read_log_isolated, limits=ReadLimits(temp_dir=temp_dir))


@pytest.fixture(scope="module")
def library(tmp_path_factory, reader, sim_tlog) -> FlightLibrary:
    """A library holding the simulated flight."""
    lib = FlightLibrary(tmp_path_factory.mktemp("library"), reader=reader)
    assert lib.import_file(sim_tlog).added
    return lib


@pytest.fixture(scope="module")
def shared_library(shared_data, tmp_path_factory, reader) -> tuple[FlightLibrary, dict]:
    """Every shared log imported once: the library and, by log name, (flight, seconds the import took)."""
    lib = FlightLibrary(tmp_path_factory.mktemp("shared-library"), reader=reader)
    imported = {}
    for name in SHARED_LOGS:
        start = time.perf_counter()
        result = lib.import_file(shared_data / name)
        imported[name] = result.flight, time.perf_counter() - start
        assert result.added, name
    print("import times:", {n: f"{s:.2f} s" for n, (_, s) in imported.items()})
    return lib, imported


def snapshot(*dirs: Path) -> dict[str, int]:
    """Every file under ``dirs``, by path, with its size - but SQLite's own: the database and its -wal/-shm
    change size, appear and vanish with checkpoints and the closing of any connection (a test compares the
    library's rows for those)."""
    return {str(p): p.stat().st_size for d in dirs for p in sorted(d.rglob("*"))
            if p.is_file() and not p.name.startswith(DB_NAME)}


# --------------------------------------------------------------------------- shared logs
@pytest.mark.parametrize("name", SHARED_LOGS)
def test_every_shared_log_imports_with_its_duration_and_distance(shared_library, shared_data, tmp_path, name):
    lib, imported = shared_library
    flight, _ = imported[name]
    assert_matches_reference(flight, shared_data / name, tmp_path)
    assert lib.get(flight.id) == flight
    assert flight.source == "imported" and flight.file.parent == lib.imports_dir
    assert flight.file.read_bytes() == (shared_data / name).read_bytes()
    suffix = Path(name.removesuffix(".gz")).suffix.lower()
    assert flight.format == {".tlog": "tlog", ".bin": "bin", ".ulg": "ulg"}[suffix]
    assert flight.compressed == name.endswith(".gz")
    assert flight.firmware is None or flight.firmware.split()[0] in {"APM:Copter", "ArduPlane", "ArduSub", "PX4"}
    # a tlog's arrival times are UTC, a .bin's / .ulg's GPS time (the ArduSub dive has no GPS)
    assert (flight.start_utc is not None) == ("ardusub" not in name)
    if flight.distance_m is not None:
        assert flight.gps_fixes > 0 and flight.max_alt_m >= 0.0
    states = pq.read_table(lib.series_dir(flight.id) / "states.parquet")
    assert states.column_names[:11] == ["t", *STATE_NAMES] and states.num_rows > 0
    assert all(e["t"] >= 0 or e["kind"] == "text" for e in flight.events)


def test_the_sitl_flight_in_both_formats_agrees(shared_library):
    """The SITL flight's tlog and its own DataFlash log: the same path flown (the tlog runs ~80 s longer:
    before the reboot and after the disarm), the README's ~101 m relative altitude."""
    _, imported = shared_library
    tlog, _ = imported["sitl/arduplane_sitl_flight.tlog"]
    dataflash, _ = imported["sitl/arduplane_sitl_flight.BIN.gz"]
    assert dataflash.distance_m == pytest.approx(tlog.distance_m, rel=0.05)
    assert dataflash.max_alt_amsl_m == pytest.approx(tlog.max_alt_amsl_m, abs=3.0)
    assert any(e["kind"] == "reboot" for e in tlog.events)  # README: the reboot at 55 s


def test_duckdb_query_over_three_flights_returns_their_durations(shared_library):
    lib, imported = shared_library
    three = [imported[n][0] for n in ("logs/px4-quad-realflight-cubeorange-hop.ulg", "sitl/arduplane_sitl_flight.tlog",
                                      "logs/ardupilot-plane-realflight-erle-pxf-20141205.bin")]
    ids = ", ".join(str(f.id) for f in three)
    table = lib.query(f"SELECT id, duration_s FROM flights WHERE id IN ({ids}) ORDER BY id")
    assert table.to_pylist() == [{"id": f.id, "duration_s": f.duration_s} for f in sorted(three, key=lambda f: f.id)]
    spans = lib.query(f"SELECT flight_id, max(t) - min(t) AS span, count(*) AS n FROM states "
                      f"WHERE flight_id IN ({ids}) GROUP BY flight_id ORDER BY flight_id").to_pylist()
    assert [r["flight_id"] for r in spans] == sorted(f.id for f in three)
    for row, flight in zip(spans, sorted(three, key=lambda f: f.id), strict=True):
        assert 0.9 * flight.duration_s < row["span"] <= flight.duration_s + 1e-6  # ours start once calibrated
    joined = lib.query("SELECT count(*) AS n FROM flights f JOIN states s ON s.flight_id = f.id").to_pylist()
    assert joined[0]["n"] == lib.query("SELECT count(*) AS n FROM states").to_pylist()[0]["n"]


# --------------------------------------------------------------------------- without shared data
def test_a_simulated_log_imports_without_shared_data(library, sim_tlog, tmp_path):
    (flight,) = [f for f in library.list() if f.original_name == sim_tlog.name]
    assert flight.duration_s == pytest.approx(SIM_SECONDS, abs=0.05)
    assert_matches_reference(flight, sim_tlog, tmp_path)
    assert flight.mav_type == 16 and flight.sysid == 1 and flight.format == "tlog" and not flight.compressed
    assert flight.start_utc == "2025-06-15T15:06:40Z"
    assert flight.distance_m > 100.0 and 0.0 < flight.max_alt_m < 100.0
    metrics = json.loads((library.series_dir(flight.id) / "metrics.json").read_text())
    assert metrics["vs_truth"]["attitude_samples"] > 0  # SIMSTATE: the truth is compared
    with sqlite3.connect(library.db_path) as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert conn.execute("PRAGMA user_version").fetchone()[0] == len(MIGRATIONS)
    again = FlightLibrary(library.data_dir)  # reopening applies nothing more
    assert again.schema_version == len(MIGRATIONS) and again.list() == library.list()


def test_a_duplicate_is_detected_and_named(library, sim_tlog, tmp_path):
    (original,) = [f for f in library.list() if f.original_name == sim_tlog.name]
    before = snapshot(library.data_dir)
    copy = tmp_path / "renamed-copy.tlog"
    shutil.copyfile(sim_tlog, copy)
    result = library.import_file(copy)
    assert result.duplicate and result.flight.id == original.id and result.flight.file == original.file
    assert library.add_recording(copy).flight.id == original.id  # the same bytes recorded: still a duplicate
    assert snapshot(library.data_dir) == before


def test_notes_tags_recordings_and_delete(library, sim_tlog, tmp_path):
    recording = tmp_path / "recordings" / "session.tlog"
    recording.parent.mkdir()
    with sim_tlog.open("rb") as src, recording.open("wb") as dst:  # another flight: the first 60 s of it
        dst.write(src.read(sim_tlog.stat().st_size * 2 // 3))
    flight = library.add_recording(recording).flight
    assert flight.source == "recorded" and flight.file == recording.resolve()  # the recording stays in place
    assert flight.note is not None or flight.duration_s < SIM_SECONDS  # cut mid-packet (or not): what it holds
    updated = library.update(flight.id, notes="gusty", tags=["test", "wind"])
    assert (updated.notes, updated.tags) == ("gusty", ["test", "wind"]) and updated.duration_s == flight.duration_s
    assert library.update(flight.id, tags=[]).notes == "gusty"
    with pytest.raises(ValueError, match="tags"):
        library.update(flight.id, tags="wind")
    library.delete(flight.id)
    assert recording.is_file() and not library.series_dir(flight.id).exists()
    with pytest.raises(FlightNotFound):
        library.get(flight.id)
    imported = library.import_file(recording).flight  # now as an import: a copy, removed with the flight
    assert imported.file.parent == library.imports_dir and imported.file.is_file()
    library.delete(imported.id)
    assert not imported.file.exists() and not library.series_dir(imported.id).exists()


def _bad_file(kind: str, tmp: Path, sim_tlog: Path) -> tuple[Path, str]:
    """A file the library must refuse, and a pattern its refusal must match."""
    rng = np.random.default_rng(7)
    if kind == "random":
        path = tmp / "random.tlog"
        path.write_bytes(rng.bytes(50_000))
        return path, "not a telemetry log"
    if kind == "empty":
        path = tmp / "empty.bin"
        path.write_bytes(b"")
        return path, "empty file"
    if kind == "truncated":
        path = tmp / "truncated.tlog"
        path.write_bytes(sim_tlog.read_bytes()[:600])  # the first packets: a heartbeat, no IMU
        return path, "shorter than the 1.0 s alignment window (file ends inside a message"
    if kind == "truncated_gz":
        path = tmp / "truncated.tlog.gz"
        path.write_bytes(gzip.compress(sim_tlog.read_bytes())[:2000])
        return path, "gzip stream ends early"
    if kind == "not_a_log":
        path = tmp / "notes.ulg"
        path.write_text("lat,lon\n1,2\n" * 100)
        return path, "not a"
    if kind == "bomb":
        path = tmp / "bomb.tlog.gz"
        with gzip.open(path, "wb", compresslevel=9) as f:
            for _ in range(BOMB_MIB):
                f.write(bytes(1 << 20))
        return path, "decompresses to more than"
    return tmp / "missing.tlog", "no such file"


@pytest.mark.parametrize("kind", ["random", "empty", "truncated", "truncated_gz", "not_a_log", "bomb", "missing"])
def test_a_bad_file_is_refused_leaving_nothing_behind(library, sim_tlog, temp_dir, tmp_path, kind):
    path, why = _bad_file(kind, tmp_path, sim_tlog)
    flights = library.list()
    before = snapshot(library.data_dir, temp_dir)
    with pytest.raises(ImportRefused) as refused:
        library.import_file(path)
    message = str(refused.value)
    assert str(path) in message and why in message, message
    assert snapshot(library.data_dir, temp_dir) == before
    assert library.list() == flights


# --------------------------------------------------------------------------- the command line
def test_cli_import_exit_codes_list_and_query(sim_tlog, tmp_path, monkeypatch, capsys):
    data = tmp_path / "data"
    env = {**os.environ, "WINGBEAT_DATA_DIR": str(data), "WINGBEAT_TEMP_DIR": str(tmp_path / "temp")}
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(b"\x00" * 5000)

    def wingbeat(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "backend.cli", *args], env=env, cwd=REPO_ROOT,
                              capture_output=True, text=True, timeout=300)

    first = wingbeat("import", str(bad), str(sim_tlog))
    assert first.returncode == 2, first.stderr
    assert f"added flight 1: {sim_tlog}" in first.stdout
    assert str(bad) in first.stderr and "1 of 2 files refused" in first.stderr
    again = wingbeat("import", str(sim_tlog))
    assert again.returncode == 0, again.stderr
    assert f"duplicate: {sim_tlog} is already flight 1" in again.stdout

    monkeypatch.setenv("WINGBEAT_DATA_DIR", str(data))  # the same data directory, in this process
    assert main(["flights", "list", "--json"]) == 0
    (listed,) = json.loads(capsys.readouterr().out)
    assert {"id", "source", "file", "duration_s", "distance_m", "max_alt_m", "vehicle"} <= set(listed)
    assert listed["id"] == 1 and listed["source"] == "imported" and listed["vehicle"]["mav_type"] == 16
    assert Path(listed["file"]).parent == data.resolve() / "imports"
    assert main(["flights", "list"]) == 0
    assert "circuit.tlog" in capsys.readouterr().out
    assert main(["flights", "query", "SELECT id, round(duration_s) AS d FROM flights", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == [{"id": 1, "d": SIM_SECONDS}]
    assert main(["flights", "query", "SELECT count(*) AS n FROM states WHERE flight_id = 1"]) == 0
    assert capsys.readouterr().out.split()[0] == "n"
    assert main(["flights", "query", "SELECT nothing FROM nowhere"]) == 2
    assert "query failed" in capsys.readouterr().err
    assert math.isfinite(listed["duration_s"])


def test_a_failure_while_writing_leaves_nothing_and_stale_temporaries_are_removed(library, sim_tlog, tmp_path,
                                                                                   monkeypatch):
    from backend.flights import library as library_module

    def full_disk(src: Path, dst: Path) -> str:
        dst.write_bytes(src.read_bytes()[:1000])
        raise OSError(28, "No space left on device")

    copy = tmp_path / "another.tlog"
    write_sim_tlog(copy, seed=2)
    flights, before = library.list(), snapshot(library.data_dir)
    monkeypatch.setattr(library_module, "_copy_hashing", full_disk)
    with pytest.raises(OSError, match="No space left"):
        library.import_file(copy)
    assert snapshot(library.data_dir) == before and library.list() == flights
    monkeypatch.undo()

    stale, fresh = library.series_root / ".tmp-dead", library.imports_dir / ".tmp-busy"
    stale.mkdir()
    (stale / "states.parquet").write_bytes(b"partial")
    fresh.write_bytes(b"another process importing now")
    old = time.time() - 7 * 3600
    os.utime(stale, (old, old))
    FlightLibrary(library.data_dir)  # a process that died mid-import left them: the next open removes the old
    assert not stale.exists() and fresh.exists()
    fresh.unlink()
    assert snapshot(library.data_dir) == before


def test_two_imports_of_one_file_at_once_add_it_once(library, tmp_path):
    path = write_sim_tlog(tmp_path / "twice.tlog", seed=3)
    both = FlightLibrary(library.data_dir, reader=lambda p, progress, stop: read_log(p, progress))  # in-process
    results, start = [], threading.Barrier(2)

    def run() -> None:
        start.wait()
        results.append(both.import_file(path))

    threads = [threading.Thread(target=run) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert sorted(r.duplicate for r in results) == [False, True]
    assert results[0].flight.id == results[1].flight.id
    assert [f.original_name for f in library.list()].count("twice.tlog") == 1
    assert not list(library.imports_dir.glob(".tmp-*")) and not list(library.series_root.glob(".tmp-*"))
    library.delete(results[0].flight.id)
