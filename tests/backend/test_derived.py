"""A flight's derived tables (issue 8 section 2): gps, baro, innovations, wingbeat and truth Parquet beside its
states, at import and for each run, checked against the log and the analysis they come from."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from backend.analysis import analyze_log
from backend.flights.derived import present_tables
from backend.flights.library import FlightLibrary
from backend.link.logs import read_log
from estimators.geodesy import lla_to_ned
from tests.backend.test_library import write_sim_tlog


@pytest.fixture(scope="module")
def imported(tmp_path_factory) -> tuple[FlightLibrary, int, Path]:
    """A library holding the simulated circuit (with the simulator's truth), and the log's path."""
    root = tmp_path_factory.mktemp("derived")
    tlog = write_sim_tlog(root / "circuit.tlog")
    library = FlightLibrary(root / "data")
    result = library.import_file(tlog)
    assert result.added
    return library, result.flight.id, tlog


@pytest.fixture(scope="module")
def analysis(imported):
    return analyze_log(read_log(imported[2]))


def table(folder: Path, name: str) -> dict[str, np.ndarray]:
    t = pq.read_table(folder / f"{name}.parquet")
    return {n: t.column(n).to_numpy(zero_copy_only=False) for n in t.column_names}


def test_gps_holds_every_fix_of_the_log_in_lla_and_about_the_states_origin(imported, analysis):
    library, flight_id, _ = imported
    folder = library.series_dir(flight_id)
    assert {"gps", "baro", "innovations", "wingbeat", "truth"} <= present_tables(folder)
    gps = table(folder, "gps")
    sensors = analysis.log.sensors
    assert list(gps)[:7] == ["t", "lat_deg", "lon_deg", "alt_m", "pos_n", "pos_e", "pos_d"]
    assert gps["t"].size == sensors.gps_t.size > 100
    assert np.array_equal(gps["t"], sensors.gps_t)
    assert np.array_equal(np.column_stack([gps["lat_deg"], gps["lon_deg"], gps["alt_m"]]), sensors.gps_lla)
    states = table(folder, "states")
    origin = sensors.gps_lla[0]
    ned = lla_to_ned(sensors.gps_lla, origin)
    assert np.allclose(np.column_stack([gps["pos_n"], gps["pos_e"], gps["pos_d"]]), ned, atol=1e-6)
    assert gps["pos_n"][0] == pytest.approx(0.0, abs=1e-9) and gps["pos_d"][0] == pytest.approx(0.0, abs=1e-9)
    # the same time base as the states: the fixes fall inside the states' span, and our track follows them
    assert states["t"][0] - 2.0 < gps["t"][0] < states["t"][-1] and gps["t"][-1] <= states["t"][-1] + 2.0
    inside = (gps["t"] > states["t"][0] + 10.0)
    ours_n = np.interp(gps["t"][inside], states["t"], states["pos_n"])
    assert np.sqrt(np.mean((ours_n - gps["pos_n"][inside]) ** 2)) < 5.0
