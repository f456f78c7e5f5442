"""ArduPilot DataFlash logs (.bin) read as columns: the records of one type decoded together.

A DataFlash log is a sequence of records ``A3 95 <type> <body>``; the FMT records (type 0x80, 89 bytes)
define every other type: its name, length, format characters and column names (FMTU and MULT add
units and unit multipliers, which label the columns but do not change their values). Records of one
type all have the type's length, so once the file is indexed each type is one ``(N, length)`` block of
bytes that numpy views as a structured array.

Indexing follows pymavlink's fast indexer (``dfindexer.build_offsets``, which ``DFReader_binary`` uses),
so the same records are found: a record starts where ``A3 95`` is followed by a defined type; other bytes
are skipped one at a time (counted here, where pymavlink prints a line per byte); a type not yet defined
by an FMT, or an FMT whose length is below 3, ends the index; an FMT defines its type's length at once
(its own included). Values are DFReader's: the format characters' multipliers are applied
(``c C e E``: / 100, ``L``: / 1e7 - DFReader divides by 1 / multiplier, and so does this module), text
is UTF-8 (Latin-1 when not valid) up to the first NUL, ``a`` is an int16 array.

:func:`read_dataflash` gives :class:`DataflashColumns`: the formats, per type its record offsets, and
``columns(name)``: a structured array with ``_index`` (the record's position in file order), ``_offset``
(bytes) and the columns as float64 (scaled or float formats), their integer type, or object (text, arrays).
"""

from __future__ import annotations

import array
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit
from pymavlink import DFReader

HEAD1, HEAD2 = 0xA3, 0x95
FMT_TYPE, FMT_LENGTH = 0x80, 89
FMT_TYPE_OFFSET, FMT_LENGTH_OFFSET = 3, 4  # bytes from the record start: the defined type, its length
MIN_LENGTH = 3  # a record is at least its header
FMT_STRUCT = struct.Struct("<BB4s16s64s")  # Type, Length, Name, Format, Columns (DFReader's own FMT)
FMT_OWN = (b"FMT", b"BBnNZ", b"Type,Length,Name,Format,Columns")
NUMPY_OF_STRUCT = {"b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4", "q": "<i8", "Q": "<u8",
                   "e": "<f2", "f": "<f4", "d": "<f8"}


class DataflashFormatError(ValueError):
    """A format (FMT) this reader cannot express; its records are left out and counted."""


# --------------------------------------------------------------------------- indexing (compiled)
@njit(cache=True)
def _index(data: np.ndarray, lengths: np.ndarray, types: np.ndarray, offsets: np.ndarray) -> tuple[int, int, int]:
    """pymavlink's build_offsets over ``data``: fills (types, offsets) of the records found, updating
    ``lengths`` (by type, 0 = undefined; FMT preset) from each FMT. Returns (records, bytes skipped,
    offset where indexing stopped early, or -1 when it ran to the end)."""
    n = data.shape[0]
    ofs = 0
    count = 0
    skipped = 0
    while ofs + 3 < n:
        if data[ofs] != HEAD1 or data[ofs + 1] != HEAD2:
            ofs += 1
            skipped += 1
            continue
        mtype = data[ofs + 2]
        if lengths[mtype] == 0:
            return count, skipped, ofs
        if mtype == FMT_TYPE:
            defined = data[ofs + FMT_TYPE_OFFSET]
            length = data[ofs + FMT_LENGTH_OFFSET] if ofs + FMT_LENGTH_OFFSET < n else 0
            if length < MIN_LENGTH:
                return count, skipped, ofs
            lengths[defined] = length
        types[count] = mtype
        offsets[count] = ofs
        count += 1
        ofs += lengths[mtype]
    return count, skipped, -1


@njit(cache=True)
def _gather(data: np.ndarray, offsets: np.ndarray, length: int, out: np.ndarray) -> None:
    """Copy the body (after the 3 header bytes) of the records at ``offsets`` into the rows of ``out``."""
    for i in range(offsets.shape[0]):
        o = offsets[i] + 3
        for k in range(length - 3):
            out[i, k] = data[o + k]


# --------------------------------------------------------------------------- formats
def _text(raw: bytes) -> str:
    """Text as DFReader gives it: UTF-8 (Latin-1 when invalid), up to the first NUL."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("ISO-8859-1")
    return DFReader.null_term(text)


@dataclass(frozen=True, slots=True)
class Format:
    """One FMT: type id, name, record length (bytes), format characters, columns; ``raw``: the numpy
    dtype of a record's body (DFReader's struct, little-endian, packed)."""

    type: int
    name: str
    length: int
    format: str
    columns: tuple[str, ...]
    raw: np.dtype

    @classmethod
    def parse(cls, body: bytes) -> Format:
        """From the 86 bytes after an FMT record's header; DataflashFormatError for a format DFReader
        would not parse either (an unknown character) or whose length does not match its characters."""
        ftype, length, name, fmt, columns = FMT_STRUCT.unpack(body)
        name, fmt, columns = (DFReader.null_term(v) for v in (name, fmt, columns))
        cols = tuple(columns.split(",")) if columns else ()
        fields_ = []
        for i, c in enumerate(fmt):
            spec = DFReader.FORMAT_TO_STRUCT.get(c)
            if spec is None:
                raise DataflashFormatError(f"{name}: unsupported format character {c!r}")
            code = spec[0]
            key = cols[i] if i < len(cols) else f"_{i}"
            if code.endswith("s"):
                fields_.append((key, f"S{int(code[:-1])}"))
            else:
                fields_.append((key, NUMPY_OF_STRUCT[code]))
        try:
            raw = np.dtype(fields_)
        except (ValueError, TypeError) as exc:  # repeated or empty column names
            raise DataflashFormatError(f"{name}: columns {columns!r}: {exc}") from exc
        if raw.itemsize != length - 3:
            raise DataflashFormatError(f"{name}: format {fmt!r} is {raw.itemsize} bytes, the record {length - 3}")
        return cls(ftype, name, length, fmt, cols, raw)

    def decoded_dtype(self) -> np.dtype:
        """The dtype of ``DataflashColumns.columns``: float64 for float and scaled formats, the logged
        integer type for integers, object for text and arrays, after ``_index`` and ``_offset``."""
        out = [("_index", "<i8"), ("_offset", "<i8")]
        for key, c in zip(self.raw.names, self.format, strict=True):
            code, mult, _ = DFReader.FORMAT_TO_STRUCT[c]
            if code.endswith("s"):
                out.append((key, object))
            elif mult is not None or code in "efd":
                out.append((key, "<f8"))
            else:
                out.append((key, self.raw.fields[key][0]))
        return np.dtype(out)


def _decode_column(raw: np.ndarray, char: str) -> np.ndarray:
    """One column of raw values as DFReader's DFMessage attribute gives it (module docstring)."""
    code, mult, _ = DFReader.FORMAT_TO_STRUCT[char]
    if char == "a":
        out = np.empty(raw.size, dtype=object)
        out[:] = [array.array("h", v) for v in raw.tolist()]  # (int16 x 32, as DFReader)
        return out
    if code.endswith("s"):
        out = np.empty(raw.size, dtype=object)
        out[:] = [_text(v) for v in raw.tolist()]
        return out
    if mult is None:
        return raw
    if 0.0 < mult < 1.0:
        return raw.astype(np.float64) / (1 / mult)
    return raw.astype(np.float64) * mult


# --------------------------------------------------------------------------- the result
@dataclass
class DataflashColumns:
    """An indexed DataFlash log (module docstring)."""

    data: np.ndarray  # uint8, the file
    types: np.ndarray  # uint8 per record, file order
    offsets: np.ndarray  # int64 per record
    formats: dict[int, Format]  # by type id, the last definition of each (as DFReader keeps them)
    name_to_id: dict[str, int]  # the last type defined under each name (DFReader's name_to_id)
    bad_formats: dict[int, str]  # FMTs that could not be used: type -> why
    skipped: int  # bytes that start no record
    stopped_at: int  # offset where indexing ended (the file size when it ran to the end)
    _columns: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def size(self) -> int:
        """Bytes in the file."""
        return int(self.data.shape[0])

    def counts(self) -> dict[str, int]:
        """Records per type name, of every indexed type (FMT included), as DFReader counts them."""
        ids, n = np.unique(self.types, return_counts=True)
        return {self.formats[i].name: c for i, c in zip(ids.tolist(), n.tolist(), strict=True) if i in self.formats}

    def rows_of(self, name: str) -> np.ndarray:
        """Positions (in file order) of the whole records of type ``name`` (a record cut by the end of
        the file is left out, as DFReader stops there)."""
        ident = self.name_to_id.get(name)
        if ident is None or ident not in self.formats:
            return np.empty(0, dtype=np.int64)
        rows = np.flatnonzero(self.types == ident)
        return rows[self.offsets[rows] + self.formats[ident].length <= self.size]

    def columns(self, name: str) -> np.ndarray:
        """All records of type ``name`` as one structured array (module docstring), decoded once and kept."""
        if name in self._columns:
            return self._columns[name]
        rows = self.rows_of(name)
        out = np.zeros(rows.size, dtype=[("_index", "<i8"), ("_offset", "<i8")])
        if rows.size:
            fmt = self.formats[self.name_to_id[name]]
            body = np.zeros((rows.size, fmt.length - 3), dtype=np.uint8)
            _gather(self.data, self.offsets[rows], fmt.length, body)
            raw = body.view(fmt.raw).reshape(rows.size)
            out = np.empty(rows.size, dtype=fmt.decoded_dtype())
            for key, char in zip(fmt.raw.names, fmt.format, strict=True):
                out[key] = _decode_column(raw[key], char)
        out["_index"] = rows
        out["_offset"] = self.offsets[rows]
        self._columns[name] = out
        return out

    def release(self) -> None:
        """Drop the decoded columns kept by ``columns`` (they are decoded again if asked for)."""
        self._columns.clear()

    def last_record(self) -> tuple[int, Format] | None:
        """(offset, format) of the last indexed record of a known format, None if none."""
        known = np.flatnonzero(np.isin(self.types, np.fromiter(self.formats, dtype=np.int64)))
        if known.size == 0:
            return None
        i = known[-1]
        return int(self.offsets[i]), self.formats[int(self.types[i])]


def index_dataflash(data: np.ndarray) -> DataflashColumns:
    """Index a DataFlash log held in ``data`` (uint8) and parse its FMT records."""
    n = int(data.shape[0])
    lengths = np.zeros(256, dtype=np.int64)
    lengths[FMT_TYPE] = FMT_LENGTH
    cap = n // MIN_LENGTH + 1
    types = np.empty(cap, dtype=np.uint8)
    offsets = np.empty(cap, dtype=np.int64)
    count, skipped, stopped = _index(data, lengths, types, offsets)
    types, offsets = types[:count].copy(), offsets[:count].copy()  # (frees the reservation: 3x the file)
    formats = {FMT_TYPE: Format.parse(FMT_STRUCT.pack(FMT_TYPE, FMT_LENGTH, *FMT_OWN))}  # DFReader's preset
    name_to_id: dict[str, int] = {}
    bad: dict[int, str] = {}
    for ofs in offsets[types == FMT_TYPE].tolist():
        if ofs + FMT_LENGTH > n:
            break  # DFReader stops at a cut FMT
        body = bytes(data[ofs + 3:ofs + FMT_LENGTH])
        ftype = body[0]
        try:
            fmt = Format.parse(body)
        except DataflashFormatError as exc:
            bad[ftype] = str(exc)
            formats.pop(ftype, None)
            continue
        formats[ftype] = fmt
        bad.pop(ftype, None)
        name_to_id[fmt.name] = ftype
    return DataflashColumns(data, types, offsets, formats, name_to_id, bad, skipped, n if stopped < 0 else stopped)


def read_dataflash(path: str | Path) -> DataflashColumns:
    """Index the DataFlash log at ``path`` (read-only memory map of the file)."""
    path = Path(path)
    data = np.memmap(path, dtype=np.uint8, mode="r") if path.stat().st_size else np.empty(0, dtype=np.uint8)
    return index_dataflash(data)


__all__ = ["DataflashColumns", "DataflashFormatError", "Format", "index_dataflash", "read_dataflash"]
