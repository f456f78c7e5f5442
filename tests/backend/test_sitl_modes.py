"""ArduPlane SITL (V4.7.0-dev) answers AVAILABLE_MODES: the station's GET /api/modes names its modes from the
vehicle's own list (18 of them, ArduPilot's own words such as FLY_BY_WIRE_A), not pymavlink's table."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.backend.test_sitl import BOOT_S, station
from tests.sitl import ArduPlaneSitl, sitl_skip_reason
from tests.waiting import wait_until

pytestmark = pytest.mark.skipif(sitl_skip_reason() is not None, reason=sitl_skip_reason() or "")


def test_arduplane_gives_its_own_mode_list_and_a_mode_is_set_by_its_name(tmp_path: Path) -> None:
    with ArduPlaneSitl(tmp_path) as sitl, station(sitl.serial0) as c:
        assert wait_until(lambda: c.get("/api/modes").status_code == 200
                          and c.get("/api/modes").json()["source"] == "vehicle", BOOT_S), c.get("/api/modes").text
        table = c.get("/api/modes").json()
        answer = c.post("/api/commands", json={"kind": "mode", "mode": "FLY_BY_WIRE_A", "confirm": True})
        assert answer.status_code == 201, answer.text
        assert wait_until(lambda: c.get("/api/state").json()["vehicle"]["heartbeat"]["custom_mode"] == 5, BOOT_S)
    names = {m["name"]: m for m in table["modes"]}
    assert len(table["modes"]) == 18 and names["FLY_BY_WIRE_A"]["number"] == 5 and names["AUTOLAND"]["number"] == 26
    assert not names["INITIALISING"]["selectable"] and not names["AVOID_ADSB"]["selectable"]  # shown, never set
    assert names["LOITER"]["selectable"] and table["family"] == "ArduPlane"
