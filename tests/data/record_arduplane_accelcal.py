"""Record ArduPlane SITL's answers to the accelerometer 6-position calibration into
``tests/data/arduplane_accelcal_6pos.json`` (the fixture of the dialogue's unit tests).

    .venv/bin/python tests/data/record_arduplane_accelcal.py   # needs ../shared/sitl (tests/sitl.py)

A GCS (sysid 255) on SERIAL0 sends MAV_CMD_PREFLIGHT_CALIBRATION param5=1 once the plane has booted, answers
each MAV_CMD_ACCELCAL_VEHICLE_POS the vehicle sends with the same position 1 s later, and keeps the
calibration's messages (its ACKs, its position requests, its STATUSTEXTs about the calibration) until the
vehicle reports success or failure, and 5 s more.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from backend.link.spec import mavlink, open_link  # noqa: E402
from tests.sitl import ArduPlaneSitl  # noqa: E402

OUT = Path(__file__).with_name("arduplane_accelcal_6pos.json")
DONE = (16777215.0, 16777216.0)  # ACCELCAL_VEHICLE_POS_SUCCESS, _FAILED
INITIALISING = 16
WORDS = ("ccel", "lace", "alib")  # the calibration's STATUSTEXTs ("Place vehicle level...", "Calibration FAILED")


def record() -> list[dict]:
    events: list[dict] = []
    with tempfile.TemporaryDirectory() as scratch, ArduPlaneSitl(Path(scratch)) as sitl:
        conn = open_link(sitl.serial0, 255, 190)
        t0 = time.monotonic()

        def keep(kind: str, **fields: object) -> None:
            events.append({"t": round(time.monotonic() - t0, 3), "kind": kind, **fields})

        while time.monotonic() - t0 < 60.0:  # booted: a HEARTBEAT past INITIALISING
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if hb is not None and hb.get_srcSystem() == 1 and hb.custom_mode != INITIALISING:
                break
        conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 0, 1, 0, 0)
        keep("sent", command=mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, params=[0, 0, 0, 0, 1, 0, 0])
        end = time.monotonic() + 120.0
        while time.monotonic() < end:
            m = conn.recv_match(blocking=True, timeout=0.5)
            if m is None or m.get_srcSystem() != 1:
                continue
            kind = m.get_type()
            if kind == "COMMAND_ACK":
                keep(kind, command=m.command, result=m.result)
            elif kind == "STATUSTEXT" and any(w in m.text for w in WORDS):
                keep(kind, severity=m.severity, text=m.text)
            elif kind == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS:
                keep(kind, command=m.command, param1=m.param1, target=[m.target_system, m.target_component])
                if m.param1 in DONE:
                    end = min(end, time.monotonic() + 5.0)
                    continue
                time.sleep(1.0)  # the operator places the vehicle
                conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS, 0, m.param1, 0, 0, 0, 0, 0, 0)
                keep("sent", command=mavlink.MAV_CMD_ACCELCAL_VEHICLE_POS, params=[m.param1, 0, 0, 0, 0, 0, 0])
    return events


if __name__ == "__main__":
    doc = {"source": "ArduPlane V4.7.0-dev SITL (../shared/sitl, model plane, plane.parm defaults), recorded by "
                     "tests/data/record_arduplane_accelcal.py: the plane cannot be turned in SITL, so ArduPilot's "
                     "dialogue ends in its own failure at the second pose (its samples too close to the first). "
                     "t: s since the recorder connected.",
           "events": record()}
    OUT.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"{len(doc['events'])} events -> {OUT}")
