"""The recorder: every packet of a live link session, both directions, written to a .tlog as it passes.

    recorder = TlogRecorder.create(Path("data/recordings"), "udpin:0.0.0.0:14550")
    recorder.packet(msg.get_msgbuf(), time.time())   # the link thread, per packet received or sent
    recorder.status   # RecordingStatus(state="recording", file=".../20261216T224141Z_udpin_0.0.0.0_14550.tlog", ...)
    recorder.close()

The file is a .tlog as QGroundControl and MAVProxy write it: per packet its time (8-byte big-endian
microseconds since the Unix epoch: when it arrived, or when the station sent it) then the packet's bytes.
One file per link session, named by its start time (UTC) and its link; while it is written a marker
``<file>.recording`` beside it holds the writing process's id.

Recording never slows the link: :meth:`TlogRecorder.packet` puts the packet on a bounded queue
(``max_queued`` packets) and returns; every ``flush_interval`` s a writer thread appends what is queued in
one ``write`` of whole records, then fsyncs. A server killed with SIGKILL
loses at most the packets of the last ``flush_interval`` s and leaves a file of whole records (pymavlink and
:mod:`backend.link.tlog_columns` read it; a power cut can still tear the last batch: see recovery).

Recording stops, saying why in :attr:`TlogRecorder.status` (the live view goes on), when the queue
overflows (the disk is slower than the link: what was queued is still written), when a write fails (a
full disk: ENOSPC) or when the free space of the directory falls below ``min_free_bytes`` (a flood of
packets cannot fill the disk). What was written stays a valid .tlog.

Recovery (:func:`recover_recordings`, at the next start): a marker whose process is gone is a recording a
crash left open; its file is cut after its last whole packet (a torn batch) and the marker removed. A
closed recording goes to ``on_closed`` (the server's :class:`~backend.flights.intake.RecordingIntake`: the
flight library).
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import re
import shutil
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from backend.link.scratch import process_running
from backend.link.tlog_columns import KIND_BAD, read_tlog

log = logging.getLogger(__name__)

MARKER_SUFFIX = ".recording"  # beside a recording being written: the writer's process id
_TIMESTAMP = struct.Struct(">Q")  # the .tlog time: Unix microseconds, big-endian

RecordingState = Literal["recording", "stopped", "closed"]


@dataclass(frozen=True, slots=True)
class RecorderSettings:
    """Flush interval (s), queue bound (packets), free space kept on the disk (bytes)."""

    flush_interval: float = 1.0  # s between writes (and fsyncs) at most: what a crash can lose
    max_queued: int = 100_000  # packets waiting for the writer's next write (100x a 1000 msg/s link's per s)
    min_free_bytes: int = 512 * 2**20  # recording stops before the disk has less free


@dataclass(frozen=True, slots=True)
class RecordingStatus:
    """The recording of a link session. state: "recording"; "stopped" (``reason`` says why; the file holds
    what was written until then); "closed" (the session ended). packets / bytes: written to the file;
    lost: packets not recorded after it stopped or while the queue was full."""

    state: RecordingState
    file: str
    started: float  # Unix s
    packets: int
    bytes: int
    lost: int
    reason: str | None


def recording_name(link: str, started: float) -> str:
    """The file name of a session of ``link`` started at ``started`` (Unix s): ``<UTC>_<link>.tlog``,
    the link's characters other than letters, digits, ``.`` and ``-`` replaced by ``_``."""
    stamp = datetime.fromtimestamp(started, UTC).strftime("%Y%m%dT%H%M%SZ")
    return f"{stamp}_{re.sub(r'[^A-Za-z0-9.-]+', '_', link).strip('_')}.tlog"


class TlogRecorder:
    """One link session's .tlog (module docstring). ``packet`` is for one thread (the link's); ``status``
    and ``close`` for any."""

    def __init__(self, path: Path, settings: RecorderSettings = RecorderSettings(),
                 clock: Callable[[], float] = time.time, on_closed: Callable[[Path], None] | None = None) -> None:
        self.path = path
        self.settings = settings
        self.on_closed = on_closed
        self._marker = path.with_name(path.name + MARKER_SUFFIX)
        self._queue: queue.Queue[bytes] = queue.Queue(settings.max_queued)
        self._closing = threading.Event()
        self._writable = True  # False once a write failed or the disk is nearly full (writer thread)
        self._lock = threading.Lock()  # guards the counters and state below against status readers
        self._state: RecordingState = "recording"
        self._reason: str | None = None
        self._packets = self._bytes = self._lost = 0
        self.started = clock()
        self._thread = threading.Thread(target=self._write_loop, name="tlog-recorder", daemon=True)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._marker.write_text(str(os.getpid()))
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        except OSError as exc:  # the session goes on unrecorded, and says so
            self._fd, self._writable = -1, False
            self._stop(f"cannot create {exc.filename or path}: {exc.strerror or exc}")
            self._remove_marker()
            return
        self._thread.start()

    @classmethod
    def create(cls, directory: Path, link: str, settings: RecorderSettings = RecorderSettings(),
               on_closed: Callable[[Path], None] | None = None) -> TlogRecorder:
        """A new recording of ``link`` in ``directory`` (created if needed), named by :func:`recording_name`
        (``-2``, ``-3``, ... when a session of the same second exists); "stopped" with the reason when it
        cannot be created. ``on_closed(path)`` is called when a recording that holds packets is closed."""
        name = recording_name(link, time.time())
        path, n = directory / name, 1
        while path.exists():
            n += 1
            path = directory / name.replace(".tlog", f"-{n}.tlog")
        return cls(path, settings, on_closed=on_closed)

    # ------------------------------------------------------------------ the link's side
    def packet(self, data: bytes, unix_time: float) -> None:
        """Record one MAVLink packet received or sent at ``unix_time`` (s); never blocks."""
        if self._state != "recording":
            self._count_lost()
            return
        try:
            self._queue.put_nowait(_TIMESTAMP.pack(int(unix_time * 1e6)) + data)
        except queue.Full:
            self._stop(f"the disk fell behind the link: {self.settings.max_queued} packets were waiting")
            self._count_lost()

    @property
    def status(self) -> RecordingStatus:
        """The recording's state and counters (any thread)."""
        with self._lock:
            return RecordingStatus(self._state, str(self.path), self.started, self._packets, self._bytes,
                                   self._lost, self._reason)

    def close(self, timeout: float = 5.0) -> None:
        """Write what is queued, fsync, close the file, remove its marker, then hand it to ``on_closed`` when it
        holds packets. Idempotent."""
        self._closing.set()  # the writer drains the queue once more, then ends
        if self._thread.is_alive():
            self._thread.join(timeout)
        with self._lock:
            if self._state == "recording":  # a stopped one stays "stopped", its reason shown
                self._state = "closed"
        if self._fd < 0:
            return
        os.close(self._fd)
        self._fd = -1
        self._remove_marker()
        if self.on_closed is not None and self._packets:
            self.on_closed(self.path)

    def _remove_marker(self) -> None:
        with contextlib.suppress(OSError):
            self._marker.unlink(missing_ok=True)

    # ------------------------------------------------------------------ the writer thread
    def _write_loop(self) -> None:
        """Every ``flush_interval`` s (and at close): everything queued, in one write."""
        while True:
            closing = self._closing.wait(self.settings.flush_interval)
            batch = []
            for _ in range(self._queue.qsize()):  # what is queued now: a busy link cannot keep it draining
                batch.append(self._queue.get_nowait())  # this thread alone takes from the queue
            if batch and self._writable:
                self._write(batch)
            elif batch:
                self._count_lost(len(batch))
            if closing:
                return

    def _write(self, batch: list[bytes]) -> None:
        """One ``write`` of whole records, then fsync; any failure, or too little free space, stops it."""
        try:
            free = shutil.disk_usage(self.path.parent).free
            if free < self.settings.min_free_bytes:
                self._writable = False
                self._stop(f"the disk is nearly full: {free / 2**20:.0f} MiB free, below the "
                           f"{self.settings.min_free_bytes / 2**20:.0f} MiB kept free")
                self._count_lost(len(batch))
                return
            data = b"".join(batch)
            view = memoryview(data)
            while view:
                view = view[os.write(self._fd, view):]
            os.fsync(self._fd)
        except OSError as exc:
            self._writable = False
            self._stop(f"writing {self.path.name} failed: {exc.strerror or exc}")
            self._count_lost(len(batch))
            return
        with self._lock:
            self._packets += len(batch)
            self._bytes += len(data)

    def _stop(self, reason: str) -> None:
        with self._lock:
            if self._state != "recording":
                return
            self._state, self._reason = "stopped", reason
        log.warning("recording %s stopped: %s", self.path, reason)

    def _count_lost(self, n: int = 1) -> None:
        with self._lock:
            self._lost += n


def recover_recordings(directory: Path) -> list[Path]:
    """The recordings a crash left open in ``directory`` (their writer process is gone), each cut after its
    last whole packet and its marker removed; recordings still being written by a live process are left."""
    recovered = []
    for marker in sorted(directory.glob(f"*.tlog{MARKER_SUFFIX}")):
        path = marker.with_name(marker.name.removesuffix(MARKER_SUFFIX))
        if recording_open(path):
            continue
        if path.exists():
            whole = complete_length(path)
            if whole < path.stat().st_size:
                log.warning("recording %s was torn by a crash: cut to its %d bytes of whole packets", path, whole)
                os.truncate(path, whole)
            recovered.append(path)
            log.info("recording %s left open by a crash: recovered", path)
        marker.unlink(missing_ok=True)
    return recovered


def complete_length(path: Path) -> int:
    """Bytes of the .tlog at ``path`` up to the end of its last whole packet (0 without any)."""
    frames = read_tlog(path)
    good = (frames.kind != KIND_BAD).nonzero()[0]  # a torn packet frames as bad data
    return int(frames.end[good[-1]]) if good.size else 0


def recording_open(path: Path) -> bool:
    """Whether the recording at ``path`` is being written: its marker names a process that is alive."""
    try:
        pid = int(path.with_name(path.name + MARKER_SUFFIX).read_text().strip() or 0)
    except (OSError, ValueError):
        return False
    return pid > 0 and process_running(pid)


__all__ = ["MARKER_SUFFIX", "RecorderSettings", "RecordingStatus", "TlogRecorder", "complete_length",
           "recording_name", "recording_open", "recover_recordings"]
