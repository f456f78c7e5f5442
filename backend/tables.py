"""CSV tables in and out: validated numeric columns, and writes that leave nothing behind on failure."""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

MAX_LISTED_ROWS = 10


class TableError(ValueError):
    """A CSV file that cannot be used as given; the message names the file, rows and columns."""


@dataclass(frozen=True, slots=True)
class CodedText:
    """A text column of a few distinct words held as integer codes: row i reads ``words[codes[i]]`` (e.g. the
    position filter's height source, codes into ``HEIGHT_SOURCES``). :func:`write_parquet` stores it as a
    dictionary column straight from the codes - no string per row; ``np.asarray`` of it gives the text as a
    numpy string array (what any other reader, e.g. :func:`write_csv`, takes)."""

    codes: np.ndarray  # (N,) integers in [0, len(words))
    words: tuple[str, ...]

    def __post_init__(self) -> None:
        codes = self.codes
        if codes.ndim != 1 or codes.dtype.kind not in "iu":
            raise ValueError(f"codes must be a 1-D integer array, got {codes.dtype} of shape {codes.shape}")
        if codes.size and (int(codes.min()) < 0 or int(codes.max()) >= len(self.words)):
            raise ValueError(f"codes must lie in [0, {len(self.words)}), got [{codes.min()}, {codes.max()}]")

    @property
    def shape(self) -> tuple[int, ...]:
        """(rows,): the codes' shape."""
        return self.codes.shape

    def __len__(self) -> int:
        return self.codes.shape[0]

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        return np.asarray(self.words, dtype=dtype)[self.codes]


def read_numeric_csv(path: Path, required: Sequence[str]) -> dict[str, np.ndarray]:
    """Read ``required`` columns of a CSV file with a header row as float64 arrays.

    Raises TableError naming the file when it is missing, empty, lacks a column, or has rows whose
    values are missing, non-numeric or non-finite (listing those rows by their line number in the file,
    the header being line 1). Extra columns are ignored.
    """
    path = Path(path)
    try:
        handle = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise TableError(f"{path}: cannot open ({exc.strerror})") from exc
    with handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            raise TableError(f"{path}: the file is empty; expected a header with {', '.join(required)}")
        names = [h.strip() for h in header]
        missing = [c for c in required if c not in names]
        if missing:
            raise TableError(f"{path}: missing column(s) {', '.join(missing)}; found {', '.join(names)}")
        index = [names.index(c) for c in required]
        rows: list[list[float]] = []
        problems: list[str] = []
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            values, problem = _parse_row(row, index, required)
            if problem:
                problems.append(f"line {line_no}: {problem}")
            else:
                rows.append(values)
    if problems:
        listed = "; ".join(problems[:MAX_LISTED_ROWS])
        more = f" (and {len(problems) - MAX_LISTED_ROWS} more rows)" if len(problems) > MAX_LISTED_ROWS else ""
        raise TableError(f"{path}: {len(problems)} bad row(s): {listed}{more}")
    if not rows:
        raise TableError(f"{path}: no data rows after the header")
    data = np.asarray(rows, dtype=np.float64)
    return {name: data[:, i] for i, name in enumerate(required)}


def _parse_row(row: list[str], index: list[int], names: Sequence[str]) -> tuple[list[float], str | None]:
    values: list[float] = []
    for i, name in zip(index, names, strict=True):
        cell = row[i].strip() if i < len(row) else ""
        if not cell:
            return values, f"{name} is missing"
        try:
            value = float(cell)
        except ValueError:
            return values, f"{name}={cell!r} is not a number"
        if not math.isfinite(value):
            return values, f"{name}={cell!r} is not finite"
        values.append(value)
    return values, None


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write; it becomes ``path`` only if the block completes
    without error (else it is removed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextmanager
def atomic_write(path: Path) -> Iterator[TextIO]:
    """Open ``path`` for writing text; the file appears only if the block completes without error."""
    with atomic_path(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as handle:
        yield handle


def write_csv(path: Path, columns: dict[str, np.ndarray], chunk: int = 50_000) -> None:
    """Write equal-length 1-D columns as a CSV with a header, atomically (pyarrow's columnar CSV writer).

    Numbers are written as the shortest text that reads back as the same value of their own type (float64:
    Python's ``repr``, e.g. ``0.1``, ``1``, ``1e-07``; integers as they are; booleans as 0 and 1), so
    ``float(cell)`` gives back the very float written; NaN cells are left empty (a value that is absent).
    Text columns (numpy string arrays) are written as they are, unquoted unless a cell holds a comma, quote
    or line break (then every text cell is quoted). Rows go out in chunks of ``chunk`` to bound memory.
    """
    import pyarrow as pa  # (imported here: pyarrow is heavy and only the writers need it)
    import pyarrow.csv as pa_csv

    names = list(columns)
    arrays = [np.asarray(columns[n]) for n in names]
    rows = {a.shape[0] for a in arrays}
    if len(rows) != 1:
        raise ValueError(f"columns differ in length: {dict(zip(names, (a.shape[0] for a in arrays), strict=True))}")
    (n,) = rows
    arrays = [a.astype(str) if a.dtype.kind == "S" else a for a in arrays]
    quoting = "needed" if any(_needs_quotes(a) for a in arrays if a.dtype.kind == "U") else "none"
    options = pa_csv.WriteOptions(include_header=False, quoting_style=quoting)
    with atomic_path(path) as tmp, tmp.open("wb") as handle:
        handle.write((",".join(names) + "\n").encode("utf-8"))
        writer = None
        for start in range(0, n, chunk):
            batch = pa.record_batch([_cells(a[start:start + chunk]) for a in arrays], names=names)
            if writer is None:
                writer = pa_csv.CSVWriter(handle, batch.schema, write_options=options)
            writer.write_batch(batch)
        if writer is not None:
            writer.close()


def _needs_quotes(text: np.ndarray) -> bool:
    """Whether any cell of a text column holds a character that CSV must quote."""
    return bool(any(np.char.find(text, c).max(initial=-1) >= 0 for c in (",", '"', "\n", "\r")))


def _cells(values: np.ndarray) -> Any:
    """One chunk of a column as the pyarrow array the CSV writer formats (:func:`write_csv`)."""
    import pyarrow as pa

    kind = values.dtype.kind
    if kind == "U":
        return pa.array(values, type=pa.string())
    if kind == "b":
        return pa.array(values.astype(np.uint8))
    if kind in "iu":
        return pa.array(values)
    if kind != "f" or values.dtype.itemsize < 4:
        values = values.astype(np.float64)
    values = np.ascontiguousarray(values)
    return pa.array(values, mask=np.isnan(values))


def write_parquet(path: Path, columns: dict[str, Any], chunk: int = 131_072, compression: str = "zstd") -> None:
    """Write equal-length 1-D columns as a Parquet table (pyarrow, zstd or another ``compression`` of pyarrow's),
    atomically: the columnar twin of :func:`write_csv` (numeric columns keep their dtype and NaN; text columns -
    numpy strings, or :class:`CodedText` written from its codes - are dictionary-encoded strings). Written a row
    group of ``chunk`` rows at a time, so that only one chunk of the table is ever copied; only text is
    dictionary-encoded (numbers are not: for an hour at 200 Hz that is 3x faster and 6 % smaller)."""
    with atomic_path(path) as tmp:
        _parquet_to(str(tmp), columns, chunk, compression)


def parquet_bytes(columns: dict[str, Any], chunk: int = 131_072, compression: str = "zstd") -> bytes:
    """The Parquet file :func:`write_parquet` writes (with ``compression``: any of pyarrow's, e.g. "lz4" or
    "none"), as bytes in memory: for a process that computes a table and another that stores it."""
    import pyarrow as pa

    sink = pa.BufferOutputStream()
    _parquet_to(sink, columns, chunk, compression)
    return sink.getvalue().to_pybytes()


def _parquet_to(sink: Any, columns: dict[str, Any], chunk: int, compression: str) -> None:
    """Write ``columns`` as Parquet into ``sink`` (a path or a pyarrow output stream): :func:`write_parquet`."""
    import pyarrow as pa  # (imported here: only analyze writes Parquet)
    import pyarrow.parquet as pq

    names = list(columns)
    arrays = [_coded(columns[n]) for n in names]
    rows = {a.shape[0] for a in arrays}
    if len(rows) > 1:
        raise ValueError(f"columns differ in length: {dict(zip(names, (a.shape[0] for a in arrays), strict=True))}")
    n = rows.pop() if rows else 0
    parts: list[Callable[[int, int], Any]] = []
    text = [name for name, values in zip(names, arrays, strict=True) if isinstance(values, CodedText)]
    for values in arrays:
        if isinstance(values, CodedText):  # text: dictionary-encoded from its codes
            codes, dictionary = values.codes.astype(np.int32), pa.array(values.words, type=pa.string())
            parts.append(lambda lo, hi, c=codes, d=dictionary: pa.DictionaryArray.from_arrays(c[lo:hi], d))
        else:
            parts.append(lambda lo, hi, v=values: pa.array(v[lo:hi]))
    writer = None
    for start in range(0, max(n, 1), chunk):
        batch = pa.record_batch([part(start, start + chunk) for part in parts], names=names)
        if writer is None:
            writer = pq.ParquetWriter(sink, batch.schema, compression=compression, use_dictionary=text or False)
        writer.write_batch(batch, row_group_size=chunk)
    if writer is not None:
        writer.close()


def _coded(values: Any) -> np.ndarray | CodedText:
    """A column as :func:`_parquet_to` writes it: a CodedText as it is, numpy text as codes into its distinct
    words (sorted), anything else as a numpy array."""
    if isinstance(values, CodedText):
        return values
    values = np.asarray(values)
    if values.dtype.kind not in "US":
        return values
    words, codes = np.unique(values.astype(str), return_inverse=True)
    return CodedText(codes.reshape(-1), tuple(words.tolist()))


def write_json(path: Path, payload: Any) -> None:
    """Write ``payload`` as indented JSON, atomically."""
    with atomic_write(path) as handle:
        json.dump(payload, handle, indent=2)
        handle.write("\n")
