"""The CSV writer (backend.tables.write_csv, pyarrow's columnar writer): every number reads back exactly, NaN
as an empty cell, text unquoted unless it must be, nothing left behind on failure."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

import backend.tables
from backend.tables import read_numeric_csv, write_csv


def _rows(path: Path) -> list[list[str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.reader(handle))


def test_the_text_written(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    write_csv(path, {"t": np.array([1.0, 1.005, 0.1]), "x": np.array([np.nan, -0.0, 1e-7]),
                     "f32": np.array([0.76, 1.0, 2.5], dtype=np.float32), "ok": np.array([True, False, True]),
                     "n": np.array([1, 2, -3]), "source": np.array(["baro", "gps", "gps"])})
    assert path.read_text() == ("t,x,f32,ok,n,source\n1,,0.76,1,1,baro\n1.005,-0,1,0,2,gps\n"
                                "0.1,1e-7,2.5,1,-3,gps\n")


def test_every_float64_reads_back_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    bits = rng.integers(0, 2**63, size=20_000, dtype=np.int64).view(np.float64)  # any finite or not
    special = np.array([0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 1 / 3, 1e16,
                        123456789.123456789, -2.5e-5, np.nan, np.inf, -np.inf])
    values = np.concatenate([bits, special, rng.normal(size=20_000), rng.normal(size=5000).astype(np.float32)])
    path = tmp_path / "r.csv"
    write_csv(path, {"v": values}, chunk=7_000)  # (several chunks)
    cells = [r[0] if r else "" for r in _rows(path)[1:]]  # (a lone empty cell is an empty line)
    assert len(cells) == values.size
    back = np.array([float(c) if c else np.nan for c in cells])
    nan = np.isnan(values)
    assert [c == "" for c in cells] == nan.tolist()
    assert np.array_equal(back[~nan].view(np.int64), values[~nan].view(np.int64))  # bit for bit (-0.0 too)


def test_float32_columns_read_back_as_the_same_float32(tmp_path: Path) -> None:
    values = np.random.default_rng(3).normal(size=3000).astype(np.float32)
    path = tmp_path / "f.csv"
    write_csv(path, {"v": values})
    back = np.array([float(r[0]) for r in _rows(path)[1:]], dtype=np.float32)
    assert np.array_equal(back, values)


def test_read_numeric_csv_reads_what_write_csv_wrote(tmp_path: Path) -> None:
    t = np.cumsum(np.random.default_rng(0).uniform(0.001, 0.01, size=1000))
    path = tmp_path / "q.csv"
    write_csv(path, {"t": t, "qw": np.cos(t), "source": np.full(t.size, "gps")})
    table = read_numeric_csv(path, ("t", "qw"))
    assert np.array_equal(table["t"], t) and np.array_equal(table["qw"], np.cos(t))


def test_text_that_needs_quotes_is_quoted(tmp_path: Path) -> None:
    path = tmp_path / "s.csv"
    write_csv(path, {"x": np.array([1.5, 2.0]), "note": np.array(['a, "b"', "line\nbreak"])})
    assert _rows(path) == [["x", "note"], ["1.5", 'a, "b"'], ["2", "line\nbreak"]]


def test_no_rows_and_unequal_columns(tmp_path: Path) -> None:
    write_csv(tmp_path / "e.csv", {"t": np.empty(0), "x": np.empty(0)})
    assert (tmp_path / "e.csv").read_text() == "t,x\n"
    with pytest.raises(ValueError, match="differ in length"):
        write_csv(tmp_path / "u.csv", {"t": np.zeros(2), "x": np.zeros(3)})
    assert not (tmp_path / "u.csv").exists()


def test_a_failing_write_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []

    def fail_on_second_chunk(values: np.ndarray):
        calls.append(values.size)
        if len(calls) > 2:
            raise OSError(28, "No space left on device")
        return original(values)

    original = backend.tables._cells
    monkeypatch.setattr(backend.tables, "_cells", fail_on_second_chunk)
    with pytest.raises(OSError):
        write_csv(tmp_path / "big.csv", {"t": np.arange(10.0), "x": np.arange(10.0)}, chunk=4)
    assert list(tmp_path.iterdir()) == []
