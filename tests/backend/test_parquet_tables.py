"""analyze's tables as Parquet beside the CSV: the same columns, values and NaN where the CSV is empty."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from backend.analysis import analyze
from backend.tables import CodedText, write_parquet


def test_write_parquet_keeps_types_and_nan(tmp_path: Path) -> None:
    path = tmp_path / "t.parquet"
    write_parquet(path, {"t": np.array([0.0, 0.5]), "x": np.array([1.5, np.nan]),
                         "source": np.array(["baro", "gps"])})
    table = pq.read_table(path)
    assert table.column_names == ["t", "x", "source"]
    assert table.column("source").to_pylist() == ["baro", "gps"]
    x = table.column("x").to_numpy()
    assert x[0] == 1.5 and np.isnan(x[1])
    assert [p.name for p in tmp_path.iterdir()] == ["t.parquet"]  # no temporary left behind


def test_analyze_writes_states_parquet_equal_to_the_csv(shared_data: Path, tmp_path: Path) -> None:
    analyze(shared_data / "logs/ardupilot-quadplane-sitl-uavlogviewer-vtol.tlog", tmp_path)
    table = pq.read_table(tmp_path / "states.parquet")
    with open(tmp_path / "states.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    assert table.column_names == rows[0] and table.num_rows == len(rows) - 1
    for i, name in enumerate(rows[0]):
        column = table.column(name).to_pylist()
        if name == "height_source":
            assert column == [r[i] for r in rows[1:]]
            continue
        csv_values = np.array([float(r[i]) if r[i] else np.nan for r in rows[1:]])
        assert np.array_equal(np.array(column, dtype=float), csv_values, equal_nan=True), name  # (exact: round trip)


def test_write_parquet_in_row_groups_is_the_whole_table(tmp_path: Path) -> None:
    """Written a chunk at a time (strided columns too, as analyze's are): one table, the same values."""
    rng = np.random.default_rng(5)
    stacked = rng.normal(size=(1000, 3))
    stacked[::9, 1] = np.nan
    source = np.where(rng.random(1000) < 0.3, "gps", "baro")
    path = tmp_path / "g.parquet"
    write_parquet(path, {"a": stacked[:, 0], "b": stacked[:, 1], "n": np.arange(1000), "source": source}, chunk=128)
    file = pq.ParquetFile(path)
    assert file.metadata.num_row_groups == 8 and file.metadata.num_rows == 1000
    table = file.read()
    assert np.array_equal(table.column("a").to_numpy(), stacked[:, 0])
    assert np.array_equal(table.column("b").to_numpy(), stacked[:, 1], equal_nan=True)
    assert table.column("n").to_pylist() == list(range(1000))
    assert table.column("source").to_pylist() == source.tolist()
    assert [p.name for p in tmp_path.iterdir()] == ["g.parquet"]


def test_coded_text_is_written_from_its_codes_and_reads_back_as_the_text(tmp_path: Path) -> None:
    """A CodedText column (the height source, the innovations' component) is a dictionary column of its words,
    read back as the same strings as the text it stands for - which np.asarray gives."""
    codes = np.array([0, 1, 1, 0, 1, 1, 1, 0], dtype=np.int8)
    column = CodedText(codes, ("baro", "gps"))
    assert np.asarray(column).tolist() == ["baro", "gps", "gps", "baro", "gps", "gps", "gps", "baro"]
    path = tmp_path / "c.parquet"
    write_parquet(path, {"t": np.arange(8.0), "source": column, "text": np.asarray(column)}, chunk=3)
    table = pq.read_table(path)
    assert table.schema.field("source").type == table.schema.field("text").type == pa.dictionary(pa.int32(),
                                                                                                  pa.string())
    assert table.column("source").to_pylist() == table.column("text").to_pylist() == np.asarray(column).tolist()
    only_gps = CodedText(np.ones(4, dtype=np.int8), ("baro", "gps"))  # a word never used: still read back right
    write_parquet(path, {"source": only_gps, "none": CodedText(np.zeros(4, dtype=np.int64), ("x",))})
    assert pq.read_table(path).to_pydict() == {"source": ["gps"] * 4, "none": ["x"] * 4}
    for bad in (np.array([0, 2]), np.array([-1, 0]), np.array([0.0, 1.0])):
        with pytest.raises(ValueError):
            CodedText(bad, ("baro", "gps"))
