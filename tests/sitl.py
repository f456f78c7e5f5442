"""ArduPlane SITL (ArduPilot's real firmware, ``../shared/sitl/arduplane``) as a vehicle for tests and
benchmarks: started in a scratch directory, its ports found by instance number, stopped by its process
group (it re-executes itself on a reboot), and a mission flown on request.

    with ArduPlaneSitl(tmp_path) as sitl:             # instance on free ports, speedup 1
        sitl.serial0                                    # "tcp:127.0.0.1:5760" (+10 per instance)
        sitl.command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)   # on SERIAL1, as a second GCS would

Where the binary is absent (a user's clone has no ../shared), :func:`sitl_skip_reason` says so and the
tests that need it skip with that reason (``WINGBEAT_SITL`` overrides the directory).
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

from backend.link.spec import mavlink, open_link
from tests.waiting import wait_until

REPO_ROOT = Path(__file__).resolve().parents[1]
SITL_DIR = Path(os.environ.get("WINGBEAT_SITL", REPO_ROOT.parent / "shared" / "sitl"))
BINARY = SITL_DIR / "arduplane"
DEFAULTS = SITL_DIR / "plane.parm"
HOME = (-35.363261, 149.165230, 584.0, 353.0)  # lat, lon deg, alt m AMSL, heading deg (the README's)
HELPER_SYSID = 250  # the second GCS the tests speak through on SERIAL1 (the station is 255)


def sitl_skip_reason() -> str | None:
    """Why ArduPlane SITL cannot run here, or None."""
    if not BINARY.is_file():
        return f"ArduPlane SITL not found at {BINARY} (set WINGBEAT_SITL to the folder of `arduplane`)"
    if not os.access(BINARY, os.X_OK) and not os.access(BINARY, os.R_OK):
        return f"{BINARY} cannot be run here"
    return None


def _free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_instance(first: int = 1) -> int:
    """An instance number whose ports (5760, 5762, 5763 + 10 x N, and the simulator's 5501 + 10 x N) are free."""
    for n in range(first, 90):
        if all(_free(p + 10 * n) for p in (5760, 5762, 5763, 5501)):
            return n
    raise RuntimeError("no free ArduPlane SITL instance ports")


class ArduPlaneSitl:
    """One ArduPlane SITL process in ``workdir`` (module docstring). ``serial0``: None = its TCP server
    on 5760 + 10 x instance (the boot waits for a client there); else a SITL ``--serial0`` device, e.g.
    ``udpclient:127.0.0.1:PORT`` (a radio-like link that does not wait)."""

    def __init__(self, workdir: Path, speedup: float = 1.0, instance: int | None = None,
                 serial0: str | None = None) -> None:
        self.workdir = Path(workdir)
        self.speedup = speedup
        self.instance = free_instance() if instance is None else instance
        self.serial0_device = serial0
        self.proc: subprocess.Popen[bytes] | None = None
        self._helper: Any = None

    @property
    def serial0(self) -> str:
        """The station's link URL to SERIAL0 (TCP) when it is SITL's TCP server."""
        return f"tcp:127.0.0.1:{5760 + 10 * self.instance}"

    @property
    def serial1(self) -> str:
        return f"tcp:127.0.0.1:{5762 + 10 * self.instance}"

    def start(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        home = ",".join(repr(x) for x in HOME)
        args = [str(BINARY), "--model", "plane", "--speedup", f"{self.speedup:g}", "--defaults", str(DEFAULTS),
                f"-I{self.instance}", "--home", home]
        if self.serial0_device is not None:
            args += ["--serial0", self.serial0_device]
        with (self.workdir / "sitl.out").open("ab") as out:
            self.proc = subprocess.Popen(args, cwd=self.workdir, stdout=out, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, start_new_session=True)
        port = 5760 + 10 * self.instance  # SERIAL0 first (the others open once a client is connected there)
        if self.serial0_device is not None:
            port += 2
        opened = wait_until(lambda: self.proc.poll() is not None or not _free(port), 30.0)
        if self.proc.poll() is not None:
            raise RuntimeError(f"ArduPlane SITL exited with {self.proc.returncode}; see {self.workdir / 'sitl.out'}")
        if not opened:
            self.stop()  # no process is left behind
            raise RuntimeError(f"ArduPlane SITL did not open port {port}; see {self.workdir / 'sitl.out'}")

    def stop(self) -> None:
        if self._helper is not None:
            self._helper.close()
            self._helper = None
        if self.proc is None:
            return
        try:
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(timeout=10)
        except ProcessLookupError:
            pass
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=5)
        self.proc = None

    def __enter__(self) -> ArduPlaneSitl:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ a second GCS on SERIAL1
    def helper(self) -> Any:
        """A pymavlink connection on SERIAL1 (system 250) that has heard the vehicle's heartbeat."""
        if self._helper is None:
            self._helper = open_link(self.serial1, HELPER_SYSID, 190)
            if self._helper.wait_heartbeat(timeout=30) is None:
                raise RuntimeError("no HEARTBEAT from ArduPlane SITL on SERIAL1")
        return self._helper

    def command(self, command: int, *params: float, timeout: float = 10.0) -> int | None:
        """Send COMMAND_LONG from the helper GCS; its MAV_RESULT (None: no ACK within ``timeout`` s, wall)."""
        conn = self.helper()
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        conn.mav.command_long_send(1, 1, command, 0, *p)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if msg is not None and msg.command == command and msg.target_system in (0, HELPER_SYSID):
                return int(msg.result)
        return None

    def reboot(self) -> None:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (disarmed): the process restarts on the same ports."""
        result = self.command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1.0)
        if self._helper is not None:
            self._helper.close()  # SITL drops its TCP clients
            self._helper = None
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"ArduPlane SITL did not accept the reboot: {result}")

    def fly_circuit(self, radius_m: float = 250.0, alt_m: float = 80.0, timeout: float = 120.0) -> None:
        """Upload a circuit (take-off, four corners of a square, jump back) and fly it in AUTO: waits for a
        GPS good enough to arm (ArduPilot's pre-arm checks, ``timeout`` s wall), arms, sets AUTO."""
        conn = self.helper()
        lat0, lon0 = HOME[0], HOME[1]
        dlat = radius_m / 6_371_000.0 * 180.0 / math.pi
        dlon = dlat / math.cos(math.radians(lat0))
        corners = [(dlat, dlon), (dlat, -dlon), (-dlat, -dlon), (-dlat, dlon)]
        items = [(mavlink.MAV_CMD_NAV_WAYPOINT, 0.0, lat0, lon0, 0.0),  # 0: home (ArduPilot overwrites it)
                 (mavlink.MAV_CMD_NAV_TAKEOFF, 15.0, lat0, lon0, alt_m)]
        items += [(mavlink.MAV_CMD_NAV_WAYPOINT, 0.0, lat0 + a, lon0 + b, alt_m) for a, b in corners]
        items.append((mavlink.MAV_CMD_DO_JUMP, 2.0, 0.0, 0.0, 0.0))  # param1: back to the first corner
        for _attempt in range(3):  # a SITL still setting up its storage may answer NO_SPACE: ask again
            if self._upload(conn, items):
                break
            time.sleep(2.0)
        else:
            raise RuntimeError("ArduPlane SITL refused the mission three times")
        deadline = time.monotonic() + timeout
        while self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout=3.0) != mavlink.MAV_RESULT_ACCEPTED:
            if time.monotonic() > deadline:
                raise RuntimeError(f"ArduPlane SITL would not arm within {timeout} s")
            time.sleep(1.0)  # the pre-arm checks wait for the GPS and the EKF
        if self.command(mavlink.MAV_CMD_DO_SET_MODE, float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                        10.0) != mavlink.MAV_RESULT_ACCEPTED:  # AUTO
            raise RuntimeError("ArduPlane SITL refused AUTO")

    @staticmethod
    def _upload(conn: Any, items: list[tuple[int, float, float, float, float]]) -> bool:
        """The MISSION_COUNT / MISSION_REQUEST(_INT) / MISSION_ITEM_INT dialogue; True when ACCEPTED."""
        conn.mav.mission_count_send(1, 1, len(items), mavlink.MAV_MISSION_TYPE_MISSION)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            msg = conn.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True,
                                  timeout=1.0)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.target_system not in (0, HELPER_SYSID):
                    continue  # another GCS's
                return msg.type == mavlink.MAV_MISSION_ACCEPTED
            command, p1, lat, lon, alt = items[msg.seq]
            conn.mav.mission_item_int_send(1, 1, msg.seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command,
                                           0, 1, p1, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), alt,
                                           mavlink.MAV_MISSION_TYPE_MISSION)
        return False
