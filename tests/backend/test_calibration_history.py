"""The calibration history in the flight library (a real SQLite file): the migration from the schema before it,
records written as a session moves, newest first with filters, DuckDB's view, and the record a flight flew with."""

from __future__ import annotations

import json
import sqlite3

import pytest

from backend.calibration.ardupilot_params import compass_parameters
from backend.calibration.service import Requester
from backend.flights.library import MIGRATIONS, FlightLibrary

PREVIOUS = compass_parameters([0.0, 0.0, 0.0], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
FITTED = compass_parameters([120.0, -85.0, 40.0], [[1.04, 0.03, -0.02], [0.03, 0.97, 0.015], [-0.02, 0.015, 1.01]])
WHO = Requester("127.0.0.1", "pytest-browser/1.0", "Ada")
FLIGHT_COLUMNS = ("sha256, source, file, original_name, size_bytes, format, compressed, sysid, duration_s, gps_fixes, "
                  "events, calibration, start_utc, imported_at")


def add_flight(db, sha: str, sysid: int, calibration: dict, start_utc: str) -> int:
    """A flight row as an import writes it (only what the calibration history reads matters here)."""
    with sqlite3.connect(db) as conn:
        cursor = conn.execute(f"INSERT INTO flights ({FLIGHT_COLUMNS}) VALUES (?, 'imported', 'x.tlog', 'x.tlog', 1, "
                              "'tlog', 0, ?, 10.0, 0, '[]', ?, ?, ?)",
                              (sha, sysid, json.dumps(calibration), start_utc, start_utc))
        return int(cursor.lastrowid)


def version_2_library(path) -> None:
    """A library file as the schema before the calibrations table wrote it, with a flight and a run in it."""
    path.mkdir()
    with sqlite3.connect(path / "library.sqlite") as conn:
        for script in MIGRATIONS[:2]:
            conn.executescript(script)
        conn.execute("PRAGMA user_version = 2")
    add_flight(path / "library.sqlite", "a" * 64, 1, PREVIOUS, "2026-01-01T10:00:00Z")
    with sqlite3.connect(path / "library.sqlite") as conn:
        conn.execute("INSERT INTO runs (flight_id, created, settings, state) VALUES (1, '2026-01-01T11:00:00Z', '{}', "
                     "'done')")


def test_the_migration_adds_the_table_to_a_library_of_the_schema_before(tmp_path):
    version_2_library(tmp_path / "lib")
    library = FlightLibrary(tmp_path / "lib")
    assert library.schema_version == len(MIGRATIONS) == 3
    (flight,) = library.list()  # the flights and runs are kept
    assert flight.sysid == 1 and flight.calibration == PREVIOUS and len(library.list_runs(flight.id)) == 2
    assert library.calibrations() == []
    record_id = library.add_calibration(1, "mag", WHO, PREVIOUS)
    assert [r["id"] for r in library.calibrations()] == [record_id]
    again = FlightLibrary(tmp_path / "lib")  # reopening applies nothing more
    assert again.schema_version == 3 and again.calibrations()[0]["previous"] == PREVIOUS


def test_records_as_a_session_moves_newest_first_and_filtered(tmp_path):
    library = FlightLibrary(tmp_path / "lib")
    first = library.add_calibration(1, "mag", WHO, PREVIOUS)
    library.update_calibration(first, state="fitted", fit={"offset_mgauss": [120.0, -85.0, 40.0],
                                                           "fitness_mgauss": 3.1, "coverage": 0.72},
                               verdict="accepted", reason=None, params=FITTED)
    library.update_calibration(first, applied="2026-01-01T10:05:00Z")
    sets = [{"id": i, "name": n, "value": v, "stored": v, "state": "confirmed", "text": "confirmed"}
            for i, (n, v) in enumerate(FITTED.items(), 1)]
    library.update_calibration(first, state="accepted", uploaded="2026-01-01T10:06:00Z", upload_sets=sets)
    second = library.add_calibration(1, "accel", Requester(), None)
    library.update_calibration(second, ended="2026-01-01T10:10:00Z", state="cancelled")
    third = library.add_calibration(2, "mag", WHO, PREVIOUS)

    assert [r["id"] for r in library.calibrations()] == [third, second, first]  # newest first
    assert [r["id"] for r in library.calibrations(sysid=1)] == [second, first]
    assert [r["id"] for r in library.calibrations(sensor="mag")] == [third, first]
    assert [r["id"] for r in library.calibrations(limit=1)] == [third]
    record = library.calibrations(sysid=1, sensor="mag")[0]
    assert (record["client"], record["user_agent"], record["operator"]) == ("127.0.0.1", "pytest-browser/1.0", "Ada")
    assert record["verdict"] == "accepted" and record["params"] == FITTED and record["upload_sets"] == sets
    assert record["fit"]["fitness_mgauss"] == 3.1 and record["applied"] == "2026-01-01T10:05:00Z"
    assert record["started"].endswith("Z") and record["ended"] is None and record["restored"] is None
    cancelled = library.calibrations(sensor="accel")[0]
    assert cancelled["state"] == "cancelled" and cancelled["operator"] is None and cancelled["previous"] is None

    with pytest.raises(KeyError, match="cannot be set"):
        library.update_calibration(first, sysid=5)
    with pytest.raises(KeyError, match="no calibration 999"):
        library.update_calibration(999, state="fitted")
    with pytest.raises(sqlite3.IntegrityError):
        library.update_calibration(first, verdict="maybe")

    rows = library.query("SELECT id, sensor, verdict, json_extract(fit, '$.coverage') AS coverage FROM calibrations "
                         "ORDER BY id").to_pylist()
    assert rows[0] == {"id": first, "sensor": "mag", "verdict": "accepted", "coverage": "0.72"}
    assert [r["sensor"] for r in rows] == ["mag", "accel", "mag"]


def test_a_flight_names_the_calibration_it_flew_with(tmp_path):
    library = FlightLibrary(tmp_path / "lib")
    record = library.add_calibration(1, "mag", WHO, PREVIOUS)
    sets = [{"id": i, "name": n, "value": v, "stored": float(v), "state": "confirmed", "text": ""}
            for i, (n, v) in enumerate(FITTED.items(), 1)]
    library.update_calibration(record, uploaded="2026-01-01T10:06:00.000Z", upload_sets=sets)
    after = add_flight(library.db_path, "b" * 64, 1, {**FITTED, "INS_ACCOFFS_X": 0.1}, "2026-01-01T11:00:00Z")
    before = add_flight(library.db_path, "c" * 64, 1, FITTED, "2026-01-01T09:00:00Z")  # flown before the upload
    other = add_flight(library.db_path, "d" * 64, 1, PREVIOUS, "2026-01-01T12:00:00Z")  # restored since
    elsewhere = add_flight(library.db_path, "e" * 64, 2, FITTED, "2026-01-01T11:00:00Z")  # another vehicle
    assert library.calibration_in_force(after) == record
    assert [library.calibration_in_force(f) for f in (before, other, elsewhere)] == [None, None, None]
    failed = library.add_calibration(1, "mag", WHO, PREVIOUS)  # a newer upload that did not complete
    library.update_calibration(failed, uploaded="2026-01-01T10:30:00.000Z",
                               upload_sets=[{**sets[0], "state": "timed_out", "stored": None}, *sets[1:]])
    assert library.calibration_in_force(after) == record
