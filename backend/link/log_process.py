"""Reading a flight log in a child process that can be stopped for certain, under a memory limit.

    flight = read_log_isolated(path, progress, stop=lambda: replay_stopping, limits=ReadLimits(),
                               memory=4 * 2**30)

:func:`read_log_isolated` runs :func:`backend.link.logs.read_log` (the same reader as ``wingbeat analyze``,
with the same :class:`~backend.link.logs.ReadLimits`) in a child process and returns the FlightLog the
child sends back over a pipe. The child is forked by multiprocessing's "forkserver" (a clean process that
has imported the readers once, never the multi-threaded station itself); its address space is limited
(RLIMIT_AS, ``memory`` bytes, default half the machine's memory), so a log that needs more fails there
(MemoryError, or the kernel ends it) and the caller gets a LogError saying so while its own memory holds
only the answer. The child's progress comes back over the pipe to ``progress``, called on the caller's
thread.

``stop()`` is asked every ``POLL_S`` s: once it is true the child is killed (SIGKILL, whatever it is doing:
inflating, framing, decoding), joined, the temporary files it left are removed
(:func:`backend.link.scratch.remove_stale`) and :class:`LogReadStopped` is raised. The child is also killed
by the kernel when its forkserver ends (PR_SET_PDEATHSIG), which happens when the station ends, so a
station killed mid-read leaves no reader running.
"""

from __future__ import annotations

import ctypes
import errno
import multiprocessing
import multiprocessing.forkserver
import os
import resource
import signal
from collections.abc import Callable
from multiprocessing.connection import Connection, wait
from pathlib import Path

from backend.link.logs import MIB, FlightLog, LogError, Progress, ReadLimits, read_log
from backend.link.scratch import remove_stale

POLL_S = 0.1  # s between two looks at stop() while the child reads
KILL_WAIT_S = 10.0  # s to wait for a killed child to be reaped
PR_SET_PDEATHSIG = 1  # prctl(2) option
PRELOAD = ["backend.link.log_reader_preload"]  # imported (and warmed) once by the forkserver, not by every child
PROGRESS, DONE, FAILED = "progress", "done", "failed"

LogReader = Callable[[Path, Progress | None, Callable[[], bool] | None], FlightLog]
"""(path, progress, stop) -> the FlightLog: :func:`read_log_isolated` or a binding of it to settings."""


class LogReadStopped(Exception):
    """The read was abandoned because ``stop()`` became true; its child process is gone."""


def default_memory_limit() -> int:
    """Bytes of address space a reader child may use when none is given: half the machine's memory."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2


def _child(conn: Connection, path: Path, limits: ReadLimits, memory: int) -> None:
    """The child's work: limit itself, read, send (PROGRESS, fraction)..., then (DONE, FlightLog) or
    (FAILED, text). Only the soft limit is lowered: once out of memory (the reader's data freed by then), the
    child lifts it again to send its answer."""
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (memory, hard))
    answer: tuple[str, object]
    try:
        answer = DONE, read_log(path, lambda fraction: conn.send((PROGRESS, fraction)), limits=limits)
    except Exception as exc:
        answer = FAILED, _failure(path, exc, memory)
    try:
        conn.send(answer)
    except MemoryError:  # a FlightLog too large to pickle within the limit
        resource.setrlimit(resource.RLIMIT_AS, (hard, hard))
        conn.send((FAILED, f"{path}: refused: its flight log does not fit the {memory / MIB:.0f} MiB of memory a "
                           "log reader may use"))
    finally:
        conn.close()


def _failure(path: Path, exc: Exception, memory: int) -> str:
    """The text of a failed read: the LogError's; the memory limit's; else the reader's unexpected error (on a
    damaged file, the file's fault too)."""
    if isinstance(exc, LogError):
        return str(exc)
    if isinstance(exc, MemoryError) or (isinstance(exc, OSError) and exc.errno == errno.ENOMEM):
        return f"{path}: refused: reading it needs more than the {memory / MIB:.0f} MiB of memory a log reader may use"
    return f"{path}: {type(exc).__name__}: {exc}"


def _end(process: multiprocessing.process.BaseProcess) -> None:
    """Kill the child if it still runs, and reap it."""
    if process.is_alive():
        process.kill()
    process.join(KILL_WAIT_S)


def _context() -> multiprocessing.context.ForkServerContext:
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(PRELOAD)
    return context


def start_reader_server() -> None:
    """Start the forkserver the reader children come from now (it imports and warms the readers, seconds on a
    loaded machine), so that the first log opened does not wait for it. Optional: the first read starts it."""
    _context()
    multiprocessing.forkserver.ensure_running()


def read_log_isolated(path: Path, progress: Progress | None = None, stop: Callable[[], bool] | None = None,
                      limits: ReadLimits | None = None, memory: int | None = None) -> FlightLog:
    """``read_log(path, progress, limits=limits)`` in a child process of at most ``memory`` bytes of address
    space (module docstring). Raises LogError as read_log does, and when the child runs out of memory or
    dies; LogReadStopped when ``stop()`` became true (the child is killed then)."""
    limits = ReadLimits() if limits is None else limits
    memory = default_memory_limit() if memory is None else memory
    context = _context()
    receiver, sender = context.Pipe(duplex=False)
    child = context.Process(target=_child, args=(sender, Path(path), limits, memory), name="wingbeat-log-reader",
                            daemon=True)
    child.start()
    sender.close()
    try:
        while True:
            if stop is not None and stop():
                raise LogReadStopped(f"{path}: reading stopped")
            wait([receiver, child.sentinel], POLL_S)
            if receiver.poll():
                try:
                    kind, value = receiver.recv()
                except EOFError:
                    kind, value = FAILED, None
            elif not child.is_alive():
                kind, value = FAILED, None
            else:
                continue
            if kind == PROGRESS:
                if progress is not None:
                    progress(value)
            elif kind == DONE:
                return value
            else:
                child.join(KILL_WAIT_S)  # (for its exit code)
                raise LogError(value or f"{path}: the log reader ended without an answer (exit code "
                                        f"{child.exitcode}; over its {memory / MIB:.0f} MiB memory limit?)")
    finally:
        _end(child)
        receiver.close()
        remove_stale(limits.temp_dir)


__all__ = ["LogReadStopped", "LogReader", "default_memory_limit", "read_log_isolated", "start_reader_server"]
