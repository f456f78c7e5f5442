"""A station-side compass fit uploaded to the REAL autopilot, ArduPlane SITL (``../shared/sitl``), and restored:
the session started on the SITL link (its COMPASS_* in force read from its list), fed the simulator's calibration
run as that vehicle would report it (SITL sits on the ground: it cannot be turned), its fit's COMPASS_* set through
the station's upload, read back from a fresh list equal to float32, the old values restored and read back. Skipped
without the binary."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from backend.calibration.ardupilot_params import compass_corrected, compass_names
from backend.calibration.service import StationCalibrations
from backend.ingest import Ingest
from backend.link.live import LiveLink, LiveLinkSettings
from backend.link.params import ParamService, float32
from backend.sim import simulate
from backend.sim.params import MagParams
from backend.sim.sensors import earth_field_ned
from backend.store import StateStore
from backend.warmup import warm_up
from tests.backend.test_commands import RATES
from tests.backend.test_sitl import BOOT_S
from tests.backend.test_sitl_params import LIST_S
from tests.sitl import ArduPlaneSitl, sitl_skip_reason
from tests.waiting import wait_until

pytestmark = pytest.mark.skipif(sitl_skip_reason() is not None, reason=sitl_skip_reason() or "")

STRENGTH_MGAUSS = 1000.0 * float(np.linalg.norm(earth_field_ned(MagParams())))


def read_list(params: ParamService) -> dict[str, float]:
    """The vehicle's whole list read again; its COMPASS_* values."""
    params.request_list()
    assert wait_until(lambda: params.status().state != "requesting", LIST_S), params.status()
    assert params.status().state == "complete", params.status()
    return {e.name: e.value for e in params.params(search="COMPASS_") if e.name in compass_names()}


def settled(params: ParamService, records) -> dict[str, tuple[str, float | None]]:
    ids = [r.id for r in records]
    assert wait_until(lambda: all(params.get(i).state not in ("queued", "sent") for i in ids), 60.0)
    return {params.get(i).name: (params.get(i).state, params.get(i).stored) for i in ids}


def test_a_station_compass_fit_uploaded_to_arduplane_read_back_and_restored(tmp_path: Path) -> None:
    run = simulate("calibration", seed=3)
    warm_up()
    ingest = Ingest(StateStore(60.0, 10.0), history_rate_hz=10.0, trajectory_rate_hz=2.0)
    with ArduPlaneSitl(tmp_path) as sitl, \
            LiveLink(sitl.serial0, ingest.on_record, LiveLinkSettings(rates=RATES)) as link:
        params = ParamService(link)
        ingest.params = params
        assert wait_until(lambda: link.health.state == "up", BOOT_S), link.health
        before = read_list(params)
        calibrations = StationCalibrations(params, expected_strength=lambda sysid: STRENGTH_MGAUSS)
        sysid, session = calibrations.start("mag")  # not fed by the ingest: SITL's own field is of a still vehicle
        assert session.previous == before
        for t, field in zip(run.sensors.mag_t, compass_corrected(1000.0 * run.sensors.mag, before) / 1000.0,
                            strict=True):
            session.add(float(t), field)
        fit = session.snapshot()["fit"]
        assert session.snapshot()["state"] == "fitted" and fit["accepted"], fit

        uploaded = settled(params, calibrations.upload("mag"))
        assert {name: state for name, (state, _) in uploaded.items()} == dict.fromkeys(compass_names(), "confirmed"), \
            "; ".join(f"{r.name} {r.state} {r.value} {r.stored} {r.text} {r.vehicle_text}" for r in params.sets())
        expected = {name: float32(v) for name, v in fit["params"].items()}
        assert {name: stored for name, (_, stored) in uploaded.items()} == expected
        assert read_list(params) == expected  # read back from the vehicle's own list
        assert expected != {name: float32(v) for name, v in before.items()}  # (the upload changed something)

        restored = settled(params, calibrations.restore("mag"))
        assert all(state == "confirmed" for state, _ in restored.values()), restored
        assert read_list(params) == {name: float32(v) for name, v in before.items()}
