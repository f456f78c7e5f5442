"""The review's series read and derive the states columns a request names, when it first names them
(backend/flights/series.py, _LazyColumns): the same values as deriving the whole table, names in the same order,
and only the groups asked for kept."""

from __future__ import annotations

import numpy as np

from backend.flights.library import FlightLibrary
from backend.flights.series import FlightSeries, _read, derive
from tests.backend.test_library import write_sim_tlog


def test_the_states_columns_are_read_when_first_asked_for_and_equal_the_whole_derivation(tmp_path):
    library = FlightLibrary(tmp_path / "data")
    fid = library.import_file(write_sim_tlog(tmp_path / "circuit.tlog")).flight.id
    path = library.series_dir(fid) / "states.parquet"
    series = FlightSeries.load(path)
    assert series.columns._kept == {}  # (nothing read but t yet)
    whole = derive({k: v for k, v in _read(path).items() if k != "height_source"})
    assert list(series.columns)[:len(whole)] == list(whole)  # the same names in the same order, then the derived
    assert {"truth_roll", "wingbeat_hz"} <= set(series.columns) and "roll" in series.columns

    answer = series.window(["roll", "alt"], width=200)
    assert set(answer["columns"]) == {"roll", "alt"}
    assert set(series.columns._kept) == {"roll", "pitch", "yaw", "alt"}  # their groups only
    for name, values in whole.items():
        np.testing.assert_array_equal(series.columns[name], values)
    assert series.columns["truth_roll"].shape == series.t.shape
