"""The station against a REAL autopilot: ArduPilot's ArduPlane firmware in software-in-the-loop
(``../shared/sitl``), driven only through the server's REST API as the dashboard drives it.

What our simulator cannot tell us, because it agrees with our code by construction: ArduPlane DENIES
stream rates faster than its scheduler ("Increase SCHED_LOOP_RATE"), boots through INITIALISING (only
HEARTBEAT and SYS_STATUS, mode changes overridden by its RC switch), drops its TCP clients when it
reboots, and explains a refusal in a STATUSTEXT after the ACK. Skipped, with the reason, without the binary.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from backend.link.spec import mavlink
from estimators.metrics import euler_rmse
from tests.backend.test_app import free_udp_port
from tests.sitl import ArduPlaneSitl, sitl_skip_reason
from tests.waiting import wait_until

pytestmark = pytest.mark.skipif(sitl_skip_reason() is not None, reason=sitl_skip_reason() or "")

TOKEN = "sitl-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
MIN_IMU_HZ = 20.0  # the bar: the IMU reaches the estimator at >= 20 Hz (vehicle time)
BOOT_S = 60.0  # wall s a (possibly loaded) machine may take to boot the firmware


@contextmanager
def station(link: str) -> Iterator[TestClient]:
    settings = Settings(link=link, token=TOKEN, ws_rate_hz=10.0, health_interval_s=0.2)
    with TestClient(create_app(settings), headers=AUTH) as client:
        yield client


def heartbeat(c: TestClient) -> dict | None:
    vehicle = c.get("/api/state").json()["vehicle"]
    return None if vehicle is None else vehicle["heartbeat"]


def link_health(c: TestClient) -> dict:
    return c.get("/api/health").json()["link"]


def stream(c: TestClient, name: str) -> dict | None:
    streams = (link_health(c)["source"].get("streams") or {}).get("1", [])
    return next((s for s in streams if s["name"] == name), None)


def imu_rate(c: TestClient, seconds: float = 2.0) -> float:
    """IMU samples per s of vehicle time reaching the estimator (the ingest's count over our state's t)."""
    def sample() -> tuple[int, float]:
        count = link_health(c)["ingest"]["by_type"].get("ImuSample", 0)
        ours = c.get("/api/state").json()["vehicle"]["ours"]
        return count, ours["t"] if ours else -1.0

    assert wait_until(lambda: sample()[1] > 0.0, 30.0), "no state of ours"
    n0, t0 = sample()
    assert wait_until(lambda: sample()[1] >= t0 + seconds, 30.0), "our state does not advance"
    n1, t1 = sample()
    return (n1 - n0) / (t1 - t0)


def rebooted_and_streaming(c: TestClient) -> bool:
    """The station saw the boot clock go back (a Reboot record) and the IMU flows at >= 20 Hz again."""
    health = link_health(c)
    imu = stream(c, "HIGHRES_IMU") or {}
    return (health["ingest"]["by_type"].get("Reboot", 0) >= 1 and health["source"]["state"] == "up"
            and imu.get("state") == "granted" and imu.get("rate_hz", 0.0) >= MIN_IMU_HZ)


def command(c: TestClient, body: dict, final: bool = True) -> dict:
    response = c.post("/api/commands", json=body)
    assert response.status_code == 201, response.json()
    record = response.json()
    if final:
        done = lambda: c.get(f"/api/commands/{record['id']}").json()["state"] not in ("queued", "sent", "in_progress")  # noqa: E731
        assert wait_until(done, 30.0), c.get(f"/api/commands/{record['id']}").json()
    return c.get(f"/api/commands/{record['id']}").json()


def test_arduplane_over_tcp_boot_streams_modes_calibration_and_a_reboot(tmp_path: Path, caplog, capfd) -> None:
    caplog.set_level(logging.INFO, logger="backend")
    with ArduPlaneSitl(tmp_path) as sitl, station(sitl.serial0) as c:
        # seen from its first HEARTBEAT, booting: INITIALISING by name, its modes known
        assert wait_until(lambda: heartbeat(c) is not None, BOOT_S), link_health(c)
        first = heartbeat(c)
        assert first["mav_type"] == 1 and first["autopilot"] == 3
        assert first["initialising"] and first["mode"] == "INITIALISING (16)", first
        modes = c.get("/api/modes").json()
        assert {m["name"] for m in modes["modes"]} >= {"MANUAL", "CRUISE", "QHOVER", "INITIALISING"}

        # a mode asked while INITIALISING is held, sent once booted, and it stays (no revert to MANUAL)
        cruise = command(c, {"kind": "mode", "mode": "CRUISE", "confirm": True}, final=False)
        assert cruise["state"] == "queued" and "INITIALISING" in cruise["text"], cruise
        assert wait_until(lambda: c.get("/api/commands").json()[0]["confirmed"] is not None, BOOT_S)
        cruise = c.get("/api/commands").json()[0]
        assert cruise["state"] == "accepted" and cruise["result"] == "MAV_RESULT_ACCEPTED", cruise
        assert cruise["confirmed"] is True, cruise
        watch_end = time.monotonic() + 3.5  # CommandSettings.mode_watch is 3 s
        assert not wait_until(lambda: heartbeat(c)["custom_mode"] != 7, watch_end - time.monotonic()), (
            heartbeat(c), c.get("/api/commands").json(), c.get("/api/state").json()["vehicle"]["status"])
        assert c.get(f"/api/commands/{cruise['id']}").json()["confirmed"] is True

        # streams: ArduPlane denies 200 Hz; the station steps down until granted and the IMU arrives >= 20 Hz
        assert wait_until(lambda: (stream(c, "HIGHRES_IMU") or {}).get("state") == "granted", 30.0), stream(
            c, "HIGHRES_IMU")
        granted = stream(c, "HIGHRES_IMU")
        assert MIN_IMU_HZ <= granted["granted_hz"] < 200.0, granted
        assert imu_rate(c) >= MIN_IMU_HZ
        assert c.get("/api/state").json()["vehicle"]["warnings"] == [] or not any(
            w.startswith("IMU at") for w in c.get("/api/state").json()["vehicle"]["warnings"])

        # a mode change and a gyro calibration, disarmed
        loiter = command(c, {"kind": "mode", "mode": "LOITER", "confirm": True})
        assert loiter["state"] == "accepted", loiter
        gyro = command(c, {"kind": "calibrate", "sensor": "gyro", "confirm": True})
        assert gyro["state"] == "accepted" and gyro["result"] == "MAV_RESULT_ACCEPTED", gyro

        # a reboot drops the TCP client: the link is reopened by itself and the streams flow again
        sitl.reboot()
        rebooted = time.monotonic()
        assert wait_until(lambda: link_health(c)["source"]["reopens"] >= 1, BOOT_S), link_health(c)
        assert wait_until(lambda: rebooted_and_streaming(c), BOOT_S), link_health(c)
        back_s = time.monotonic() - rebooted
        assert imu_rate(c) >= MIN_IMU_HZ
    print(f"ArduPlane SITL over TCP: link and streams back {back_s:.1f} s after the reboot")
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert not errors, [r.getMessage() for r in errors]
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) < 10, warnings  # one per outage, not a flood
    printed = capfd.readouterr()
    assert "EOF on TCP socket" not in printed.out + printed.err


def test_arduplane_over_udp_reboot_asks_for_the_streams_again(tmp_path: Path) -> None:
    """A reboot shorter than the link-loss limit (UDP: no connection drops): the boot clock going back
    is the sign, and the streams are asked for again (else ArduPlane falls back to its few-Hz defaults)."""
    port = free_udp_port()
    with station(f"udpin:127.0.0.1:{port}") as c, \
            ArduPlaneSitl(tmp_path, serial0=f"udpclient:127.0.0.1:{port}") as sitl:
        assert wait_until(lambda: (stream(c, "HIGHRES_IMU") or {}).get("state") == "granted", BOOT_S), link_health(c)
        assert imu_rate(c) >= MIN_IMU_HZ
        sitl.reboot()
        assert wait_until(lambda: rebooted_and_streaming(c), BOOT_S), link_health(c)
        assert imu_rate(c) >= MIN_IMU_HZ
        assert link_health(c)["source"]["state"] == "up"


def test_calibration_while_armed_is_refused_here_with_the_reason(tmp_path: Path) -> None:
    with ArduPlaneSitl(tmp_path) as sitl, station(sitl.serial0) as c:
        assert wait_until(lambda: (heartbeat(c) or {}).get("initialising") is False, BOOT_S)
        force = 2989.0  # ArduPilot's magic number: arm without the GPS pre-arm checks
        assert sitl.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, force) == mavlink.MAV_RESULT_ACCEPTED
        assert wait_until(lambda: heartbeat(c)["armed"], 10.0)
        refused = c.post("/api/commands", json={"kind": "calibrate", "sensor": "gyro", "confirm": True})
        assert refused.status_code == 409 and "armed" in refused.json()["detail"], refused.json()
        assert c.get("/api/commands").json() == []  # nothing was sent


def test_cross_check_over_a_short_flight(tmp_path: Path) -> None:
    """Our live attitude against the simulator's truth (SIMSTATE, on the same link) while ArduPlane flies a
    circuit in AUTO; loose bounds (a short, accelerated flight), the README's figures come from
    ``python -m bench sitl`` over four minutes."""
    with ArduPlaneSitl(tmp_path, speedup=4.0) as sitl, station(sitl.serial0) as c:
        assert wait_until(lambda: (heartbeat(c) or {}).get("initialising") is False, BOOT_S)
        sitl.fly_circuit(timeout=120.0)
        ours, truth = [], []
        deadline = time.monotonic() + 30.0  # wall: 120 s of flight at speedup 4
        while time.monotonic() < deadline:
            v = c.get("/api/state").json()["vehicle"]
            if v["ours"] and v["ours"]["aligned"] and v["truth"]:
                ours.append((v["ours"]["t"], v["ours"]["q"]))
                truth.append((v["truth"]["t"], v["truth"]["q"]))
            time.sleep(0.05)
    q_ours = np.array([q for _, q in ours])
    q_truth = np.array([q for _, q in truth])
    close = np.abs(np.array([t for t, _ in ours]) - np.array([t for t, _ in truth])) < 0.05
    rms = euler_rmse(q_ours, q_truth, close)
    assert close.sum() > 100, close.sum()
    print(f"ArduPlane SITL short circuit, ours vs SIMSTATE: {rms}")
    assert rms["roll"] < 4.0 and rms["pitch"] < 4.0 and rms["yaw"] < 10.0, rms
