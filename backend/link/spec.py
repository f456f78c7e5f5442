"""Validated MAVLink link URLs, written the way MAVProxy writes them, and opening them with pymavlink.

    spec = parse_link("udpin:0.0.0.0:14550")   # LinkSpec(kind="udpin", host="0.0.0.0", port=14550)
    spec.url                                    # "udpin:0.0.0.0:14550" (parse_link(spec.url) == spec)
    conn = open_link(spec, source_system=255, source_component=190)

Accepted forms (``kind``):

* ``udpin:HOST:PORT`` - listen for UDP on HOST:PORT (``udp:`` is MAVProxy's alias and parses to it);
  replies go to every peer heard from. PORT 0 binds a free port (read it back with :func:`bound_port`).
* ``udpout:HOST:PORT`` - send UDP to HOST:PORT from an ephemeral port; replies come back to it.
* ``tcp:HOST:PORT`` - connect to a TCP server (e.g. ArduPilot SITL on 5760).
* ``tcpin:HOST:PORT`` - accept one TCP client on HOST:PORT (PORT 0: a free port).
* ``DEVICE:BAUD`` or ``DEVICE,BAUD`` - a serial port (``/dev/ttyUSB0:57600``, ``COM3:115200``);
  needs pyserial. The URL is written back as ``DEVICE:BAUD``.

HOST is an IPv4 address or a host name (IPv6 literals are not accepted). Errors raise
:class:`LinkSpecError` (a ValueError) naming the URL and what is wrong with it.
"""

from __future__ import annotations

import os
import re
import socket
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before the first pymavlink import (DESIGN.md)
os.environ["MAVLINK_DIALECT"] = "all"  # as backend/link/__init__.py

from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink
"""The MAVLink dialect module in use (ardupilotmega or a superset): message ids, enums, constants.
Re-exported so that code outside ``backend/link`` never imports pymavlink itself (DESIGN.md)."""

NETWORK_KINDS = ("udpin", "udpout", "tcp", "tcpin")
LISTENING_KINDS = ("udpin", "tcpin")  # these may bind port 0 (any free port)
SERIAL_KIND = "serial"
_ALIASES = {"udp": "udpin"}
UDP_RECEIVE_BUFFER = 1 << 20  # bytes asked of the OS (Linux caps it at net.core.rmem_max; ~1 KiB per small
# datagram): about a second of a 1000-message/s stream, so a link thread kept from the CPU for a moment loses
# nothing, yet an overloaded station drops rather than answering seconds late (4 MiB queued ~5 s of backlog
# and timed out stream requests on a loaded machine)
_HOST = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9.\-]*[A-Za-z0-9])?$")
_SERIAL_DEVICE = re.compile(r"^(/dev/\S+|COM\d+)$", re.IGNORECASE)


class LinkSpecError(ValueError):
    """A link URL that cannot be used: unknown scheme, bad host, port or baud rate."""


class LinkOpenError(OSError):
    """A valid link spec that could not be opened (port in use, device missing, peer refused)."""


class LinkClosedError(ConnectionError):
    """The peer closed a TCP link (or reset it): raised out of ``recv_match`` so that the owner reopens it.
    pymavlink itself only prints "EOF on TCP socket" and returns nothing, each time it is read."""


@dataclass(frozen=True, slots=True)
class LinkSpec:
    """One MAVLink link. ``kind`` is one of udpin, udpout, tcp, tcpin, serial.

    Network kinds use ``host`` and ``port`` (0..65535, 0 only for listening kinds); serial uses
    ``device`` and ``baud`` (bit/s). Unused fields are None.
    """

    kind: str
    host: str | None = None
    port: int | None = None
    device: str | None = None
    baud: int | None = None

    def __post_init__(self) -> None:
        if self.kind in NETWORK_KINDS:
            if self.device is not None or self.baud is not None:
                raise LinkSpecError(f"{self.kind} link takes a host and port, not a device/baud")
            _check_host(self.host, self.kind)
            _check_port(self.port, self.kind)
        elif self.kind == SERIAL_KIND:
            if self.host is not None or self.port is not None:
                raise LinkSpecError("serial link takes a device and baud, not a host/port")
            if not isinstance(self.device, str) or not _SERIAL_DEVICE.match(self.device):
                raise LinkSpecError(f"serial device must look like /dev/ttyUSB0 or COM3, got {self.device!r}")
            if not isinstance(self.baud, int) or isinstance(self.baud, bool) or self.baud <= 0:
                raise LinkSpecError(f"serial baud must be a positive integer, got {self.baud!r}")
        else:
            raise LinkSpecError(f"unknown link kind {self.kind!r}; expected one of "
                                f"{', '.join(NETWORK_KINDS + (SERIAL_KIND,))}")

    @property
    def url(self) -> str:
        """The canonical URL; ``parse_link(spec.url) == spec``."""
        if self.kind == SERIAL_KIND:
            return f"{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"

    @property
    def is_listening(self) -> bool:
        """True for kinds that wait for the peer to speak first (udpin, tcpin)."""
        return self.kind in LISTENING_KINDS


def _check_host(host: Any, kind: str) -> None:
    if not isinstance(host, str) or not host:
        raise LinkSpecError(f"{kind} link needs a host, got {host!r}")
    if not _HOST.match(host) or len(host) > 253:
        raise LinkSpecError(f"{kind} host {host!r} is not an IPv4 address or host name")
    parts = host.split(".")
    if all(p.isdigit() for p in parts) and (len(parts) != 4 or any(int(p) > 255 for p in parts)):
        raise LinkSpecError(f"{kind} host {host!r} is not a valid IPv4 address")


def _check_port(port: Any, kind: str) -> None:
    if not isinstance(port, int) or isinstance(port, bool):
        raise LinkSpecError(f"{kind} port must be an integer, got {port!r}")
    lowest = 0 if kind in LISTENING_KINDS else 1
    if not lowest <= port <= 65535:
        raise LinkSpecError(f"{kind} port must be in {lowest}..65535, got {port}")


def _parse_int(text: str, what: str, url: str) -> int:
    if not text.isdigit():
        raise LinkSpecError(f"{what} in link {url!r} must be a decimal integer, got {text!r}")
    return int(text)


def parse_link(url: str) -> LinkSpec:
    """Parse a MAVProxy-style link URL (see the module docstring) into a validated :class:`LinkSpec`."""
    if not isinstance(url, str):
        raise LinkSpecError(f"link URL must be a string, got {type(url).__name__}")
    text = url.strip()
    if not text:
        raise LinkSpecError("link URL is empty")
    head = re.split(r"[:,]", text, maxsplit=1)
    if _SERIAL_DEVICE.match(head[0]):
        if len(head) < 2 or not head[1]:
            raise LinkSpecError(f"serial link {url!r} needs a baud rate, e.g. {head[0]}:57600")
        return LinkSpec(SERIAL_KIND, device=head[0], baud=_parse_int(head[1], "baud rate", url))
    scheme, sep, rest = text.partition(":")
    if not sep:
        raise LinkSpecError(f"link {url!r} has no scheme; expected e.g. udpin:0.0.0.0:14550, "
                            f"tcp:127.0.0.1:5760 or /dev/ttyUSB0:57600")
    kind = _ALIASES.get(scheme.lower(), scheme.lower())
    if kind not in NETWORK_KINDS:
        raise LinkSpecError(f"unknown link scheme {scheme!r} in {url!r}; expected one of "
                            f"{', '.join(NETWORK_KINDS)} or a serial device /dev/...:BAUD")
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        raise LinkSpecError(f"{kind} link {url!r} must be {kind}:HOST:PORT")
    return LinkSpec(kind, host=host, port=_parse_int(port, "port", url))


def open_link(spec: LinkSpec | str, source_system: int, source_component: int) -> Any:
    """Open ``spec`` (a LinkSpec or URL) as a pymavlink ``mavutil`` connection that signs its packets
    as ``source_system``/``source_component`` (the GCS is 255/190, the simulated vehicle 1/1).

    One attempt, no waiting and nothing printed (pymavlink's own TCP client retries 3 times, sleeping and
    printing between them): the owner of the link decides when to try again. A TCP client connection
    raises :class:`LinkClosedError` from ``recv_match`` once its peer has closed or reset it.

    A UDP connection's receive buffer is enlarged to ``UDP_RECEIVE_BUFFER`` (a burst waits for the reader).

    Raises :class:`LinkSpecError` for a bad spec or ids, :class:`LinkOpenError` when the OS refuses.
    """
    spec = parse_link(spec) if isinstance(spec, str) else spec
    for name, value in (("source_system", source_system), ("source_component", source_component)):
        if not isinstance(value, int) or not 0 <= value <= 255:
            raise LinkSpecError(f"{name} must be an integer in 0..255, got {value!r}")
    try:
        if spec.kind == SERIAL_KIND:
            return mavutil.mavlink_connection(spec.device, baud=spec.baud, source_system=source_system,
                                              source_component=source_component)
        conn = mavutil.mavlink_connection(spec.url, source_system=source_system,
                                          source_component=source_component, retries=0)
    except Exception as exc:  # socket.error, serial.SerialException, pymavlink's own errors
        raise LinkOpenError(f"cannot open link {spec.url}: {exc}") from exc
    if spec.kind == "tcp":
        _report_closure(conn, spec.url)
    if spec.kind in ("udpin", "udpout"):
        conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER)
    return conn


def _report_closure(conn: Any, url: str) -> None:
    """Make a pymavlink TCP client raise :class:`LinkClosedError` where it would print and carry on."""

    def closed() -> None:
        raise LinkClosedError(f"the peer closed the TCP link {url}")

    conn.handle_eof = conn.handle_disconnect = closed


def bound_port(conn: Any) -> int | None:
    """The local port a listening connection (udpin, tcpin) is bound to, e.g. after asking for port 0;
    None for other connections."""
    sock = getattr(conn, "listen", None)  # mavtcpin keeps its listening socket here
    if sock is None and getattr(conn, "udp_server", False):
        sock = conn.port
    return None if sock is None else int(sock.getsockname()[1])


def _any_case(text: str) -> str:
    return "".join(f"[{c.lower()}{c.upper()}]" for c in text)


_PORT_1 = r"0*(?:6553[0-5]|655[0-2]\d|65[0-4]\d\d|6[0-4]\d{3}|[1-5]\d{4}|[1-9]\d{0,3})"  # 1..65535
_OCTET = r"0*(?:25[0-5]|2[0-4]\d|1\d\d|[1-9]?\d)"
_IPV4 = rf"(?:{_OCTET}\.){{3}}{_OCTET}"
_NAME = r"(?!\d+(?:\.\d+)*:)(?=[^:]{1,253}:)[A-Za-z0-9](?:[A-Za-z0-9.\-]*[A-Za-z0-9])?"
_NET_HOST = rf"(?:{_IPV4}|{_NAME})"
LINK_URL_PATTERN = (
    r"^\s*(?:"
    + rf"(?:{'|'.join(_any_case(k) for k in ('udpin', 'udp', 'tcpin'))}):{_NET_HOST}:(?:{_PORT_1}|0+)"
    + rf"|(?:{'|'.join(_any_case(k) for k in ('udpout', 'tcp'))}):{_NET_HOST}:{_PORT_1}"
    + rf"|(?:/dev/[^\s:,]+|{_any_case('com')}\d+)[:,]0*[1-9]\d*"
    + r")\s*$")
"""The URLs :func:`parse_link` accepts, as one regex (ECMA-262 and Python alike, for the API document; the
parser says what is wrong with any other)."""
