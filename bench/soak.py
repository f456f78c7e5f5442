"""Soak (issue 10): ``wingbeat demo`` for ``SOAK_MINUTES`` minutes with clients attached; memory and lag growth.

The demo (server + built-in simulated vehicle over MAVLink UDP, real time) runs as its own process on a free
port; this process attaches ``WS_CLIENTS`` WebSocket clients to ``/ws/telemetry`` (reading every frame) and
polls ``GET /api/state`` at ``POLL_HZ``. Every ``SAMPLE_S`` s it records the server's RSS (/proc) and, over
the frames of that interval, the median frame age (the client's receive time minus the frame's ``time``,
the server's wall clock when it built the frame: one machine, one clock) and the median lag of the vehicle
time shown (wall time minus the estimated state's ``vehicle.ours.t``, relative to its first value: it grows
when ingestion falls behind the vehicle). Prints the table, writes a PNG plot (``SOAK_PLOT``, default in
the temp directory) and says whether RSS or lag grew beyond ``RSS_GROWTH_MIB`` / ``LAG_GROWTH_S`` between
the first sample after ``SETTLE_S`` and the last. Run: ``SOAK_MINUTES=3 .venv/bin/python -m bench soak``
(``make soak``).
"""

from __future__ import annotations

import asyncio
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import websockets

from bench import free_port, stop_process

SAMPLE_S = 10.0  # s between samples
WS_CLIENTS = 3
POLL_HZ = 2.0  # REST polls of /api/state per second
SETTLE_S = 60.0  # s after the first frame before the baseline sample (warm-up allocations, the flight's take-off)
RSS_GROWTH_MIB = 50.0  # growth of the server's RSS from the baseline to the end that counts as a leak
LAG_GROWTH_S = 1.0  # growth of the vehicle-time lag from the baseline to the end that counts as falling behind
START_TIMEOUT_S = 300.0  # s for the demo to compile the estimators and stream its first state


@dataclass
class Interval:
    """What the clients saw since the last sample."""

    ages: list[float] = field(default_factory=list)  # s: frame receive time - frame time
    lags: list[float] = field(default_factory=list)  # s: receive wall time - vehicle time shown
    polls: int = 0
    poll_errors: int = 0


@dataclass(frozen=True)
class Sample:
    """One row of the table."""

    elapsed_s: float
    rss_mib: float
    frames: int
    age_ms: float
    lag_s: float  # relative to the first sample's
    polls: int
    poll_errors: int


def rss_mib(pid: int) -> float:
    """Resident memory of process ``pid`` (MiB)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


async def websocket_client(url: str, interval: list[Interval]) -> None:
    """Read every telemetry frame, recording its age and the lag of the vehicle time it shows."""
    async with websockets.connect(url, max_size=None) as ws:
        async for message in ws:
            now = time.time()
            frame = json.loads(message)
            ours = (frame.get("vehicle") or {}).get("ours")
            if "time" in frame:
                interval[0].ages.append(now - frame["time"])
            if ours is not None:
                interval[0].lags.append(now - ours["t"])


async def poller(base: str, interval: list[Interval]) -> None:
    """GET /api/state at POLL_HZ (a dashboard's REST use), counting failures."""
    async with httpx.AsyncClient(base_url=base, timeout=10.0) as client:
        while True:
            try:
                ok = (await client.get("/api/state")).status_code == 200
            except httpx.HTTPError:
                ok = False
            interval[0].polls += 1
            interval[0].poll_errors += not ok
            await asyncio.sleep(1.0 / POLL_HZ)


async def wait_for_state(base: str, proc: subprocess.Popen) -> None:
    """Until the demo serves an estimated state (it compiles the estimators first)."""
    deadline = time.monotonic() + START_TIMEOUT_S
    async with httpx.AsyncClient(base_url=base, timeout=5.0) as client:
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise RuntimeError(f"the demo exited with status {proc.returncode}")
            try:
                state = (await client.get("/api/state")).json()
                if isinstance(state, dict) and (state.get("vehicle") or {}).get("ours") is not None:
                    return
            except (httpx.HTTPError, ValueError):
                pass
            await asyncio.sleep(0.5)
    raise RuntimeError(f"the demo streamed no state within {START_TIMEOUT_S} s")


async def soak(minutes: float, proc: subprocess.Popen, port: int) -> list[Sample]:
    base = f"http://127.0.0.1:{port}"
    await wait_for_state(base, proc)
    interval = [Interval()]
    tasks = [asyncio.create_task(websocket_client(f"ws://127.0.0.1:{port}/ws/telemetry", interval))
             for _ in range(WS_CLIENTS)] + [asyncio.create_task(poller(base, interval))]
    samples: list[Sample] = []
    start, lag0 = time.monotonic(), None
    try:
        while time.monotonic() - start < minutes * 60.0:
            await asyncio.sleep(SAMPLE_S)
            for task in tasks:
                if task.done():
                    task.result()  # a client's failure ends the soak with its error
            seen, interval[0] = interval[0], Interval()
            lag = statistics.median(seen.lags) if seen.lags else float("nan")
            lag0 = lag if lag0 is None else lag0
            samples.append(Sample(time.monotonic() - start, rss_mib(proc.pid), len(seen.ages) // WS_CLIENTS,
                                  1e3 * statistics.median(seen.ages) if seen.ages else float("nan"), lag - lag0,
                                  seen.polls, seen.poll_errors))
            print(format_row(samples[-1]), flush=True)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    return samples


HEADER = f"{'t (s)':>7} {'RSS (MiB)':>10} {'frames/client':>14} {'frame age (ms)':>15} {'lag (s)':>8} " \
         f"{'polls':>6} {'poll errors':>12}"


def format_row(s: Sample) -> str:
    return (f"{s.elapsed_s:7.0f} {s.rss_mib:10.1f} {s.frames:14d} {s.age_ms:15.1f} {s.lag_s:8.3f} {s.polls:6d} "
            f"{s.poll_errors:12d}")


def plot(samples: list[Sample], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [s.elapsed_s / 60.0 for s in samples]
    fig, (ax_rss, ax_lag) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    ax_rss.plot(t, [s.rss_mib for s in samples], marker=".")
    ax_rss.set_ylabel("server RSS (MiB)")
    ax_lag.plot(t, [s.lag_s for s in samples], marker=".", label="vehicle-time lag growth (s)")
    ax_lag.plot(t, [s.age_ms / 1e3 for s in samples], marker=".", label="median frame age (s)")
    ax_lag.set_xlabel("minutes")
    ax_lag.legend()
    fig.suptitle(f"wingbeat demo soak: {WS_CLIENTS} WebSocket clients, /api/state at {POLL_HZ:g} Hz")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def verdict(samples: list[Sample]) -> list[str]:
    """Lines saying whether RSS or lag grew beyond the thresholds (baseline: the first sample after SETTLE_S)."""
    base = next((s for s in samples if s.elapsed_s >= SETTLE_S), samples[0])
    end = samples[-1]
    rss, lag = end.rss_mib - base.rss_mib, end.lag_s - base.lag_s
    return [f"RSS {base.rss_mib:.1f} -> {end.rss_mib:.1f} MiB (t {base.elapsed_s:.0f} -> {end.elapsed_s:.0f} s): "
            f"{rss:+.1f} MiB, {'GREW beyond' if rss > RSS_GROWTH_MIB else 'within'} {RSS_GROWTH_MIB:g} MiB",
            f"lag {lag:+.3f} s over the same span: {'GREW beyond' if lag > LAG_GROWTH_S else 'within'} "
            f"{LAG_GROWTH_S:g} s; poll errors {sum(s.poll_errors for s in samples)}"]


def run() -> None:
    minutes = float(os.environ.get("SOAK_MINUTES", "10"))
    path = Path(os.environ.get("SOAK_PLOT", Path(tempfile.gettempdir()) / "wingbeat-soak.png"))
    port = free_port()
    wingbeat = Path(sys.executable).with_name("wingbeat")
    print(f"soak: wingbeat demo on 127.0.0.1:{port} for {minutes:g} min, {WS_CLIENTS} WebSocket clients, "
          f"/api/state at {POLL_HZ:g} Hz, a sample every {SAMPLE_S:g} s", flush=True)
    proc = subprocess.Popen([str(wingbeat), "demo", "--port", str(port)], stdout=subprocess.DEVNULL)
    try:
        print(HEADER, flush=True)
        samples = asyncio.run(soak(minutes, proc, port))
    finally:
        stop_process(proc)
    plot(samples, path)
    for line in verdict(samples):
        print(line)
    print(f"plot: {path}")
