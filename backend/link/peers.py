"""Who may talk on a UDP link: the station locks onto the address its vehicle speaks from.

A UDP socket takes datagrams from anyone. pymavlink's ``udpin`` answers every address it ever heard
(one datagram from anyone adds a destination of all GCS traffic) and decodes what each sends (a spoofed
COMMAND_ACK would close a command). :class:`UdpPeers` replaces the connection's receive routine:

* before any vehicle is known every datagram is decoded and every sender answered (pymavlink's way: a
  vehicle must hear our heartbeat to start streaming);
* :meth:`UdpPeers.lock` (the live link calls it on a vehicle's first HEARTBEAT, with the address that
  datagram came from, :attr:`UdpPeers.last_address`) makes that address the vehicle's: from then on
  only locked addresses are decoded and answered; datagrams from any other are counted per address
  (:attr:`UdpPeers.foreign`, with the system id they claim) and dropped before parsing, so a flood from
  elsewhere costs one ``recvfrom`` each;
* ``admit_sysids``: system ids whose vehicle may still lock a new address (the link's allow-list; a
  HEARTBEAT datagram claiming one of them is decoded so that its vehicle can be locked);
* a locked vehicle silent for ``RELOCK_SILENCE`` s whose HEARTBEAT comes from a new address moves there
  (ArduPilot opens a new socket, so a new source port, when it reboots; a live vehicle streams without
  pause, so a spoofer cannot take its lock this way - signing is the answer to a spoofer in general);
* :meth:`UdpPeers.release` (the vehicle was lost): its address is no longer locked; the vehicle's next
  heartbeat, from wherever it comes (a radio bridge restarted on another port), locks again. With no
  lock left, everyone is heard again.

Messages are parsed one datagram at a time (MAVLink packets never span UDP datagrams), so each message's
address is exact; a frame cut by the end of its datagram is dropped there as BAD_DATA (pymavlink's parser
would keep it and swallow the next datagrams into it: one 2-byte datagram ``fd ff`` lost the vehicle's next
255 bytes). Thread-safety: the link's loop thread alone calls ``recv_msg``, ``lock``, ``release``;
``foreign`` is copied under a lock for other threads.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass
from typing import Any

from backend.link.spec import mavlink

log = logging.getLogger(__name__)

MAX_DATAGRAM = 65535
FOREIGN_KEPT = 32  # senders listed by address; the rest are summed in ``foreign_other``
FOREIGN_PER_CALL = 4096  # dropped datagrams drained per receive call before the loop gets a turn
RELOCK_SILENCE = 1.5  # s a locked address must have been silent before its vehicle's heartbeat moves the lock
_MAGIC_V2, _MAGIC_V1 = 0xFD, 0xFE
_HEARTBEAT = 0

Address = tuple[str, int]


@dataclass(frozen=True, slots=True)
class ForeignSender:
    """An address the link ignores: datagrams dropped from it and the system id its latest one claims
    (None when it was not a MAVLink packet)."""

    address: str  # "host:port"
    datagrams: int
    claimed_sysid: int | None  # of its latest datagram


def peek_header(data: bytes) -> tuple[int, int] | None:
    """(sysid, message id) of the MAVLink packet a datagram starts with, unverified; None if it does not
    start with one."""
    if len(data) >= 10 and data[0] == _MAGIC_V2:
        return data[5], data[7] | data[8] << 8 | data[9] << 16
    if len(data) >= 6 and data[0] == _MAGIC_V1:
        return data[3], data[5]
    return None


def _drop_cut_frame(mav: Any) -> Any | None:
    """Empty pymavlink's parser ``mav`` of what a datagram left in it (the start of a frame its end cut); that
    is counted as a receive error and returned as BAD_DATA (None when nothing was left)."""
    if mav.buf_len() == 0:
        return None
    cut = mav.buf[mav.buf_index:]
    mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2
    mav.total_receive_errors += 1
    return mavlink.MAVLink_bad_data(cut, "frame cut by the end of its datagram")


class UdpPeers:
    """The address filter of one pymavlink UDP connection (module docstring); installs itself on ``conn``."""

    def __init__(self, conn: Any, admit_sysids: frozenset[int] | None = None) -> None:
        self._conn = conn
        self._sock = conn.port
        self._udp_server = bool(getattr(conn, "udp_server", False))
        self.admit_sysids = admit_sysids
        self.locked: dict[int, Address] = {}  # sysid -> the address its vehicle speaks from
        self._locked_addresses: frozenset[Address] = frozenset()
        self._heard: dict[Address, float] = {}  # locked address -> monotonic s of its latest datagram
        self.last_address: Address | None = None  # of the datagram the last message returned came from
        self._queue: deque[tuple[Any, Address]] = deque()  # messages of the datagram being returned
        # address -> [datagrams, the latest one]; entries added under _lock, counts bumped by the loop alone
        self._foreign: OrderedDict[Address, list[Any]] = OrderedDict()
        self._foreign_other = 0
        self._lock = threading.Lock()
        conn.recv_msg = self.recv_msg

    # ------------------------------------------------------------------ the lock (loop thread)
    def lock(self, sysid: int, address: Address) -> None:
        """``address`` is vehicle ``sysid``'s: only locked addresses are heard and answered from now on."""
        self.locked[sysid] = address
        self._heard[address] = time.monotonic()
        self._answer_locked()

    def release(self, sysid: int) -> None:
        """Vehicle ``sysid`` was lost: its address is free; with no lock left, everyone is heard again."""
        self.locked.pop(sysid, None)
        self._answer_locked()

    def _answer_locked(self) -> None:
        self._locked_addresses = frozenset(self.locked.values())
        self._heard = {a: t for a, t in self._heard.items() if a in self._locked_addresses}
        if self._udp_server and self.locked:  # pymavlink's udpin writes to every address in ``clients``
            self._conn.clients = set(self.locked.values())

    # ------------------------------------------------------------------ counters (any thread)
    @property
    def foreign(self) -> tuple[ForeignSender, ...]:
        """Ignored senders, in the order first heard (the oldest forgotten beyond ``FOREIGN_KEPT``)."""
        with self._lock:
            entries = [(a, n, latest) for a, (n, latest) in self._foreign.items()]
        return tuple(ForeignSender(f"{a[0]}:{a[1]}", n, None if (h := peek_header(latest)) is None else h[0])
                     for a, n, latest in entries)

    @property
    def foreign_other(self) -> int:
        """Datagrams dropped from senders beyond the ``FOREIGN_KEPT`` listed."""
        return self._foreign_other

    # ------------------------------------------------------------------ receiving (loop thread)
    def recv_msg(self) -> Any:
        """pymavlink's ``recv_msg`` for this connection: the next message of an admitted datagram, else None."""
        conn = self._conn
        if not self._queue:
            conn.pre_message()
            for _ in range(FOREIGN_PER_CALL):
                try:
                    data, address = self._sock.recvfrom(MAX_DATAGRAM)
                except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                    return None
                if self._admits(address, data):
                    break
            else:
                return None
            if self._udp_server and not self.locked:
                conn.clients.add(address)
            if conn.first_byte:
                conn.auto_mavlink_version(data)
            for msg in conn.mav.parse_buffer(data) or ():
                self._queue.append((msg, address))
            if (cut := _drop_cut_frame(conn.mav)) is not None:
                self._queue.append((cut, address))
            if not self._queue:
                return None
        msg, self.last_address = self._queue.popleft()
        conn.post_message(msg)
        return msg

    def _admits(self, address: Address, data: bytes) -> bool:
        """Whether a datagram is decoded; if not, it is counted against its sender (the flood's path: kept
        short)."""
        locked = self._locked_addresses
        if not locked:
            return True
        if address in locked:
            self._heard[address] = time.monotonic()
            return True
        header = peek_header(data)
        if header is not None and header[1] == _HEARTBEAT:
            sysid = header[0]
            if self.admit_sysids is not None and sysid in self.admit_sysids and sysid not in self.locked:
                return True  # an allowed vehicle not locked yet introduces itself
            if sysid in self.locked and time.monotonic() - self._heard[self.locked[sysid]] >= RELOCK_SILENCE:
                log.info("vehicle %d now speaks from %s:%d (silent at %s:%d): the lock moves", sysid, *address,
                         *self.locked[sysid])
                self.lock(sysid, address)  # rebooted on a new port
                return True
        entry = self._foreign.get(address)
        if entry is None:
            entry = self._new_foreign(address)
        entry[0] += 1
        entry[1] = data
        return False

    def _new_foreign(self, address: Address) -> list[Any]:
        with self._lock:
            if len(self._foreign) >= FOREIGN_KEPT:
                _, (n, _) = self._foreign.popitem(last=False)
                self._foreign_other += n
            entry = self._foreign[address] = [0, b""]
            return entry


__all__ = ["FOREIGN_KEPT", "ForeignSender", "UdpPeers", "peek_header"]
