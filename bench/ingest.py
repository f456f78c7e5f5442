"""Ingestion throughput and latency (issue 3), loopback only (127.0.0.1), bounded in time (< 3 min).

1. Throughput: MAVLink messages/s decoded and estimated (LiveLink + Ingest with the pipeline) live over
   UDP from SimVehicle (as fast as possible, and paced at 20x), and a log replayed as fast as possible
   (LogReplay at speed inf + Ingest) on the SITL tlog, against pymavlink's own reading speed of the same
   log (``mavlink_connection(path)`` + ``recv_match`` loop) measured in the same run.
2. Latency at ~500 messages/s: create_app under uvicorn (a thread, free port) with a udpin link; a
   pacing thread drives SimVehicle one IMU tick at a time and records the wall time each tick's datagrams
   were sent (loopback: arrival follows within microseconds); a WebSocket client reads ``vehicle.ours.t``
   (the state's IMU time) from each frame. Two figures, p50/p99, both upper bounds (they include the
   client's receive and JSON decode):
   - frame age (the issue's "datagram arriving -> WebSocket frame leaving"): for every frame, its arrival
     minus the sending of the newest datagram it shows - how stale the state a browser sees is;
   - display wait: for every IMU tick, the arrival of the first frame that shows it minus its sending -
     this adds the wait for the next frame, so the frame period (40 ms at 25 Hz) bounds it from below.
   Run at the default 25 Hz frame rate, 50 and 100 Hz.
3. Load: 1 (the anchor) and 20 WebSocket clients at 50 Hz while SimVehicle streams 2,000 messages/s for
   25 s; the ingest lag (wall s the latest estimated state is behind the sender's clock), the link
   socket's receive queue (bytes) and kernel drops (/proc/net/udp) at the start vs the end: must not grow.
The server, its link and ingest run in this process; the WebSocket clients and (in 1 and 3) the
SimVehicle sender run in spawned child processes, as they would on other machines; the machine has 2
cores, so the figures are noisy. Run: ``.venv/bin/python -m bench ingest``.
"""

from __future__ import annotations

import asyncio
import json
import math
import multiprocessing
import socket
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from bench import shared_data

SIM_DURATION = 240.0  # s of simulated flight streamed by the live parts
PACED_SPEED = 20.0  # x sim time of the paced throughput run
PACED_WALL = 5.0  # s
LATENCY_RATE = 500.0  # messages/s of the latency run
LATENCY_WALL = 8.0  # s measured (after WARMUP_WALL)
LATENCY_WS_HZ = (25.0, 50.0, 100.0)  # frame rates tried (25: the server default)
WARMUP_WALL = 2.0  # s
LOAD_RATE = 2000.0  # messages/s of the load run
LOAD_CLIENTS = (1, 20)  # WebSocket clients of the load runs (1: the anchor)
LOAD_WS_HZ = 50.0
LOAD_WALL = 25.0  # s
CLIENT_START_WALL = 10.0  # s allowed for the client process to start and connect
LOAD_WINDOW = 5.0  # s averaged at the start and at the end of the load run
LAG_SLACK_MS = 10.0  # the lag "grows" when its end exceeds twice its start plus this, or the kernel drops


def sim_message_rate() -> float:
    """MAVLink messages per sim second the vehicle streams at its default rates."""
    from backend.sim.vehicle import DEFAULT_RATES

    return float(sum(DEFAULT_RATES.values()))


def percentile_ms(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q) * 1e3) if values else math.nan


# --------------------------------------------------------------------------- 1. throughput
def pymavlink_rate(path: Path) -> tuple[int, float]:
    """(messages, messages/s) of pymavlink reading the log with a recv_match loop (the anchor)."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path))
    n, start = 0, time.perf_counter()
    while conn.recv_match() is not None:
        n += 1
    elapsed = time.perf_counter() - start
    conn.close()
    return n, n / elapsed


def replay_rate(path: Path) -> dict:
    """LogReplay (speed inf) + Ingest: read seconds, records emitted and their rate."""
    from backend.ingest import Ingest
    from backend.link.replay import LogReplay
    from backend.store import StateStore

    ingest = Ingest(StateStore())
    replay = LogReplay(path, ingest.on_record, speed=math.inf, on_seek=lambda _t: ingest.reset())
    start = time.perf_counter()
    replay.start()
    loaded = time.perf_counter()
    if not replay.wait_finished(120.0):
        replay.stop()
        raise RuntimeError("the replay did not finish within 120 s")
    done = time.perf_counter()
    status = replay.status
    replay.stop()
    return {"read_s": loaded - start, "emit_s": done - loaded, "total_s": done - start,
            "records": status.emitted, "errors": ingest.errors + status.callback_errors}


def sender_process(flight, port: int, speed: float, wall_limit: float) -> dict:
    """SimVehicle streaming ``flight`` to udpout 127.0.0.1:``port`` at ``speed`` for at most
    ``wall_limit`` s, run in a child process (spawned) so the sender does not share the receiver's GIL.
    Returns sent (messages) and progress [(time.monotonic s, sim time s)] every 0.1 s."""
    from backend.sim.vehicle import SimVehicle, VehicleSettings

    progress = []
    with SimVehicle(flight, f"udpout:127.0.0.1:{port}", VehicleSettings(speed=speed)) as vehicle:
        vehicle.start()
        wall0 = time.monotonic()
        while not vehicle.finished and time.monotonic() < wall0 + wall_limit:
            progress.append((time.monotonic(), vehicle.sim_time))
            time.sleep(0.1)
        vehicle.stop()
        progress.append((time.monotonic(), vehicle.sim_time))
        sent = sum(vehicle.sent.values())
    return {"sent": sent, "progress": progress}


def spawn_pool(workers: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))


def live_rate(flight, speed: float, wall_limit: float) -> dict:
    """SimVehicle (udpout, child process) -> LiveLink (udpin) + Ingest: messages received/s (from the
    first to the last message received), samples estimated/s, loss."""
    from backend.ingest import Ingest
    from backend.link.live import LiveLink
    from backend.store import StateStore

    ingest = Ingest(StateStore())
    with LiveLink("udpin:127.0.0.1:0", ingest.on_record) as link, spawn_pool(1) as pool:
        job = pool.submit(sender_process, flight, link.local_port, speed, wall_limit)
        first = last_change = None
        last = 0
        while True:
            time.sleep(0.02)
            received = link.health.received
            now = time.perf_counter()
            if received != last:
                first = now if first is None else first
                last, last_change = received, now
            if job.done() and (last_change is None or now - last_change > 0.3):
                break
        sent = job.result()["sent"]
        health = link.health
    if first is None:
        raise RuntimeError("no message was received")
    elapsed = last_change - first
    samples = sum(ingest.by_type.get(k, 0) for k in ("ImuSample", "MagSample", "GpsSample", "BaroSample"))
    return {"sent": sent, "received": health.received, "msgs_per_s": health.received / elapsed,
            "samples_per_s": samples / elapsed, "loss": max(0.0, 1.0 - health.received / max(sent, 1)),
            "errors": ingest.errors + health.callback_errors, "wall_s": elapsed}


def throughput(flight) -> None:
    data = shared_data()
    tlog = None if data is None else data / "sitl" / "arduplane_sitl_flight.tlog"
    if tlog is None or not tlog.is_file():
        print("1. throughput: SKIPPED, the SITL tlog is absent (set WINGBEAT_SHARED_DATA to shared/data); "
              "no anchor without it")
        return
    print(f"1. throughput (log {tlog.name}, {tlog.stat().st_size / 1e6:.1f} MB)", flush=True)
    n_log, anchor = pymavlink_rate(tlog)
    replay = replay_rate(tlog)
    fast = live_rate(flight, math.inf, 30.0)
    paced = live_rate(flight, PACED_SPEED, PACED_WALL)
    print(f"{'what':58s} {'msgs/s':>9s} {'samples/s':>10s} {'loss':>6s} {'vs pymavlink':>13s}")
    print(f"{'pymavlink mavlink_connection + recv_match of the log (anchor)':58s} {anchor:9.0f} "
          f"{'-':>10s} {'-':>6s} {1.0:12.2f}x")
    log_rate = n_log / replay["total_s"]
    print(f"{'replay inf + Ingest, whole (read_log + records + pipeline)':58s} {log_rate:9.0f} "
          f"{replay['records'] / replay['total_s']:10.0f} {'-':>6s} {log_rate / anchor:12.2f}x")
    print(f"    read_log {replay['read_s']:.2f} s, then {replay['records']} records estimated in "
          f"{replay['emit_s']:.2f} s ({replay['records'] / replay['emit_s']:.0f} records/s), "
          f"{replay['errors']} errors; log messages {n_log}")
    for name, r in (("live UDP SimVehicle as fast as possible + LiveLink + Ingest", fast),
                    (f"live UDP SimVehicle paced {PACED_SPEED:.0f}x + LiveLink + Ingest", paced)):
        print(f"{name:58s} {r['msgs_per_s']:9.0f} {r['samples_per_s']:10.0f} {r['loss']:6.1%} "
              f"{r['msgs_per_s'] / anchor:12.2f}x")
    print(f"    live: {fast['sent']} / {paced['sent']} sent, {fast['received']} / {paced['received']} received, "
          f"errors {fast['errors']} / {paced['errors']}; msgs/s = received per wall s")


# --------------------------------------------------------------------------- the server
class Server:
    """create_app under uvicorn on a free 127.0.0.1 port in a thread, with a udpin link on a free port."""

    def __init__(self, ws_rate_hz: float) -> None:
        import uvicorn

        from backend.app import create_app
        from backend.config import Settings

        self.app = create_app(Settings(link="udpin:127.0.0.1:0", ws_rate_hz=ws_rate_hz))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        config = uvicorn.Config(self.app, log_level="warning", lifespan="on", ws="websockets-sansio")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)

    def __enter__(self) -> Server:
        self.thread.start()
        deadline = time.monotonic() + 20.0
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(10.0)
        self.sock.close()

    @property
    def link(self):
        return self.app.state.sources.source

    @property
    def udp_port(self) -> int:
        return self.link.local_port

    def wait_clients(self, n: int, job) -> None:
        """Wait until ``n`` WebSocket clients are connected (the client job must still run)."""
        deadline = time.monotonic() + CLIENT_START_WALL
        while self.app.state.hub.clients < n:
            if job.done():
                job.result()  # raises the clients' failure
                raise RuntimeError("the WebSocket clients ended before connecting")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{self.app.state.hub.clients} of {n} WebSocket clients connected "
                                   f"within {CLIENT_START_WALL} s")
            time.sleep(0.02)

    def state_t(self) -> float | None:
        snap = self.app.state.store.snapshot()
        return None if snap is None or snap["ours"] is None else snap["ours"]["t"]


def udp_socket_stats(port: int) -> tuple[float, float]:
    """(bytes waiting in the receive queue, datagrams the kernel dropped so far) of the UDP socket bound
    to ``port`` (Linux /proc/net/udp); NaN when unknown."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return math.nan, math.nan
    for line in lines:
        fields = line.split()
        if int(fields[1].split(":")[1], 16) == port:
            return float(int(fields[4].split(":")[1], 16)), float(fields[-1])
    return math.nan, math.nan


def frame_t(text: str | bytes) -> float | None:
    """The state time ``vehicle.ours.t`` of a telemetry frame, None before any state."""
    frame = json.loads(text)
    vehicle = frame.get("vehicle")
    ours = None if vehicle is None else vehicle.get("ours")
    return None if ours is None else ours.get("t")


# --------------------------------------------------------------------------- 2. latency
class PacedSender:
    """Drives a SimVehicle one IMU tick at a time at ``speed`` and records when each tick was sent."""

    def __init__(self, vehicle, imu_t: np.ndarray, speed: float) -> None:
        self.vehicle = vehicle
        self.imu_t = imu_t  # the vehicle's ticks: its flight's IMU times, s
        self.speed = speed
        self.sent_t: list[float] = []  # IMU time of the tick, s
        self.sent_wall: list[float] = []  # time.monotonic() after its datagrams were sent
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="paced-sender", daemon=True)

    def _run(self) -> None:
        v, imu_t = self.vehicle, self.imu_t
        wall0, t0 = time.monotonic(), float(imu_t[0])
        for t in imu_t:
            if self.stop.is_set():
                return
            wait = wall0 + (t - t0) / self.speed - time.monotonic()
            if wait > 0.0:
                time.sleep(wait)
            v.step_until(float(t))
            self.sent_wall.append(time.monotonic())
            self.sent_t.append(float(t))


async def _latency_client(url: str, duration: float) -> list[tuple[float, float]]:
    """(arrival monotonic s, state time s) of every frame with a state, for ``duration`` s from connecting."""
    from websockets.asyncio.client import connect

    out = []
    async with connect(url, max_size=None) as ws:
        until = time.monotonic() + duration
        while time.monotonic() < until:
            text = await asyncio.wait_for(ws.recv(), 5.0)
            wall = time.monotonic()
            t = frame_t(text)
            if t is not None:
                out.append((wall, t))
    return out


def latency(flight, ws_rate_hz: float) -> dict:
    from backend.sim.vehicle import SimVehicle, VehicleSettings

    speed = LATENCY_RATE / sim_message_rate()
    with Server(ws_rate_hz) as server:
        vehicle = SimVehicle(flight, f"udpout:127.0.0.1:{server.udp_port}", VehicleSettings(speed=speed))
        sender = PacedSender(vehicle, flight.sensors.imu_t, speed)
        try:
            with spawn_pool(1) as pool:
                job = pool.submit(client_process, "latency", f"ws://127.0.0.1:{server.port}/ws/telemetry", 1,
                                  WARMUP_WALL + LATENCY_WALL)
                server.wait_clients(1, job)
                sender.thread.start()
                frames = job.result(timeout=CLIENT_START_WALL + WARMUP_WALL + LATENCY_WALL + 30.0)
            sender.stop.set()
            sender.thread.join(5.0)
            received = server.link.health.received
        finally:
            vehicle.close()
    sent_t, sent_wall = np.asarray(sender.sent_t), np.asarray(sender.sent_wall)
    start = sent_wall[0] + WARMUP_WALL
    wait, age, shown, best = [], [], 0, -math.inf
    for wall, t in frames:
        best = max(best, t)
        upto = int(np.searchsorted(sent_t, best + 1e-9, side="right"))
        for k in range(shown, upto):
            if sent_wall[k] >= start:
                wait.append(wall - sent_wall[k])
        shown = max(shown, upto)
        if upto and sent_wall[upto - 1] >= start:
            age.append(wall - sent_wall[upto - 1])
    duration = sent_wall[-1] - sent_wall[0]
    return {"age_p50": percentile_ms(age, 50), "age_p99": percentile_ms(age, 99), "age_max": percentile_ms(age, 100),
            "wait_p50": percentile_ms(wait, 50), "wait_p99": percentile_ms(wait, 99), "ticks": len(wait),
            "frames": len(age), "msgs_per_s": received / duration if duration > 0 else 0.0}


# --------------------------------------------------------------------------- 3. load
async def _load_clients(url: str, n: int, duration: float) -> tuple[list[int], float]:
    """Frames received per client over ``duration`` s from the last client's connection, and that span."""
    from websockets.asyncio.client import connect

    counts = [0] * n
    connected = asyncio.Event()
    open_clients = [0]
    first = [math.inf]

    async def client(i: int) -> None:
        async with connect(url, max_size=None) as ws:
            open_clients[0] += 1
            if open_clients[0] == n:
                first[0] = time.monotonic()
                connected.set()
            await connected.wait()
            while time.monotonic() < first[0] + duration:
                text = await asyncio.wait_for(ws.recv(), 5.0)
                frame_t(text)  # a real client decodes every frame
                counts[i] += 1

    await asyncio.gather(*(client(i) for i in range(n)))
    return counts, time.monotonic() - first[0]


def client_process(kind: str, url: str, n: int, duration: float) -> object:
    """The WebSocket clients, run in a child process (spawned) so they do not share the server's GIL;
    time.monotonic is the system-wide clock, comparable with the parent's."""
    if kind == "latency":
        return asyncio.run(_latency_client(url, duration))
    return asyncio.run(_load_clients(url, n, duration))


def load(flight, n_clients: int) -> dict:
    speed = LOAD_RATE / sim_message_rate()
    samples: list[tuple[float, float, float, float]] = []  # (monotonic s, state t s, rx queue B, drops)
    with Server(LOAD_WS_HZ) as server, spawn_pool(2) as pool:
        udp_port = server.udp_port
        stop = threading.Event()

        def sample() -> None:
            while not stop.wait(0.25):
                state_t = server.state_t()
                if state_t is not None:
                    samples.append((time.monotonic(), state_t, *udp_socket_stats(udp_port)))

        sampler = threading.Thread(target=sample, name="lag-sampler", daemon=True)
        try:
            clients = pool.submit(client_process, "load", f"ws://127.0.0.1:{server.port}/ws/telemetry",
                                  n_clients, LOAD_WALL)
            server.wait_clients(n_clients, clients)
            sender = pool.submit(sender_process, flight, udp_port, speed, LOAD_WALL)
            sampler.start()
            counts, client_wall = clients.result(timeout=CLIENT_START_WALL + LOAD_WALL + 30.0)
            sent = sender.result(timeout=CLIENT_START_WALL + LOAD_WALL + 30.0)
            health = server.link.health
        finally:
            stop.set()
    walls, sims = np.asarray(sent["progress"]).T
    start, elapsed = walls[0], walls[-1] - walls[0]
    rows = np.asarray([r for r in samples if walls[0] <= r[0] <= walls[-1]])
    if rows.shape[0] < 4:
        raise RuntimeError("too few lag samples")
    since = rows[:, 0] - start
    lag = (np.interp(rows[:, 0], walls, sims) - rows[:, 1]) / speed  # wall s the state is behind the sender
    first = (since >= WARMUP_WALL) & (since < WARMUP_WALL + LOAD_WINDOW)
    last = since >= elapsed - LOAD_WINDOW

    def drops(mask: np.ndarray) -> float:  # kernel drops per s over the window
        t, d = since[mask], rows[mask, 3]
        return float((d[-1] - d[0]) / (t[-1] - t[0])) if t.size > 1 else math.nan

    return {"lag_start_ms": float(np.mean(lag[first])) * 1e3, "lag_end_ms": float(np.mean(lag[last])) * 1e3,
            "rxq_start": float(np.mean(rows[first, 2])), "rxq_end": float(np.mean(rows[last, 2])),
            "drops_start": drops(first), "drops_end": drops(last),
            "frames_per_s": float(np.mean(counts)) / client_wall, "min_frames_per_s": min(counts) / client_wall,
            "msgs_per_s": health.received / elapsed, "sent_per_s": sent["sent"] / elapsed,
            "loss": max(0.0, 1.0 - health.received / max(sent["sent"], 1))}


# --------------------------------------------------------------------------- the table
def guarded(name: str, func: Callable[[], object]) -> object | None:
    """Run one part; a failure prints its reason instead of ending the benchmark."""
    try:
        return func()
    except Exception as exc:  # a part that cannot run says why; the others still run
        print(f"{name}: FAILED ({type(exc).__name__}: {exc})", flush=True)
        return None


def run() -> dict:
    """Print the tables; returns the figures."""
    from backend.sim import simulate

    print(f"simulating a {SIM_DURATION:.0f} s circuit ...", flush=True)
    flight = simulate("circuit", seed=0, duration=SIM_DURATION)
    guarded("1. throughput", lambda: throughput(flight))

    results: dict = {}
    print(f"\n2. latency at ~{LATENCY_RATE:.0f} msgs/s: frame age = datagram sent -> the frame showing it "
          "received (goal p99 < 20 ms); display wait = a tick sent -> the first frame showing it", flush=True)
    print(f"{'ws frame rate':14s} {'msgs/s':>7s} {'frames':>7s} {'age p50 ms':>10s} {'p99':>6s} {'max':>6s} "
          f"{'goal':>5s} {'ticks':>6s} {'wait p50 ms':>11s} {'p99':>6s}")
    for hz in LATENCY_WS_HZ:
        r = guarded(f"latency at {hz:.0f} Hz", lambda hz=hz: latency(flight, hz))
        if r is not None:
            results[f"latency_{hz:.0f}"] = r
            print(f"{hz:10.0f} Hz {r['msgs_per_s']:7.0f} {r['frames']:7d} {r['age_p50']:10.1f} {r['age_p99']:6.1f} "
                  f"{r['age_max']:6.1f} {'met' if r['age_p99'] < 20.0 else 'MISS':>5s} {r['ticks']:6d} "
                  f"{r['wait_p50']:11.1f} {r['wait_p99']:6.1f}", flush=True)
    print("    (the display wait includes the wait for the next frame: up to one frame period, 40 ms at 25 Hz)")

    print(f"\n3. load: WebSocket clients at {LOAD_WS_HZ:.0f} Hz while ingesting {LOAD_RATE:.0f} msgs/s for "
          f"{LOAD_WALL:.0f} s; start = {WARMUP_WALL:.0f}-{WARMUP_WALL + LOAD_WINDOW:.0f} s, end = the last "
          f"{LOAD_WINDOW:.0f} s (goal: the lag does not grow)", flush=True)
    print(f"{'clients':>7s} {'lag ms start':>12s} {'end':>6s} {'rx queue B start':>16s} {'end':>6s} "
          f"{'drops/s start':>13s} {'end':>5s} {'received/s':>10s} {'loss':>6s} {'frames/s/client':>15s} verdict")
    for n in LOAD_CLIENTS:
        r = guarded(f"3. load, {n} clients", lambda n=n: load(flight, n))
        if r is None:
            continue
        results[f"load_{n}"] = r
        grows = r["lag_end_ms"] > 2.0 * r["lag_start_ms"] + LAG_SLACK_MS or r["drops_end"] > 0.0
        print(f"{n:7d} {r['lag_start_ms']:12.1f} {r['lag_end_ms']:6.1f} {r['rxq_start']:16.0f} {r['rxq_end']:6.0f} "
              f"{r['drops_start']:13.1f} {r['drops_end']:5.1f} {r['msgs_per_s']:10.0f} {r['loss']:6.1%} "
              f"{r['min_frames_per_s']:15.1f} {'GROWS (or drops)' if grows else 'steady'}", flush=True)
    print("    lag: wall s the server's latest state is behind the sender's clock; frames/s/client: the slowest")
    return results


if __name__ == "__main__":
    run()
