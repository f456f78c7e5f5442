"""Hostile logs get bounded work (issue 10, section 2): each test is an attack a log file makes on the
station - a gzip bomb uploaded to a real server, a log that takes long to parse replaced (by another open,
an upload, a link, a disconnect) while it is parsed, a reader that runs out of memory, the temporary
files a killed station leaves behind - against real files, real processes and a real uvicorn server."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import zlib
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from backend.config import Settings
from backend.link.log_process import LogReadStopped, read_log_isolated
from backend.link.logs import LogError, ReadLimits, read_log
from backend.link.replay import LogReplay
from backend.link.scratch import remove_stale, scratch_path
from tests.backend.test_replay import write_tlog
from tests.backend.test_replay_api import flight_messages
from tests.backend.test_web_security import FakeLink, RealServer

TOKEN = "s3cret-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
OCTETS = {**AUTH, "Content-Type": "application/octet-stream"}
LINK = "udpin:127.0.0.1:0"
MIB = 2**20
BOMB_MIB = 400  # zeros, gzipped: ~400 KiB (the 398 KiB .tlog.gz expanded to 401 MiB)
SLOW_MIB = 128  # zeros after a valid tlog: framing them takes >= 15 s on the development machine
REFUSE_WITHIN = 30.0  # s for the bomb's refusal (measured 0.3-4 s: the README's figure), ~10x margin
GONE_WITHIN = 10.0  # s for a killed reader to be gone (measured < 0.2 s)
SERVER_GROWTH_MIB = 100  # most the server's peak resident memory may grow while it refuses the bomb
READER_MEMORY_MIB = 4096  # the readers' address-space limit in these servers (the slow log needs ~1.2 GiB)


# --------------------------------------------------------------------------- hostile files
def write_bomb(path: Path, mib: int = BOMB_MIB) -> Path:
    """``mib`` MiB of zeros as a .gz (1 MiB at a time: the test's own memory stays small)."""
    deflate, zeros = zlib.compressobj(9, zlib.DEFLATED, zlib.MAX_WBITS | 16), bytes(MIB)
    with path.open("wb") as f:
        for _ in range(mib):
            f.write(deflate.compress(zeros))
        f.write(deflate.flush())
    return path


def write_slow_log(path: Path) -> Path:
    """A real tlog (a vehicle, IMU data) followed by SLOW_MIB MiB of zeros (sparse on disk), each of which the
    framer reads as bad data: valid at its start, long to parse."""
    write_tlog(path, flight_messages())
    with path.open("r+b") as f:
        f.truncate(path.stat().st_size + SLOW_MIB * MIB)
    return path


@pytest.fixture(scope="module")
def bomb(tmp_path_factory) -> Path:
    return write_bomb(tmp_path_factory.mktemp("bomb") / "bomb.tlog.gz")


# --------------------------------------------------------------------------- processes
def _ppid(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rpartition(")")[2].split()[1])


def _children(pid: int) -> set[int]:
    return {int(p) for p in os.listdir("/proc") if p.isdigit() and _ppid(int(p)) == pid}


def readers() -> set[int]:
    """Pids of the log reader processes running for this process (children of its forkserver)."""
    forkservers = {p for p in _children(os.getpid())
                   if b"forkserver" in Path(f"/proc/{p}/cmdline").read_bytes()}
    return {child for server in forkservers for child in _children(server)}


def wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"not within {timeout} s: {what}"
        time.sleep(0.02)


def dead_pid() -> int:
    """The pid of a process that has ended."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def temp_files(directory: Path) -> list[Path]:
    """The files in ``directory`` (none when it does not exist)."""
    return list(directory.iterdir()) if directory.is_dir() else []


def peak_rss_mib() -> float:
    """This process's peak resident memory (VmHWM), MiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmHWM in /proc/self/status")


# --------------------------------------------------------------------------- a real server
@pytest.fixture
def station(tmp_path) -> Iterator[tuple[RealServer, httpx.Client, Settings]]:
    """A real uvicorn server with a live (fake) link, a log directory holding a real log and one that is
    slow to parse, its own temporary directory and reader memory limit; an HTTP client for it."""
    logs = tmp_path / "logs"
    logs.mkdir()
    write_tlog(logs / "flight.tlog", flight_messages())
    write_slow_log(logs / "slow.tlog")
    settings = Settings(link=LINK, log_dir=logs, temp_dir=tmp_path / "tmp", token=TOKEN, allowed_hosts=(),
                        log_memory_mb=READER_MEMORY_MIB)
    with RealServer(settings) as server, httpx.Client(base_url=f"http://127.0.0.1:{server.port}", headers=AUTH,
                                                        timeout=120.0) as client:
        yield server, client, settings


def live_link_untouched(server: RealServer) -> bool:
    sources = server.app.state.sources
    return sources.kind == "link" and isinstance(sources.source, FakeLink) and not sources.source.stopped


# --------------------------------------------------------------------------- the gzip bomb
def test_a_gzip_bomb_uploaded_is_refused_within_seconds_in_bounded_memory_leaving_no_file(station, bomb):
    server, client, settings = station
    Path("/proc/self/clear_refs").write_text("5")  # VmHWM := VmRSS: the peak from here on
    before = peak_rss_mib()
    start = time.monotonic()
    r = client.post("/api/replay/upload", params={"name": "bomb.tlog.gz"}, content=bomb.read_bytes(),
                    headers=OCTETS)
    took = time.monotonic() - start
    assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json"
    assert "gzip bomb" in r.json()["detail"] and f"100 times its {bomb.stat().st_size} bytes" in r.json()["detail"]
    assert took < REFUSE_WITHIN
    assert peak_rss_mib() - before < SERVER_GROWTH_MIB
    assert live_link_untouched(server)  # refused before it replaced anything
    assert sorted(p.name for p in settings.log_dir.iterdir()) == ["flight.tlog", "slow.tlog"]  # not kept
    assert not temp_files(settings.temp_dir)  # nor its decompressed part
    wait_for(lambda: not readers(), GONE_WITHIN, "the reader process ended")


def test_a_gzip_bomb_read_in_process_is_refused_as_it_inflates(bomb, tmp_path):
    """``wingbeat analyze`` reads in process: the same caps hold there."""
    limits = ReadLimits(temp_dir=tmp_path / "tmp")
    with pytest.raises(LogError, match="a gzip bomb"):
        read_log(bomb, limits=limits)
    assert not temp_files(limits.temp_dir)
    with pytest.raises(LogError, match="the limit of 1 MiB decompressed"):
        read_log(bomb, limits=ReadLimits(max_unpacked=MIB, temp_dir=limits.temp_dir))
    with pytest.raises(LogError, match="the disk of .* can hold leaving"):  # a margin larger than any disk
        read_log(bomb, limits=ReadLimits(disk_margin=2**62, temp_dir=limits.temp_dir))
    assert not temp_files(limits.temp_dir)


def test_a_tlog_of_zeros_is_refused_at_once(tmp_path):
    path = tmp_path / "zeros.tlog"
    with path.open("wb") as f:
        f.truncate(SLOW_MIB * MIB)
    with pytest.raises(LogError, match="no valid MAVLink message in its first 1048576 bytes"):
        read_log(path)


# --------------------------------------------------------------------------- replace during parse
def open_slow_log_in_background(client: httpx.Client) -> tuple[threading.Thread, list]:
    """POST /api/replay slow.tlog on a thread; returns it and the list its response lands in, once the reader
    process parsing it runs."""
    answers: list = []
    thread = threading.Thread(target=lambda: answers.append(client.post("/api/replay", json={"name": "slow.tlog"})),
                              daemon=True)
    thread.start()
    wait_for(lambda: readers(), GONE_WITHIN, "a reader process started")
    return thread, answers


REPLACERS = {  # (client, log_dir) -> the response of a request that replaces the source
    "open": lambda c, _logs: c.post("/api/replay", json={"name": "flight.tlog", "paused": True}),
    "upload": lambda c, logs: c.post("/api/replay/upload", params={"name": "up.tlog"},
                                     content=(logs / "flight.tlog").read_bytes(), headers=OCTETS),
    "link": lambda c, _logs: c.post("/api/links", json={"url": LINK}),
    "disconnect": lambda c, _logs: c.delete("/api/links"),
}


@pytest.mark.parametrize("replacer", REPLACERS)
def test_replacing_the_source_while_a_log_is_parsed_kills_its_reader(station, replacer):
    server, client, settings = station
    thread, answers = open_slow_log_in_background(client)
    parsing = readers()
    r = REPLACERS[replacer](client, settings.log_dir)
    assert r.status_code in (200, 201), r.text
    wait_for(lambda: not parsing & readers(), GONE_WITHIN, "the slow log's reader was killed")
    thread.join(GONE_WITHIN)
    assert not thread.is_alive()
    assert answers[0].status_code == 409 and "another source was chosen" in answers[0].json()["detail"]
    sources = server.app.state.sources
    expected = {"open": ("log", "flight.tlog"), "upload": ("log", "up.tlog"), "link": ("link", LINK),
                "disconnect": (None, None)}[replacer]
    kind, target = expected
    assert sources.kind == kind and (target is None or sources.target.endswith(target))
    assert not temp_files(settings.temp_dir)


def test_stopping_a_replay_while_it_reads_kills_its_reader_and_ends_its_thread(tmp_path):
    replay = LogReplay(write_slow_log(tmp_path / "slow.tlog"), lambda record: None)
    replay.start(background=True)
    wait_for(lambda: readers(), GONE_WITHIN, "a reader process started")
    parsing = readers()
    replay.stop(timeout=GONE_WITHIN)  # raises if its thread is still alive then
    assert not parsing & readers()
    assert replay.status.state == "loading" and replay.flight is None


def test_a_reader_killed_with_its_log_decompressed_leaves_no_temporary_file(tmp_path):
    slow = write_slow_log(tmp_path / "slow.tlog")
    packed = tmp_path / "slow.tlog.gz"
    deflate = zlib.compressobj(9, zlib.DEFLATED, zlib.MAX_WBITS | 16)
    with slow.open("rb") as src, packed.open("wb") as dst:
        while block := src.read(MIB):
            dst.write(deflate.compress(block))
        dst.write(deflate.flush())
    limits = ReadLimits(max_ratio=10_000.0, temp_dir=tmp_path / "tmp")  # zeros: far over the default ratio
    with pytest.raises(LogReadStopped):  # stopped once the decompressed file is there, while it is framed
        read_log_isolated(packed, stop=lambda: bool(temp_files(limits.temp_dir)), limits=limits)
    assert not temp_files(limits.temp_dir)


def test_a_reader_over_its_memory_limit_is_a_clear_error(tmp_path):
    path = tmp_path / "flight.tlog"
    write_tlog(path, flight_messages())
    with pytest.raises(LogError, match="needs more than the 64 MiB of memory a log reader may use"):
        read_log_isolated(path, memory=64 * MIB)
    assert read_log_isolated(path).sensors.imu_t.size > 0  # the next reader has its own limit


# --------------------------------------------------------------------------- stale files of a dead station
def test_stale_temporary_and_partial_files_are_removed_at_start(tmp_path):
    logs, temp = tmp_path / "logs", tmp_path / "tmp"
    logs.mkdir()
    temp.mkdir()
    gone = dead_pid()
    stale = [temp / f"wingbeat-{gone}-0123456789abcdef.tlog", logs / f".wingbeat-{gone}-0123456789abcdef.part"]
    kept = [scratch_path(temp, ".bin"), scratch_path(logs, ".part", hidden=True),  # a live process's (this one)
            logs / "flight.tlog", temp / "notes.txt"]  # not the station's
    for path in stale + kept:
        path.write_bytes(b"x" * 1000)
    settings = Settings(log_dir=logs, temp_dir=temp, token=TOKEN, allowed_hosts=())
    with RealServer(settings):
        assert not any(p.exists() for p in stale) and all(p.exists() for p in kept)
    assert remove_stale(tmp_path / "missing") == []


def test_a_gzip_bomb_given_at_start_leaves_the_station_running_without_a_source(bomb, tmp_path):
    settings = Settings(log=bomb, temp_dir=tmp_path / "tmp", token=TOKEN, allowed_hosts=())
    with RealServer(settings) as server:
        assert server.app.state.sources.source is None and not temp_files(settings.temp_dir)
