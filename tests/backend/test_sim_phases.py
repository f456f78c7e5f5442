"""The simulator flies the modes: each phase's shape (backend.sim.phases), the splice's consistency, and the
vehicle over UDP leaving its script for the mode it is set to."""

from __future__ import annotations

import numpy as np
import pytest

from backend.link.spec import bound_port, mavlink, open_link
from backend.sim import simulate
from backend.sim.phases import BLEND_S, phase_motion, splice
from backend.sim.signals import derivative
from backend.sim.simulate import flight_settings, resimulate
from backend.sim.vehicle import MODE_NUMBERS, MODES, STANDARD_MODES, SimVehicle
from estimators import quaternion as quat
from tests.backend.test_sim import _integrate_gyro

SPLICE_T = 100.0  # s: on the circuit's first lap, at the cruise height
RADIUS = 25.0  # m: FlightParams.corner_radius, the loiter circle's


@pytest.fixture(scope="module")
def circuit():
    return simulate("circuit", seed=0)


def _spliced(flight, phase: str, t: float):
    m = flight.motion
    i = int(np.searchsorted(m.t, t))
    fl, fp = flight_settings(flight.options)
    new = phase_motion(phase, m, i, fl, fp, np.random.default_rng(5))
    return resimulate(flight, splice(m, new, i)), i


def _after(truth, start: float, end: float = np.inf) -> np.ndarray:
    return (truth.t >= start) & (truth.t <= end)


def test_a_splice_keeps_acceleration_and_body_rate_consistent_and_the_sensors_carry_on(circuit):
    spliced, i = _spliced(circuit, "LOITER", SPLICE_T)
    tr, dt = spliced.truth, spliced.truth.t[1] - spliced.truth.t[0]
    window = slice(i - 400, i + int(2 * BLEND_S / dt))  # 2 s before the splice to 3 s past the blend
    np.testing.assert_allclose(derivative(tr.pos_ned, dt)[window], tr.vel_ned[window], atol=5e-3)
    np.testing.assert_allclose(derivative(tr.vel_ned, dt)[window], tr.accel_ned[window], atol=0.1)
    q = _integrate_gyro(tr.q[window.start], tr.omega[window], dt)
    assert np.degrees(quat.angle_between(q, tr.q[window])).max() < 0.05
    step = np.diff(np.unwrap(tr.wingbeat_phase[window]))
    assert (step > 0.0).all() and step.max() < 2.0 * np.pi * 6.0 * dt  # the wingbeat runs on, no jump
    assert np.array_equal(spliced.sensors.gyro[:i], circuit.sensors.gyro[:i])  # the past is the past
    np.testing.assert_array_equal(spliced.truth.gyro_bias, circuit.truth.gyro_bias)  # biases not re-drawn
    assert np.abs(spliced.truth.pos_ned[i + 4000] - circuit.truth.pos_ned[i + 4000]).max() > 10.0  # it left


def test_level_holds_heading_and_height(circuit):
    spliced, i = _spliced(circuit, "LEVEL", SPLICE_T)
    tr = spliced.truth
    h0 = -tr.centroid_pos_ned[i, 2]
    later = _after(tr, SPLICE_T + 10.0, SPLICE_T + 60.0)
    p = tr.centroid_pos_ned[later, :2]
    along = (p[-1] - p[0]) / np.linalg.norm(p[-1] - p[0])
    lateral = (p - p[0]) @ np.array([-along[1], along[0]])
    assert np.abs(lateral).max() < 3.0 and np.linalg.norm(p[-1] - p[0]) > 250.0  # a straight line, 50 s of it
    assert np.abs(-tr.centroid_pos_ned[later, 2] - h0).max() < 2.0
    assert np.degrees(np.abs(tr.euler[later, 0]).mean()) < 5.0  # wings level (gusts aside)


def test_loiter_circles_where_it_was_at_its_height(circuit):
    spliced, i = _spliced(circuit, "LOITER", SPLICE_T)
    tr = spliced.truth
    h0 = -tr.centroid_pos_ned[i, 2]
    laps = _after(tr, SPLICE_T + 10.0, SPLICE_T + 10.0 + 4 * 2 * np.pi * RADIUS / 6.5)  # four laps
    p = tr.centroid_pos_ned[laps, :2]
    radius = np.hypot(*(p - p.mean(axis=0)).T)
    assert abs(radius.mean() - RADIUS) < 3.0 and radius.std() < 3.0, (radius.mean(), radius.std())
    assert np.hypot(*(p.mean(axis=0) - tr.centroid_pos_ned[i, :2])) < RADIUS + 5.0  # beside the entry point
    assert np.abs(-tr.centroid_pos_ned[laps, 2] - h0).max() < 2.0


def test_cruise_flies_laps_of_the_circuit_from_where_it_is(circuit):
    spliced, i = _spliced(circuit, "CRUISE", 60.0)
    tr = spliced.truth
    lap = _after(tr, 60.0, 60.0 + 440.0 / 6.5)  # one lap of the rounded 158 m x 78 m rectangle
    p = tr.centroid_pos_ned[lap, :2]
    far = max(np.hypot(*(p[k] - p).T).max() for k in range(0, p.shape[0], 200))
    assert 150.0 < far < 185.0, far  # its diagonal: sqrt(158^2 + 78^2) = 176 m less the rounded corners
    assert np.hypot(*(p[-1] - p[0])) < 15.0  # back where the lap began
    assert np.abs(-tr.centroid_pos_ned[lap, 2] - 25.0).max() < 2.5


def test_rtl_returns_home_and_circles_it(circuit):
    spliced, _ = _spliced(circuit, "RTL", 150.0)
    tr = spliced.truth
    home = tr.centroid_pos_ned[_after(tr, 240.0), :2]
    assert np.abs(np.hypot(*home.T) - RADIUS).max() < 8.0
    assert np.abs(-tr.centroid_pos_ned[_after(tr, 240.0), 2] - 25.0).max() < 2.0


def test_land_descends_touches_down_and_rests(circuit):
    spliced, i = _spliced(circuit, "LAND", SPLICE_T)
    tr = spliced.truth
    rest = _after(tr, 160.0)
    height = -tr.centroid_pos_ned[:, 2]
    per_second = height[_after(tr, SPLICE_T, 160.0)][::200]
    assert (np.diff(per_second) < 0.3).all() and per_second.max() < height[i] + 1.0  # down, gusts aside
    assert tr.still[rest].all() and not tr.throttle[rest].any()
    assert np.abs(-tr.pos_ned[rest, 2] - 0.15).max() < 0.05  # on the grass


def test_takeoff_from_the_ground_climbs_to_the_cruise_height_then_circles(circuit):
    spliced, i = _spliced(circuit, "TAKEOFF", 2.0)  # before the script's launch at 5 s
    tr = spliced.truth
    assert tr.still[_after(tr, 0.0, 2.4)].all() and not tr.still[_after(tr, 4.0, 10.0)].any()
    high = _after(tr, 40.0)
    assert np.abs(-tr.centroid_pos_ned[high, 2] - 25.0).max() < 1.5
    p = tr.centroid_pos_ned[_after(tr, 60.0), :2]
    radius = np.hypot(*(p - p.mean(axis=0)).T)
    assert abs(radius.mean() - RADIUS) < 3.0  # the loiter after the climb


# --------------------------------------------------------------------------- the vehicle over UDP
@pytest.fixture
def gcs():
    conn = open_link("udpin:127.0.0.1:0", 255, 190)
    yield conn
    conn.close()


def _drain(gcs) -> list:
    out = []
    while (msg := gcs.recv_match(blocking=False)) is not None:
        out.append(msg)
    return out


def _command(vehicle: SimVehicle, gcs, cmd: int, *params: float) -> list:
    """Send a COMMAND_LONG, let the vehicle take it (unpaced), return what it sent meanwhile."""
    gcs.mav.command_long_send(1, 1, cmd, 0, *(list(params) + [0.0] * (7 - len(params))))
    seen: list = []
    t = start = vehicle.sim_time
    while not any(m.get_type() == "COMMAND_ACK" and m.command == cmd for m in seen):
        assert t < start + 5.0, f"no COMMAND_ACK for {cmd} in 5 s of sim time"
        t += 0.05
        vehicle.step_until(t)
        seen += _drain(gcs)
    return seen


def _fly_to(vehicle: SimVehicle, gcs, t: float) -> None:
    """Fly on (unpaced) to sim time ``t`` s, reading what the vehicle sends (a full socket loses packets)."""
    while vehicle.sim_time < t and not vehicle.finished:
        vehicle.step_until(min(t, vehicle.sim_time + 1.0))
        _drain(gcs)


def test_the_vehicle_answers_available_modes_and_sends_current_mode(circuit, gcs):
    with SimVehicle(circuit, f"udpout:127.0.0.1:{bound_port(gcs)}") as vehicle:
        vehicle.step_until(3.0)
        _drain(gcs)
        seen = _command(vehicle, gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES, 0)
        for _ in range(30):
            vehicle.step_until(vehicle.sim_time + 0.05)
            seen += _drain(gcs)
        one = _command(vehicle, gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES, 3)
    modes = [m for m in seen if m.get_type() == "AVAILABLE_MODES"]
    assert [(m.custom_mode, m.mode_name) for m in modes] == list(MODES.items())
    assert {m.number_modes for m in modes} == {len(MODES)} and [m.mode_index for m in modes] == [1, 2, 3, 4, 5, 6, 7, 8]
    assert modes[2].standard_mode == mavlink.MAV_STANDARD_MODE_CRUISE
    assert [(m.mode_index, m.mode_name) for m in one if m.get_type() == "AVAILABLE_MODES"] == [(3, "CRUISE")]
    current = [m for m in seen if m.get_type() == "CURRENT_MODE"]
    assert current and current[-1].custom_mode == MODE_NUMBERS["AUTO"] == current[-1].intended_custom_mode
    assert current[-1].standard_mode == STANDARD_MODES["AUTO"]


def test_the_vehicle_leaves_its_script_for_loiter_then_lands_and_disarms(circuit, gcs):
    with SimVehicle(circuit, f"udpout:127.0.0.1:{bound_port(gcs)}") as vehicle:
        _fly_to(vehicle, gcs, SPLICE_T)
        assert vehicle.armed and vehicle.flying and vehicle.activity == "script"
        _drain(gcs)
        seen = _command(vehicle, gcs, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                        MODE_NUMBERS["LOITER"])
        assert [m.custom_mode for m in seen if m.get_type() == "CURRENT_MODE"] == [MODE_NUMBERS["LOITER"]]
        _fly_to(vehicle, gcs, SPLICE_T + 60.0)
        assert vehicle.activity == "LOITER" and [s.label for s in vehicle.splices] == ["LOITER"]
        took_over = vehicle.splices[0].t
        tr = vehicle.flight.truth
        p = tr.centroid_pos_ned[_after(tr, took_over + 10.0, SPLICE_T + 60.0), :2]
        assert abs(np.hypot(*(p - p.mean(axis=0)).T).mean() - RADIUS) < 4.0  # circling
        _command(vehicle, gcs, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                 MODE_NUMBERS["AUTOLAND"])
        while vehicle.armed and not vehicle.finished:
            _fly_to(vehicle, gcs, vehicle.sim_time + 1.0)
        landed = vehicle.flight.truth
        assert not vehicle.armed and vehicle.at_rest and vehicle.sim_time < circuit.truth.t[-1]
        now = int(np.searchsorted(landed.t, vehicle.sim_time))
        assert -landed.pos_ned[now, 2] < 0.5
        assert 0.0 < took_over - SPLICE_T < 2.0  # splice_lead 0.5 s (at speed inf) after the command came in
