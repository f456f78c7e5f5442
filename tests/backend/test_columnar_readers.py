"""The columnar .tlog and DataFlash readers against pymavlink, message by message: every shared log and
streams damaged by a seeded fuzzer (flipped bits, dropped bytes, inserted garbage, truncation)."""

from __future__ import annotations

import contextlib
import gzip
import io
import math
import struct
from pathlib import Path

import numpy as np
import pytest

from backend.link import dataflash_columns, tlog_columns
from backend.link.decode import DataflashDecoder, mavlink, mavutil  # (MAVLink 2: imported through backend.link)
from backend.link.logs import DFReader

TLOGS = ["logs/ardupilot-copter-realflight-ubc-mission2.tlog", "logs/ardupilot-quadplane-sitl-uavlogviewer-vtol.tlog",
         "sitl/arduplane_sitl_flight.tlog", "sitl/arduplane_sitl_takeoff_speedup.tlog.gz"]
BINS = ["logs/ardupilot-copter-realflight-dronekit-log171.bin", "logs/ardupilot-plane-realflight-erle-pxf-20141205.bin",
        "logs/ardupilot-sub-realdive-ardusub-small.bin", "sitl/arduplane_sitl_flight.BIN.gz"]
FUZZ_SEEDS = range(6)


def plain(shared_data: Path, name: str, tmp_path: Path) -> Path:
    """The shared log ``name``, decompressed into tmp_path when it is a .gz."""
    path = shared_data / name
    if path.suffix != ".gz":
        return path
    out = tmp_path / path.stem
    out.write_bytes(gzip.decompress(path.read_bytes()))
    return out


def corrupt(data: bytes, seed: int) -> bytes:
    """``data`` with a seeded mix of damage: flipped bits, dropped runs, inserted garbage (random bytes and
    runs of start bytes), and a cut tail."""
    rng = np.random.default_rng(seed)
    buf = bytearray(data)
    for _ in range(40):
        at = int(rng.integers(0, len(buf)))
        op = rng.integers(0, 4)
        if op == 0:
            buf[at] ^= 1 << int(rng.integers(0, 8))
        elif op == 1:
            del buf[at:at + int(rng.integers(1, 40))]
        elif op == 2:
            buf[at:at] = rng.bytes(int(rng.integers(1, 60)))
        else:
            buf[at:at] = bytes(rng.choice([0xFE, 0xFD, 0xA3, 0x95], size=int(rng.integers(1, 6))).tolist())
    return bytes(buf[:len(buf) - int(rng.integers(0, 200))])


def same_value(a: object, b: object) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same_value(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return type(a) is type(b) and a == b


# --------------------------------------------------------------------------- .tlog
def pymavlink_tlog(path: Path) -> list[tuple[object, int]]:
    """pymavlink's messages of a tlog (robust parsing, as logs.py reads) with the byte reached after each."""
    conn = mavutil.mavlogfile(str(path), robust_parsing=True)
    out = []
    try:
        while (msg := conn.recv_msg()) is not None:
            out.append((msg, conn.f.tell() - conn.mav.buf_len()))
    finally:
        conn.close()
    return out


def fields_of(name: str) -> tuple[str, ...]:
    layout = tlog_columns.dialect()[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
    return tuple(k for k in layout.dtype.names if not k.startswith("_"))


def assert_tlog_equal(path: Path) -> dict[str, int]:
    """Every message of the columnar reader equals pymavlink's: type, receive time, source, sequence, bytes
    read, every field's value and type; returns the counts."""
    ref = pymavlink_tlog(path)
    frames = tlog_columns.read_tlog(path)
    ours = list(tlog_columns.iter_messages(frames, fields_of))
    assert len(ours) == len(ref) == frames.kind.size
    for i, ((msg, end), view) in enumerate(zip(ref, ours, strict=True)):
        name = msg.get_type()
        assert view.get_type() == name, i
        if not math.isnan(view._timestamp):  # (NaN: no timestamp read yet; pymavlink has its clock)
            assert view._timestamp == msg._timestamp, (i, name)
        if name == "BAD_DATA":
            continue
        assert (view.get_srcSystem(), view.get_srcComponent()) == (msg.get_srcSystem(), msg.get_srcComponent())
        assert frames.end[i] == end, (i, name)
        if name.startswith("UNKNOWN_"):
            continue
        assert view.get_seq() == msg.get_seq()
        expected, got = msg.to_dict(), view.to_dict()
        assert got.keys() == expected.keys(), name
        bad = [k for k in expected if not same_value(expected[k], got[k])]
        assert not bad, (i, name, {k: (expected[k], got[k]) for k in bad})
    counts = frames.counts()
    assert counts == {n: sum(1 for m, _ in ref if m.get_type() == n) for n in {m.get_type() for m, _ in ref}}
    return counts


@pytest.mark.parametrize("name", TLOGS)
def test_tlog_messages_equal_pymavlinks(shared_data, tmp_path, name):
    counts = assert_tlog_equal(plain(shared_data, name, tmp_path))
    assert counts.get("BAD_DATA", 0) == 0 and sum(counts.values()) > 20_000


@pytest.mark.parametrize("seed", FUZZ_SEEDS)
def test_damaged_tlog_accepts_and_rejects_as_pymavlink(shared_data, tmp_path, seed):
    data = (shared_data / TLOGS[1]).read_bytes()[:300_000]
    path = tmp_path / "damaged.tlog"
    path.write_bytes(corrupt(data, seed))
    counts = assert_tlog_equal(path)
    assert counts["BAD_DATA"] > 0  # the damage was seen, and resynchronised after
    assert sum(counts.values()) > 5_000


def packet(msg, seq: int = 0, mavlink1: bool = False) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.seq = seq
    return msg.pack(mav, force_mavlink1=mavlink1)


def test_synthetic_tlog_mavlink1_trimmed_signed_unknown_and_short_packets(tmp_path):
    """MAVLink 1 and 2 packets, a trimmed MAVLink 2 payload, a signed one (signature carried, not checked,
    as pymavlink without a key), an id the dialect lacks, a bad CRC, and a short v1 packet that makes
    pymavlink read into the next timestamp: the same messages and byte counts as pymavlink."""
    heartbeat = mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)
    imu = mavlink.MAVLink_raw_imu_message(1_000_000, 0, 0, -1000, 0, 0, 0, 0, 0, 0)  # zeros: trimmed in v2
    text = mavlink.MAVLink_statustext_message(6, b"ArduPlane V4.7.0-dev (2598e9d4)")
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key, signer.signing.sign_outgoing = bytes(32), True
    signed = imu.pack(signer)
    assert signed[2] & 0x01 and len(signed) == 10 + signed[1] + 2 + 13
    unknown = bytearray(packet(imu, 4))
    unknown[7:10] = (60_123).to_bytes(3, "little")  # an id no dialect defines (CRC no longer checkable)
    bad_crc = bytearray(packet(text, 5))
    bad_crc[-1] ^= 0xFF
    short = packet(mavlink.MAVLink_param_request_list_message(1, 1), 6, mavlink1=True)  # 8 bytes < v2 min
    pieces = [packet(heartbeat), packet(imu, 1, mavlink1=True), packet(imu, 2), signed, packet(text, 7),
              bytes(unknown), bytes(bad_crc), short, packet(heartbeat, 8), packet(heartbeat, 9)[:9]]
    path = tmp_path / "synthetic.tlog"
    path.write_bytes(b"".join(struct.pack(">Q", 1_700_000_000_000_000 + i * 10_000) + p
                              for i, p in enumerate(pieces)))
    counts = assert_tlog_equal(path)
    assert counts["UNKNOWN_60123"] == 1 and counts["BAD_DATA"] >= 1 and counts["RAW_IMU"] == 3
    frames = tlog_columns.read_tlog(path)
    assert frames.columns("STATUSTEXT")["text"].tolist() == [b"ArduPlane V4.7.0-dev (2598e9d4)"]
    assert [m.text for m in frames.pymavlink_messages("STATUSTEXT")] == ["ArduPlane V4.7.0-dev (2598e9d4)"]
    assert len(frames.pymavlink_messages("UNKNOWN_60123")) == 1  # undecoded types: fetched through pymavlink


def test_tlog_columns_are_typed_scaled_and_zero_extended(tmp_path):
    imu = mavlink.MAVLink_raw_imu_message(1_000_000, 12, -34, -1000, 1, 2, 3, 200, 0, -500, 0, 0)
    path = tmp_path / "one.tlog"
    path.write_bytes(struct.pack(">Q", 1_700_000_000_123_456) + packet(imu))
    cols = tlog_columns.read_tlog(path).columns("RAW_IMU")
    assert cols.dtype["xacc"] == np.dtype("<i2") and cols.dtype["time_usec"] == np.dtype("<u8")
    row = cols[0]
    assert (row["time_usec"], row["xacc"], row["yacc"], row["zacc"], row["zmag"], row["id"]) == (
        1_000_000, 12, -34, -1000, -500, 0)
    assert row["_timestamp"] == 1_700_000_000.123456 and row["_sysid"] == 1


# --------------------------------------------------------------------------- DataFlash
def pymavlink_dataflash(path: Path) -> tuple[list, dict[str, int]] | None:
    """DFReader's messages of the types DataflashDecoder reads, in the order it returns them, and its
    counts; None when DFReader cannot open the file at all (it raises on some damaged FMTs)."""
    try:
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            reader = DFReader.DFReader_binary(str(path))
            out = []
            while (msg := reader.recv_match(type=list(DataflashDecoder.MESSAGE_TYPES))) is not None:
                out.append(msg)
    except Exception:  # noqa: BLE001 (pymavlink gives up on the file: nothing to compare)
        return None
    formats = reader.formats
    return out, {formats[i].name: c for i, c in enumerate(reader.counts) if c > 0 and i in formats}


def assert_dataflash_equal(path: Path) -> dataflash_columns.DataflashColumns | None:
    """The columnar records equal DFReader's (order, type, every column's value and type) and so do the
    counts of every type; returns the index (None when DFReader could not read the file)."""
    ref = pymavlink_dataflash(path)
    if ref is None:
        return None
    messages, counts = ref
    index = dataflash_columns.read_dataflash(path)
    assert index.counts() == counts
    columns = {n: index.columns(n) for n in DataflashDecoder.MESSAGE_TYPES if index.rows_of(n).size}
    order = sorted((int(i), n, k) for n, c in columns.items() for k, i in enumerate(c["_index"].tolist()))
    assert [n for _, n, _ in order] == [m.get_type() for m in messages]
    for msg, (_, name, k) in zip(messages, order, strict=True):
        row = columns[name][k]
        for col in msg.fmt.columns:
            value = row[col]
            value = value.item() if isinstance(value, np.generic) else value
            assert same_value(getattr(msg, col), value), (name, col, getattr(msg, col), value)
    return index


@pytest.mark.parametrize("name", BINS)
def test_dataflash_records_equal_dfreaders(shared_data, tmp_path, name):
    index = assert_dataflash_equal(plain(shared_data, name, tmp_path))
    assert index is not None and index.skipped == 0


@pytest.mark.parametrize("seed", FUZZ_SEEDS)
def test_damaged_dataflash_indexes_as_pymavlink_and_quietly(shared_data, tmp_path, capfd, seed):
    data = (shared_data / BINS[2]).read_bytes()
    path = tmp_path / "damaged.bin"
    path.write_bytes(corrupt(data, seed))
    capfd.readouterr()
    index = dataflash_columns.read_dataflash(path)
    assert capfd.readouterr() == ("", "")  # pymavlink prints a line per bad byte; counts go in the summary
    assert index.skipped > 0
    assert_dataflash_equal(path)


def test_dataflash_text_scaling_and_a_cut_record(tmp_path):
    fmt = b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", 0x81, 3 + 8 + 4 + 2 + 4 + 2, b"TST", b"QLcnH",
                                        b"TimeUS,Lat,Temp,Name,N")
    rec = b"\xa3\x95\x81" + struct.pack("<Qih4sH", 1_500_000, -353632620, -1234, b"AB\x00\x00", 7)
    path = tmp_path / "t.bin"
    path.write_bytes(fmt + rec + rec[:10])
    index = dataflash_columns.read_dataflash(path)
    cols = index.columns("TST")
    assert cols.size == 1 and index.counts() == {"FMT": 1, "TST": 2}  # the cut record is indexed, not decoded
    assert cols["Lat"][0] == -353632620 / (1 / 1e-7) and cols["Temp"][0] == -12.34 and cols["Name"][0] == "AB"
    assert cols["N"][0] == 7 and cols["TimeUS"][0] == 1_500_000
    assert_dataflash_equal(path)


def test_framing_and_indexing_keep_their_arrays_at_their_size(shared_data, tmp_path):
    """The framing reserves a row per 9 bytes of file (the index one per 3) and a pool the file's size: what
    is kept is cut to what was found (own copies), so the reservation - address space a reader child's
    memory limit counts - is freed; pooled packets (damage: not contiguous in the file) still read back."""
    path = tmp_path / "damaged.tlog"
    path.write_bytes(corrupt((shared_data / TLOGS[1]).read_bytes()[:300_000], 9))  # (seed 9: two pooled packets)
    frames = tlog_columns.read_tlog(path)
    n = frames.kind.size
    for a in (frames.kind, frames.msgid, frames.sysid, frames.compid, frames.seq, frames.mlen, frames.timestamp,
              frames.packet, frames.end, frames.pool):
        assert a.base is None
    assert {a.size for a in (frames.msgid, frames.timestamp, frames.packet, frames.end)} == {n}
    pooled = frames.packet[(frames.packet < 0) & (frames.kind != tlog_columns.KIND_BAD)]
    assert pooled.size and frames.pool.size <= int(-1 - pooled.min()) + tlog_columns.MAX_PACKET < path.stat().st_size
    assert_tlog_equal(path)  # (pooled packets included)
    index = dataflash_columns.read_dataflash(plain(shared_data, BINS[2], tmp_path))
    assert index.types.base is None and index.offsets.base is None and index.offsets.size == index.types.size
