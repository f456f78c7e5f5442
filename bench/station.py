"""The station's own CPU and its kernel drops while a vehicle streams to it (issue 12: a loaded machine).

``wingbeat serve --link udpin:127.0.0.1:PORT`` runs as its own process (temporary data and log directories);
the simulated vehicle (the "static" scenario, its default stream rates) sends to it from a spawned child
process at 1x and 2x its real rate, then at 2x with ``HOGS`` CPU-bound processes beside both (the test
suite's loaded machine). Each phase streams for ``PHASE_S`` s; over its last ``MEASURED_S`` s the table gives
the station's CPU (``/proc/<pid>/stat``, in cores) and the datagrams the kernel dropped at the station's
socket for want of a reader (``/proc/net/udp``) against those sent. The anchor is the station's CPU with no
vehicle, measured in the same run; ratios are the station's CPU over it. Run: ``.venv/bin/python -m bench
station``.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import free_port, stop_process
from bench.ingest import sender_process, spawn_pool, udp_socket_stats

PHASE_S = 30.0  # s of streaming per phase
MEASURED_S = 20.0  # s at the end of a phase that are measured (the first seconds negotiate the streams)
IDLE_S = 10.0  # s of the anchor: the station with no vehicle
HOGS = 2  # CPU-bound processes of the loaded phase
START_TIMEOUT_S = 300.0  # s for the station to compile the estimators and listen


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wait_listening(port: int, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"wingbeat serve exited with {proc.returncode} before it listened")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            return
        except OSError:
            time.sleep(0.5)
    raise RuntimeError(f"wingbeat serve did not listen on {port} within {START_TIMEOUT_S:.0f} s")


def measured_window(pid: int, udp: int, seconds: float) -> tuple[float, float]:
    """(the station's CPU in cores, kernel drops; NaN when unknown) over the next ``seconds`` s."""
    cpu0, (_, drops0), wall0 = cpu_s(pid), udp_socket_stats(udp), time.monotonic()
    time.sleep(seconds)
    return (cpu_s(pid) - cpu0) / (time.monotonic() - wall0), udp_socket_stats(udp)[1] - drops0


def static_sender(port: int, speed: float, wall_limit: float) -> dict:
    """:func:`bench.ingest.sender_process` of the static scenario, simulated in the child (its flight holds
    read-only mappings, which do not pickle)."""
    from backend.sim import simulate

    return sender_process(simulate("static", seed=3, duration=speed * PHASE_S + 60.0), port, speed, wall_limit)


def phase(pid: int, udp: int, speed: float, hogs: int) -> dict:
    """The vehicle at ``speed`` for PHASE_S s beside ``hogs`` CPU-bound processes: the last MEASURED_S s."""
    hog_procs = [subprocess.Popen(["sh", "-c", "while :; do :; done"]) for _ in range(hogs)]
    try:
        with spawn_pool(1) as pool:
            job = pool.submit(static_sender, udp, speed, PHASE_S)
            time.sleep(PHASE_S - MEASURED_S)
            cpu, drops = measured_window(pid, udp, MEASURED_S)
            sent = job.result()
    finally:
        for p in hog_procs:
            p.kill()
    (w0, _), (w1, _) = sent["progress"][0], sent["progress"][-1]
    rate = sent["sent"] / max(w1 - w0, 1e-9)  # messages per wall s
    return {"cpu": cpu, "drops": drops, "sent_per_s": rate, "dropped": drops / max(rate * MEASURED_S, 1.0)}


def run() -> None:
    port, udp = free_port(socket.SOCK_STREAM), free_port(socket.SOCK_DGRAM)
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "WINGBEAT_DATA_DIR": f"{tmp}/data", "WINGBEAT_LOG_DIR": f"{tmp}/logs"}
        wingbeat = Path(sys.executable).with_name("wingbeat")
        proc = subprocess.Popen([str(wingbeat), "serve", "--link", f"udpin:127.0.0.1:{udp}", "--port", str(port)],
                                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_listening(port, proc)
            idle, _ = measured_window(proc.pid, udp, IDLE_S)
            rows = [(f"vehicle {speed:g}x{f', {hogs} CPU-bound processes beside' if hogs else ''}",
                     phase(proc.pid, udp, speed, hogs)) for speed, hogs in ((1.0, 0), (2.0, 0), (2.0, HOGS))]
        finally:
            stop_process(proc)
    print(f"wingbeat serve, the static sim streaming over UDP on 127.0.0.1; the last {MEASURED_S:g} s of "
          f"{PHASE_S:g} s each")
    print(f"{'what':48s} {'msgs/s':>7s} {'station CPU':>12s} {'vs idle':>8s} {'kernel drops':>13s}")
    print(f"{'no vehicle (anchor)':48s} {'-':>7s} {idle:10.2f} c {1.0:7.1f}x {'-':>13s}")
    for name, r in rows:
        print(f"{name:48s} {r['sent_per_s']:7.0f} {r['cpu']:10.2f} c {r['cpu'] / max(idle, 1e-3):7.1f}x "
              f"{r['drops']:6.0f} {r['dropped']:5.1%}")
