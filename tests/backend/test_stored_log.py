"""The decoded log kept beside a flight's series (backend/flights/stored_log.py) for its re-estimations: on every
shared log it gives back the FlightLog the reader decoded, bit for bit, and the same analysis; float32 only where
lossless; a store of other classes, another version or cut short is not read; and the library's runs use it -
never reading the log again - building it once for a flight imported before it existed."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from backend.analysis import analyze_log, settings_for
from backend.flights.library import FlightLibrary
from backend.flights.stored_log import (
    INDEX_NAME,
    STORED_LOG_DIR,
    StoredLogError,
    compact,
    pack_stored_log,
    read_stored_log,
    stored_log_usable,
    unpack_stored_log,
    write_stored_log,
)
from backend.link.logs import read_log
from tests.backend.test_library import SHARED_LOGS, write_sim_tlog


def assert_same(a, b, where: str = "log") -> None:
    """Equal field by field: arrays of the same dtype and shape, bit for bit (NaN where NaN)."""
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), where
        if a.dtype.kind == "f":
            assert np.array_equal(np.signbit(a), np.signbit(b)), where
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, float) and a != a:
        assert isinstance(b, float) and b != b, where
    else:
        assert type(a) is type(b) and a == b, (where, a, b)


@pytest.mark.parametrize("name", SHARED_LOGS)
def test_a_stored_log_is_the_log_read_and_gives_the_same_analysis(shared_data, tmp_path, name):
    log = read_log(shared_data / name)
    write_stored_log(tmp_path / STORED_LOG_DIR, log)
    stored = read_stored_log(tmp_path / STORED_LOG_DIR)
    assert_same(stored, log)
    assert_same(unpack_stored_log(pack_stored_log(tmp_path / STORED_LOG_DIR)), log)  # (as shipped to a worker)
    settings = settings_for(log)  # (one settings object: without the log's UTC the declination is dated now)
    assert settings_for(stored) == settings or log.utc_offset is None
    ours, theirs = analyze_log(stored, settings), analyze_log(log, settings)
    assert list(ours.columns) == list(theirs.columns)
    for column in ours.columns:
        assert_same(np.asarray(ours.columns[column]), np.asarray(theirs.columns[column]), column)
    assert_same(ours.metrics, theirs.metrics, "metrics")


def test_float32_only_where_every_value_survives():
    exact = np.array([0.5, -0.0, np.nan, np.inf, 3.0e-3], dtype=np.float32).astype(np.float64)
    assert compact(exact).dtype == np.float32 and np.signbit(compact(exact)[1])
    for inexact in ([0.1], [1e300], [1.0 + 2.0**-30]):
        assert compact(np.array(inexact)).dtype == np.float64
    assert compact(np.arange(3)).dtype == np.int64


def test_the_imu_is_stored_as_float32_and_time_as_float64(tmp_path):
    log = read_log(write_sim_tlog(tmp_path / "circuit.tlog", duration=90.0))
    folder = tmp_path / STORED_LOG_DIR
    write_stored_log(folder, log)
    assert np.load(folder / "log.sensors.gyro.npy").dtype == np.float32  # (HIGHRES_IMU's floats)
    assert np.load(folder / "log.sensors.imu_t.npy").dtype == np.float64
    back = read_stored_log(folder)
    assert back.sensors.gyro.dtype == np.float64 and back.sensors.gyro.flags.writeable  # (copy-on-write map)
    assert_same(back, log)
    packed = pack_stored_log(folder)
    assert packed.startswith(b"wingbeat-stored-log\n") and len(packed) < 1.01 * sum(
        p.stat().st_size for p in folder.iterdir())  # (the .npy files as stored: float32 kept)
    shipped = unpack_stored_log(packed)
    assert shipped.sensors.imu_t.flags.writeable and shipped.sensors.gyro.dtype == np.float64
    assert_same(shipped, log)
    assert unpack_stored_log(packed[:-1]) is None and unpack_stored_log(b"other bytes") is None

    index = json.loads((folder / INDEX_NAME).read_text())
    stale = {**index, "classes": {**index["classes"]}}
    key = next(k for k in stale["classes"] if k.endswith(":FlightLog"))
    stale["classes"][key] = stale["classes"][key][:-1]  # (a store written before the last field existed)
    (folder / INDEX_NAME).write_text(json.dumps(stale))
    assert read_stored_log(folder) is None and not stored_log_usable(folder) and pack_stored_log(folder) is None
    (folder / INDEX_NAME).write_text(json.dumps({**index, "version": -1}))
    assert read_stored_log(folder) is None
    (folder / INDEX_NAME).unlink()  # (cut short before its index)
    assert read_stored_log(folder) is None
    assert read_stored_log(tmp_path / "nowhere") is None
    log.params = {"X": object()}  # a value the store cannot keep
    with pytest.raises(StoredLogError, match="params"):
        write_stored_log(tmp_path / "other", log)


def test_runs_map_the_stored_log_and_a_flight_imported_before_it_gets_one(tmp_path):
    reads: list[Path] = []

    def reader(path, progress, stop):
        reads.append(Path(path))
        return read_log(path, progress)

    library = FlightLibrary(tmp_path / "data", reader=reader)
    fid = library.import_file(write_sim_tlog(tmp_path / "circuit.tlog")).flight.id
    assert len(reads) == 1 and (library.stored_log_dir(fid) / INDEX_NAME).is_file()
    first = library.add_run(fid, {"attitude": {"kp": 2.0}})
    assert len(reads) == 1 and first.state == "done"  # the log was not read again
    assert first.metrics["log"] == str(library.get(fid).file)  # (named as a read of it would name it)

    shutil.rmtree(library.stored_log_dir(fid))  # as for a flight imported before the store existed
    again = library.add_run(fid, {"attitude": {"kp": 2.0}})
    assert len(reads) == 2 and (library.stored_log_dir(fid) / INDEX_NAME).is_file()
    third = library.add_run(fid, {"attitude": {"kp": 2.0}})
    assert len(reads) == 2 and third.metrics["run_timing_s"]["read"] < first.metrics["run_timing_s"]["estimate"]
    assert not list((tmp_path / "data" / "series").glob(".tmp-*"))
    for run in (again, third):  # the run on the log read and the runs on the store: the same estimate
        assert run.metrics["vs_truth"]["attitude_deg"] == pytest.approx(first.metrics["vs_truth"]["attitude_deg"],
                                                                        rel=1e-6)  # (WMM dated now: ~1e-10 rad)
    library.delete(fid)
    assert not library.series_dir(fid).exists()
