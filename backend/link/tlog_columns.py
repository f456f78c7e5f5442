"""MAVLink telemetry logs (.tlog) read as columns: one structured array per message type.

A .tlog is a sequence of ``[8-byte big-endian receive time in us][MAVLink packet]``. This module frames the
whole file in one compiled pass (numba) and decodes the payloads of each message type together
(numpy), instead of pymavlink's one Python object per message. Everything about a message - its id,
CRC_EXTRA, wire length, field names, order, types and array lengths - comes at run time from the
pymavlink dialect in use (``ardupilotmega``, which includes ``common``); nothing is copied by hand.

Framing follows pymavlink's ``mavlogfile.recv_msg`` with ``robust_parsing`` byte for byte, so that the same
packets are accepted and the same ones rejected, even on damaged files:

* each read starts with 8 timestamp bytes (after a bad packet, a time more than 3 days from the last good
  one makes pymavlink slide forward one byte at a time until one is plausible: ``scan_timestamp``);
* then the parser asks for what it needs: the 8 bytes of a MAVLink 1 minimum, the rest of the packet once
  the length byte is known (MAVLink 1 start 0xFE: 6-byte header; MAVLink 2 0xFD: 10-byte header, plus a
  13-byte signature when incompat_flags bit 0 is set). Bytes that do not start a packet are skipped up to
  the next start byte and count as one BAD_DATA;
* a packet of a known id is checked with the X.25 CRC over header and payload plus the message's
  CRC_EXTRA; a mismatch or unknown incompat_flags is BAD_DATA; an unknown id is ``UNKNOWN_<id>`` (no CRC
  check is possible), with source (0, 0) as pymavlink gives it;
* MAVLink 2 payloads trimmed of trailing zeros are zero-extended to the message's wire length (longer
  ones are cut to it).

The result, :class:`TlogColumns`, holds per message: its kind, id, source, sequence number, receive time
(s, Unix), where its packet lies, and where reading stood after it (pymavlink's ``f.tell() - buf_len()``).
``columns(name)`` decodes one message type into a structured array (fields ``_index`` - its position among
all messages -, ``_timestamp``, ``_sysid``, ``_compid``, ``_seq``, then the payload fields in wire order
with pymavlink's names and types); ``pymavlink_messages(name)`` gives pymavlink's own objects for any
type, including ids the dialect does not know.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from backend.link.decode import mavlink
from backend.link.record_views import iter_views, view_class

KIND_MESSAGE, KIND_BAD, KIND_UNKNOWN = 0, 1, 2
MARKER_V1, MARKER_V2 = 0xFE, 0xFD
HEADER_V1, HEADER_V2 = 6, 10  # bytes, start byte included
SIGNATURE_LEN = 13  # MAVLink 2 signature block, bytes
MAX_PACKET = HEADER_V2 + 255 + 2 + SIGNATURE_LEN  # bytes: the longest MAVLink packet
IFLAG_SIGNED = 0x01
TIMESTAMP_LEN = 8
MAX_TIMESTAMP_JUMP = 3 * 24 * 60 * 60  # s: pymavlink's plausible step after bad data
HEADER_FIELDS = [("_index", "<i8"), ("_timestamp", "<f8"), ("_sysid", "u1"), ("_compid", "u1"), ("_seq", "u1")]
HEADER_SIZE = int(np.dtype(HEADER_FIELDS).itemsize)
NUMPY_TYPES = {"uint8_t": "u1", "int8_t": "i1", "uint16_t": "<u2", "int16_t": "<i2", "uint32_t": "<u4",
               "int32_t": "<i4", "uint64_t": "<u8", "int64_t": "<i8", "float": "<f4", "double": "<f8"}


class TlogFormatError(ValueError):
    """The dialect holds a message whose layout this reader cannot express (a pymavlink it does not know)."""


# --------------------------------------------------------------------------- the dialect, at run time
@dataclass(frozen=True, slots=True)
class MessageLayout:
    """One message of the dialect: name, id, CRC_EXTRA, wire length (bytes) and the numpy dtype of a
    record (header fields, then the payload in wire order); ``chars``: its char fields (text), ``arrays``:
    its other array fields."""

    name: str
    msgid: int
    crc_extra: int
    wire_length: int
    dtype: np.dtype
    chars: frozenset[str]
    arrays: frozenset[str]


def _layout(cls: Any) -> MessageLayout:
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # (array_lengths: wire order)
    fields_, chars, arrays = list(HEADER_FIELDS), set(), set()
    for name in cls.ordered_fieldnames:
        base, n = types[name], lengths[name]
        if base == "char":
            fields_.append((name, f"S{max(n, 1)}"))
            chars.add(name)
            continue
        kind = next((v for k, v in NUMPY_TYPES.items() if base.startswith(k)), None)  # uint8_t_mavlink_version
        if kind is None:
            raise TlogFormatError(f"{cls.msgname}.{name}: unknown MAVLink type {base!r}")
        fields_.append((name, kind, (n,)) if n else (name, kind))
        if n:
            arrays.add(name)
    dtype = np.dtype(fields_)
    if dtype.itemsize - HEADER_SIZE != cls.unpacker.size:
        raise TlogFormatError(f"{cls.msgname}: {dtype.itemsize - HEADER_SIZE} payload bytes from the field list, "
                              f"pymavlink's unpacker has {cls.unpacker.size}")
    return MessageLayout(cls.msgname, cls.id, cls.crc_extra, cls.unpacker.size, dtype, frozenset(chars),
                         frozenset(arrays))


@functools.cache
def dialect() -> dict[int, MessageLayout]:
    """Every message of pymavlink's dialect in use, by id (built once per process)."""
    return {msgid: _layout(cls) for msgid, cls in mavlink.mavlink_map.items()}


@functools.cache
def _crc_table() -> np.ndarray:
    """CRC_EXTRA by message id (-1: an id the dialect does not know)."""
    layouts = dialect()
    table = np.full(max(layouts) + 1, -1, dtype=np.int16)
    for msgid, layout in layouts.items():
        table[msgid] = layout.crc_extra
    return table


# --------------------------------------------------------------------------- framing (compiled)
@njit(cache=True)
def _x25(data: np.ndarray, start: int, stop: int, extra: int) -> int:
    """X.25 CRC (MCRF4XX) of data[start:stop] followed by the byte ``extra``."""
    crc = 0xFFFF
    for i in range(start, stop + 1):
        b = data[i] if i < stop else extra
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


@njit(cache=True)
def _frame(data: np.ndarray, crc_extra: np.ndarray, kind: np.ndarray, msgid: np.ndarray, sysid: np.ndarray,
           compid: np.ndarray, seq: np.ndarray, mlen: np.ndarray, stamp: np.ndarray, packet: np.ndarray,
           end: np.ndarray, pool: np.ndarray) -> tuple[int, int, int]:
    """pymavlink's mavlogfile.recv_msg loop (module docstring) over the whole of ``data``.

    Fills one row per message (kind, id, source, seq, payload length, receive time s - NaN before the first
    timestamp was read -, packet start: an offset into ``data``, or -1 - offset into ``pool`` for a packet
    whose bytes were not contiguous in the file, and ``end``: the file offset read minus the bytes still
    buffered). Returns (messages, file offset reached, bytes left in the parser's buffer).
    """
    n = data.shape[0]
    buf = np.empty(1024, dtype=np.uint8)
    where = np.empty(1024, dtype=np.int64)  # file offset of each buffered byte
    bi = 0  # buffer start
    be = 0  # buffer end
    pos = 0  # file offset
    expected = HEADER_V1 + 2
    now = np.nan
    last_good = np.nan
    last_bad = False
    count = 0
    pool_used = 0
    while True:
        # pre_message: the receive time
        if pos + TIMESTAMP_LEN <= n:
            tusec = np.uint64(0)
            for k in range(TIMESTAMP_LEN):
                tusec = (tusec << np.uint64(8)) | np.uint64(data[pos + k])
            pos += TIMESTAMP_LEN
            t = float(tusec) * 1.0e-6
            if last_bad and not np.isnan(last_good) and abs(t - last_good) > MAX_TIMESTAMP_JUMP:
                while abs(t - last_good) > MAX_TIMESTAMP_JUMP and pos < n:  # scan_timestamp
                    tusec = (tusec << np.uint64(8)) | np.uint64(data[pos])
                    pos += 1
                    t = float(tusec) * 1.0e-6
            now = t
        else:
            pos = n  # a short read consumes the bytes it got
        got = 0  # 0: none yet, 1: message, 2: end of file
        while got == 0:
            blen = be - bi
            need = expected - blen
            if need <= 0:
                need = 1
            take = min(need, n - pos)
            if be + take > buf.shape[0]:
                buf[:blen] = buf[bi:be]
                where[:blen] = where[bi:be]
                bi, be = 0, blen
            for k in range(take):
                buf[be + k] = data[pos + k]
                where[be + k] = pos + k
            be += take
            pos += take
            # __parse_char_legacy
            blen = be - bi
            header = HEADER_V1
            if blen >= 1 and buf[bi] == MARKER_V2:
                header = HEADER_V2
            result = -1  # -1 none, else the kind
            if blen >= 1 and buf[bi] != MARKER_V1 and buf[bi] != MARKER_V2:
                bi += 1
                while be - bi >= 1 and buf[bi] != MARKER_V1 and buf[bi] != MARKER_V2:
                    bi += 1
                expected = header + 2
                result = KIND_BAD
            else:
                if blen >= 3:
                    expected = int(buf[bi + 1]) + header + 2
                    if buf[bi] == MARKER_V2 and (buf[bi + 2] & IFLAG_SIGNED):
                        expected += SIGNATURE_LEN
                if expected >= header + 2 and blen >= expected:
                    start, length = bi, expected
                    bi += expected
                    expected = header + 2
                    magic, size = buf[start], int(buf[start + 1])
                    flags = buf[start + 2] if magic == MARKER_V2 else 0
                    if header == HEADER_V2:
                        ident = int(buf[start + 7]) | (int(buf[start + 8]) << 8) | (int(buf[start + 9]) << 16)
                        src, comp, sq = buf[start + 5], buf[start + 6], buf[start + 4]
                    else:
                        ident = int(buf[start + 5])
                        src, comp, sq = buf[start + 3], buf[start + 4], buf[start + 2]
                    if magic == MARKER_V2 and (flags & ~IFLAG_SIGNED) != 0:
                        result = KIND_BAD
                    elif ident >= crc_extra.shape[0] or crc_extra[ident] < 0:
                        result = KIND_UNKNOWN
                    else:
                        body = start + header + size
                        crc = int(buf[body]) | (int(buf[body + 1]) << 8)
                        result = KIND_MESSAGE if crc == _x25(buf, start + 1, body, crc_extra[ident]) else KIND_BAD
                    if result != KIND_BAD:
                        msgid[count] = ident
                        sysid[count], compid[count], seq[count], mlen[count] = src, comp, sq, size
                        if where[start + length - 1] - where[start] == length - 1:
                            packet[count] = where[start]
                        else:
                            pool[pool_used:pool_used + length] = buf[start:start + length]
                            packet[count] = -1 - pool_used
                            pool_used += length
            if result >= 0:
                kind[count] = result
                stamp[count] = now
                end[count] = pos - (be - bi)
                if result == KIND_UNKNOWN:
                    sysid[count], compid[count] = 0, 0  # MAVLink_unknown carries no header
                if result == KIND_BAD:
                    last_bad = True
                else:
                    last_bad, last_good = False, now
                count += 1
                got = 1
            elif take == 0:
                got = 2
            if be == bi:
                bi, be = 0, 0
        if got == 2:
            return count, pos, be - bi


@njit(cache=True)
def _gather(data: np.ndarray, pool: np.ndarray, packet: np.ndarray, mlen: np.ndarray, header_len: np.ndarray,
            rows: np.ndarray, out: np.ndarray, offset: int, width: int) -> None:
    """Copy the payload of each message of ``rows`` (header_len[i] bytes after its packet start) into
    out[i, offset:offset + width], zero-extended."""
    for i in range(rows.shape[0]):
        r = rows[i]
        p = packet[r]
        size = min(int(mlen[r]), width)
        if p >= 0:
            src = data
            start = p + header_len[i]
        else:
            src = pool
            start = -1 - p + header_len[i]
        for k in range(size):
            out[i, offset + k] = src[start + k]


# --------------------------------------------------------------------------- the result
@dataclass
class TlogColumns:
    """A framed .tlog (module docstring). Arrays are per message, in file order."""

    data: np.ndarray  # uint8, the file
    kind: np.ndarray  # int8: KIND_MESSAGE, KIND_BAD, KIND_UNKNOWN
    msgid: np.ndarray  # int32
    sysid: np.ndarray  # uint8
    compid: np.ndarray  # uint8
    seq: np.ndarray  # uint8
    mlen: np.ndarray  # uint8, payload bytes on the wire
    timestamp: np.ndarray  # float64, s (Unix) of the 8-byte receive time; NaN before the first one
    packet: np.ndarray  # int64, start of the packet in data (>= 0) or -1 - start in pool
    end: np.ndarray  # int64, bytes read after the message, less those still buffered
    pool: np.ndarray  # uint8, packets that were not contiguous in the file
    size: int  # bytes in the file
    leftover: int  # bytes left unparsed in the buffer at the end of the file
    _columns: dict[str, np.ndarray] = field(default_factory=dict)

    def counts(self) -> dict[str, int]:
        """Messages per type, as pymavlink's ``get_type()`` names them (BAD_DATA and UNKNOWN_<id> included)."""
        layouts = dialect()
        out: dict[str, int] = {}
        bad = int(np.count_nonzero(self.kind == KIND_BAD))
        good = self.msgid[self.kind != KIND_BAD]
        ids, n = np.unique(good, return_counts=True)
        for ident, c in zip(ids.tolist(), n.tolist(), strict=True):
            out[layouts[ident].name if ident in layouts else f"UNKNOWN_{ident}"] = c
        if bad:
            out["BAD_DATA"] = bad
        return out

    def rows_of(self, name: str) -> np.ndarray:
        """Positions (among all messages) of the messages of type ``name``."""
        if name == "BAD_DATA":
            return np.flatnonzero(self.kind == KIND_BAD)
        if name.startswith("UNKNOWN_"):
            return np.flatnonzero((self.kind == KIND_UNKNOWN) & (self.msgid == int(name.removeprefix("UNKNOWN_"))))
        ident = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
        if ident is None:
            return np.empty(0, dtype=np.int64)
        return np.flatnonzero((self.kind == KIND_MESSAGE) & (self.msgid == ident))

    def columns(self, name: str) -> np.ndarray:
        """The messages of dialect type ``name`` as one structured array (module docstring), decoded once
        and kept."""
        if name in self._columns:
            return self._columns[name]
        layout = dialect()[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
        picked = self.rows_of(name)
        out = np.zeros(picked.size, dtype=layout.dtype)
        raw = out.view(np.uint8).reshape(picked.size, layout.dtype.itemsize)
        first = self.data[np.maximum(self.packet[picked], 0)]  # start byte (pool packets: fixed below)
        if (self.packet[picked] < 0).any():
            pooled = self.packet[picked] < 0
            first[pooled] = self.pool[-1 - self.packet[picked][pooled]]
        header_len = np.where(first == MARKER_V2, HEADER_V2, HEADER_V1).astype(np.int64)
        _gather(self.data, self.pool, self.packet, self.mlen, header_len, picked, raw, HEADER_SIZE,
                layout.wire_length)
        out["_index"] = picked
        out["_timestamp"] = self.timestamp[picked]
        out["_sysid"], out["_compid"], out["_seq"] = self.sysid[picked], self.compid[picked], self.seq[picked]
        self._columns[name] = out
        return out

    def release(self) -> None:
        """Drop the decoded columns kept by ``columns`` (they are decoded again if asked for)."""
        self._columns.clear()

    def packet_bytes(self, row: int) -> bytes:
        """The whole packet of message ``row`` (not for BAD_DATA, whose bytes are not kept)."""
        p = int(self.packet[row])
        src, start = (self.data, p) if p >= 0 else (self.pool, -1 - p)
        header = HEADER_V2 if src[start] == MARKER_V2 else HEADER_V1
        signed = SIGNATURE_LEN if header == HEADER_V2 and src[start + 2] & IFLAG_SIGNED else 0
        return bytes(src[start:start + header + int(self.mlen[row]) + 2 + signed])

    def pymavlink_messages(self, name: str) -> list[Any]:
        """pymavlink's own message objects (``MAVLink.decode`` of each packet, with ``_timestamp`` set) of
        type ``name``: any dialect type or ``UNKNOWN_<id>``; the fallback for what ``columns`` does not give."""
        mav = mavlink.MAVLink(None)
        out = []
        for row in self.rows_of(name).tolist():
            msg = mav.decode(bytearray(self.packet_bytes(row)))
            msg._timestamp = float(self.timestamp[row])
            out.append(msg)
        return out


def frame_tlog(data: np.ndarray) -> TlogColumns:
    """Frame a whole .tlog held in ``data`` (uint8; e.g. ``np.fromfile`` or a read-only ``np.memmap``)."""
    n = int(data.shape[0])
    cap = n // (TIMESTAMP_LEN + 1) + 1024  # every message but those drained at the end reads >= 9 bytes
    kind = np.empty(cap, dtype=np.int8)
    msgid = np.empty(cap, dtype=np.int32)
    sysid, compid, seq, mlen = (np.empty(cap, dtype=np.uint8) for _ in range(4))
    stamp = np.empty(cap, dtype=np.float64)
    packet = np.empty(cap, dtype=np.int64)
    end = np.empty(cap, dtype=np.int64)
    pool = np.empty(n + 1024, dtype=np.uint8)  # pages are only committed where a packet is copied
    count, _, leftover = _frame(data, _crc_table(), kind, msgid, sysid, compid, seq, mlen, stamp, packet, end, pool)
    # Kept at their size (copies): the reservations above - some 4.7x the file of address space, which a
    # reader child's memory limit counts - are freed here. The pool is cut after its last packet.
    pooled = packet[:count][(packet[:count] < 0) & (kind[:count] != KIND_BAD)]  # (BAD_DATA rows: no packet)
    pool_end = min(pool.size, int(-1 - pooled.min()) + MAX_PACKET) if pooled.size else 0
    rows = [a[:count].copy() for a in (kind, msgid, sysid, compid, seq, mlen, stamp, packet, end)]
    return TlogColumns(data, *rows, pool[:pool_end].copy(), n, leftover)


def read_tlog(path: str | Path) -> TlogColumns:
    """Frame the .tlog at ``path`` (read-only memory map of the file)."""
    path = Path(path)
    if path.stat().st_size == 0:
        data = np.empty(0, dtype=np.uint8)
    else:
        data = np.memmap(path, dtype=np.uint8, mode="r")
    return frame_tlog(data)


# --------------------------------------------------------------------------- pymavlink-like views
def _text(raw: bytes) -> str:
    """A char field as pymavlink's message constructors make it: up to the first NUL, ASCII (replaced)."""
    return raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")


def _to_dict(view: Any) -> dict[str, Any]:
    return {"mavpackettype": view.get_type(), **{k: getattr(view, k) for k in view._keys[len(HEADER_FIELDS):]}}


VIEW_METHODS = {"get_srcSystem": lambda self: self[2], "get_srcComponent": lambda self: self[3],
                "get_seq": lambda self: self[4], "to_dict": _to_dict}


def message_view_class(name: str, fields_: tuple[str, ...]) -> type:
    """A view (:func:`~backend.link.record_views.view_class`) standing for a pymavlink message of dialect
    type ``name`` over the rows ``(_index, _timestamp, _sysid, _compid, _seq, *fields_)`` of
    ``TlogColumns.columns``: text as pymavlink decodes it, arrays as lists, ``get_srcSystem()``,
    ``get_srcComponent()``, ``get_seq()``, ``to_dict()``, and ``id`` as pymavlink has it."""
    layout = dialect()[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
    converters: dict[str, Callable[[Any], Any]] = {k: _text for k in fields_ if k in layout.chars}
    converters.update({k: list for k in fields_ if k in layout.arrays})
    methods: dict[str, Any] = dict(VIEW_METHODS)
    if "id" not in layout.dtype.names:
        methods["id"] = layout.msgid  # a pymavlink message without an ``id`` field has its class's: the msgid
    return view_class(name, (*(k for k, _ in HEADER_FIELDS), *fields_), converters, methods)


class _Placeholder:
    """BAD_DATA or UNKNOWN_<id> as the decoders see it: a type, a source (0, 0) and a receive time."""

    __slots__ = ("_type", "_timestamp")

    def __init__(self, name: str, timestamp: float) -> None:
        self._type, self._timestamp = name, timestamp

    def get_type(self) -> str:
        return self._type

    def get_srcSystem(self) -> int:  # noqa: N802 (pymavlink's name)
        return 0

    def get_srcComponent(self) -> int:  # noqa: N802
        return 0


def iter_messages(frames: TlogColumns, fields_of: Callable[[str], tuple[str, ...]]) -> Iterator[Any]:
    """Every message in file order as a pymavlink-like view (:func:`message_view_class`) carrying the
    fields ``fields_of(name)`` of its type; BAD_DATA and unknown ids as placeholders. Made a chunk at a
    time (:func:`~backend.link.record_views.iter_views`), so memory stays bounded."""
    parts = {name: (frames.columns(name), message_view_class(name, fields_of(name)))
             for name in frames.counts() if name != "BAD_DATA" and not name.startswith("UNKNOWN_")}

    def placeholders(lo: int, hi: int, out: list[Any]) -> None:
        for i in np.flatnonzero(frames.kind[lo:hi] != KIND_MESSAGE).tolist():
            r = lo + i
            name = "BAD_DATA" if frames.kind[r] == KIND_BAD else f"UNKNOWN_{int(frames.msgid[r])}"
            out[i] = _Placeholder(name, float(frames.timestamp[r]))

    return iter_views(int(frames.kind.size), parts, placeholders)


__all__ = ["KIND_BAD", "KIND_MESSAGE", "KIND_UNKNOWN", "MessageLayout", "TlogColumns", "TlogFormatError", "dialect",
           "frame_tlog", "iter_messages", "message_view_class", "read_tlog"]
