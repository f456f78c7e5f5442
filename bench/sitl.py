"""The live station against a real autopilot: ArduPlane SITL (``../shared/sitl``) flies a circuit in AUTO
while ``wingbeat serve --link tcp:...`` (a subprocess, driven only through its REST API) estimates it;
our live attitude and position against the simulator's truth (SIMSTATE on the same link), beside the
vehicle's own EKF3; the IMU rate reaching the estimator; the time for the link and streams to come back
by themselves after a reboot; what the server's log holds (tracebacks, lines).

    python -m bench sitl            # about six minutes: boot, ~30 s to a GPS good enough to arm, 4 min of flight
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

from backend.link.spec import mavlink
from estimators.geodesy import lla_to_ned
from estimators.metrics import euler_rmse
from tests.browser.conftest import free_tcp_port
from tests.sitl import ArduPlaneSitl, sitl_skip_reason

FLIGHT_S = 240.0  # wall s of flight measured (speedup 1)
TOKEN = "bench-sitl-token"
FORCE_DISARM = 21196.0  # ArduPilot's magic number: disarm in flight (the bench ends the flight for the reboot)


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as resp:
        return json.load(resp)


def _serve(port: int, link: str, log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "backend.cli", "serve", "--link", link, "--port", str(port)],
                                stdout=out, stderr=subprocess.STDOUT,
                                env={**os.environ, "WINGBEAT_TOKEN": TOKEN, "PYTHONUNBUFFERED": "1"})
    deadline = time.monotonic() + 180.0  # the first start compiles the estimators
    while time.monotonic() < deadline:
        try:
            _get(f"http://127.0.0.1:{port}/api/health")
            return proc
        except OSError:
            time.sleep(0.5)
    proc.kill()
    raise RuntimeError(f"wingbeat serve did not answer; see {log}")


def _fly(base: str, seconds: float) -> dict:
    """Poll the station's state for ``seconds``: ours, onboard and truth attitude, horizontal positions."""
    rows = []
    start_imu = _get(base + "/api/health")["link"]["ingest"]["by_type"].get("ImuSample", 0)
    t_first = None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        v = _get(base + "/api/state")["vehicle"]
        ours, truth, onboard = v["ours"], v["truth"], v["onboard"]["attitude"]
        if ours and ours["aligned"] and truth and onboard and ours["origin_lla"]:
            t_first = t_first if t_first is not None else ours["t"]
            ned = lla_to_ned(np.array([truth["lat"], truth["lon"], ours["origin_lla"][2]]),
                             np.array(ours["origin_lla"]))
            rows.append((ours["t"], truth["t"], ours["q"], truth["q"], onboard["q"], ours["pos_ned"][:2], ned[:2]))
        time.sleep(0.05)
    imu = _get(base + "/api/health")["link"]["ingest"]["by_type"].get("ImuSample", 0) - start_imu
    close = np.array([abs(a - b) < 0.03 for a, b, *_ in rows])  # ours and truth of the same instant
    q_ours, q_truth, q_onboard = (np.array([r[i] for r in rows]) for i in (2, 3, 4))
    horizontal = np.linalg.norm(np.array([r[5] for r in rows]) - np.array([r[6] for r in rows]), axis=1)
    return {"samples": int(close.sum()), "ours": euler_rmse(q_ours, q_truth, close),
            "onboard": euler_rmse(q_onboard, q_truth, close),
            "horizontal_m": float(np.sqrt(np.mean(horizontal[close] ** 2))),
            "imu_hz": imu / (rows[-1][0] - t_first) if rows else 0.0}


def _reboot_recovery(sitl: ArduPlaneSitl, base: str) -> float:
    """Disarm, reboot, and the wall s until the link is up with the IMU at >= 20 Hz again."""
    sitl.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE_DISARM)
    time.sleep(1.0)  # the heartbeat shows disarmed
    before = _get(base + "/api/health")["link"]["ingest"]["by_type"].get("Reboot", 0)
    sitl.reboot()
    start = time.monotonic()
    while time.monotonic() - start < 120.0:
        health = _get(base + "/api/health")["link"]
        imu = next((s for s in health["source"]["streams"].get("1", []) if s["name"] == "HIGHRES_IMU"), {})
        if (health["ingest"]["by_type"].get("Reboot", 0) > before and health["source"]["state"] == "up"
                and imu.get("rate_hz", 0.0) >= 20.0):
            return time.monotonic() - start
        time.sleep(0.1)
    return float("inf")


def run() -> None:
    reason = sitl_skip_reason()
    if reason is not None:
        print(f"skipped: {reason}")
        return
    work = Path(tempfile.mkdtemp(prefix="bench-sitl-"))
    port = free_tcp_port()
    base = f"http://127.0.0.1:{port}"
    log = work / "serve.log"
    with ArduPlaneSitl(work / "sitl") as sitl:
        server = _serve(port, sitl.serial0, log)
        try:
            sitl.fly_circuit(timeout=180.0)
            flight = _fly(base, FLIGHT_S)
            back_s = _reboot_recovery(sitl, base)
        finally:
            server.terminate()
            server.wait(timeout=15)
    text = log.read_text(errors="replace")
    lines = text.splitlines()
    print(f"ArduPlane SITL, circuit in AUTO, {FLIGHT_S:.0f} s of flight, station on {sitl.serial0} "
          f"({flight['samples']} paired states)")
    print(f"{'':24}{'roll':>8}{'pitch':>8}{'yaw':>8}  deg RMS vs SIMSTATE truth")
    for name in ("ours", "onboard"):
        e = flight[name]
        print(f"{name + (' (live)' if name == 'ours' else ' EKF3'):24}{e['roll']:8.2f}{e['pitch']:8.2f}{e['yaw']:8.2f}")
    print(f"horizontal position, ours vs truth: {flight['horizontal_m']:.2f} m RMS")
    print(f"IMU reaching the estimator: {flight['imu_hz']:.1f} Hz of vehicle time")
    print(f"link and >= 20 Hz IMU back after a reboot: {back_s:.1f} s")
    print(f"server log: {len(lines)} lines, {text.count('Traceback')} tracebacks, "
          f"{text.count('EOF on TCP socket')} 'EOF on TCP socket' ({log})")
