"""The flight library on a one-hour 200 Hz simulated flight (issue 8's bench): import, open, one plot request.

In one run, on the .tlog of :func:`bench.logread.flight_files`: pymavlink reading it (the anchor), then
``wingbeat import`` of it into a fresh data directory (a child process: start-up, hash, read, analyse,
Parquet, SQLite row; its peak resident memory from ``wait4``), then a ``wingbeat serve`` on that data
directory (a child process) answering, over HTTP on 127.0.0.1, the first series request of the flight
("open": its Parquet read and its plot columns derived) and then plot requests (four series at 1000
pixel columns, the whole flight and a one-minute zoom; median of 20), three re-estimations of the flight with a
gravity gain changed (``POST /api/flights/{id}/runs``, timed from the POST to its job done; the first maps the
decoded log stored at import, ``backend/flights/stored_log.py``, and samples the references, which the
estimation process keeps for the next ones, ``RunCache``; with the worker's own split: read = mapping the stored
log, estimate, Parquet = the run's own tables encoded and written - what it shares with the flight is printed -,
rest = handing the run over between the processes, the SQLite row and the rename), and that server's peak
resident memory (VmHWM) then - the runs are computed in its
estimation process (``backend/flights/rerun.py``), whose own peak the run reports; last, a third
re-estimation after the stored log is removed (a flight imported before the store existed: that run reads the
log once, in the reader's child process, and stores it) and the peak after it. The load average is
printed before and after (the machine is shared: compare the ratios to pymavlink's read of the same run).
Goals (issue 8): open < 1 s, re-estimate < 1 s, a plot request < 50 ms, peak < 1 GB. Run:
``.venv/bin/python -m bench library``.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from bench import REPO_ROOT
from bench.logread import BENCH_DIR, child, flight_files, pymavlink_read

OPEN_GOAL_S, RUN_GOAL_S, PLOT_GOAL_S, PEAK_GOAL_MB = 1.0, 1.0, 0.050, 1000.0
TOKEN = "bench-library-token"
PLOT = "roll,onboard_roll,alt,onboard_alt"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _get(url: str) -> tuple[dict, float]:
    start = time.perf_counter()
    with urllib.request.urlopen(url, timeout=120) as resp:
        body = json.load(resp)
    return body, time.perf_counter() - start


def _peak_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _rerun(url: str, flight_id: int, kp: float) -> tuple[float, dict]:
    """(s from the POST of a re-estimation with the gravity gain ``kp`` to its job done, the run)."""
    body = json.dumps({"settings": {"attitude": {"kp": kp}}}).encode()
    request = urllib.request.Request(f"{url}/api/flights/{flight_id}/runs", data=body, method="POST",
                                     headers={"Content-Type": "application/json", "Authorization": f"Bearer {TOKEN}"})
    start = time.perf_counter()
    with urllib.request.urlopen(request, timeout=120) as resp:
        job = json.load(resp)
    while job["state"] in ("queued", "running"):
        time.sleep(0.01)
        job, _ = _get(f"{url}/api/flights/imports/{job['id']}")
    elapsed = time.perf_counter() - start
    if job["state"] != "done":
        raise RuntimeError(f"the re-estimation failed: {job}")
    run, _ = _get(f"{url}/api/flights/{flight_id}/runs/{job['run_id']}")
    return elapsed, run


def _serve(data_dir: Path) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    env = {**os.environ, "WINGBEAT_DATA_DIR": str(data_dir), "WINGBEAT_RECORD": "false", "WINGBEAT_TOKEN": TOKEN}
    argv = [sys.executable, "-m", "backend.cli", "serve", "--link", "udpin:127.0.0.1:0", "--port", str(port)]
    proc = subprocess.Popen(argv, cwd=REPO_ROOT,
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline:
        try:
            _get(f"{url}/api/flights")
            return proc, url
        except OSError:
            time.sleep(0.2)
    proc.kill()
    raise RuntimeError("the server did not answer within 120 s")


def run() -> dict:
    """Print the table; returns the figures."""
    tlog, _ = flight_files()
    load_before = os.getloadavg()
    _, pymavlink_s, _ = pymavlink_read(tlog)
    data_dir = BENCH_DIR / "library"
    shutil.rmtree(data_dir, ignore_errors=True)
    wingbeat = str(Path(sys.executable).with_name("wingbeat"))
    env_before = os.environ.get("WINGBEAT_DATA_DIR")
    os.environ["WINGBEAT_DATA_DIR"] = str(data_dir)
    try:
        import_s, _, import_mb, status = child([wingbeat, "import", str(tlog)])
    finally:
        if env_before is None:
            os.environ.pop("WINGBEAT_DATA_DIR")
        else:
            os.environ["WINGBEAT_DATA_DIR"] = env_before
    if status != 0:
        raise RuntimeError(f"wingbeat import {tlog} failed with status {status}")
    proc, url = _serve(data_dir)
    try:
        [flight], _ = _get(f"{url}/api/flights")
        series = f"{url}/api/flights/{flight['id']}/series?names={PLOT}&width=1000"
        _, open_s = _get(series)
        whole = statistics.median(_get(series)[1] for _ in range(20))
        t0 = flight["duration_s"] / 2
        zoom = statistics.median(_get(f"{series}&t0={t0}&t1={t0 + 60.0}")[1] for _ in range(20))
        open_peak_mb = _peak_mb(proc.pid)
        rerun_first_s, first = _rerun(url, flight["id"], 2.0)
        rerun_s, again = _rerun(url, flight["id"], 0.5)
        rerun_third_s, third = _rerun(url, flight["id"], 1.0)
        peak_mb = _peak_mb(proc.pid)
        shared_json = data_dir / "series" / f"flight_id={flight['id']}" / f"run={third['id']}" / "shared.json"
        shared = json.loads(shared_json.read_text()) if shared_json.is_file() else None
        shutil.rmtree(data_dir / "series" / f"flight_id={flight['id']}" / "log")  # as if imported before the store
        rerun_build_s, built = _rerun(url, flight["id"], 0.7)
        build_peak_mb = _peak_mb(proc.pid)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    figures = {"file_mb": tlog.stat().st_size / 1e6, "pymavlink_s": pymavlink_s, "import_s": import_s,
               "import_peak_mb": import_mb, "open_s": open_s, "plot_s": whole, "zoom_s": zoom,
               "rerun_first_s": rerun_first_s, "rerun_s": rerun_s, "rerun_third_s": rerun_third_s,
               "rerun_timing_s": again["metrics"]["run_timing_s"], "shared": shared,
               "rerun_worker_s": again["seconds"], "server_peak_mb": peak_mb, "open_peak_mb": open_peak_mb,
               "rerun_build_s": rerun_build_s, "rerun_build_read_s": built["metrics"]["run_timing_s"]["read"],
               "build_peak_mb": build_peak_mb, "worker_peak_mb": built["metrics"]["run_worker"]["peak_rss_mb"],
               "load_before": load_before, "load_after": os.getloadavg()}
    worker_peak_mb = figures["worker_peak_mb"]

    def verdict(value: float, goal: float) -> str:
        return "goal" if value < goal else "MISSED"

    print("load average (1, 5, 15 min) before: {:.1f} {:.1f} {:.1f}, after: {:.1f} {:.1f} {:.1f} (2 cores)".format(
        *load_before, *figures["load_after"]))
    print(f"one-hour 200 Hz flight, {figures['file_mb']:.0f} MB .tlog; pymavlink reads it in {pymavlink_s:.1f} s")
    print(f"import (wingbeat import, first time): {import_s:.1f} s = {import_s / pymavlink_s:.2f}x pymavlink's read, "
          f"peak {import_mb:.0f} MB")
    print(f"open (first series request):  {open_s * 1e3:7.0f} ms  (goal < {OPEN_GOAL_S * 1e3:.0f}: "
          f"{verdict(open_s, OPEN_GOAL_S)})")
    print(f"plot request, whole flight:   {whole * 1e3:7.1f} ms  (goal < {PLOT_GOAL_S * 1e3:.0f}: "
          f"{verdict(whole, PLOT_GOAL_S)})")
    print(f"plot request, one-minute zoom:{zoom * 1e3:7.1f} ms  ({verdict(zoom, PLOT_GOAL_S)})")
    print(f"server peak memory:           {peak_mb:7.0f} MB  (goal < {PEAK_GOAL_MB:.0f}: "
          f"{verdict(peak_mb, PEAK_GOAL_MB)}; {open_peak_mb:.0f} MB before the re-estimations)")
    for label, elapsed, run in (("first", rerun_first_s, first), ("second", rerun_s, again),
                                ("third", rerun_third_s, third)):
        timing = run["metrics"]["run_timing_s"]
        rest = run["seconds"] - timing["estimate"] - timing["read"] - timing["encode"]
        print(f"re-estimate, {label} (POST to done): {elapsed * 1e3:5.0f} ms  (goal < {RUN_GOAL_S * 1e3:.0f}: "
              f"{verdict(elapsed, RUN_GOAL_S)}; run {run['seconds']:.2f} s = stored log {timing['read']:.2f} s "
              f"+ estimate {timing['estimate']:.2f} s + Parquet {timing['encode']:.2f} s + the rest (process "
              f"hand-over, row, rename) {rest:.2f} s; {elapsed / pymavlink_s:.3f}x pymavlink's read)")
    print("what a run shares with the flight (shared.json: not written again): " + (
        "nothing" if shared is None else f"tables {', '.join(shared['tables']) or 'none'}, "
        f"{len(shared['states_columns'])} states columns"))
    print(f"estimation process peak memory: {worker_peak_mb:7.0f} MB  (the server's child: not in the server's "
          "peak)")
    print(f"re-estimate of a flight imported before the stored log (reads the log once, stores it): "
          f"{rerun_build_s:.1f} s (read {figures['rerun_build_read_s']:.1f} s); server peak then "
          f"{build_peak_mb:.0f} MB")
    return figures


if __name__ == "__main__":
    run()
