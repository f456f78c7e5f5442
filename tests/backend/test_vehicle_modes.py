"""The station asks the vehicle for its own modes (AVAILABLE_MODES), over UDP, also through 30 % loss both ways."""

from __future__ import annotations

from backend.link.commands import CommandSettings, mode_table_body
from backend.link.decode import AvailableMode, Heartbeat
from backend.link.spec import mavlink
from backend.link.vehicle_modes import VehicleModes
from backend.sim import simulate
from backend.sim.vehicle import MODE_NUMBERS, MODES
from tests.backend.test_commands import random_loss, rig
from tests.waiting import wait_until

AUTOLAND = MODE_NUMBERS["AUTOLAND"]


def test_the_station_learns_the_vehicles_own_modes_and_sets_one_by_its_name():
    with rig(simulate("static", seed=0, duration=120.0)) as r:
        assert wait_until(lambda: r.service.modes.table(1) is not None), "no AVAILABLE_MODES list"
        hb = r.store.snapshot(1)["heartbeat"]
        body = r.service.mode_table(1, hb)
        done = r.wait(r.service.submit_mode("autoland"), lambda x: x.confirmed is not None)
        assert wait_until(lambda: (r.service.mode_table(1, hb)["current_mode"] or {}).get("custom_mode") == AUTOLAND)
    assert body["source"] == "vehicle" and [(m["number"], m["name"]) for m in body["modes"]] == list(MODES.items())
    assert all(m["selectable"] for m in body["modes"])
    assert body["modes"][2]["standard_mode"] == mavlink.MAV_STANDARD_MODE_CRUISE
    assert done.state == "accepted" and done.params == {"mode": "AUTOLAND", "custom_mode": AUTOLAND}, done


def test_through_thirty_percent_loss_both_ways_the_list_completes_and_a_mode_change_goes_through():
    # each try gets through both ways with p = 0.7 * 0.7: ten resends leave a failure chance of 0.51^11 = 6e-4
    patient = CommandSettings(retry_interval=1.0, retries=10)
    with rig(simulate("static", seed=0, duration=200.0), commands=patient, drop_up=random_loss(0.3, 1),
             drop_down=random_loss(0.3, 2), first_only=False, lost_after=10.0) as r:
        assert wait_until(lambda: r.service.modes.table(1) is not None, 60.0), "the list never completed"
        names = [m.name for m in r.service.modes.table(1)]
        done = r.wait(r.service.submit_mode("LOITER"), timeout=60.0)
        dropped = len(r.relay.dropped)
    assert names == list(MODES.values())
    assert done.state == "accepted" and r.vehicle.mode == "LOITER", done
    assert dropped > 100  # the relay did lose packets both ways


def test_a_list_with_gaps_asks_for_the_missing_entries_and_unselectable_modes_are_not_offered():
    modes = VehicleModes(retry_interval=1.0, max_asks=3)
    modes.heard(7)
    assert modes.due(0.0) == [(7, 0)]
    modes.asked(7, 0.0)
    assert modes.due(0.5) == []  # waiting for the answer
    flags = mavlink.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE
    modes.on_mode(AvailableMode(1.0, 7, 3, 1, 0, 0, 0, "MANUAL"))
    modes.on_mode(AvailableMode(1.0, 7, 3, 3, 0, 9, flags, "HIDDEN"))
    assert modes.due(1.0) == [(7, 2)] and modes.table(7) is None  # only the lost one again
    modes.asked(7, 1.0)
    modes.on_mode(AvailableMode(2.0, 7, 3, 2, 0, 12, 0, "LOITER"))
    assert [m.name for m in modes.table(7)] == ["MANUAL", "LOITER", "HIDDEN"] and modes.due(9.0) == []
    body = mode_table_body(7, Heartbeat(0.0, 7, 1, 16, 3, 0, 0, False), modes.table(7))
    assert [m["selectable"] for m in body["modes"]] == [True, True, False] and body["source"] == "vehicle"
    table = mode_table_body(7, Heartbeat(0.0, 7, 1, 16, 3, 0, 0, False))
    assert table["source"] == "table" and {"number": 12, "name": "LOITER", "selectable": True,
                                           "standard_mode": None} in table["modes"]
    refusing = VehicleModes(max_asks=2)
    refusing.heard(3)
    refusing.refused(3)
    assert refusing.due(0.0) == []
