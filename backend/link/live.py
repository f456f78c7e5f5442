"""The live MAVLink link: one thread owns the connection, decodes what arrives, keeps the vehicles talking.

    with LiveLink("udpin:0.0.0.0:14550", on_record=store.add) as link:   # starts the thread
        link.health          # LinkHealth(connected=True, state="up", vehicles=(1, 2), messages_per_s=330.0, ...)
        link.send_command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=(2, 1))

The loop (thread ``mavlink-live``), one pass per received message or ``recv_timeout``:

1. receive one message (blocking, short timeout); count it for health: sequence gaps per (sysid, compid)
   mod 256 are losses, ``BAD_DATA`` and pymavlink's ``total_receive_errors`` are CRC / framing errors;
2. decode it with one :class:`~backend.link.decode.MavlinkRouter` (one decoder per vehicle system id,
   a ``VehicleTag`` record before the records of each change of vehicle) and hand every record to
   ``on_record`` (an exception there is counted in ``callback_errors`` and logged; the loop goes on);
3. a GCS HEARTBEAT every ``heartbeat_interval`` s (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID);
4. per vehicle (an autopilot the router identified: one per system id, never a GCS or a radio): "up"
   from its first HEARTBEAT and while its heartbeats keep coming, "lost" ``lost_after`` s after the
   last, back "up" on the next one. The link is "waiting" before any vehicle, "up" while any vehicle
   is, else "lost" ("closed" while a closed connection is being reopened). Every time a vehicle comes
   up, reboots (a ``Reboot`` record: its boot clock went back) or the connection is reopened, and once
   it has left INITIALISING, the streams the estimators need are negotiated (:class:`StreamStatus`):
   MAV_CMD_SET_MESSAGE_INTERVAL at the rate of ``LiveLinkSettings.rates``, one command in flight per
   vehicle, each resent ``ack_retries`` times (confirmation 1, 2, ...) when no ack comes within
   ``ack_timeout`` s. DENIED or FAILED (ArduPilot: "Requested rate ... too fast. Increase
   SCHED_LOOP_RATE") asks again at ``rate_step`` times the rate, down to ``min_rate``, so the request
   converges on a rate the vehicle grants; UNSUPPORTED, or no ack at all, falls back to
   REQUEST_DATA_STREAM: ALL at ``fallback_rate``, then each ArduPilot group at the fastest rate asked
   of its messages. The rate each message actually arrives at is measured and shown beside the grant;
5. call the tick hooks (:meth:`LiveLink.add_tick_hook`, e.g. the command service's retries and timeouts) once
   every ``recv_timeout`` s, not once per message;
6. drain the outgoing queue of :meth:`LiveLink.send` / :meth:`LiveLink.send_command_long`.

On UDP the link locks onto the address each vehicle's first heartbeat came from: other senders are
counted and shown (``LinkHealth.foreign``), neither decoded nor answered (:mod:`backend.link.peers`);
a lost vehicle's address is released. ``LiveLinkSettings.allowed_sysids`` limits the link to those
vehicles (other system ids are counted in ``not_allowed``). A loop pass that raises anything (pymavlink,
the decoder, ours) is logged with its traceback, counted in ``failures``, and the connection closed and
reopened (``link_error`` says why meanwhile; repeated failures back off like failed reopenings).

With a ``recorder`` (:class:`~backend.flights.recorder.TlogRecorder`), every packet decoded (BAD_DATA aside) and
every packet sent is handed to it with its Unix time as it passes (``LinkHealth.recording`` shows its status);
the link closes it when it stops.

A connection that closes (a TCP peer that reboots or dies: :class:`~backend.link.spec.LinkClosedError`;
a serial device unplugged: OSError) is reopened with a backoff from ``reopen_delay`` doubling to
``reopen_max_delay`` s, one warning per outage, nothing queued meanwhile is sent late (it is dropped and
counted: a command must not reach the vehicle seconds after the user saw it time out).

Wall times are ``time.monotonic`` seconds. Thread-safety: the loop thread alone touches the connection;
other threads enqueue messages and read :attr:`LiveLink.health`, a snapshot taken under a lock.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal, Protocol

from backend.link.decode import Heartbeat, MavlinkDecoderSettings, MavlinkRouter, Reboot, Record, still_booting
from backend.link.peers import ForeignSender, UdpPeers
from backend.link.signing import rejected_by_signing, sign_link
from backend.link.spec import LinkOpenError, LinkSpec, bound_port, mavlink, open_link, parse_link

log = logging.getLogger(__name__)

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190
SEQ_MODULUS = 256
REORDER_GAP = SEQ_MODULUS // 2  # a sequence "gap" this large is a late or repeated packet, not a loss

STREAM_RATES: Mapping[str, float] = MappingProxyType({
    "HIGHRES_IMU": 200.0, "SCALED_PRESSURE": 50.0, "GPS_RAW_INT": 5.0, "ATTITUDE": 25.0,
    "GLOBAL_POSITION_INT": 10.0, "SIMSTATE": 25.0})
"""Message name -> requested rate, Hz: what the estimators need."""

DATA_STREAM_GROUPS: Mapping[int, tuple[str, ...]] = MappingProxyType({
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("HIGHRES_IMU", "SCALED_PRESSURE", "RAW_IMU", "SCALED_IMU"),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("GPS_RAW_INT", "SYS_STATUS"),
    mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "SIMSTATE", "AHRS2")})
"""REQUEST_DATA_STREAM group -> the messages ArduPilot streams in it (the fallback's per-group rates)."""

LinkState = Literal["waiting", "up", "lost", "closed"]
StreamRequest = Literal["none", "pending", "interval", "data_stream"]
StreamState = Literal["waiting", "asking", "granted", "refused", "data_stream"]


@dataclass(frozen=True)
class LiveLinkSettings:
    """How the live link talks to the vehicle. Times in s (wall, monotonic), rates in Hz."""

    rates: Mapping[str, float] = field(default_factory=lambda: STREAM_RATES)  # SET_MESSAGE_INTERVAL requests
    heartbeat_interval: float = 1.0  # between GCS heartbeats
    lost_after: float = 3.5  # since the last vehicle heartbeat: the link is "lost"
    ack_timeout: float = 1.2  # for the ack of one SET_MESSAGE_INTERVAL (QGroundControl waits 1.2 s; a loaded
    # station or a slow radio takes most of a second)
    ack_retries: int = 2  # resends of an unanswered SET_MESSAGE_INTERVAL before REQUEST_DATA_STREAM
    fallback_rate: float = 10.0  # REQUEST_DATA_STREAM(ALL) rate before the per-group requests
    rate_step: float = 0.7  # a refused rate is asked again at this fraction of it
    min_rate: float = 1.0  # a message refused at this rate is not asked for again
    rate_window: float = 2.0  # sliding window of messages_per_s and of each message's measured rate
    reopen_delay: float = 0.25  # first wait before reopening a closed connection
    reopen_max_delay: float = 4.0  # the backoff's longest wait
    recv_timeout: float = 0.02  # longest blocking receive of one loop pass
    source_system: int = GCS_SYSTEM_ID
    source_component: int = GCS_COMPONENT_ID
    decoder: MavlinkDecoderSettings = field(default_factory=MavlinkDecoderSettings)
    allowed_sysids: frozenset[int] | None = None  # only these vehicles are heard (None: any)
    signing_key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing (backend.link.signing)

    def __post_init__(self) -> None:
        for name in ("heartbeat_interval", "lost_after", "ack_timeout", "fallback_rate", "rate_window",
                     "recv_timeout", "min_rate", "reopen_delay", "reopen_max_delay"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"LiveLinkSettings.{name} must be a finite number > 0, got {value!r}")
        if not 0.0 < self.rate_step < 1.0:
            raise ValueError(f"LiveLinkSettings.rate_step must be in (0, 1), got {self.rate_step!r}")
        if self.allowed_sysids is not None and not all(isinstance(x, int) and 1 <= x <= 255
                                                       for x in self.allowed_sysids):
            raise ValueError(f"LiveLinkSettings.allowed_sysids must be system ids 1..255, got {self.allowed_sysids!r}")
        if not (isinstance(self.ack_retries, int) and self.ack_retries >= 0):
            raise ValueError(f"LiveLinkSettings.ack_retries must be an integer >= 0, got {self.ack_retries!r}")
        for name, hz in self.rates.items():
            if not hasattr(mavlink, f"MAVLINK_MSG_ID_{name}"):
                raise ValueError(f"LiveLinkSettings.rates: unknown MAVLink message {name!r}")
            if not (math.isfinite(hz) and hz > 0.0):
                raise ValueError(f"LiveLinkSettings.rates[{name!r}] must be a finite rate > 0 Hz, got {hz!r}")


@dataclass(frozen=True, slots=True)
class StreamStatus:
    """One message stream of a vehicle: asked for at ``wanted_hz``, last asked at ``asked_hz``, granted
    at ``granted_hz`` (None: not granted), ``state``; ``rate_hz``: measured at the station over the
    link's ``rate_window`` (vehicle messages per wall s)."""

    name: str
    wanted_hz: float
    asked_hz: float
    granted_hz: float | None
    state: StreamState
    rate_hz: float


@dataclass(frozen=True, slots=True)
class LinkHealth:
    """A snapshot of the link (module docstring for ``state``).

    vehicle: (sysid, compid) of the first vehicle heard (the default target of commands), else None;
    vehicles: system ids of the vehicles up now, in the order first heard; messages_per_s: received over the last
    ``rate_window`` s; received: messages since start (BAD_DATA excluded); lost: packets missing from the
    per-(sysid, compid) sequence numbers; loss_fraction = lost / (lost + sequenced received), 0 before
    any; crc_errors: packets pymavlink rejected (bad CRC, bad framing); last_heartbeat_age_s: s since the
    latest HEARTBEAT of any vehicle (None before any); stream_request: how the streams of ``vehicle``
    were last asked for; acks: SET_MESSAGE_INTERVAL acks of that request; callback_errors: exceptions
    raised by ``on_record``; streams: per vehicle (sysid), each requested message's negotiation and
    measured rate; reopens: times a closed connection was reopened; link_error: why the connection is
    closed now (None while it is open); dropped_sends: messages queued while it was closed (not sent);
    locked: on UDP, the address each vehicle speaks from (sysid -> "host:port"; only these are heard once
    any is locked, :mod:`backend.link.peers`); foreign: the senders ignored meanwhile, foreign_other: their
    datagrams beyond the senders listed; not_allowed: messages of system ids outside ``allowed_sysids``;
    failures: loop passes that raised (each closes and reopens the connection); signing: packets are
    signed and only signed ones accepted; signature_rejects: packets refused for a bad or missing signature;
    recording: the recorder's status (None without one).
    """

    connected: bool
    state: LinkState
    vehicle: tuple[int, int] | None
    vehicles: tuple[int, ...]
    messages_per_s: float
    received: int
    lost: int
    loss_fraction: float
    crc_errors: int
    last_heartbeat_age_s: float | None
    stream_request: StreamRequest
    acks: int
    callback_errors: int
    streams: Mapping[int, tuple[StreamStatus, ...]] = field(default_factory=dict)
    reopens: int = 0
    link_error: str | None = None
    dropped_sends: int = 0
    locked: Mapping[int, str] = field(default_factory=dict)
    foreign: tuple[ForeignSender, ...] = ()
    foreign_other: int = 0
    not_allowed: int = 0
    failures: int = 0
    signing: bool = False
    signature_rejects: int = 0
    recording: Any = None


class PacketRecorder(Protocol):
    """Where the link hands every packet it receives or sends (:class:`~backend.flights.recorder.TlogRecorder`)."""

    def packet(self, data: bytes, unix_time: float) -> None: ...

    @property
    def status(self) -> Any: ...

    def close(self) -> None: ...


@dataclass
class _Stream:
    """The negotiation of one message's rate with one vehicle (guarded by LiveLink._lock)."""

    name: str
    wanted: float  # Hz
    asked: float  # Hz, the rate of the latest request
    granted: float | None = None
    state: StreamState = "waiting"


@dataclass
class _Vehicle:
    """One vehicle of the link: its heartbeats and its stream requests (LiveLink's loop thread writes it;
    the fields up to ``streams`` are guarded by LiveLink._lock, the rest are the loop thread's own)."""

    source: tuple[int, int]  # (sysid, compid) of its autopilot
    last_heartbeat: float  # wall s
    up: bool = True
    initialising: bool = False  # its latest HEARTBEAT says it is still booting (no requests then)
    initialised_at: float | None = None  # wall s it left INITIALISING (inf: in it now; None: never seen in it)
    stream_request: StreamRequest = "none"
    acks: int = 0
    ack_result: int | None = None  # the answer to its request in flight, set on receipt
    streams: dict[str, _Stream] = field(default_factory=dict)  # message name -> its negotiation
    to_request: list[str] = field(default_factory=list)  # the SET_MESSAGE_INTERVAL requests still to make
    tries: int = 0  # of the request in flight
    ack_deadline: float = 0.0  # wall s


class _MessageRates:
    """Arrivals per (sysid, message name) over a sliding window (wall s): each message's measured rate. Not
    thread-safe (the link calls it under its lock); each call costs the arrivals it drops from the window."""

    def __init__(self, window: float) -> None:
        self.window = window
        self._arrivals: dict[tuple[int, str], deque[float]] = {}

    def add(self, sysid: int, name: str, now: float) -> None:
        times = self._arrivals.get((sysid, name))
        if times is None:
            times = self._arrivals[(sysid, name)] = deque()
        times.append(now)
        self._trim(times, now)

    def rate(self, sysid: int, name: str, now: float) -> float:
        """Messages per s of ``name`` from ``sysid`` over the last window."""
        times = self._arrivals.get((sysid, name))
        if times is None:
            return 0.0
        self._trim(times, now)
        return len(times) / self.window

    def _trim(self, times: deque[float], now: float) -> None:
        while times and times[0] < now - self.window:
            times.popleft()


class LiveLinkError(RuntimeError):
    """The live link was used wrongly (started twice, sent to before any vehicle is known)."""


class _SequenceCounter:
    """Losses from MAVLink sequence numbers, per (sysid, compid)."""

    def __init__(self) -> None:
        self.last: dict[tuple[int, int], int] = {}
        self.sequenced = 0
        self.lost = 0

    def observe(self, source: tuple[int, int], seq: int) -> None:
        previous = self.last.get(source)
        self.sequenced += 1
        if previous is None:
            self.last[source] = seq
            return
        gap = (seq - previous - 1) % SEQ_MODULUS
        if gap >= REORDER_GAP:  # late or duplicated: it was already counted (as lost or received)
            return
        self.lost += gap
        self.last[source] = seq

    def forget(self, source: tuple[int, int]) -> None:
        """The source restarted (its sequence starts again): do not count the jump as loss."""
        self.last.pop(source, None)

    @property
    def loss_fraction(self) -> float:
        total = self.lost + self.sequenced
        return self.lost / total if total else 0.0


class LiveLink:
    """A live MAVLink link to the vehicles on one connection (see the module docstring).

    ``url`` is a link URL or :class:`LinkSpec` (``udpin:127.0.0.1:0`` binds a free port: read
    :attr:`local_port` after :meth:`start`); ``on_record`` is called on the link thread with every
    decoded record. ``router`` (its ``vehicles``, ``rejected``, ``decoders[sysid].reboots``) is written
    by the link thread: read it from elsewhere as a momentary value only.
    """

    def __init__(self, url: str | LinkSpec, on_record: Callable[[Record], None],
                 settings: LiveLinkSettings = LiveLinkSettings(), recorder: PacketRecorder | None = None) -> None:
        self.url = url
        self.recorder = recorder
        self._spec = parse_link(url) if isinstance(url, str) else url
        self.on_record = on_record
        self.settings = settings
        self.router = MavlinkRouter(settings.decoder)
        self._conn: Any = None
        self._peers: UdpPeers | None = None  # a UDP connection's address filter (loop thread; read under _lock)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._outbox: queue.SimpleQueue[Any] = queue.SimpleQueue()
        # Concurrency: the loop thread writes every field below; _lock guards them against the
        # reads of ``health`` (one consistent snapshot) and of the first vehicle by send_command_long.
        self._lock = threading.Lock()
        self._vehicles: dict[int, _Vehicle] = {}  # sysid -> vehicle, in the order heard
        self._arrivals: deque[float] = deque()
        self._received = 0
        self._bad_data = 0
        self._receive_errors = 0  # pymavlink's total_receive_errors, copied by the loop
        self._signature_rejects = 0  # copied by the loop, summed over the connections opened
        self._signature_rejects_before = 0  # of the connections closed
        self._sequence = _SequenceCounter()
        self._callback_errors = 0
        self._failures = 0  # loop passes that raised
        self._failure_streak = 0  # of them since a pass last went through: the restart's backoff
        self._not_allowed = 0
        self._rates = _MessageRates(settings.rate_window)
        self._reopens = 0
        self._link_error: str | None = None  # why the connection is closed (None while open)
        self._dropped_sends = 0
        self._next_heartbeat = 0.0  # loop thread only
        self._next_open = 0.0  # loop thread only: monotonic s of the next reopening attempt
        self._reopen_wait = settings.reopen_delay  # loop thread only: the backoff's next wait
        self._tick_hooks: list[Callable[[float], None]] = []  # appended before use; read by the loop thread
        self._next_hooks = -math.inf  # monotonic s: the tick hooks' next call

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Open the link (raises LinkSpecError / LinkOpenError here) and start the loop thread."""
        if self._thread is not None:
            raise LiveLinkError("the live link is already started")
        self._conn = self._open()
        self._thread = threading.Thread(target=self._run, name="mavlink-live", daemon=True)
        self._thread.start()

    def _open(self) -> Any:
        conn = open_link(self._spec, self.settings.source_system, self.settings.source_component)
        if self._spec.port == 0 and (port := bound_port(conn)) is not None:
            self._spec = dataclasses.replace(self._spec, port=port)  # reopened on the same port, not a new one
        if self.settings.signing_key is not None:
            sign_link(conn, self.settings.signing_key)
        if self.recorder is not None:
            conn.mav.set_send_callback(self._sent)
        peers = UdpPeers(conn, self.settings.allowed_sysids) if self._spec.kind in ("udpin", "udpout") else None
        with self._lock:
            self._peers = peers
        return conn

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the loop, join it and close the connection. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise LiveLinkError(f"live link thread did not stop within {timeout} s")
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self.recorder is not None:
            self.recorder.close()

    def __enter__(self) -> LiveLink:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def local_port(self) -> int | None:
        """The bound port of a listening link (udpin/tcpin) once started, else None."""
        return None if self._conn is None else bound_port(self._conn)

    @property
    def health(self) -> LinkHealth:
        """A consistent snapshot of the link's state and counters (any thread)."""
        now = time.monotonic()
        with self._lock:
            while self._arrivals and self._arrivals[0] < now - self.settings.rate_window:
                self._arrivals.popleft()
            errors = max(self._bad_data, self._receive_errors)  # a BAD_DATA is counted in both
            first = next(iter(self._vehicles.values()), None)
            up = tuple(sysid for sysid, v in self._vehicles.items() if v.up)
            state: LinkState = ("closed" if self._link_error is not None else "waiting" if first is None
                                else "up" if up else "lost")
            age = None if first is None else now - max(v.last_heartbeat for v in self._vehicles.values())
            streams = {sysid: tuple(StreamStatus(x.name, x.wanted, x.asked, x.granted, x.state,
                                                 self._rates.rate(sysid, x.name, now)) for x in v.streams.values())
                       for sysid, v in self._vehicles.items()}
            peers = self._peers
            locked = {} if peers is None else {sysid: f"{a[0]}:{a[1]}" for sysid, a in peers.locked.items()}
            return LinkHealth(state == "up", state, None if first is None else first.source, up,
                              len(self._arrivals) / self.settings.rate_window, self._received,
                              self._sequence.lost, self._sequence.loss_fraction, errors, age,
                              "none" if first is None else first.stream_request, 0 if first is None else first.acks,
                              self._callback_errors, streams, self._reopens, self._link_error, self._dropped_sends,
                              locked, () if peers is None else peers.foreign,
                              0 if peers is None else peers.foreign_other, self._not_allowed, self._failures,
                              self.settings.signing_key is not None, self._signature_rejects,
                              None if self.recorder is None else self.recorder.status)

    def add_tick_hook(self, hook: Callable[[float], None]) -> None:
        """Call ``hook(now)`` (now: monotonic s) on the loop thread every ``recv_timeout`` s (the first loop pass
        after each: not once per message, which a stream of hundreds a second would make most of the link's
        work), just before the outgoing queue is sent, so what it queues leaves in the same pass. An exception
        in a hook is logged; the loop goes on."""
        self._tick_hooks.append(hook)

    # ------------------------------------------------------------------ sending (any thread)
    def send(self, msg: Any) -> None:
        """Queue a pymavlink message object (e.g. ``mavlink.MAVLink_set_mode_message(...)``) for the
        loop to send."""
        if not hasattr(msg, "pack"):
            raise TypeError(f"send() takes a MAVLink message object, got {type(msg).__name__}")
        self._outbox.put(msg)

    def send_command_long(self, command: int, *params: float, confirmation: int = 0,
                          target: tuple[int, int] | None = None) -> None:
        """Queue a COMMAND_LONG (up to 7 params, the rest 0) to ``target`` (sysid, compid), by default
        the first vehicle heard. Raises LiveLinkError before any vehicle is known."""
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG has 7 params, got {len(params)}")
        if target is None:
            with self._lock:
                first = next(iter(self._vehicles.values()), None)
            target = None if first is None else first.source
            if target is None:
                raise LiveLinkError("no vehicle heard yet: pass target=(sysid, compid)")
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if not all(math.isfinite(x) for x in p):
            raise ValueError(f"COMMAND_LONG params must be finite, got {p}")
        self.send(mavlink.MAVLink_command_long_message(target[0], target[1], command, confirmation, *p))

    # ------------------------------------------------------------------ the loop
    def _run(self) -> None:
        while not self._stop.is_set():
            conn = self._conn
            if conn is None:
                self._reopen(time.monotonic())
                continue
            try:
                self._pass(conn)
            except OSError as exc:  # LinkClosedError (a TCP peer closed it), a serial device unplugged, ...
                self._closed(conn, exc, str(exc) or type(exc).__name__, self.settings.reopen_delay)
            except Exception as exc:  # a surprise in pymavlink, the decoder or ours: shown, then restarted
                self._failures += 1
                self._failure_streak += 1
                log.exception("live link %s failed (%d times so far): restarting it", self.url, self._failures)
                wait = min(self.settings.reopen_delay * 2.0 ** min(self._failure_streak - 1, 16),
                           self.settings.reopen_max_delay)
                self._closed(conn, exc, f"link failed ({type(exc).__name__}: {exc}); restarting", wait)

    def _pass(self, conn: Any) -> None:
        """One pass of the loop (module docstring): receive one message, decode it, housekeeping."""
        msg = conn.recv_match(blocking=True, timeout=self.settings.recv_timeout)
        now = time.monotonic()
        if msg is not None:
            self._receive(msg, now)
        self._housekeeping(conn, now)
        self._failure_streak = 0

    def _closed(self, conn: Any, exc: Exception, reason: str, wait: float) -> None:
        """The connection closed under us or the loop failed: drop it and reopen it after ``wait`` s, then
        with a backoff (:meth:`_reopen`)."""
        if isinstance(exc, OSError):
            log.warning("live link %s closed (%s): reopening it", self.url, exc)
        try:
            conn.close()
        except OSError:
            pass
        with self._lock:
            self._conn, self._link_error, self._peers = None, reason, None
            self._signature_rejects_before = self._signature_rejects
        self._next_open, self._reopen_wait = time.monotonic() + wait, self.settings.reopen_delay

    def _reopen(self, now: float) -> None:
        """One attempt to reopen a closed connection when its backoff has passed; meanwhile vehicles
        still go lost, tick hooks still run (command time-outs) and queued messages are dropped."""
        if now < self._next_open:
            self._stop.wait(min(self._next_open - now, self.settings.recv_timeout * 5))
            self._housekeeping(None, time.monotonic())
            return
        try:
            conn = self._open()
        except LinkOpenError as exc:
            with self._lock:
                self._link_error = str(exc)
            self._reopen_wait = min(self._reopen_wait * 2.0, self.settings.reopen_max_delay)
            self._next_open = now + self._reopen_wait
            return
        with self._lock:
            self._conn, self._link_error = conn, None
            self._reopens += 1
            for vehicle in self._vehicles.values():  # a new connection: the vehicle may have restarted
                vehicle.stream_request = "none"
                self._sequence.forget(vehicle.source)
        self._next_heartbeat = now  # say who we are at once (ArduPilot SITL waits for a client)
        log.info("live link %s reopened", self.url)

    def _sent(self, msg: Any) -> None:
        """pymavlink's send callback: the packet just written goes to the recorder."""
        self.recorder.packet(msg.get_msgbuf(), time.time())  # type: ignore[union-attr]  # set with a recorder

    def _receive(self, msg: Any, now: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            with self._lock:
                self._bad_data += 1
            return
        if self.recorder is not None:
            self.recorder.packet(msg.get_msgbuf(), time.time())
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        allowed = self.settings.allowed_sysids
        if allowed is not None and source[0] not in allowed:
            with self._lock:
                self._not_allowed += 1
            return
        records = self.router.decode(msg)  # first: a vehicle's HEARTBEAT identifies it in the router
        with self._lock:
            self._received += 1
            self._arrivals.append(now)
            while self._arrivals[0] < now - self.settings.rate_window:  # bounded even if health is never read
                self._arrivals.popleft()
            if msg.get_msgId() >= 0:
                self._sequence.observe(source, msg.get_seq())
            if source[0] in self._vehicles:
                self._rates.add(source[0], mtype, now)
            if mtype == "HEARTBEAT":
                self._heartbeat(source, now)
            elif mtype == "COMMAND_ACK":
                self._command_ack(msg, source)
            vehicle = self._vehicles.get(source[0])
            for record in records:
                if vehicle is None:
                    break
                if isinstance(record, Heartbeat):  # booting: no stream requests yet
                    if record.initialising:
                        vehicle.initialised_at = math.inf  # seen booting: the time it leaves is to come
                    elif vehicle.initialised_at == math.inf:
                        vehicle.initialised_at = now
                    since = None if vehicle.initialised_at is None else max(0.0, now - vehicle.initialised_at)
                    vehicle.initialising = still_booting(record, since)
                elif isinstance(record, Reboot):
                    log.info("vehicle %d rebooted: asking for its streams again", record.sysid)
                    vehicle.stream_request = "none"
        for record in records:
            try:
                self.on_record(record)
            except Exception:  # the callback's bug must not kill the link
                with self._lock:
                    self._callback_errors += 1
                    count = self._callback_errors
                if count == 1 or count % 1000 == 0:
                    log.exception("on_record raised (%d times so far)", count)

    def _heartbeat(self, source: tuple[int, int], now: float) -> None:
        """(under _lock) A vehicle's heartbeat keeps it up; its first, or its first after being lost, brings
        it up (and has its streams requested in housekeeping, once it is no longer initialising)."""
        if source[0] == self.settings.source_system or self.router.vehicles.get(source[0]) != source:
            return  # ourselves echoed, a GCS, a radio, another component of a vehicle's system
        vehicle = self._vehicles.get(source[0])
        if vehicle is None:
            vehicle = self._vehicles[source[0]] = _Vehicle(source, now)
            log.info("vehicle %s heard", source)
            self._lock_peer(source[0])
        vehicle.last_heartbeat = now
        if not vehicle.up:
            vehicle.up, vehicle.stream_request = True, "none"
            self._lock_peer(source[0])

    def _lock_peer(self, sysid: int) -> None:
        """(under _lock) On UDP: the address the vehicle's heartbeat came from is its own from now on."""
        peers = self._peers
        if peers is not None and peers.last_address is not None:
            peers.lock(sysid, peers.last_address)
            log.info("vehicle %d speaks from %s:%d: other senders are ignored", sysid, *peers.last_address)

    def _command_ack(self, msg: Any, source: tuple[int, int]) -> None:
        """(under _lock) The answer to the SET_MESSAGE_INTERVAL a vehicle has in flight (an ack names the
        command, not the message: a late ack of an earlier try is taken as this one's)."""
        vehicle = self._vehicles.get(source[0])
        if (vehicle is not None and vehicle.source == source and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
                and vehicle.stream_request == "pending"):
            vehicle.ack_result = int(msg.result)

    def _housekeeping(self, conn: Any | None, now: float) -> None:
        """Per pass: GCS heartbeat, lost vehicles, stream requests, tick hooks, the outgoing queue
        (``conn`` None: the connection is closed; nothing is sent and the queue is dropped)."""
        if conn is None:
            self._mark_lost(now)
            self._run_tick_hooks(now)
            dropped = 0
            while True:
                try:
                    self._outbox.get_nowait()
                except queue.Empty:
                    break
                dropped += 1
            if dropped:
                with self._lock:
                    self._dropped_sends += dropped
            return
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + self.settings.heartbeat_interval
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                    mavlink.MAV_STATE_ACTIVE)
        with self._lock:
            self._receive_errors = int(conn.mav.total_receive_errors)
            self._signature_rejects = self._signature_rejects_before + rejected_by_signing(conn)
        for vehicle in self._mark_lost(now):
            self._request_streams(conn, vehicle, now)
        self._run_tick_hooks(now)
        while True:
            try:
                msg = self._outbox.get_nowait()
            except queue.Empty:
                break
            conn.mav.send(msg)

    def _mark_lost(self, now: float) -> list[_Vehicle]:
        """Vehicles whose heartbeats stopped ``lost_after`` s ago are lost; returns every vehicle."""
        with self._lock:
            vehicles = list(self._vehicles.values())
            for vehicle in vehicles:
                if vehicle.up and now - vehicle.last_heartbeat > self.settings.lost_after:
                    vehicle.up = False
                    self._sequence.forget(vehicle.source)  # a restarted vehicle starts its sequence again
                    if self._peers is not None:  # its next heartbeat, from wherever, locks it again
                        self._peers.release(vehicle.source[0])
                    log.warning("vehicle %s lost: no heartbeat for %.1f s", vehicle.source, self.settings.lost_after)
        return vehicles

    def _run_tick_hooks(self, now: float) -> None:
        if now < self._next_hooks:
            return
        self._next_hooks = now + self.settings.recv_timeout
        for hook in list(self._tick_hooks):
            try:
                hook(now)
            except Exception:  # a hook's bug must not keep the queue from being sent
                log.exception("live link tick hook failed")

    def _request_streams(self, conn: Any, vehicle: _Vehicle, now: float) -> None:
        """One SET_MESSAGE_INTERVAL in flight at a time per vehicle, each retried ``ack_retries`` times;
        ACCEPTED grants the rate asked; DENIED or FAILED asks again ``rate_step`` times slower (none below
        ``min_rate``); UNSUPPORTED or no answer at all -> REQUEST_DATA_STREAM."""
        s = self.settings
        with self._lock:
            if not vehicle.up or vehicle.initialising:
                return
            request = vehicle.stream_request
            result, vehicle.ack_result = vehicle.ack_result, None
            stream = vehicle.streams.get(vehicle.to_request[0]) if vehicle.to_request else None
            if request == "none":
                vehicle.stream_request, vehicle.acks, vehicle.tries = "pending", 0, 0
                vehicle.streams = {name: _Stream(name, hz, hz) for name, hz in s.rates.items()}
                vehicle.to_request = list(s.rates)
                if not vehicle.to_request:  # nothing to ask for
                    vehicle.stream_request = "interval"
                    return
            elif request != "pending" or stream is None:
                return
            elif result == mavlink.MAV_RESULT_UNSUPPORTED:
                vehicle.stream_request = "data_stream"
            elif result is not None:
                vehicle.acks += 1
                vehicle.tries = 0
                if result == mavlink.MAV_RESULT_ACCEPTED:
                    stream.granted, stream.state = stream.asked, "granted"
                    vehicle.to_request.pop(0)
                elif stream.asked * s.rate_step >= s.min_rate:
                    stream.asked *= s.rate_step
                else:
                    stream.state = "refused"
                    vehicle.to_request.pop(0)
                    log.warning("vehicle %s refuses %s even at %.1f Hz", vehicle.source, stream.name, stream.asked)
                if not vehicle.to_request:
                    vehicle.stream_request = "interval"
            elif now < vehicle.ack_deadline:
                return
            elif vehicle.tries > s.ack_retries:
                vehicle.stream_request = "data_stream"
            request = vehicle.stream_request
            if request == "data_stream":
                for x in vehicle.streams.values():
                    if x.state in ("waiting", "asking"):
                        x.state = "data_stream"
            elif request == "pending":
                name = vehicle.to_request[0]
                stream = vehicle.streams[name]
                stream.state = "asking"
                vehicle.tries += 1
                vehicle.ack_deadline = now + s.ack_timeout
        target = vehicle.source
        if request == "data_stream":
            log.info("SET_MESSAGE_INTERVAL refused or not acked by %s: REQUEST_DATA_STREAM instead", target)
            self._request_data_streams(conn, target)
        elif request == "pending":
            conn.mav.command_long_send(target[0], target[1], mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                       vehicle.tries - 1, float(getattr(mavlink, f"MAVLINK_MSG_ID_{name}")),
                                       1e6 / stream.asked, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _request_data_streams(self, conn: Any, vehicle: tuple[int, int]) -> None:
        conn.mav.request_data_stream_send(vehicle[0], vehicle[1], mavlink.MAV_DATA_STREAM_ALL,
                                          round(self.settings.fallback_rate), 1)
        for group, names in DATA_STREAM_GROUPS.items():
            hz = max((self.settings.rates[n] for n in names if n in self.settings.rates), default=None)
            if hz is not None:
                conn.mav.request_data_stream_send(vehicle[0], vehicle[1], group, max(1, round(hz)), 1)


__all__ = ["DATA_STREAM_GROUPS", "GCS_COMPONENT_ID", "GCS_SYSTEM_ID", "LinkHealth", "LinkState", "LiveLink",
           "LiveLinkError", "LiveLinkSettings", "PacketRecorder", "STREAM_RATES", "StreamRequest", "StreamState",
           "StreamStatus"]
