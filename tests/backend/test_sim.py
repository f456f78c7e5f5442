"""The flapping-wing simulator: truth consistency, scenarios and sensor models against known truth."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from numba import njit

from backend.sim import SCENARIOS, ImuParams, MagParams, SensorParams, simulate, write_csv
from backend.sim.params import GRAVITY, FlightParams
from backend.sim.signals import derivative
from estimators import quaternion as quat
from estimators.geodesy import lla_to_ned, pressure_altitude

G_NED = np.array([0.0, 0.0, GRAVITY])


@pytest.fixture(scope="module")
def circuit():
    return simulate("circuit", seed=0)


@pytest.fixture(scope="module")
def calm():
    """Calm air, flapping on."""
    return simulate("circuit", seed=0, gust=0.0)


@pytest.fixture(scope="module")
def calm_rigid():
    """Calm air, flapping effects off (heave = 0)."""
    return simulate("circuit", seed=0, gust=0.0, heave=0.0)


@pytest.fixture(scope="module")
def calibration():
    return simulate("calibration", seed=0)


@njit(cache=False)  # a cache keyed on pytest's module name breaks other importers
def _integrate_gyro(q0: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """Second-order Magnus (trapezoid + commutator) integration of body rates into attitude."""
    out = np.empty((omega.shape[0], 4))
    out[0] = q0
    for k in range(omega.shape[0] - 1):
        rv = 0.5 * (omega[k] + omega[k + 1]) * dt + dt * dt / 12.0 * np.cross(omega[k], omega[k + 1])
        out[k + 1] = quat.normalize_one(quat.multiply_one(out[k], quat.from_rotation_vector_one(rv)))
    return out


def _cruise(truth) -> np.ndarray:
    return (truth.t > 40.0) & (truth.t < 240.0)


# --------------------------------------------------------------------------- determinism, API
def test_same_seed_same_flight_other_seed_differs():
    a, b = simulate("circuit", seed=7, duration=100.0), simulate("circuit", seed=7, duration=100.0)
    c = simulate("circuit", seed=8, duration=100.0)
    for name in ("imu_t", "gyro", "accel", "mag", "pressure", "gps_t", "gps_lla", "gps_vel", "throttle"):
        np.testing.assert_array_equal(getattr(a.sensors, name), getattr(b.sensors, name))
    np.testing.assert_array_equal(a.truth.q, b.truth.q)
    assert not np.array_equal(a.sensors.gyro, c.sensors.gyro)
    assert not np.array_equal(a.truth.q, c.truth.q)  # gusts are seeded too


def test_bad_requests_raise():
    assert set(SCENARIOS) >= {"circuit", "calibration", "static"}
    with pytest.raises(ValueError, match="unknown scenario"):
        simulate("loop_the_loop")
    with pytest.raises(ValueError, match="unknown simulate options"):
        simulate("static", heav=0.0)
    with pytest.raises(ValueError, match="heave"):
        simulate("static", heave=-0.01)
    with pytest.raises(ValueError, match="duration"):
        simulate("static", duration=float("nan"))
    with pytest.raises(ValueError, match="at least"):
        simulate("circuit", duration=30.0)
    with pytest.raises(ValueError, match="divide"):
        simulate("static", duration=5.0, sensors=SensorParams(mag=MagParams(rate=30.0)))


def test_five_minute_circuit_simulates_in_seconds():
    start = time.perf_counter()
    simulate("circuit", seed=1, duration=300.0)
    assert time.perf_counter() - start < 5.0


# --------------------------------------------------------------------------- truth consistency
@pytest.mark.parametrize("scenario", ["circuit", "calibration"])
def test_true_gyro_integrates_to_true_attitude(scenario, circuit, calibration):
    truth = (circuit if scenario == "circuit" else calibration).truth
    q = _integrate_gyro(truth.q[0], truth.omega, truth.t[1] - truth.t[0])
    error_deg = np.degrees(quat.angle_between(q, truth.q))
    assert truth.t[-1] > 100.0
    assert error_deg.max() < 0.05


def test_velocity_and_acceleration_are_derivatives_of_position(circuit):
    tr = circuit.truth
    dt = tr.t[1] - tr.t[0]
    sensor = (tr.pos_ned, tr.vel_ned, tr.accel_ned)
    for pos, vel, acc in (sensor, (tr.centroid_pos_ned, tr.centroid_vel_ned, None)):
        np.testing.assert_allclose(derivative(pos, dt)[2:-2], vel[2:-2], atol=5e-3)
        if acc is not None:  # 4th-order differences of the 15 Hz heave harmonic leave ~0.02 m/s^2
            np.testing.assert_allclose(derivative(vel, dt)[2:-2], acc[2:-2], atol=0.1)
    np.testing.assert_allclose(tr.pos_ned[:, 2], tr.centroid_pos_ned[:, 2] - tr.heave, atol=1e-12)
    expected = np.einsum("nji,nj->ni", quat.to_matrix(tr.q[::50]), tr.accel_ned[::50] - G_NED)
    np.testing.assert_allclose(tr.specific_force[::50], expected, atol=1e-9)


def test_at_rest_level_specific_force_is_minus_g():
    tr = simulate("static", duration=10.0).truth
    assert tr.still.all()
    np.testing.assert_allclose(tr.specific_force, np.tile([0.0, 0.0, -GRAVITY], (tr.t.size, 1)), atol=1e-12)
    np.testing.assert_allclose(tr.euler[:, :2], 0.0, atol=1e-12)
    np.testing.assert_array_equal(tr.omega, 0.0)


def test_coordinated_turn_specific_force_in_body_xz_plane(calm_rigid, calm):
    tr = calm_rigid.truth
    speed = np.hypot(tr.centroid_vel_ned[:, 0], tr.centroid_vel_ned[:, 1])
    yaw_rate = np.gradient(np.unwrap(tr.euler[:, 2]), tr.t)
    radius = FlightParams().corner_radius
    steady_turn = _cruise(tr) & (np.abs(yaw_rate - speed / radius) < 1e-4)
    assert steady_turn.sum() > 2000
    f = tr.specific_force[steady_turn]
    assert np.abs(f[:, 1]).max() < 1e-9
    bank = np.arctan(speed[steady_turn] ** 2 / (radius * GRAVITY * np.cos(tr.euler[steady_turn, 1])))
    np.testing.assert_allclose(tr.euler[steady_turn, 0], bank, atol=np.radians(0.05))
    assert np.degrees(tr.euler[steady_turn, 0]).mean() > 9.0  # ~atan(6.5^2 / (25 g))
    # with flapping the heave leans with the bank: f_y oscillates but averages out
    f_flap = calm.truth.specific_force[steady_turn]
    assert np.abs(f_flap[:, 1]).max() > 1.0
    assert abs(f_flap[:, 1].mean()) < 0.05


def test_wingbeat_leaves_a_body_frame_tilt_bias(calm, calm_rigid):
    """ESTIMATORS.md: heave x pitch oscillation does not average out in the body frame."""
    bias = []
    for result in (calm, calm_rigid):
        tr = result.truth
        yaw_rate = np.gradient(np.unwrap(tr.euler[:, 2]), tr.t)
        straight = _cruise(tr) & (np.abs(yaw_rate) < 1e-4)
        f = tr.specific_force[straight]
        bias.append(np.degrees(np.arctan2(f[:, 0].mean(), -f[:, 2].mean()) - tr.euler[straight, 1].mean()))
    assert abs(bias[0]) > 1.5
    assert abs(bias[1]) < 1e-6


# --------------------------------------------------------------------------- scenarios
def test_circuit_covers_the_sports_field(calm, circuit):
    for result, tol in ((calm, 0.5), (circuit, 4.0)):
        tr = result.truth
        cruise = _cruise(tr)
        north, east = tr.centroid_pos_ned[cruise, 0], tr.centroid_pos_ned[cruise, 1]
        assert abs(np.ptp(north) - 158.0) < tol and abs(np.ptp(east) - 78.0) < tol
        assert abs(north.mean()) < 15.0 and abs(east.mean()) < 10.0  # centred on the field
    tr = circuit.truth
    speed = np.hypot(tr.centroid_vel_ned[_cruise(tr), 0], tr.centroid_vel_ned[_cruise(tr), 1])
    assert 6.0 < speed.mean() < 7.0
    assert 20.0 < -tr.centroid_pos_ned[_cruise(tr), 2].mean() < 30.0
    assert tr.still[: int(4.0 / (tr.t[1] - tr.t[0]))].all() and tr.still[-100:].all()  # launch, landing
    assert -tr.pos_ned[-1, 2] < 0.5
    climb = -tr.centroid_vel_ned[:, 2]
    assert 1.5 < climb.max() < 2.6 and 0.8 < -climb.min() < 5.0


def test_heave_amplitude_and_frequency_as_set():
    tr = simulate("circuit", seed=2, gust=0.0, heave=0.05, flap_frequency=4.0, heave_harmonics=()).truth
    cruise = _cruise(tr)
    np.testing.assert_allclose(np.abs(tr.heave[cruise]).max(), 0.05, rtol=1e-3)
    np.testing.assert_allclose(tr.wingbeat_freq[cruise], 4.0)
    np.testing.assert_allclose(tr.heave[cruise], 0.05 * np.sin(tr.wingbeat_phase[cruise]), atol=1e-9)
    acc = tr.accel_ned[cruise, 2] - np.mean(tr.accel_ned[cruise, 2])
    spectrum = np.abs(np.fft.rfft(acc))
    freqs = np.fft.rfftfreq(acc.size, tr.t[1] - tr.t[0])
    assert abs(freqs[np.argmax(spectrum)] - 4.0) < 0.02
    np.testing.assert_allclose(np.abs(acc).max(), (2 * np.pi * 4.0) ** 2 * 0.05, rtol=0.05)
    # default: 3 cm fundamental (harmonics on top), and heave = 0 switches flapping effects off
    default = simulate("circuit", seed=2, duration=120.0, gust=0.0).truth
    flying = (default.t > 40.0) & (default.t < 80.0)
    fundamental = 2.0 * np.mean(default.heave[flying] * np.sin(default.wingbeat_phase[flying]))
    np.testing.assert_allclose(fundamental, 0.03, rtol=0.02)
    off = simulate("circuit", seed=2, duration=120.0, gust=0.0, heave=0.0)
    np.testing.assert_array_equal(off.truth.heave, 0.0)
    assert np.all(off.truth.wingbeat_freq[flying] > 3.0)  # the motor still runs


def test_wingbeat_frequency_follows_throttle(circuit):
    tr, s = circuit.truth, circuit.sensors
    running = tr.throttle >= 0.1
    np.testing.assert_allclose(tr.wingbeat_freq[running], 3.0 + 2.0 * tr.throttle[running], rtol=1e-12)
    np.testing.assert_array_equal(tr.wingbeat_freq[tr.throttle == 0.0], 0.0)
    assert tr.wingbeat_freq.max() > 4.6 and 4.0 < np.median(tr.wingbeat_freq[_cruise(tr)]) < 4.3
    assert np.median(np.diff(s.throttle_t)) == pytest.approx(0.02)
    np.testing.assert_array_equal(s.throttle, np.interp(s.throttle_t, tr.t, tr.throttle))
    # the wingbeat shows in the gyro: spectral peak at the cruise wingbeat frequency
    cruise = _cruise(tr)
    rate = s.gyro[cruise, 1] - s.gyro[cruise, 1].mean()
    freqs = np.fft.rfftfreq(rate.size, 0.005)
    band = (freqs > 1.0) & (freqs < 6.0)
    peak = freqs[band][np.argmax(np.abs(np.fft.rfft(rate))[band])]
    assert abs(peak - np.median(tr.wingbeat_freq[cruise])) < 0.2


def test_calibration_covers_the_sphere_with_enough_still_orientations(calibration):
    tr = calibration.truth
    assert tr.still[: int(5.0 / (tr.t[1] - tr.t[0]))].all()  # gyro still at start
    np.testing.assert_array_equal(tr.throttle, 0.0)
    np.testing.assert_array_equal(tr.heave, 0.0)
    n = np.arange(200) + 0.5  # Fibonacci sphere of test directions
    polar, azimuth = np.arccos(1.0 - 2.0 * n / 200), np.pi * (1.0 + 5**0.5) * n
    directions = np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)],
                          axis=1)
    field = quat.rotate(tr.q, tr.mag_field_ned / np.linalg.norm(tr.mag_field_ned), inverse=True)
    nearest = np.degrees(np.arccos(np.clip((field @ directions.T).max(axis=0), -1.0, 1.0)))
    assert nearest.max() < 35.0
    # distinct still orientations (gravity in body >= 20 deg apart, each held >= 2.5 s)
    gravity = quat.rotate(tr.q, np.array([0.0, 0.0, 1.0]), inverse=True)
    edges = np.flatnonzero(np.diff(np.r_[0, tr.still.astype(int), 0]))
    distinct: list[np.ndarray] = []
    for start, end in zip(edges[::2], edges[1::2], strict=True):
        if tr.t[end - 1] - tr.t[start] >= 2.5:
            g = gravity[start]
            if all(np.degrees(np.arccos(np.clip(g @ d, -1, 1))) > 20.0 for d in distinct):
                distinct.append(g)
    assert len(distinct) >= 9
    faces = {(int(np.argmax(np.abs(d))), bool(d[np.argmax(np.abs(d))] > 0)) for d in distinct
             if np.abs(d).max() > 0.999}
    assert len(faces) == 6  # all six accelerometer faces


# --------------------------------------------------------------------------- sensors
def test_imu_errors_match_their_truth():
    result = simulate("static", seed=4, duration=30.0)
    s, tr = result.sensors, result.truth
    calibrated = (s.accel - tr.accel_offset) @ tr.accel_matrix.T
    np.testing.assert_allclose(calibrated.mean(axis=0), [0.0, 0.0, -GRAVITY], atol=0.01)
    assert np.abs(s.accel.mean(axis=0) - [0.0, 0.0, -GRAVITY]).max() > 0.05  # raw is off
    np.testing.assert_allclose(s.gyro.mean(axis=0), tr.gyro_bias.mean(axis=0), atol=2e-4)
    assert np.linalg.norm(tr.gyro_bias[0]) > 1e-3 and not np.array_equal(tr.gyro_bias[0], tr.gyro_bias[-1])
    clipped = simulate("static", seed=4, duration=2.0, sensors=SensorParams(imu=ImuParams(accel_range=5.0)))
    assert np.abs(clipped.sensors.accel).max() <= 5.0 + 1e-9
    assert np.isclose(np.abs(clipped.sensors.accel[:, 2]), 5.0, atol=1e-2).all()


def test_magnetometer_iron_and_pulses_match_their_truth(calibration):
    s, tr = calibration.sensors, calibration.truth
    field = (s.mag - tr.mag_hard_iron) @ tr.mag_soft_iron.T
    expected = quat.rotate(tr.q[np.searchsorted(tr.t, s.mag_t)], tr.mag_field_ned, inverse=True)
    residual = np.linalg.norm(field - expected, axis=1)
    pulsed = np.isin(s.mag_t, tr.mag_spike_t)
    assert pulsed.any() and residual[pulsed].min() > 0.1
    assert residual[~pulsed].max() < 0.02  # noise only
    assert np.linalg.norm(tr.mag_field_ned) == pytest.approx(0.45)
    assert np.degrees(np.arctan2(tr.mag_field_ned[2], np.hypot(*tr.mag_field_ned[:2]))) == pytest.approx(30.0)
    assert tr.declination == pytest.approx(-0.052)


def test_gps_rate_latency_and_honest_accuracy():
    result = simulate("static", seed=5, duration=1800.0)
    s, tr = result.sensors, result.truth
    gaps = np.diff(s.gps_t)
    assert np.median(gaps) == pytest.approx(0.2)
    for start in s.gps_t[:-1][gaps > 0.3]:  # every gap is a recorded dropout
        assert any(a - 0.2 <= start + 0.2 and start < b for a, b in tr.gps_dropouts)
    assert len(tr.gps_dropouts) > 0
    latency = result.gps_arrival_t - s.gps_t
    assert latency.min() >= 0.1 and latency.max() <= 0.12
    idx = np.searchsorted(tr.t, s.gps_t)
    np.testing.assert_allclose(tr.t[idx], s.gps_t)  # t is the validity time of the truth sample
    error = lla_to_ned(s.gps_lla, tr.origin_lla) - tr.pos_ned[idx]
    h_acc, v_acc, speed_acc = s.gps_acc.T
    assert 0.5 < np.median(h_acc) < 1.0 and 1.0 < np.median(v_acc) < 1.5
    assert 0.75 < np.std(error[:, :2] / h_acc[:, None]) < 1.3
    assert 0.7 < np.std(error[:, 2] / v_acc) < 1.4
    assert 0.9 < np.std((s.gps_vel - tr.vel_ned[idx]) / speed_acc[:, None]) < 1.1
    lag = np.corrcoef(error[1:, 0], error[:-1, 0])[0, 1]
    assert lag > 0.5  # correlated, not white


def test_baro_fault_inside_the_truth_window(circuit):
    s, tr = circuit.sensors, circuit.truth
    start, end = tr.baro_fault
    assert 60.0 < start < end <= 200.0 and end - start == pytest.approx(10.0)
    height = pressure_altitude(s.pressure, tr.sea_level_pressure) - tr.origin_lla[2]
    error = height + tr.pos_ned[np.searchsorted(tr.t, s.baro_t), 2]
    inside = (s.baro_t >= start) & (s.baro_t <= end)
    assert np.abs(error[~inside]).max() < 2.5
    assert np.abs(error[inside]).mean() > 5.0
    clean = simulate("circuit", seed=0, baro_fault=False)
    assert clean.truth.baro_fault is None
    np.testing.assert_allclose(clean.sensors.pressure[~inside], s.pressure[~inside])
    assert np.abs(s.temperature - 28.0).max() < 0.5


def test_write_csv_files_and_attitude_input_format(tmp_path):
    result = simulate("calibration", seed=1, duration=20.0)
    paths = write_csv(result, tmp_path)
    assert {p.name for p in paths} == {"imu.csv", "mag.csv", "baro.csv", "gps.csv", "throttle.csv",
                                        "truth.csv", "attitude_input.csv", "meta.json"}
    with open(tmp_path / "attitude_input.csv") as handle:
        assert handle.readline().strip() == "t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z"
    table = np.loadtxt(tmp_path / "attitude_input.csv", delimiter=",", skiprows=1)
    s = result.sensors
    assert table.shape == (s.imu_t.size, 10)
    np.testing.assert_allclose(table[:, 1:4], s.gyro, rtol=1e-9, atol=1e-12)
    held = np.searchsorted(s.mag_t, s.imu_t, side="right") - 1
    np.testing.assert_allclose(table[:, 7:], s.mag[held], rtol=1e-9)
    with open(tmp_path / "imu.csv") as handle:
        assert handle.readline().strip() == "t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z"
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["scenario"] == "calibration" and meta["seed"] == 1 and meta["baro_fault_s"] is None
    np.testing.assert_allclose(meta["mag_hard_iron_gauss"], result.truth.mag_hard_iron)
    gps = np.loadtxt(tmp_path / "gps.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(gps[:, 1] - gps[:, 0], result.gps_arrival_t - s.gps_t, atol=1e-6)


# --------------------------------------------------------------------------- hand launch
def test_hand_launch_starts_in_flight_with_the_turn_on_bias():
    """Recorded from the throw: moving, flapping and climbing from the first sample; the same vehicle
    as the calibration run (same accelerometer and iron), its gyro bias off by up to 1 deg/s per axis
    and drifting by up to 0.05 deg/s per minute besides the random walk."""
    flight, bench = simulate("handlaunch", seed=5), simulate("calibration", seed=5, duration=10.0)
    tr = flight.truth
    assert tr.launch_t == 0.0 and not tr.still[tr.t < 250.0].any() and tr.still[-1]  # still once landed
    assert np.hypot(*tr.vel_ned[0, :2]) == pytest.approx(FlightParams().throw_speed, abs=0.5)
    assert tr.wingbeat_freq[0] > 3.0 and tr.centroid_vel_ned[400, 2] < -0.2  # flapping, climbing
    assert tr.baro_fault is None and tr.t[-1] == pytest.approx(300.0)
    q = _integrate_gyro(tr.q[0], tr.omega, tr.t[1] - tr.t[0])
    assert np.degrees(quat.angle_between(q, tr.q)).max() < 0.05  # the truth is consistent from the throw on
    np.testing.assert_array_equal(tr.accel_offset, bench.truth.accel_offset)
    np.testing.assert_array_equal(tr.mag_hard_iron, bench.truth.mag_hard_iron)
    turn_on = tr.gyro_bias[0] - bench.truth.gyro_bias[0]
    assert np.all(np.abs(turn_on) <= np.radians(1.0)) and np.linalg.norm(turn_on) > np.radians(0.1)
    walk = 4.0 * ImuParams().gyro_bias_walk * np.sqrt(300.0)  # 4 sigma of 300 s of random walk
    assert np.all(np.abs(tr.gyro_bias[-1] - tr.gyro_bias[0]) <= np.radians(0.05) / 60.0 * 300.0 + walk)
    assert bench.truth.launch_t is None
    circuit = simulate("circuit", seed=5, duration=100.0)
    assert circuit.truth.launch_t == FlightParams().launch_time and circuit.truth.still[0]
    np.testing.assert_array_equal(circuit.truth.gyro_bias[0], bench.truth.gyro_bias[0])  # no turn-on change
