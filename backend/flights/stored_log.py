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
import json
import math
import shutil
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from backend.link.logs import FlightLog

STORED_LOG_DIR = "log"  # in a flight's series folder
INDEX_NAME = "log.json"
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


def _decode(value: Any, folder: Path) -> Any:
    if isinstance(value, list):
        return [_decode(v, folder) for v in value]
    if not isinstance(value, dict):
        return value
    if "__array__" in value:
        path = folder / f"{value['__array__']}.npy"
        try:
            stored = np.asarray(np.load(path, mmap_mode="c", allow_pickle=False))  # (copy-on-write pages of the file)
        except ValueError:  # (an empty array cannot be mapped)
            stored = np.load(path, allow_pickle=False)
        return stored.astype(np.float64) if stored.dtype == np.float32 else stored
    if "__dataclass__" in value:
        return _class(value["__dataclass__"])(**{k: _decode(v, folder) for k, v in value["fields"].items()})
    if "__path__" in value:
        return Path(value["__path__"])
    if "__tuple__" in value:
        return tuple(_decode(v, folder) for v in value["__tuple__"])
    if "__dict__" in value:
        return {k: _decode(v, folder) for k, v in value["__dict__"].items()}
    if "__float__" in value:
        return float(value["__float__"])
    raise StoredLogError(f"{folder / INDEX_NAME}: an unknown entry {sorted(value)}")


def read_stored_log(folder: Path) -> FlightLog | None:
    """The log stored in ``folder`` (its arrays memory-mapped, float32 ones widened to float64), or None when
    there is none, it is incomplete, of another ``VERSION``, or its classes' fields have changed since."""
    folder = Path(folder)
    try:
        index = json.loads((folder / INDEX_NAME).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(index, dict) or index.get("version") != VERSION or not _current(index.get("classes", {})):
        return None
    try:
        log = _decode(index["log"], folder)
    except (OSError, ValueError, KeyError, TypeError, AttributeError, ImportError):
        return None
    return log if isinstance(log, FlightLog) else None


__all__ = ["INDEX_NAME", "STORED_LOG_DIR", "VERSION", "StoredLogError", "build_stored_log", "compact",
           "read_stored_log", "write_stored_log"]
