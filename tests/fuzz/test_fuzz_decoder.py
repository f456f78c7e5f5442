"""Property-based tests of the MAVLink decoding path: what any sender can put on the link.

Inputs: every message id of pymavlink's ardupilotmega dialect built with its own ``MAVLink_*_message``
classes and random field values (NaN, infinities and each type's extremes included), packed by the dialect;
frames of random payload bytes with a valid CRC (MAVLink 1 and 2) for every id; and random bytes with valid
frames spliced in. They go through pymavlink's parser to :class:`MavlinkDecoder` and :class:`MavlinkRouter`,
and over a real UDP socket to :class:`LiveLink` (its :class:`UdpPeers` receive path).

Properties: nothing raises; nothing non-finite leaves a decoder (the gate counts it in ``rejected``); each
sensor stream's time increases; on the live link no loop pass fails, every junk datagram is counted
(``crc_errors``) or decoded, and the vehicle's next message still gets through.
"""

from __future__ import annotations

import functools
import itertools
import socket
import struct
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import example, given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as apm

from backend.link.decode import MavlinkDecoder, MavlinkRouter, StatusText, VehicleTag, is_finite_record, mavlink
from backend.link.live import LiveLink, LiveLinkSettings
from estimators.samples import BaroSample, GpsSample, ImuSample, MagSample
from tests.fuzz.campaign import campaign
from tests.waiting import wait_until

pytestmark = pytest.mark.fuzz

MESSAGE_IDS = sorted(apm.mavlink_map)
GROUP = 24  # message ids per test case (all of them would overrun hypothesis's buffer for one example)
ID_GROUPS = [MESSAGE_IDS[i:i + GROUP] for i in range(0, len(MESSAGE_IDS), GROUP)]
VEHICLE = (1, 1)  # (sysid, compid) of the vehicle the decoders lock onto
SENSOR_TYPES = (ImuSample, MagSample, BaroSample, GpsSample)
INT_RANGES = {f"{sign}int{bits}_t": ((0, 2 ** bits - 1) if sign else (-2 ** (bits - 1), 2 ** (bits - 1) - 1))
              for sign in ("u", "") for bits in (8, 16, 32, 64)}
MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
_sequence = itertools.count()


# --------------------------------------------------------------------------- building what a sender sends
def field_values(ftype: str, length: int) -> st.SearchStrategy[Any]:
    """Values of one field of a MAVLink message (``length`` > 0: an array, or a char[length] string)."""
    if ftype == "char":  # the dialect's classes take bytes (and keep them up to a NUL, as ASCII)
        return st.binary(max_size=length)
    if ftype in ("float", "double"):  # NaN, +-inf, subnormals and the largest finite values included
        one = st.floats(width=32 if ftype == "float" else 64)
    else:
        one = st.integers(*INT_RANGES[ftype])
    return st.lists(one, min_size=length, max_size=length) if length else one


@functools.cache
def messages_of(msgid: int) -> st.SearchStrategy[Any]:
    """Messages of id ``msgid`` built by the dialect's own class with random field values."""
    cls = apm.mavlink_map[msgid]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # (in wire order)
    return st.builds(cls, *(field_values(t, lengths[name]) for name, t in zip(cls.fieldnames, cls.fieldtypes,
                                                                               strict=True)))


sources = st.one_of(st.just(VEHICLE), st.tuples(st.integers(0, 255), st.integers(0, 255)))


def packed(msg: Any, source: tuple[int, int]) -> bytes:
    """``msg`` packed by the ardupilotmega dialect as sent by ``source`` (MAVLink 2)."""
    return msg.pack(apm.MAVLink(None, srcSystem=source[0], srcComponent=source[1]))


def frame(msgid: int, payload: bytes, source: tuple[int, int], seq: int = 0, v1: bool = False) -> bytes:
    """A MAVLink frame of any ``payload`` whose CRC (with the message's CRC_EXTRA) is valid."""
    if v1:
        header = struct.pack("<6B", MAGIC_V1, len(payload), seq, source[0], source[1], msgid)
    else:
        header = struct.pack("<7BHB", MAGIC_V2, len(payload), 0, 0, seq, source[0], source[1], msgid & 0xFFFF,
                             msgid >> 16)
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(struct.pack("B", mavlink.mavlink_map[msgid].crc_extra))
    return header + payload + struct.pack("<H", crc.crc)


@st.composite
def payload_frames(draw: st.DrawFn, msgid: int) -> bytes:
    """A frame of ``msgid`` with random payload bytes of any length up to 255 and a valid CRC."""
    v1 = msgid < 256 and draw(st.booleans())
    return frame(msgid, draw(st.binary(max_size=255)), draw(sources), draw(st.integers(0, 255)), v1)


@st.composite
def any_frames(draw: st.DrawFn) -> bytes:
    """A valid frame of a random id: random field values, or random payload bytes."""
    msgid = draw(st.sampled_from(MESSAGE_IDS))
    if draw(st.booleans()):
        return packed(draw(messages_of(msgid)), draw(sources))
    return draw(payload_frames(msgid))


junk = st.one_of(st.binary(min_size=1, max_size=600),  # anything
                 st.builds(bytes.__add__, st.sampled_from([b"\xfd", b"\xfe"]), st.binary(max_size=300)),  # a start
                 st.builds(lambda head, cut: head[:cut], any_frames(), st.integers(1, 300)))  # a cut frame


def boot_messages() -> list[bytes]:
    """What makes the decoders ready: the vehicle's HEARTBEAT (ArduPilot, flapping wing) and a clock."""
    return [packed(apm.MAVLink_heartbeat_message(16, 3, 128, 0, 4, 3), VEHICLE),
            packed(apm.MAVLink_attitude_message(1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), VEHICLE)]


# --------------------------------------------------------------------------- checking what comes out
class Decoders:
    """A MavlinkDecoder and a MavlinkRouter fed the same bytes through pymavlink's parser, their output checked."""

    def __init__(self) -> None:
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True  # as pymavlink's connections parse
        self.decoder, self.router = MavlinkDecoder(), MavlinkRouter()
        self.wall = 1e9  # s: the receive time pymavlink's connections stamp on each message
        self.last_t: dict[tuple[str, int | None, type], float] = {}

    def feed(self, data: bytes) -> None:
        """Parse ``data`` and decode every message with both decoders, checking each record."""
        for msg in self.parser.parse_buffer(data) or ():
            self.wall += 0.01
            msg._timestamp = self.wall
            self._check("decoder", None, self.decoder.decode(msg))
            self._check("router", None, self.router.decode(msg))

    def _check(self, who: str, sysid: int | None, records: list[Any]) -> None:
        for record in records:
            if isinstance(record, VehicleTag):
                sysid = record.sysid
            assert is_finite_record(record), f"{who} passed on a non-finite record {record}"
            if isinstance(record, SENSOR_TYPES):
                key = (who, sysid, type(record))
                assert record.t > self.last_t.get(key, -float("inf")), f"{who}: time went back at {record}"
                self.last_t[key] = record.t
        counters = (self.decoder.rejected, self.router.rejected, self.decoder.ignored, self.router.ignored)
        assert all(isinstance(n, int) and n > 0 for c in counters for n in c.values())


def booted() -> Decoders:
    decoders = Decoders()
    for data in boot_messages():
        decoders.feed(data)
    assert decoders.decoder.vehicle == VEHICLE and decoders.router.vehicles == {1: VEHICLE}
    return decoders


# --------------------------------------------------------------------------- the decoders
@pytest.mark.parametrize("ids", ID_GROUPS, ids=lambda ids: f"{ids[0]}-{ids[-1]}")
@campaign(2)
@given(data=st.data())
def test_every_message_id_with_random_field_values(ids: list[int], data: st.DataObject) -> None:
    """Each id of the dialect, random fields (NaN, inf, extremes), from the vehicle or anyone, once booted."""
    decoders = booted()
    for msgid in data.draw(st.permutations(ids)):
        decoders.feed(packed(data.draw(messages_of(msgid)), data.draw(sources)))


@pytest.mark.parametrize("ids", ID_GROUPS, ids=lambda ids: f"{ids[0]}-{ids[-1]}")
@campaign(2)
@given(data=st.data())
def test_every_message_id_with_random_payload_bytes(ids: list[int], data: st.DataObject) -> None:
    """Each id of the dialect framed around random payload bytes (short, long, invalid text) with a valid CRC."""
    decoders = booted()
    for msgid in data.draw(st.permutations(ids)):
        decoders.feed(data.draw(payload_frames(msgid)))


@campaign(40)
@given(st.lists(st.one_of(any_frames(), junk), max_size=40), st.booleans())
def test_random_streams_of_frames_and_junk(stream: list[bytes], boot: bool) -> None:
    """Any mix of valid frames of random ids and sources and junk, before the vehicle is known or after."""
    decoders = booted() if boot else Decoders()
    for data in stream:
        decoders.feed(data)


# --------------------------------------------------------------------------- the live link over UDP
class LinkUnderTest:
    """A LiveLink on a udpin socket and a sender that booted a vehicle on it (the vehicle's address)."""

    def __init__(self, link: LiveLink, records: list[Any]) -> None:
        self.link, self.records = link, records
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.address = ("127.0.0.1", link.local_port)

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.address)

    def sentinel(self) -> bool:
        """Send the vehicle's HEARTBEAT (it stays up) and a STATUSTEXT with a new number; True once the link
        decoded it (so everything sent before it was received: one sender, loopback)."""
        text = f"sentinel {next(_sequence)}"
        self.send(boot_messages()[0])
        self.send(packed(apm.MAVLink_statustext_message(6, text.encode(), 0, 0), VEHICLE))
        return wait_until(lambda: any(isinstance(r, StatusText) and r.text == text for r in self.records[-50:]))


@pytest.fixture(scope="module")
def live() -> Iterator[LinkUnderTest]:
    records: list[Any] = []
    with LiveLink("udpin:127.0.0.1:0", records.append, LiveLinkSettings(rates={"ATTITUDE": 4.0})) as link:
        under_test = LinkUnderTest(link, records)
        for data in boot_messages():
            under_test.send(data)
        assert under_test.sentinel(), "the vehicle's first messages were not decoded"
        yield under_test
        under_test.sock.close()


@campaign(25)
@given(st.lists(st.one_of(junk, any_frames().filter(lambda f: f[5 if f[0] == MAGIC_V2 else 3] != VEHICLE[0])),
                min_size=1, max_size=20))
@example([b"\xfd\xff"])  # a frame start that claims 255 bytes: it must not swallow the vehicle's next datagram
def test_random_datagrams_on_the_live_link(live: LinkUnderTest, datagrams: list[bytes]) -> None:
    """Datagrams of junk and of other systems' random frames from the vehicle's own address: the link stays
    up, counts each datagram, and the vehicle's next message gets through."""
    before = live.link.health
    for data in datagrams:
        live.send(data)
    assert live.sentinel(), "the vehicle's message after the junk was lost"
    after = live.link.health
    assert (after.failures, after.callback_errors, after.link_error) == (0, 0, None)
    counted = (after.received - before.received) + (after.crc_errors - before.crc_errors)
    assert counted >= len(datagrams) + 1  # each datagram decoded or counted as bad data (+1: the sentinel)
