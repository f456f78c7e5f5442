"""Property-based tests of the log readers on damaged copies of the shared flight logs.

Each example takes one shared log (.tlog, .bin, .ulg; the short campaign its first ``HEAD`` bytes, the long
one the whole file), applies a few seeded mutations - flipped bits, dropped and inserted bytes, a cut - and
sometimes gzips the result, then reads it with :func:`read_log` (the columnar readers for .tlog and .bin,
pyulog for .ulg). Properties: the answer is a :class:`FlightLog` or a :class:`LogError`, nothing else; what
is read is finite and time-ordered per stream, with the damage counted (``rejected``) or noted (``note``,
``truncated_at``).
"""

from __future__ import annotations

import gzip
import struct
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from backend.link.logs import FlightLog, LogError, ReadLimits, read_log
from tests.conftest import SHARED_DATA
from tests.fuzz.campaign import LONG, campaign

pytestmark = pytest.mark.fuzz

LOGS = sorted(p.name for p in (SHARED_DATA / "logs").glob("*") if p.suffix in (".tlog", ".bin", ".ulg")) \
    if (SHARED_DATA / "logs").is_dir() else ["(none)"]
HEAD = 256 << 10  # bytes of a log mutated in the short campaign (a whole log takes seconds to read)
STREAMS = (("imu_t", ("gyro", "accel")), ("mag_t", ("mag",)), ("baro_t", ("pressure", "temperature")),
           ("gps_t", ("gps_lla", "gps_vel", "gps_acc")), ("throttle_t", ("throttle",)))

positions = st.floats(0.0, 1.0)  # where in the file, as a fraction of its length
mutation = st.one_of(
    st.tuples(st.just("flip"), positions, st.integers(0, 7)),
    st.tuples(st.just("drop"), positions, st.integers(1, 4096)),
    st.tuples(st.just("insert"), positions, st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("truncate"), positions))


def mutate(data: bytes, mutations: list[tuple]) -> bytes:
    """``data`` with each mutation applied in turn (positions are fractions of the current length)."""
    out = bytearray(data)
    for kind, where, *arg in mutations:
        at = min(int(where * len(out)), max(len(out) - 1, 0))
        if kind == "flip" and out:
            out[at] ^= 1 << arg[0]
        elif kind == "drop":
            del out[at:at + arg[0]]
        elif kind == "insert":
            out[at:at] = arg[0]
        elif kind == "truncate":
            del out[at:]
    return bytes(out)


@pytest.fixture(scope="module")
def scratch() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="wingbeat-fuzz-") as directory:
        yield Path(directory)


def check(flight: FlightLog) -> None:
    """What a reader hands back from damaged input: finite, time-ordered streams; counters of ints."""
    sensors = flight.sensors
    for t_name, names in STREAMS:
        t = getattr(sensors, t_name)
        assert np.isfinite(t).all() and (np.diff(t) > 0).all(), f"{t_name} not finite and increasing"
        for name in names:
            values = getattr(sensors, name)
            assert len(values) == len(t) and np.isfinite(values).all(), f"{name} has non-finite values"
    assert all(isinstance(n, int) and n > 0 for n in flight.rejected.values())
    assert flight.truncated_at is None or flight.truncated_at >= 0


@pytest.mark.parametrize("name", LOGS)
@campaign(10)
@given(mutations=st.lists(mutation, min_size=1, max_size=6), compress=st.booleans())
def test_damaged_logs_are_read_or_refused_with_a_log_error(shared_data: Path, scratch: Path, name: str,
                                                           mutations: list[tuple], compress: bool) -> None:
    original = (shared_data / "logs" / name).read_bytes()
    data = mutate(original if LONG else original[:HEAD], mutations)
    path = scratch / (name + (".gz" if compress else ""))
    path.write_bytes(gzip.compress(data, compresslevel=1) if compress else data)
    try:
        flight = read_log(path, limits=ReadLimits(temp_dir=scratch))
    except LogError as exc:
        assert str(path) in str(exc)  # the refusal names the file
        return
    check(flight)


def test_a_ulog_whose_end_cuts_a_corrupt_message_is_refused_not_read_forever(shared_data: Path, scratch: Path) -> None:
    """Found by the fuzz test above: pyulog's recovery from a corrupt header (type 0, > 10000 bytes) seeks back
    by the declared size even when the file's end cut the message, and reads the same bytes again forever."""
    original = (shared_data / "logs" / "px4-quad-realflight-cubeorange-hop.ulg").read_bytes()
    offset = 16  # the first definition message past 20 kB (the seek back must land inside the file)
    while offset < 20_016:
        offset += 3 + struct.unpack_from("<H", original, offset)[0]
    path = scratch / "cut-corrupt.ulg"
    path.write_bytes(original[:offset] + struct.pack("<HB", 20_000, 0) + bytes(4))
    with pytest.raises(LogError, match="loops on damage"):
        read_log(path)
