"""A run keeps only what its settings change (issue 8 section 4: a re-estimate in about a second): the GPS fixes,
and at the flight's own times the onboard and truth references, are the flight's (``shared.json``:
backend/flights/run_tables.py), and the review reads the same series from such a run as from one holding every
table itself (a run kept before); the estimation process's cache (RunCache) gives the runs it would give
without it."""

from __future__ import annotations

import json
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from backend.flights.library import FlightLibrary
from backend.flights.rerun import RunCache, compute_run
from backend.flights.run_tables import SHARED_NAME, RunTables, SharedError
from backend.flights.series import FlightSeries, SeriesCache
from backend.scene.review import load_flight
from tests.backend.test_library import write_sim_tlog

KP = {"attitude": {"kp": 2.0}}
NAMES = ("roll", "onboard_roll", "attitude_error", "onboard_alt", "truth_roll", "truth_attitude_error", "alt_gps",
         "alt_baro", "nis_baro", "wingbeat_hz")


@pytest.fixture(scope="module")
def imported(tmp_path_factory) -> tuple[FlightLibrary, int]:
    root = tmp_path_factory.mktemp("run-tables")
    library = FlightLibrary(root / "data")
    return library, library.import_file(write_sim_tlog(root / "circuit.tlog")).flight.id


def whole(library: FlightLibrary, fid: int, run_id: int) -> FlightSeries:
    return FlightSeries.load(library.run_dir(fid, run_id) / "states.parquet")


def test_a_run_at_the_flights_times_keeps_only_its_own_columns_and_reads_the_rest_from_the_flight(imported):
    library, fid = imported
    run = library.add_run(fid, KP)
    folder = library.run_dir(fid, run.id)
    shared = json.loads((folder / SHARED_NAME).read_text())
    assert shared["tables"] == ["gps", "truth"] and all(c.startswith("onboard_") for c in shared["states_columns"])
    assert len(shared["states_columns"]) == 10
    assert not (folder / "gps.parquet").exists() and not (folder / "truth.parquet").exists()
    own = pq.read_schema(folder / "states.parquet").names
    assert not any(n.startswith("onboard_") for n in own) and {"t", "qw", "height_source", "gyro_bias_x"} <= set(own)
    # the same run kept whole (as a run computed without the flight's folder, or kept before shared.json)
    full = compute_run(library.stored_log_dir(fid), KP, library.get(fid).file)
    assert not full.shared_tables and {"gps.parquet", "truth.parquet"} <= set(full.tables)
    kept = library.store_run(fid, KP, full, time.perf_counter())
    assert not (library.run_dir(fid, kept.id) / SHARED_NAME).exists()
    for key in ("vs_truth", "vs_onboard", "onboard_vs_truth_attitude_deg"):
        assert run.metrics[key] == kept.metrics[key], key
    a, b = whole(library, fid, run.id), whole(library, fid, kept.id)
    assert set(a.names) == set(b.names) and set(a.absent) == set(b.absent)
    for name in NAMES:
        wa, wb = a.window([name], width=300), b.window([name], width=300)
        assert wa["t"] == wb["t"], name
        lo, hi = (np.array(wa["columns"][name][k], dtype=float) for k in ("min", "max"))
        # (a shared onboard or truth column is run 0's float64, the whole run's float32: an angle between two
        # quaternions near 0 deg then differs by up to ~1e-3 deg)
        assert np.allclose(lo, np.array(wb["columns"][name]["min"], dtype=float), rtol=1e-5, atol=2e-3,
                           equal_nan=True), name
        assert np.allclose(hi, np.array(wb["columns"][name]["max"], dtype=float), rtol=1e-5, atol=2e-3,
                           equal_nan=True), name
    states = RunTables.of(folder).read_states()
    assert set(states) == set(pq.read_schema(library.run_dir(fid, kept.id) / "states.parquet").names)
    scene_a, scene_b = load_flight(library, fid, run.id), load_flight(library, fid, kept.id)
    assert np.allclose(scene_a.tracks["onboard"].ned, scene_b.tracks["onboard"].ned, atol=1e-3, equal_nan=True)
    assert scene_a.has_gps and np.allclose(scene_a.tracks["gps"].ned, scene_b.tracks["gps"].ned, atol=1e-4)
    assert SeriesCache(library).get(fid, run.id).window(["truth_roll"], width=50)["columns"]["truth_roll"]["min"]


def test_a_run_at_other_times_keeps_its_own_references(imported):
    """A longer alignment window starts our track later: its onboard and truth columns are its own, the GPS
    fixes still the flight's."""
    library, fid = imported
    run = library.add_run(fid, {"align_time": 3.0})
    folder = library.run_dir(fid, run.id)
    assert json.loads((folder / SHARED_NAME).read_text()) == {"tables": ["gps"], "states_columns": []}
    assert (folder / "truth.parquet").is_file() and "onboard_qw" in pq.read_schema(folder / "states.parquet").names
    t = whole(library, fid, run.id).t
    assert t[0] > whole(library, fid, 0).t[0] + 1.5
    assert whole(library, fid, run.id).window(["truth_roll", "onboard_roll"], width=50)["columns"]["truth_roll"]


def test_the_estimation_process_cache_gives_the_runs_it_would_give_without_it(imported):
    library, fid = imported
    folder, flight_dir = library.stored_log_dir(fid), library.series_dir(fid)
    cache = RunCache()
    settings = ({"attitude": {"kp": 0.3}}, {"periodic": None}, {"align_time": 2.0}, {"attitude": {"kp": 0.3}})
    for overrides in settings:
        cached = compute_run(folder, overrides, flight_dir=flight_dir, cache=cache)
        fresh = compute_run(folder, overrides, flight_dir=flight_dir)
        for key in ("vs_onboard", "vs_truth", "onboard_vs_truth_attitude_deg", "nis", "height_source_switches"):
            assert cached.metrics[key] == fresh.metrics[key], (overrides, key)
        assert cached.tables == fresh.tables and cached.shared_columns == fresh.shared_columns, overrides
    assert cache.log is not None and cache.references is not None


def test_a_shared_table_the_flight_lacks_is_refused_and_nothing_is_kept(imported, tmp_path):
    library, fid = imported
    output = compute_run(library.stored_log_dir(fid), KP, flight_dir=library.series_dir(fid))
    before = [r.id for r in library.list_runs(fid)]
    gps = library.series_dir(fid) / "gps.parquet"
    moved = tmp_path / "gps.parquet"
    gps.rename(moved)
    try:
        with pytest.raises(SharedError, match="gps"):
            library.store_run(fid, KP, output, time.perf_counter())
    finally:
        moved.rename(gps)
    assert [r.id for r in library.list_runs(fid)] == before
    assert not list(library.series_root.glob(".tmp-*"))
    broken = library.run_dir(fid, library.store_run(fid, KP, output, time.perf_counter()).id)
    (broken / SHARED_NAME).write_text(json.dumps({"tables": ["../../elsewhere"], "states_columns": []}))
    with pytest.raises(SharedError, match="shared tables must be"):
        RunTables.of(broken)


def test_a_flight_kept_before_its_derived_tables_gets_runs_holding_them(tmp_path):
    """Run 0 without gps.parquet and truth.parquet (imported before the derived tables): a run shares only the
    onboard columns of its states and keeps the GPS and truth tables itself; the series read the same."""
    library = FlightLibrary(tmp_path / "data")
    fid = library.import_file(write_sim_tlog(tmp_path / "circuit.tlog")).flight.id
    for name in ("gps", "truth"):
        (library.series_dir(fid) / f"{name}.parquet").unlink()
    run = library.add_run(fid, KP)
    folder = library.run_dir(fid, run.id)
    shared = json.loads((folder / SHARED_NAME).read_text())
    assert shared["tables"] == [] and len(shared["states_columns"]) == 10
    assert (folder / "gps.parquet").is_file() and (folder / "truth.parquet").is_file()
    series = SeriesCache(library).get(fid, run.id)
    assert {"alt_gps", "truth_roll", "onboard_roll"} <= set(series.names)
    assert series.window(["onboard_roll"], width=50)["columns"]["onboard_roll"]["min"][-1] is not None
