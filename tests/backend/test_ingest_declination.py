"""The server's declination: a link's or a replayed log's Declination record is applied to the vehicle's
pipeline (turning an aligned heading), the World Magnetic Model at the first GPS fix otherwise, and the
store's snapshot says which is in use."""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from backend.geomag import WMM_SOURCE, declination_rad
from backend.ingest import Ingest
from backend.link.decode import Declination, GpsSample, Heartbeat, ImuSample, MagSample
from backend.link.logs import read_log
from backend.link.replay import DECLINATION_SOURCE, LogReplay, replay_records
from backend.store import StateStore
from estimators import quaternion

SYSID = 7
LAT, LON, ALT = -35.3632, 149.1652, 584.0  # Canberra: declination about +12.7 deg (east)
TRUE_YAW_DEG = 40.0


def still(t0: float, seconds: float, declination: float) -> list:
    """A level vehicle at rest heading TRUE_YAW_DEG, in a field ``declination`` rad east of north."""
    q = quaternion.from_euler(np.array([0.0]), np.array([0.0]), np.radians([TRUE_YAW_DEG]))[0]
    dip = np.radians(-66.0)
    field_ned = np.array([np.cos(dip) * np.cos(declination), np.cos(dip) * np.sin(declination), np.sin(dip)])
    accel = quaternion.rotate(q, np.array([0.0, 0.0, -9.80665]), inverse=True)
    field = quaternion.rotate(q, field_ned, inverse=True)
    out: list = []
    for t in t0 + np.arange(0.0, seconds, 0.01):
        out += [ImuSample(float(t), np.zeros(3), accel), MagSample(float(t), field)]
    return out


def fix(t: float) -> GpsSample:
    return GpsSample(t, LAT, LON, ALT, np.zeros(3), 1.0, 1.5, 0.1)


def heartbeat(t: float = 0.0) -> Heartbeat:
    return Heartbeat(t, SYSID, 1, 16, 3, 0, 0, False)


def feed(ingest: Ingest, records: list) -> None:
    for r in records:
        ingest.on_record(r)
    assert ingest.errors == 0 and ingest.rejected == 0


def yaw_deg(store: StateStore) -> float:
    return math.degrees(store.snapshot()["ours"]["euler"][2])


def wmm_here() -> float:
    return declination_rad(LAT, LON, ALT, datetime.now(UTC))


def test_wmm_at_the_first_fix_when_the_link_gives_none() -> None:
    store = StateStore()
    ingest = Ingest(store)
    feed(ingest, [heartbeat(), *still(0.0, 0.5, wmm_here())])
    assert store.snapshot()["declination"] is None  # nothing chosen yet: the pipeline's default (0)
    feed(ingest, [fix(0.5), *still(0.5, 2.0, wmm_here())])  # aligned after the fix: with the model's value
    snap = store.snapshot()
    assert snap["declination"]["source"] == WMM_SOURCE
    assert snap["declination"]["rad"] == pytest.approx(wmm_here(), abs=1e-6)
    assert math.degrees(snap["declination"]["rad"]) == pytest.approx(12.7, abs=0.5)
    assert yaw_deg(store) == pytest.approx(TRUE_YAW_DEG, abs=0.01)
    feed(ingest, [fix(2.6)])  # only the first fix chooses
    assert store.snapshot()["declination"]["rad"] == pytest.approx(wmm_here(), abs=1e-6)


def test_a_declination_record_turns_an_aligned_heading_and_outranks_the_model() -> None:
    own = math.radians(11.0)  # the vehicle's COMPASS_DEC, not quite the model's value
    store = StateStore()
    ingest = Ingest(store)
    feed(ingest, [heartbeat(), fix(0.0), *still(0.0, 2.0, own)])  # aligned with the model's value
    assert store.snapshot()["declination"]["source"] == WMM_SOURCE
    off = yaw_deg(store) - TRUE_YAW_DEG
    assert off == pytest.approx(math.degrees(wmm_here() - own), abs=0.01)  # the model's error, 1.7 deg

    feed(ingest, [Declination(2.0, own, "COMPASS_DEC"), *still(2.0, 0.01, own)])  # and one IMU sample
    snap = store.snapshot()
    assert snap["declination"] == {"rad": pytest.approx(own), "source": "COMPASS_DEC"}
    assert yaw_deg(store) == pytest.approx(TRUE_YAW_DEG, abs=0.01)  # turned at once, not converging
    feed(ingest, still(2.0, 1.0, own))
    assert yaw_deg(store) == pytest.approx(TRUE_YAW_DEG, abs=0.01)

    ingest.reset()  # a replay seek: a new pipeline, which starts with the vehicle's own declination
    feed(ingest, [heartbeat(10.0), fix(10.0), *still(10.0, 2.0, own)])
    assert store.snapshot()["declination"]["source"] == "COMPASS_DEC"
    assert yaw_deg(store) == pytest.approx(TRUE_YAW_DEG, abs=0.01)


def test_an_unset_compass_dec_is_not_a_declination() -> None:
    store = StateStore()
    ingest = Ingest(store)
    feed(ingest, [heartbeat(), Declination(0.0, 0.0, "COMPASS_DEC"), fix(0.0)])
    assert store.snapshot()["declination"]["source"] == WMM_SOURCE


def test_replay_emits_the_logs_declination_once_before_the_sensors(shared_data: Path) -> None:
    path = shared_data / "logs" / "ardupilot-sub-realdive-ardusub-small.bin"  # COMPASS_DEC 0.2618 rad
    flight = read_log(path)
    records = replay_records(flight)
    found = [i for i, r in enumerate(records) if isinstance(r, Declination)]
    assert len(found) == 1
    first_sensor = next(i for i, r in enumerate(records) if isinstance(r, ImuSample | MagSample))
    assert isinstance(records[0], Heartbeat) and found[0] < first_sensor
    assert records[found[0]] == Declination(records[0].t, flight.declination, DECLINATION_SOURCE)

    store = StateStore()
    ingest = Ingest(store)
    with LogReplay(path, ingest.on_record, speed=math.inf) as replay:
        assert replay.wait_finished(60.0)
    assert store.snapshot()["declination"] == {"rad": pytest.approx(0.2618, abs=1e-4), "source": DECLINATION_SOURCE}
