"""Parameters and arming against the simulated autopilot over real UDP on 127.0.0.1: the list read (and
completed by index reads when 30 % of the packets are lost both ways), sets confirmed, rounded and refused,
a batch through the loss, arming refused with the vehicle's pre-arm reasons and accepted through retries;
the REST routes (token, confirmation, progress, search)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from backend.link.commands import CommandRefused, CommandSettings
from backend.link.decode import Parameter
from backend.link.params import NO_INDEX, ParamInvalid, ParamService, ParamSettings, float32, stored_value
from backend.link.spec import mavlink
from backend.sim import simulate
from backend.sim.vehicle import SimVehicle, VehicleSettings
from backend.sim.vehicle_params import DEFAULTS
from tests.backend.test_commands import AUTH, TOKEN, free_udp_port, random_loss, rig
from tests.waiting import wait_until

FINAL_SET = ("confirmed", "rounded", "refused", "timed_out")
LOSS = 0.3
CALIBRATION = {**{f"COMPASS_OFS_{a}": v for a, v in zip("XYZ", (112.5, -48.25, 301.0), strict=True)},
               **{f"COMPASS_DIA_{a}": v for a, v in zip("XYZ", (1.02, 0.97, 1.01), strict=True)},
               **{f"COMPASS_ODI_{a}": v for a, v in zip("XYZ", (0.013, -0.021, 0.004), strict=True)},
               **{f"INS_ACCOFFS_{a}": v for a, v in zip("XYZ", (0.11, -0.07, 0.32), strict=True)},
               **{f"INS_ACCSCAL_{a}": v for a, v in zip("XYZ", (1.001, 0.998, 1.003), strict=True)}}


@pytest.fixture(scope="module")
def static():
    return simulate("static", seed=1, duration=900.0)  # outlasts any test here at 10x (a 30 % lossy list takes long)


def finished(r, set_id: int):
    assert wait_until(lambda: r.params.get(set_id).state in FINAL_SET), r.params.get(set_id)
    return r.params.get(set_id)


def test_stored_value_is_ardupilots_cast():
    assert stored_value(0.1, mavlink.MAV_PARAM_TYPE_REAL32) == float32(0.1) != 0.1
    assert stored_value(1.5, mavlink.MAV_PARAM_TYPE_INT8) == 1.0
    assert stored_value(2.996, mavlink.MAV_PARAM_TYPE_INT16) == 3.0  # +0.01 then truncated
    assert stored_value(-1.5, mavlink.MAV_PARAM_TYPE_INT8) == -1.0
    assert stored_value(300.0, mavlink.MAV_PARAM_TYPE_INT8) == 127.0


def test_the_list_completes_and_sets_are_confirmed_rounded_or_refused(static):
    with rig(static) as r:
        status = r.params.request_list()
        assert status.state == "requesting" and status.total is None
        assert wait_until(lambda: r.params.status().state != "requesting"), r.params.status()
        status = r.params.status()
        assert status.state == "complete" and status.received == status.total == len(DEFAULTS), status
        assert status.missing_count == 0 and status.reads == 0  # nothing lost on loopback
        names = [e.name for e in r.params.params(search="compass_ofs")]
        assert names == ["COMPASS_OFS_X", "COMPASS_OFS_Y", "COMPASS_OFS_Z"]
        sysid = r.params.params(search="SYSID_THISMAV")[0]
        assert sysid.value == 1.0 and sysid.param_type == mavlink.MAV_PARAM_TYPE_INT8

        plain = finished(r, r.params.submit_set("compass_ofs_x", 12.3).id)
        assert plain.state == "confirmed" and plain.stored == float32(12.3) and plain.previous == 0.0, plain
        assert plain.text == "confirmed: COMPASS_OFS_X = 12.3 (was 0)"
        assert r.vehicle.params.values["COMPASS_OFS_X"] == float32(12.3)
        assert r.params.params(search="COMPASS_OFS_X")[0].value == float32(12.3)  # the table follows

        rounded = finished(r, r.params.submit_set("COMPASS_USE", 0.6).id)
        assert rounded.state == "rounded" and rounded.stored == 0.0, rounded
        assert rounded.text.startswith("rounded to 0, not 0.6") and "INT8" in rounded.text

        refused = finished(r, r.params.submit_set("SYSID_SW_TYPE", 3).id)
        assert refused.state == "refused" and "Param write denied (SYSID_SW_TYPE)" in refused.text, refused
        assert r.vehicle.params.values["SYSID_SW_TYPE"] == 0.0

        with pytest.raises(ParamInvalid, match="no parameter NO_SUCH_PARAM"):
            r.params.submit_set("NO_SUCH_PARAM", 1.0)  # the complete list does not have it
        with pytest.raises(ParamInvalid, match="finite"):
            r.params.submit_set("COMPASS_OFS_Y", math.nan)
        with pytest.raises(ParamInvalid, match="twice"):
            r.params.submit_batch([("COMPASS_OFS_Y", 1.0), ("compass_ofs_y", 2.0)])


def test_an_unanswered_set_times_out_after_its_retries(static):
    with rig(static, params=ParamSettings(retry_interval=0.2, retries=2)) as r:
        record = finished(r, r.params.submit_set("NOT_LISTED_YET", 1.0).id)  # the list was never read
        assert record.state == "timed_out" and record.attempts == 3, record
        assert "may not have this parameter" in record.text


def test_one_set_per_parameter_at_a_time(static):
    with rig(static, params=ParamSettings(retry_interval=30.0)) as r:
        r.relay.rules["down"] = lambda m: m.get_type() == "PARAM_VALUE"  # no answer comes
        r.relay.first_only = False
        r.params.submit_set("COMPASS_OFS_Z", 5.0)
        with pytest.raises(CommandRefused, match="one set per parameter"):
            r.params.submit_set("COMPASS_OFS_Z", 6.0)


def test_thirty_percent_loss_both_ways_list_batch_and_arming_complete(static):
    """The issue's bar: with 30 % of packets dropped each way, the list completes (its gaps read by index), a
    calibration upload completes with every value read back equal, and arming completes through retries."""
    # a round trip gets through with p = 0.7 x 0.7 = 0.49: 4 attempts (the default 3 retries) all fail 7 % of the
    # time (a loaded run saw it); 9 attempts 0.2 %, sent within the 4.5 s the simulator takes them as retries
    with rig(static, CommandSettings(retry_interval=0.5, retries=8), lost_after=10.0, first_only=False,
             drop_up=random_loss(LOSS, 1), drop_down=random_loss(LOSS, 2),
             params=ParamSettings(retries=20)) as r:
        r.params.request_list()
        assert wait_until(lambda: r.params.status().state != "requesting", 60.0), r.params.status()
        status = r.params.status()
        assert status.state == "complete" and status.received == len(DEFAULTS), status
        assert status.reads > 0, status  # packets of the stream were lost and read again by index

        batch = r.params.submit_batch(CALIBRATION)
        assert len({s.batch for s in batch}) == 1 and batch[0].batch is not None
        done = [finished(r, s.id) for s in batch]
        assert [s.state for s in done] == ["confirmed"] * len(CALIBRATION), [(s.name, s.text) for s in done]
        assert max(s.attempts for s in done) > 1  # answers were lost and the sets sent again
        assert {n: r.vehicle.params.values[n] for n in CALIBRATION} == {n: float32(v) for n, v in CALIBRATION.items()}

        armed = r.service.submit_arm(True)
        done_arm = r.wait(armed, lambda x: x.confirmed is not None, timeout=60.0)
        assert done_arm.state == "accepted" and done_arm.confirmed is True and r.vehicle.armed, done_arm
        assert r.executed(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == 1  # retries answered, not armed twice
    ups = [m for m in r.relay.dropped if m.get_type() in ("PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST")]
    downs = [m for m in r.relay.dropped if m.get_type() == "PARAM_VALUE"]
    assert ups and downs  # the loss hit both ways


def test_arming_refused_with_the_vehicles_prearm_reasons_then_forced(static):
    with rig(static) as r:
        cal = r.service.submit_calibration("mag")  # the static vehicle is never turned: it keeps running
        r.wait(cal, lambda x: x.state == "in_progress")
        refused = r.wait(r.service.submit_arm(True), lambda x: x.state == "failed" and x.vehicle_text)
        assert "PreArm: Compass calibration running" in refused.text, refused
        assert not r.vehicle.armed
        forced = r.wait(r.service.submit_arm(True, force=True), lambda x: x.confirmed is not None)
        assert forced.state == "accepted" and forced.confirmed and forced.params == {"arm": True, "force": True}
        assert r.vehicle.armed
        disarmed = r.wait(r.service.submit_arm(False), lambda x: x.confirmed is not None)
        assert disarmed.state == "accepted" and disarmed.confirmed and not r.vehicle.armed, disarmed


def test_rest_params_and_arming_token_confirmation_progress_search(static):
    port = free_udp_port()
    settings = Settings(link=f"udpin:127.0.0.1:{port}", token=TOKEN, ws_rate_hz=20.0, health_interval_s=0.1)
    vehicle_settings = VehicleSettings(speed=1.0, rates={"HIGHRES_IMU": 10.0})  # the station asks 200 Hz of it
    with TestClient(create_app(settings)) as c, SimVehicle(static, f"udpout:127.0.0.1:{port}", vehicle_settings) as v:
        v.start()
        assert wait_until(lambda: c.get("/api/params").status_code == 200), c.get("/api/params").json()
        assert c.get("/api/params").json()["status"]["state"] == "idle"
        assert c.post("/api/params/refresh").status_code == 401
        assert c.post("/api/params/refresh", headers=AUTH).status_code == 202
        assert wait_until(lambda: c.get("/api/params").json()["status"]["state"] == "complete")
        found = c.get("/api/params", params={"search": "accscal"}).json()
        assert found["matches"] == 3 and [p["name"] for p in found["params"]] == [
            "INS_ACCSCAL_X", "INS_ACCSCAL_Y", "INS_ACCSCAL_Z"] and found["params"][0]["type"] == "REAL32"
        assert found["status"]["received"] == found["status"]["total"] == len(DEFAULTS)

        unconfirmed = c.put("/api/params/INS_ACCSCAL_X", json={"value": 1.01}, headers=AUTH)
        assert unconfirmed.status_code == 428 and "confirm" in unconfirmed.json()["detail"]
        assert c.put("/api/params/INS_ACCSCAL_X", json={"value": 1.01, "confirm": True}).status_code == 401
        unknown = c.put("/api/params/NO_SUCH", json={"value": 1, "confirm": True}, headers=AUTH)
        assert unknown.status_code == 409, unknown.json()  # the vehicle has no such parameter
        created = c.put("/api/params/INS_ACCSCAL_X", json={"value": 1.01, "confirm": True}, headers=AUTH)
        assert created.status_code == 201 and created.json()["state"] == "queued", created.json()
        url = f"/api/params/sets/{created.json()['id']}"
        assert wait_until(lambda: c.get(url).json()["state"] in FINAL_SET)
        assert c.get(url).json()["state"] == "confirmed" and c.get(url).json()["stored"] == float32(1.01), \
            c.get(url).json()
        batch = c.post("/api/params/batch", json={"values": {"INS_ACCOFFS_X": 0.2, "COMPASS_USE": 2.5},
                                                  "confirm": True}, headers=AUTH)
        assert batch.status_code == 201 and len(batch.json()) == 2
        assert wait_until(lambda: all(s["state"] in FINAL_SET for s in c.get("/api/params/sets").json()))
        states = {s["name"]: s["state"] for s in c.get("/api/params/sets").json()}
        assert states == {"INS_ACCSCAL_X": "confirmed", "INS_ACCOFFS_X": "confirmed", "COMPASS_USE": "rounded"}
        assert c.get("/api/params/sets/999").status_code == 404

        arm = {"kind": "arm", "arm": True}
        assert c.post("/api/commands", json=arm, headers=AUTH).status_code == 428
        force = c.post("/api/commands", json={**arm, "confirm": True, "force": True}, headers=AUTH)
        assert force.status_code == 428 and "confirm_force" in force.json()["detail"]
        created = c.post("/api/commands", json={**arm, "confirm": True}, headers=AUTH)
        assert created.status_code == 201 and created.json()["kind"] == "arm"
        url = f"/api/commands/{created.json()['id']}"
        assert wait_until(lambda: c.get(url).json()["confirmed"] is not None), c.get(url).json()
        assert c.get(url).json()["state"] == "accepted" and v.armed


def test_no_live_link_no_params():
    with TestClient(create_app(Settings(token=TOKEN)), headers=dict(AUTH)) as c:
        assert c.get("/api/params").status_code == 409
        assert c.put("/api/params/X", json={"value": 1, "confirm": True}).status_code == 409
        assert c.get("/api/params/sets").json() == []


class VectorLink:
    """A link to a vehicle answering as ArduPilot does for a vector parameter: setting one element echoes every
    element (AP_Param notifies the whole Vector3f), the others as they still are, before their own sets."""

    def __init__(self) -> None:
        self.router = SimpleNamespace(vehicles={1: (1, 1)})
        self.health = SimpleNamespace(vehicles=[1])
        self.sent: list = []

    def add_tick_hook(self, hook) -> None:
        self.tick = hook

    def send(self, msg) -> None:
        self.sent.append(msg)


def test_an_echo_of_a_vector_siblings_old_value_is_not_a_refusal():
    """Against ArduPlane SITL a batch of COMPASS_DIA_X/Y/Z had DIA_Y and DIA_Z taken as refused: DIA_X's echo of
    the whole vector (Y and Z still 1) came before their own echoes."""
    link = VectorLink()
    params = ParamService(link)
    real = mavlink.MAV_PARAM_TYPE_REAL32
    for i, name in enumerate(("COMPASS_DIA_X", "COMPASS_DIA_Y", "COMPASS_DIA_Z")):
        params.on_param(1, Parameter(0.0, name, 1.0, real, i, 3))
    batch = params.submit_batch({"COMPASS_DIA_X": 1.01, "COMPASS_DIA_Y": 0.97, "COMPASS_DIA_Z": 1.02}, 1)
    link.tick(0.0)
    assert len(link.sent) == 3
    for name, value in (("COMPASS_DIA_X", 1.01), ("COMPASS_DIA_Y", 1.0), ("COMPASS_DIA_Z", 1.0)):  # X's notify
        params.on_param(1, Parameter(0.0, name, float32(value), real, NO_INDEX, 3))
    states = {r.name: params.get(r.id).state for r in batch}
    assert states == {"COMPASS_DIA_X": "confirmed", "COMPASS_DIA_Y": "sent", "COMPASS_DIA_Z": "sent"}, states
    params.on_param(1, Parameter(0.0, "COMPASS_DIA_Y", float32(0.97), real, NO_INDEX, 3))  # their own echoes
    params.on_status(1, "Param write denied (COMPASS_DIA_Z)")  # a refusal says so
    assert [params.get(r.id).state for r in batch] == ["confirmed", "confirmed", "refused"]
