"""The vehicle's parameters on a live link: the list read with every gap filled, and sets confirmed one by one.

    params = ParamService(link)                         # link: a LiveLink; registers its tick hook
    params.request_list(sysid=1)                        # PARAM_REQUEST_LIST, then the missing ones by index
    params.status(1).state, params.status(1).missing    # "requesting" ... "complete"; indices still missing
    record = params.submit_set("COMPASS_OFS_X", 12.5)   # a ParamSetRecord, state "queued"
    params.get(record.id).state                         # "confirmed", "rounded", "refused", "timed_out"
    params.submit_batch({"INS_ACCOFFS_X": 0.1, ...})    # several sets, each confirmed or reported

Reading (the MAVLink parameter protocol). PARAM_REQUEST_LIST makes the vehicle stream every parameter as a
PARAM_VALUE carrying its name, value, MAV_PARAM_TYPE, index and the vehicle's count. Packets get lost: once
the count is known and nothing new has come for ``gap`` s, each missing index is asked for with
PARAM_REQUEST_READ (by index, ``read_batch`` per ``read_interval`` s), up to ``read_retries`` times each; the
list is ``complete`` when every index 0 .. count-1 has come, ``incomplete`` (naming the indices) when some
never do. Without any PARAM_VALUE the list request is sent again every ``list_retry`` s, ``list_retries``
times, then the list has ``failed``. A new count (a parameter that enables others) starts the list again.

Setting. PARAM_SET (name, value as float32, the type the list gave) is answered with the PARAM_VALUE of that
name: ArduPilot sends it with index 65535 after every set, its old value when it refuses (a read-only
parameter, with the STATUSTEXT "Param write denied (NAME)"). Without an answer the set is sent again every
``retry_interval`` s, ``retries`` times, then it is ``timed_out`` (the vehicle may not have the parameter: a
name absent from a complete list is refused at once, :class:`ParamInvalid`). The answer is read as:

* ``confirmed``: the value is what was asked, as float32 (the vehicle's storage: 0.1 reads 0.100000001);
* ``rounded``: another value, e.g. an integer parameter given a fraction (ArduPilot adds 0.01 and truncates:
  1.5 -> 1) or a value clamped to its type's range; the text says "rounded to X";
* ``refused``: the vehicle kept its previous value, or said "Param write denied".

A PARAM_VALUE of that name with a list index and another value than asked is the list's copy, not the answer
(a list streaming, or a late second one, may have sent it before the set arrived): only the set's echo (index
65535) or the value asked ends it; without either, the last retry ends it by the value the list showed.
One set per parameter and vehicle is in flight (the answer names the parameter only);
a batch is a list of sets sent ``max_in_flight`` at a time, each reported on its own.

Targets and lost links as :class:`~backend.link.commands.CommandService`: the vehicle asked for, or the only
one heard; while it is lost nothing is sent, sets wait up to ``lost_timeout`` s, the list waits.

Thread-safety: one lock; ``request_list``, ``submit_*`` and the readers run on any thread, ``tick`` and the
``on_*`` feeds on the link thread (the ingest routes the vehicle's ``Parameter`` and ``StatusText`` records
here). Times: Unix s for people (``created``, ``finished``); deadlines on ``clock`` (monotonic s).
"""

from __future__ import annotations

import itertools
import math
import re
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from backend.link.commands import (
    VEHICLE_TEXT_KEEP,
    CommandInvalid,
    CommandRefused,
    CommandSettings,
    NotOffered,
    link_target,
)
from backend.link.decode import Parameter, mavlink

ListState = Literal["idle", "requesting", "complete", "incomplete", "failed"]
SetState = Literal["queued", "sent", "confirmed", "rounded", "refused", "timed_out"]
SET_FINAL: frozenset[str] = frozenset({"confirmed", "rounded", "refused", "timed_out"})
NO_INDEX = 65535  # PARAM_VALUE.param_index of an answer to PARAM_SET or to a read by name (ArduPilot: -1)
NAME_LENGTH = 16  # MAVLink param_id, characters
_DENIED = re.compile(r"Param write denied \((\w+)\)")

_INT_RANGES: Mapping[int, tuple[int, int]] = {
    mavlink.MAV_PARAM_TYPE_UINT8: (0, 2**8 - 1), mavlink.MAV_PARAM_TYPE_INT8: (-2**7, 2**7 - 1),
    mavlink.MAV_PARAM_TYPE_UINT16: (0, 2**16 - 1), mavlink.MAV_PARAM_TYPE_INT16: (-2**15, 2**15 - 1),
    mavlink.MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1), mavlink.MAV_PARAM_TYPE_INT32: (-2**31, 2**31 - 1)}
"""MAV_PARAM_TYPE of the integer types a PARAM_VALUE float carries exactly enough -> (min, max)."""


def float32(value: float) -> float:
    """``value`` as a MAVLink float field carries it (IEEE single precision)."""
    return float(np.float32(value))


def stored_value(value: float, param_type: int) -> float:
    """What an ArduPilot vehicle stores for ``value`` set on a parameter of MAV_PARAM_TYPE ``param_type``
    (AP_Param::set_float): float32 for REAL32 (and unknown types); for the integer types 0.01 away from zero
    added, truncated, clamped to the type's range."""
    bounds = _INT_RANGES.get(param_type)
    if bounds is None:
        return float32(value)
    nudged = float32(value) + math.copysign(0.01, value)
    return float(min(max(math.trunc(nudged), bounds[0]), bounds[1]))


def type_name(param_type: int) -> str:
    """"INT8", "REAL32", ... of a MAV_PARAM_TYPE ("type <n>" when unknown)."""
    entry = mavlink.enums["MAV_PARAM_TYPE"].get(param_type)
    return entry.name.removeprefix("MAV_PARAM_TYPE_") if entry is not None else f"type {param_type}"


class ParamInvalid(CommandInvalid):
    """A set that can never be right: a bad name, a non-finite value (HTTP 422)."""


class ParamNotOffered(ParamInvalid, NotOffered):
    """A set of a parameter the vehicle does not have (its list is complete): HTTP 409."""


@dataclass(frozen=True)
class ParamSettings:
    """Retries and timeouts of reading and setting, s (monotonic); counts as named."""

    list_retry: float = 3.0  # without any PARAM_VALUE, before the list is asked again
    list_retries: int = 3
    gap: float = 0.5  # the list is silent this long: its missing indices are read one by one
    read_interval: float = 1.0  # between rounds of PARAM_REQUEST_READ (answers come late on a busy link)
    read_batch: int = 20
    read_retries: int = 10  # reads of one index before it is given up
    retry_interval: float = 1.5  # a set without an answer is sent again then (a busy link answers late)
    retries: int = 5
    max_in_flight: int = 4  # sets sent and unanswered at a time, per vehicle
    lost_timeout: float = CommandSettings.lost_timeout
    text_window: float = CommandSettings.text_window  # after an answer: "Param write denied" still counts
    keep: int = 200  # set records kept (the oldest finished ones are forgotten)

    def __post_init__(self) -> None:
        for name in ("list_retry", "gap", "read_interval", "retry_interval", "lost_timeout", "text_window"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"ParamSettings.{name} must be a finite number of s > 0, got {value!r}")
        for name in ("list_retries", "read_retries", "retries"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 0):
                raise ValueError(f"ParamSettings.{name} must be an integer >= 0, got {getattr(self, name)!r}")
        for name in ("read_batch", "max_in_flight", "keep"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"ParamSettings.{name} must be an integer >= 1, got {getattr(self, name)!r}")


@dataclass(frozen=True, slots=True)
class ParamEntry:
    """One parameter as the vehicle last reported it: value (as its float field), MAV_PARAM_TYPE, index
    (None: only seen by name, as an answer to a set)."""

    name: str
    value: float
    param_type: int
    index: int | None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready, with the type's name."""
        return {**asdict(self), "type": type_name(self.param_type)}


@dataclass(frozen=True, slots=True)
class ParamListStatus:
    """Reading the list of vehicle ``sysid``: state (module docstring), received of total indices (total
    None before any answer), missing indices (at most ``MISSING_SHOWN``; missing_count all), list requests
    and index reads sent, started / finished Unix s, text in words."""

    sysid: int
    state: ListState
    received: int
    total: int | None
    missing: tuple[int, ...]
    missing_count: int
    requests: int
    reads: int
    started: float | None
    finished: float | None
    text: str

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["missing"] = list(self.missing)
        return out


MISSING_SHOWN = 100


@dataclass(frozen=True, slots=True)
class ParamSetRecord:
    """One parameter set as the user sees it (a snapshot): what was asked (name, value) of vehicle sysid,
    previous (the table's value then, None: unknown), stored (the vehicle's answer), state (module docstring),
    attempts (PARAM_SETs sent), batch (its batch id, or None), created / finished Unix s, text, vehicle_text
    (its STATUSTEXTs meanwhile)."""

    id: int
    sysid: int
    name: str
    value: float
    previous: float | None
    stored: float | None
    param_type: int | None
    state: SetState
    attempts: int
    batch: int | None
    created: float
    finished: float | None
    text: str
    vehicle_text: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["vehicle_text"] = list(self.vehicle_text)
        return out


class ParamLink(Protocol):
    """What the service needs of a link (a :class:`~backend.link.live.LiveLink`)."""

    router: Any  # .vehicles: sysid -> (sysid, compid)

    @property
    def health(self) -> Any: ...  # .vehicles (sysids up)

    def add_tick_hook(self, hook: Callable[[float], None]) -> None: ...

    def send(self, msg: Any) -> None: ...


@dataclass
class _Table:
    """The list of one vehicle (lock held)."""

    target: tuple[int, int]
    state: ListState = "idle"
    entries: dict[str, ParamEntry] = field(default_factory=dict)
    names: dict[int, str] = field(default_factory=dict)  # index -> name
    total: int | None = None
    requests: int = 0
    reads: int = 0
    read_tries: dict[int, int] = field(default_factory=dict)  # index -> PARAM_REQUEST_READs sent
    last_heard: float = -math.inf  # clock s of the last PARAM_VALUE with a list index
    next_action: float = 0.0  # clock s: the next list request or batch of reads
    started: float | None = None
    finished: float | None = None
    text: str = "not read yet"

    def missing(self) -> list[int]:
        return [] if self.total is None else [i for i in range(self.total) if i not in self.names]


@dataclass
class _Set:
    """A set's lifecycle (lock held)."""

    id: int
    target: tuple[int, int]
    name: str
    value: float
    previous: float | None
    param_type: int | None
    batch: int | None
    created: float
    state: SetState = "queued"
    stored: float | None = None
    attempts: int = 0
    next_send: float = 0.0
    lost_since: float | None = None
    finished: float | None = None
    texts_until: float = -math.inf
    text: str = "queued"
    vehicle_text: list[str] = field(default_factory=list)

    @property
    def done(self) -> bool:
        return self.state in SET_FINAL

    def record(self) -> ParamSetRecord:
        return ParamSetRecord(self.id, self.target[0], self.name, self.value, self.previous, self.stored,
                              self.param_type, self.state, self.attempts, self.batch, self.created, self.finished,
                              self.text, tuple(self.vehicle_text))


class ParamService:
    """Parameters of the vehicles on one link (module docstring). Registers :meth:`tick` as the link's hook."""

    def __init__(self, link: ParamLink, settings: ParamSettings = ParamSettings(),
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.link = link
        self.settings = settings
        self.clock = clock
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._batches = itertools.count(1)
        self._tables: dict[int, _Table] = {}
        self._sets: list[_Set] = []  # oldest first
        link.add_tick_hook(self.tick)

    # ------------------------------------------------------------------ reading (any thread)
    def status(self, sysid: int | None = None) -> ParamListStatus:
        """How far reading the list of vehicle ``sysid`` (None: the only one heard) has come."""
        with self._lock:
            return self._status(self._table(self._target(sysid, lost_ok=True)))

    def params(self, sysid: int | None = None, search: str = "") -> list[ParamEntry]:
        """The parameters known of the vehicle whose name contains ``search`` (any case), by name."""
        needle = search.strip().upper()
        with self._lock:
            table = self._table(self._target(sysid, lost_ok=True))
            return [e for name, e in sorted(table.entries.items()) if needle in name]

    def sets(self, limit: int | None = None) -> list[ParamSetRecord]:
        """The sets, newest first (at most ``limit``)."""
        with self._lock:
            return [s.record() for s in self._sets[::-1][:limit]]

    def get(self, set_id: int) -> ParamSetRecord | None:
        with self._lock:
            s = next((s for s in self._sets if s.id == set_id), None)
            return None if s is None else s.record()

    # ------------------------------------------------------------------ asking (any thread)
    def request_list(self, sysid: int | None = None) -> ParamListStatus:
        """Read every parameter of the vehicle again (values already known stay shown until replaced)."""
        with self._lock:
            table = self._table(self._target(sysid))
            table.names.clear()
            table.read_tries.clear()
            table.total, table.requests, table.reads = None, 0, 0
            table.state, table.next_action, table.last_heard = "requesting", self.clock(), -math.inf
            table.started, table.finished, table.text = time.time(), None, "asking for the list"
            return self._status(table)

    def submit_set(self, name: str, value: float, sysid: int | None = None) -> ParamSetRecord:
        """Set parameter ``name`` to ``value`` (module docstring for the answers)."""
        return self.submit_batch({name: value}, sysid, batch=False)[0]

    def submit_batch(self, values: Mapping[str, float] | Iterable[tuple[str, float]], sysid: int | None = None,
                     batch: bool = True) -> list[ParamSetRecord]:
        """Set several parameters (``{name: value}``), each confirmed or reported on its own; all are checked
        before any is queued (:class:`ParamInvalid`, :class:`~backend.link.commands.CommandRefused`)."""
        items = list(values.items() if isinstance(values, Mapping) else values)
        if not items:
            raise ParamInvalid("no parameter to set")
        with self._lock:
            target = self._target(sysid)
            table = self._table(target)
            checked = [self._check(table, name, value) for name, value in items]
            if len({name for name, _ in checked}) < len(checked):
                raise ParamInvalid("a parameter is named twice in one batch")
            batch_id = next(self._batches) if batch else None
            wall = time.time()
            added = []
            for name, value in checked:
                entry = table.entries.get(name)
                s = _Set(next(self._ids), target, name, value, None if entry is None else entry.value,
                         None if entry is None else entry.param_type, batch_id, wall)
                self._sets.append(s)
                added.append(s)
            done = [s for s in self._sets if s.done]
            for old in done[:max(0, len(self._sets) - self.settings.keep)]:
                self._sets.remove(old)
            return [s.record() for s in added]

    def close(self, reason: str = "the link was closed") -> None:
        """Time out every unanswered set with ``reason`` (the link is going away)."""
        with self._lock:
            for s in self._sets:
                if not s.done:
                    self._finish(s, "timed_out", f"no answer: {reason}")

    # ------------------------------------------------------------------ the link thread
    def tick(self, now: float) -> None:
        """Ask for the list again, read missing indices, send and resend sets, time out the overdue."""
        now = self.clock()
        with self._lock:
            up = set(self.link.health.vehicles)
            for table in self._tables.values():
                if table.state == "requesting" and table.target[0] in up:
                    self._list_tick(table, now)
            in_flight: dict[int, int] = {}
            for s in self._sets:
                if s.done:
                    continue
                sysid = s.target[0]
                if sysid not in up:
                    self._lost(s, now)
                    continue
                if s.lost_since is not None:
                    s.next_send, s.lost_since = now, None  # back: one more try at once
                if s.state == "sent":
                    in_flight[sysid] = in_flight.get(sysid, 0) + 1
                    if now >= s.next_send:
                        self._send_set(s, now)
                elif in_flight.get(sysid, 0) < self.settings.max_in_flight:
                    in_flight[sysid] = in_flight.get(sysid, 0) + 1
                    self._send_set(s, now)

    def on_param(self, sysid: int, p: Parameter) -> None:
        """A PARAM_VALUE of vehicle ``sysid``: into its table, and the answer to a set of that name."""
        now = self.clock()
        with self._lock:
            table = self._tables.get(sysid)
            target = self.link.router.vehicles.get(sysid)
            if table is None and target is None:
                return
            table = table or self._table(target)
            listed = 0 <= p.index < p.count and p.index != NO_INDEX
            if listed and table.total not in (None, p.count) and table.state == "requesting":
                table.names.clear()  # the vehicle's count changed: its indices moved
                table.read_tries.clear()
                table.text = f"the vehicle now has {p.count} parameters (was {table.total}): reading again"
            if listed:
                table.total = p.count
                old = table.names.get(p.index)
                if old is not None and old != p.name:
                    table.entries.pop(old, None)
                table.names[p.index] = p.name
                table.last_heard = now
            known = table.entries.get(p.name)
            index = p.index if listed else (known.index if known is not None else None)
            table.entries[p.name] = ParamEntry(p.name, p.value, p.param_type, index)
            if table.state == "requesting" and table.total is not None and not table.missing():
                table.state, table.finished = "complete", time.time()
                table.text = f"all {table.total} parameters read ({table.requests} list requests, " \
                             f"{table.reads} index reads)"
            for s in self._sets:
                if s.target[0] == sysid and s.name == p.name and s.state == "sent":
                    self._answer(s, p)

    def on_status(self, sysid: int, text: str) -> None:
        """A STATUSTEXT of vehicle ``sysid`` naming a set's parameter: kept with it while in flight (and
        ``text_window`` s after); "Param write denied (NAME)" refuses it."""
        now = self.clock()
        denied = _DENIED.search(text)
        with self._lock:
            for s in self._sets:
                if s.target[0] != sysid or s.state == "queued" or (s.done and now > s.texts_until):
                    continue
                if s.name not in text:
                    continue  # a vehicle names the parameter it speaks of ("Param write denied (NAME)")
                s.vehicle_text = (s.vehicle_text + [text])[-VEHICLE_TEXT_KEEP:]
                if denied is not None and denied.group(1) == s.name and s.state != "refused":
                    kept = "" if s.stored is None else f"; it keeps {_shown(s.stored)}"
                    self._finish(s, "refused", f"refused: the vehicle says \"{text}\"{kept}")

    # ------------------------------------------------------------------ helpers (lock held)
    def _target(self, sysid: int | None, lost_ok: bool = False) -> tuple[int, int]:
        return link_target(self.link, sysid, lost_ok)

    def _table(self, target: tuple[int, int]) -> _Table:
        table = self._tables.get(target[0])
        if table is None:
            table = self._tables[target[0]] = _Table(target)
        return table

    def _check(self, table: _Table, name: str, value: float) -> tuple[str, float]:
        name = str(name).strip().upper()
        if not name or len(name) > NAME_LENGTH or not name.isascii():
            raise ParamInvalid(f"parameter name {name!r}: 1 to {NAME_LENGTH} ASCII characters")
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ParamInvalid(f"{name}: the value must be a finite number, got {value!r}")
        if abs(value) > float(np.finfo(np.float32).max):
            raise ParamInvalid(f"{name}: {value!r} does not fit a MAVLink float")
        if table.state == "complete" and name not in table.entries:
            raise ParamNotOffered(f"vehicle {table.target[0]} has no parameter {name} (its list of {table.total} is "
                                  "complete)")
        busy = next((s for s in self._sets if not s.done and s.target == table.target and s.name == name), None)
        if busy is not None:
            raise CommandRefused(f"set {busy.id} of {name} is still {busy.state} on vehicle {table.target[0]}: one "
                                 "set per parameter at a time (the answer names only the parameter)")
        return name, float(value)

    def _status(self, table: _Table) -> ParamListStatus:
        missing = table.missing()
        return ParamListStatus(table.target[0], table.state, len(table.names), table.total,
                               tuple(missing[:MISSING_SHOWN]), len(missing), table.requests, table.reads,
                               table.started, table.finished, table.text)

    def _list_tick(self, table: _Table, now: float) -> None:
        s = self.settings
        if table.total is None:
            if now < table.next_action:
                return
            if table.requests > s.list_retries:
                table.state, table.finished = "failed", time.time()
                table.text = f"no parameter came after {table.requests} list requests over " \
                             f"{table.requests * s.list_retry:g} s"
                return
            self.link.send(mavlink.MAVLink_param_request_list_message(*table.target))
            table.requests += 1
            table.next_action = now + s.list_retry
            table.text = "asking for the list" + (f" (request {table.requests})" if table.requests > 1 else "")
            return
        if now - table.last_heard < s.gap or now < table.next_action:
            return
        missing = table.missing()
        wanted = [i for i in missing if table.read_tries.get(i, 0) < s.read_retries]
        if not wanted:
            table.state, table.finished = "incomplete", time.time()
            shown = ", ".join(map(str, missing[:10])) + (" ..." if len(missing) > 10 else "")
            table.text = f"{len(missing)} of {table.total} parameters never came after {s.read_retries} reads " \
                         f"each: indices {shown}"
            return
        wanted.sort(key=lambda i: table.read_tries.get(i, 0))  # the least asked first
        for i in wanted[:s.read_batch]:
            self.link.send(mavlink.MAVLink_param_request_read_message(*table.target, b"", i))
            table.read_tries[i] = table.read_tries.get(i, 0) + 1
            table.reads += 1
        table.next_action = now + s.read_interval
        table.text = f"{len(table.names)} of {table.total} read; asking for the {len(missing)} missing by index"

    def _send_set(self, s: _Set, now: float) -> None:
        if s.attempts > self.settings.retries and s.stored is not None:
            self._verdict(s, s.stored)  # no echo, but the list showed the vehicle's value after the set
            return
        if s.attempts > self.settings.retries:
            self._finish(s, "timed_out", f"no PARAM_VALUE of {s.name} after {s.attempts} attempts over "
                                         f"{s.attempts * self.settings.retry_interval:g} s: the vehicle may not have "
                                         "this parameter, or the link loses too much")
            return
        param_type = s.param_type or mavlink.MAV_PARAM_TYPE_REAL32  # ArduPilot uses its own type anyway
        self.link.send(mavlink.MAVLink_param_set_message(*s.target, s.name.encode("ascii"), float32(s.value),
                                                         param_type))
        s.attempts += 1
        s.next_send = now + self.settings.retry_interval
        s.state = "sent"
        s.text = "sent, waiting for the PARAM_VALUE" if s.attempts == 1 else \
            f"no answer yet: sent again (attempt {s.attempts})"

    def _answer(self, s: _Set, p: Parameter) -> None:
        """A PARAM_VALUE of the set's parameter: the value asked confirms it; another value ends it only as the
        set's echo (index 65535), else it is the list's copy (maybe sent before the set arrived): kept for the
        verdict after the last retry. An echo of the previous value is not taken as a refusal either: ArduPilot
        sends one for every element of a vector parameter when one element is set (COMPASS_DIA_X's set echoes
        DIA_Y and DIA_Z as they still are), and a refusal says so ("Param write denied", :meth:`on_status`);
        the set's own echo follows, or the last retry decides."""
        s.stored, s.param_type = p.value, p.param_type
        echo = p.index == NO_INDEX or not 0 <= p.index < p.count
        param_type = s.param_type or mavlink.MAV_PARAM_TYPE_REAL32
        kept = s.previous is not None and p.value == s.previous and stored_value(s.value, param_type) != p.value
        if p.value == float32(s.value) or (echo and not kept):
            self._verdict(s, p.value)
        elif echo:
            s.text = f"the vehicle still shows {_shown(p.value)} (an echo of another element?): waiting for its answer"
        else:
            s.text = f"the vehicle's list shows {_shown(p.value)}: waiting for the answer to the set"

    def _verdict(self, s: _Set, value: float) -> None:
        """Finish ``s`` by ``value``, what the vehicle reported: confirmed, refused or rounded."""
        param_type = s.param_type or mavlink.MAV_PARAM_TYPE_REAL32
        if value == float32(s.value):
            self._finish(s, "confirmed", f"confirmed: {s.name} = {_shown(value)}"
                         + (f" (was {_shown(s.previous)})" if s.previous is not None and s.previous != value else ""))
        elif s.previous is not None and value == s.previous and stored_value(s.value, param_type) != value:
            self._finish(s, "refused", f"refused: the vehicle keeps {s.name} = {_shown(value)}")
        else:
            why = (f" ({type_name(param_type)} parameter)" if param_type in _INT_RANGES
                   else " (the vehicle adjusted it)")
            self._finish(s, "rounded", f"rounded to {_shown(value)}, not {_shown(s.value)}{why}")

    def _lost(self, s: _Set, now: float) -> None:
        if s.lost_since is None:
            s.lost_since = now
            s.text = f"link lost (no HEARTBEAT from vehicle {s.target[0]}): waiting up to " \
                     f"{self.settings.lost_timeout:g} s; nothing is sent meanwhile"
        elif now - s.lost_since > self.settings.lost_timeout:
            self._finish(s, "timed_out", f"link lost: no HEARTBEAT from vehicle {s.target[0]} for "
                                         f"{self.settings.lost_timeout:g} s; whether {s.name} was set is unknown")

    def _finish(self, s: _Set, state: SetState, text: str) -> None:
        s.state, s.text = state, text
        s.finished = time.time()
        s.texts_until = self.clock() + self.settings.text_window


def _shown(value: float) -> str:
    """A parameter value in words: the 7 significant digits a float32 holds (12.3, not 12.3000002)."""
    return f"{value:.7g}"


__all__ = ["ListState", "MISSING_SHOWN", "NO_INDEX", "ParamEntry", "ParamInvalid", "ParamLink", "ParamListStatus",
           "ParamNotOffered", "ParamService", "ParamSetRecord", "ParamSettings", "SET_FINAL", "SetState", "float32",
           "stored_value", "type_name"]
