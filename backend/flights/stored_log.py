"""A flight's decoded log kept beside its series, so that a re-estimation neither reads the log again nor holds it.

    write_stored_log(library.series_dir(7) / STORED_LOG_DIR, log)    # at import (the FlightLog just read)
    log = read_stored_log(library.series_dir(7) / STORED_LOG_DIR)    # a FlightLog equal to it, or None

Layout of ``series/flight_id=<id>/log/``: one ``.npy`` per array of the :class:`~backend.link.logs.FlightLog`
(its sensor streams, onboard estimate and truth: ``sensors.imu_t.npy``, ``sensors.gyro.npy``,
``onboard.q.npy``, ...) and ``log.json``, written last, with everything else of it (source, format, vehicle,
declination, UTC offset, parameters, status texts, modes, ...) and the names of the arrays. A float64 array is
kept as float32 where that loses nothing - every value is a float32 (MAVLink's and DataFlash's float fields:
the IMU's gyro and accelerometer, the magnetometer) - and as float64 otherwise (time, pressure, GPS,
quaternions computed from float32 angles). A one-hour 200 Hz flight: ~40 MB.

Reading memory-maps the ``.npy`` files and gives float64 arrays again, bit for bit the values the reader
decoded (float32 -> float64 is exact), so a run on the stored log gives the same analysis as one on the log read
again (``tests/backend/test_stored_log.py`` holds them equal on the shared logs).

The encoding follows the dataclasses' own fields, nested (``SensorLog``, ``StateColumns``, ``VehicleInfo``,
lists of ``StatusText`` ...), by name. ``log.json`` records every dataclass's field names: a stored log whose
classes have gained or lost a field since it was written (a reader that now decodes more) is not read - None,
as for a flight imported before this store existed or a store of another ``VERSION`` - and the library builds
it again from the log (:meth:`~backend.flights.library.FlightLibrary.add_run`).
"""

from __future__ import annotations

import dataclasses
import importlib
import io
import json
import math
import shutil
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from backend.link.logs import FlightLog

STORED_LOG_DIR = "log"  # in a flight's series folder
INDEX_NAME = "log.json"
PACK_MAGIC = b"wingbeat-stored-log\n"  # the start of :func:`pack_stored_log`'s bytes
VERSION = 1  # bump when the stored form changes in a way field names do not show
_MODULES = ("backend.", "estimators.")  # the only modules whose classes are rebuilt from log.json


class StoredLogError(ValueError):
    """A value of the log that the store cannot keep (an array of objects, a class of another package)."""


def compact(values: np.ndarray) -> np.ndarray:
    """``values`` as float32 when every value survives the round trip (bit for bit, NaN kept), else as it is."""
    if values.dtype != np.float64:
        return values
    with np.errstate(over="ignore"):  # (a value past float32's range becomes inf: not the same, kept as float64)
        narrow = values.astype(np.float32)
    same = np.array_equal(narrow.astype(np.float64), values, equal_nan=True)
    return narrow if same and np.array_equal(np.signbit(narrow), np.signbit(values)) else values


class _Encoder:
    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.arrays: list[str] = []
        self.classes: dict[str, list[str]] = {}

    def __call__(self, value: Any, name: str) -> Any:
        if isinstance(value, np.ndarray):
            if value.dtype.kind not in "biuf":
                raise StoredLogError(f"{name}: arrays of {value.dtype} are not stored")
            np.save(self.folder / f"{name}.npy", compact(np.ascontiguousarray(value)), allow_pickle=False)
            self.arrays.append(name)
            return {"__array__": name}
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            cls = type(value)
            key = f"{cls.__module__}:{cls.__qualname__}"
            if not key.startswith(_MODULES):
                raise StoredLogError(f"{name}: {key} is not a class of this program")
            names = [f.name for f in dataclasses.fields(value)]
            self.classes[key] = names
            return {"__dataclass__": key, "fields": {n: self(getattr(value, n), f"{name}.{n}") for n in names}}
        if isinstance(value, Path):
            return {"__path__": str(value)}
        if isinstance(value, tuple):
            return {"__tuple__": [self(v, f"{name}.{i}") for i, v in enumerate(value)]}
        if isinstance(value, list):
            return [self(v, f"{name}.{i}") for i, v in enumerate(value)]
        if isinstance(value, dict):
            if not all(isinstance(k, str) for k in value):
                raise StoredLogError(f"{name}: a dict with keys other than text is not stored")
            return {"__dict__": {k: self(v, f"{name}.{k}") for k, v in value.items()}}
        if isinstance(value, np.generic):
            return self(value.item(), name)
        if isinstance(value, float) and not math.isfinite(value):
            return {"__float__": repr(value)}
        if value is None or isinstance(value, bool | int | float | str):
            return value
        raise StoredLogError(f"{name}: a {type(value).__name__} is not stored")


def write_stored_log(folder: Path, log: FlightLog) -> None:
    """Write ``log`` into ``folder`` (made; it must not exist): its arrays as ``.npy``, then ``log.json``."""
    folder = Path(folder)
    folder.mkdir(parents=True)
    encode = _Encoder(folder)
    body = encode(log, "log")
    index = {"version": VERSION, "classes": encode.classes, "arrays": encode.arrays, "log": body}
    tmp = folder / f".{INDEX_NAME}.tmp"
    tmp.write_text(json.dumps(index, allow_nan=False))
    tmp.replace(folder / INDEX_NAME)  # (its presence says the store is whole)


def build_stored_log(folder: Path, log: FlightLog, temp_dir: Path | None = None, prefix: str = ".tmp-") -> bool:
    """Write ``log`` as ``folder`` under a temporary name (``prefix`` + a random name, in ``temp_dir`` - on the
    same file system - or beside ``folder``), then rename it into place; False (nothing left behind) when another
    process placed one first."""
    folder = Path(folder)
    tmp = Path(temp_dir if temp_dir is not None else folder.parent) / f"{prefix}{uuid.uuid4().hex}"
    try:
        write_stored_log(tmp, log)
        try:
            tmp.rename(folder)
        except OSError:  # (a store placed meanwhile, or a stale one: the next run reads or replaces it)
            return False
        return True
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _class(key: str) -> type:
    module, _, qualname = key.partition(":")
    if not module.startswith(_MODULES):
        raise StoredLogError(f"{key} is not a class of this program")
    cls: Any = importlib.import_module(module)
    for part in qualname.split("."):
        cls = getattr(cls, part)
    return cls


def _current(classes: dict[str, list[str]]) -> bool:
    """Whether every class of the store still has exactly the fields it had when the store was written."""
    try:
        return all([f.name for f in dataclasses.fields(_class(key))] == names for key, names in classes.items())
    except (AttributeError, ImportError, StoredLogError, TypeError):
        return False


Loader = Callable[[str], np.ndarray]  # an array's name -> its stored values


def _decode(value: Any, load: Loader, where: str) -> Any:
    """``value`` of a ``log.json`` body rebuilt, its arrays by ``load`` (float32 ones widened to float64);
    ``where``: the store, for an error's message."""
    if isinstance(value, list):
        return [_decode(v, load, where) for v in value]
    if not isinstance(value, dict):
        return value
    if "__array__" in value:
        stored = load(value["__array__"])
        return stored.astype(np.float64) if stored.dtype == np.float32 else stored
    if "__dataclass__" in value:
        return _class(value["__dataclass__"])(**{k: _decode(v, load, where) for k, v in value["fields"].items()})
    if "__path__" in value:
        return Path(value["__path__"])
    if "__tuple__" in value:
        return tuple(_decode(v, load, where) for v in value["__tuple__"])
    if "__dict__" in value:
        return {k: _decode(v, load, where) for k, v in value["__dict__"].items()}
    if "__float__" in value:
        return float(value["__float__"])
    raise StoredLogError(f"{where}: an unknown entry {sorted(value)}")


def _usable(index: Any) -> bool:
    """Whether a ``log.json`` index is of this ``VERSION`` and its classes' fields are those of this program."""
    return isinstance(index, dict) and index.get("version") == VERSION and _current(index.get("classes", {}))


def _index(folder: Path) -> dict | None:
    """The usable index of the store in ``folder`` (:func:`_usable`), or None."""
    try:
        index = json.loads((Path(folder) / INDEX_NAME).read_text())
    except (OSError, ValueError):
        return None
    return index if _usable(index) else None


def _rebuilt(index: dict, load: Loader, where: str) -> FlightLog | None:
    try:
        log = _decode(index["log"], load, where)
    except (OSError, ValueError, KeyError, TypeError, AttributeError, ImportError):
        return None
    return log if isinstance(log, FlightLog) else None


def _mapped(folder: Path) -> Loader:
    def load(name: str) -> np.ndarray:
        path = folder / f"{name}.npy"
        try:
            return np.asarray(np.load(path, mmap_mode="c", allow_pickle=False))  # (copy-on-write pages of the file)
        except ValueError:  # (an empty array cannot be mapped)
            return np.load(path, allow_pickle=False)

    return load


def read_stored_log(folder: Path) -> FlightLog | None:
    """The log stored in ``folder`` (its arrays memory-mapped, float32 ones widened to float64), or None when
    there is none, it is incomplete, of another ``VERSION``, or its classes' fields have changed since."""
    folder = Path(folder)
    index = _index(folder)
    return None if index is None else _rebuilt(index, _mapped(folder), str(folder / INDEX_NAME))


def stored_log_usable(folder: Path) -> bool:
    """Whether ``folder`` holds a whole store that :func:`read_stored_log` reads (its index checked; no array
    read)."""
    return _index(Path(folder)) is not None


def pack_stored_log(folder: Path) -> bytes | None:
    """The store in ``folder`` as one byte string, for a process that cannot read the folder (a worker on another
    host: :mod:`backend.flights.reanalyze`), or None when :func:`read_stored_log` would give None. Layout:
    ``PACK_MAGIC``, the length of a JSON header (8 bytes, little-endian), the header (``log.json``'s index and
    each array's [offset, length] in the rest), then each array's ``.npy`` bytes as stored (float32 kept)."""
    folder = Path(folder)
    index = _index(folder)
    if index is None:
        return None
    try:
        files = [(name, (folder / f"{name}.npy").read_bytes()) for name in index["arrays"]]
    except OSError:
        return None
    offsets, at = {}, 0
    for name, data in files:
        offsets[name] = [at, len(data)]
        at += len(data)
    header = json.dumps({"index": index, "offsets": offsets}, allow_nan=False).encode()
    return b"".join([PACK_MAGIC, len(header).to_bytes(8, "little"), header, *(data for _, data in files)])


def unpack_stored_log(packed: bytes) -> FlightLog | None:
    """The log of :func:`pack_stored_log`'s bytes (arrays copied out of them, float32 ones widened to float64: the
    values :func:`read_stored_log` gives), or None for bytes that are not a usable packed store."""
    view = memoryview(packed)
    start = len(PACK_MAGIC) + 8
    if bytes(view[:len(PACK_MAGIC)]) != PACK_MAGIC or len(view) < start:
        return None
    size = int.from_bytes(view[len(PACK_MAGIC):start], "little")
    try:
        header = json.loads(bytes(view[start:start + size]))
        index, offsets = header["index"], header["offsets"]
    except (ValueError, KeyError, TypeError):
        return None
    if not _usable(index):
        return None
    base = start + size

    def load(name: str) -> np.ndarray:
        at, length = offsets[name]
        if base + at + length > len(view):
            raise ValueError(f"the packed store is cut short in {name}")
        return np.load(io.BytesIO(view[base + at:base + at + length]), allow_pickle=False)

    return _rebuilt(index, load, "a packed stored log")


__all__ = ["INDEX_NAME", "PACK_MAGIC", "STORED_LOG_DIR", "VERSION", "StoredLogError", "build_stored_log", "compact",
           "pack_stored_log", "read_stored_log", "stored_log_usable", "unpack_stored_log", "write_stored_log"]
