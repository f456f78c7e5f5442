"""Parameters and arming against the REAL autopilot, ArduPlane SITL (``../shared/sitl``), through the server's
REST API as the dashboard drives it: its whole list read, one parameter set, read back and restored, and
arming refused just after boot with ArduPilot's own pre-arm reasons in the result. Skipped without the binary."""

from __future__ import annotations

from pathlib import Path

import pytest

from backend.link.params import float32
from tests.backend.test_sitl import BOOT_S, command, heartbeat, station
from tests.sitl import ArduPlaneSitl, sitl_skip_reason
from tests.waiting import wait_until

pytestmark = pytest.mark.skipif(sitl_skip_reason() is not None, reason=sitl_skip_reason() or "")

PARAM = "COMPASS_OFS_X"  # a float the operator uploads after a calibration; harmless on the ground
LIST_S = 120.0  # wall s for ArduPlane's ~1300 parameters on a loaded machine


def param(c, name: str) -> dict:
    return next(p for p in c.get("/api/params", params={"search": name}).json()["params"] if p["name"] == name)


def set_param(c, name: str, value: float) -> dict:
    created = c.put(f"/api/params/{name}", json={"value": value, "confirm": True})
    assert created.status_code == 201, created.json()
    url = f"/api/params/sets/{created.json()['id']}"
    assert wait_until(lambda: c.get(url).json()["state"] not in ("queued", "sent"), 30.0), c.get(url).json()
    return c.get(url).json()


def read_list(c) -> dict:
    assert c.post("/api/params/refresh").status_code == 202
    assert wait_until(lambda: c.get("/api/params").json()["status"]["state"] != "requesting", LIST_S)
    return c.get("/api/params").json()["status"]


def test_arduplane_refuses_to_arm_with_its_reasons_and_its_parameters_read_set_restored(tmp_path: Path) -> None:
    with ArduPlaneSitl(tmp_path) as sitl, station(sitl.serial0) as c:  # noqa: F841 (the process runs meanwhile)
        assert wait_until(lambda: (heartbeat(c) or {}).get("initialising") is False, BOOT_S)
        refused = command(c, {"kind": "arm", "arm": True, "confirm": True})
        assert refused["state"] == "failed", refused
        assert any(t.startswith(("PreArm: ", "Arm: ")) for t in refused["vehicle_text"]), refused
        assert "the vehicle says" in refused["text"] and not heartbeat(c)["armed"]

        status = read_list(c)
        assert status["state"] == "complete" and status["received"] == status["total"] > 500, status
        found = c.get("/api/params", params={"search": "SYSID"}).json()["params"]  # 4.7 renamed SYSID_THISMAV
        assert any(p["name"] in ("MAV_SYSID", "SYSID_THISMAV") and p["value"] == 1.0 and p["type"].startswith("INT")
                   for p in found), found

        before = param(c, PARAM)["value"]
        changed = set_param(c, PARAM, before + 12.5)
        assert changed["state"] == "confirmed" and changed["stored"] == float32(before + 12.5), changed
        assert read_list(c)["state"] == "complete"
        assert param(c, PARAM)["value"] == float32(before + 12.5)  # read back from the vehicle's list
        restored = set_param(c, PARAM, before)
        assert restored["state"] == "confirmed", restored
        assert read_list(c)["state"] == "complete" and param(c, PARAM)["value"] == before
