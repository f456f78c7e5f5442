"""Synthetic checks of the complementary filter: alignment, yaw convergence, integration, guards."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from estimators.attitude import (
    PAPER_SETTINGS,
    AttitudeFilter,
    AttitudeSettings,
    align,
    estimate_attitude,
    track_attitude,
)
from estimators.metrics import attitude_errors
from estimators.quaternion import (
    angle_between,
    from_euler,
    from_rotation_vector_one,
    multiply,
    rotate,
    to_euler,
)

G = 9.80665
DIP = np.radians(60.0)
#: no corrections at all: pure gyro integration
GYRO_ONLY = dataclasses.replace(PAPER_SETTINGS, kp=0.0, kp_mag=0.0, ki=0.0)


def field_ned(declination: float = 0.0) -> np.ndarray:
    """Unit Earth field in NED, dip 60 deg down, pointing ``declination`` rad east of north."""
    return np.array([np.cos(DIP) * np.cos(declination), np.cos(DIP) * np.sin(declination), np.sin(DIP)])


def still(q: np.ndarray, n: int, rate: float = 100.0, declination: float = 0.0):
    """``n`` noiseless samples of a still vehicle at attitude q: t, gyro, accel, mag."""
    t = np.arange(n) / rate
    f = rotate(q, np.array([0.0, 0.0, -G]), inverse=True)
    m = rotate(q, field_ned(declination), inverse=True)
    return t, np.zeros((n, 3)), np.tile(f, (n, 1)), np.tile(m, (n, 1))


def test_static_alignment_gives_true_attitude():
    q_true = from_euler(np.radians(10.0), np.radians(-20.0), np.radians(140.0))
    _, _, f, m = still(q_true, 1)
    assert angle_between(align(f[0], m[0]), q_true) < 1e-9
    filt = AttitudeFilter()
    filt.initialize(f, m)
    assert angle_between(filt.q, q_true) < 1e-9
    assert filt.flags.initialised


def test_upside_down_alignment():
    q_true = from_euler(np.pi - 0.1, 0.2, -1.0)
    _, _, f, m = still(q_true, 1)
    assert angle_between(align(f, m), q_true) < 1e-9


def test_paper_filter_converges_from_30_deg_yaw_error():
    q_true = from_euler(0.1, -0.05, np.radians(20.0))
    t, g, f, m = still(q_true, 2000)  # 20 s at 100 Hz
    q0 = multiply(from_euler(0.0, 0.0, np.radians(30.0)), q_true)  # 30 deg yaw error, about NED down
    q = estimate_attitude(t, g, f, m, PAPER_SETTINGS, q0=q0)
    err = np.degrees(angle_between(q, q_true))
    assert err[0] == pytest.approx(30.0, abs=1e-6)
    assert err[300] < 0.5 * err[0]  # shrinking after 3 s, not growing
    assert err[-1] < 0.1


def test_gyro_integration_of_known_rotation():
    rate, duration = 1000.0, 2.0
    w = np.array([0.3, -0.2, 0.5])  # rad/s, body
    n = int(rate * duration) + 1
    t = np.arange(n) / rate
    q0 = from_euler(0.2, 0.1, -0.3)
    q = estimate_attitude(t, np.tile(w, (n, 1)), np.tile([0.0, 0.0, -G], (n, 1)), None, GYRO_ONLY, q0=q0)
    expected = multiply(q0, from_rotation_vector_one(w * t[-1]))
    assert angle_between(q[-1], expected) < 1e-5
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)


def test_non_finite_sample_keeps_previous_q():
    filt = AttitudeFilter(PAPER_SETTINGS)
    filt.set_attitude(from_euler(0.1, 0.2, 0.3))
    filt.step(0.0, np.zeros(3), np.array([0.0, 0.0, -G]))
    q1 = filt.step(0.01, np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.0, -G]))
    q2 = filt.step(0.02, np.array([np.nan, 0.0, 0.0]), np.array([0.0, 0.0, -G]))
    assert np.array_equal(q1, q2) and filt.flags.sample_skipped
    q3 = filt.step(0.03, np.array([0.5, 0.0, 0.0]), np.array([np.inf, 0.0, -G]))  # gyro only
    assert np.all(np.isfinite(q3)) and filt.flags.accel_rejected and not filt.flags.sample_skipped
    q4 = filt.step(0.03, np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.0, -G]))  # dt = 0
    assert np.array_equal(q3, q4) and filt.flags.sample_skipped


def test_batch_non_finite_rows_keep_previous_q():
    t, g, f, m = still(from_euler(0.1, 0.0, 0.0), 50)
    g[:, 0] = 0.3
    g[20] = np.nan
    q = estimate_attitude(t, g, f, m)
    assert np.all(np.isfinite(q))
    assert np.array_equal(q[20], q[19])


def random_flight(n: int = 3000, seed: int = 1):
    """Noisy tumbling motion with gaps in the magnetometer and GPS velocity fixes on a fifth of the samples."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.004, 0.006, n))
    g = np.cumsum(rng.normal(0.0, 0.05, (n, 3)), axis=0) + 0.01
    f = np.array([0.0, 0.0, -G]) + rng.normal(0.0, 2.0, (n, 3))
    m = rng.normal(0.0, 0.3, (n, 3)) + [0.2, 0.0, 0.4]
    m[rng.random(n) < 0.8] = np.nan
    v = rng.normal(0.0, 3.0, (n, 3))
    v[rng.random(n) < 0.8] = np.nan
    return t, g, f, m, v


@pytest.mark.parametrize("settings", [AttitudeSettings(), PAPER_SETTINGS], ids=["ours", "paper"])
def test_streaming_equals_batch(settings):
    t, g, f, m, v = random_flight()
    batch = estimate_attitude(t, g, f, m, settings, vel_ned=v)
    filt = AttitudeFilter(settings)
    stream = np.array([filt.step(t[i], g[i], f[i], m[i], v[i]) for i in range(t.shape[0])])
    np.testing.assert_allclose(stream, batch, rtol=0.0, atol=1e-12)


def test_declination_handling():
    decl = np.radians(12.0)
    q_true = from_euler(0.05, 0.1, np.radians(-60.0))
    t, g, f, m = still(q_true, 1500, declination=decl)
    assert angle_between(align(f, m, declination=decl), q_true) < 1e-9
    with_decl = dataclasses.replace(PAPER_SETTINGS, declination=decl, ki=0.0)
    q0 = from_euler(0.05, 0.1, 0.0)
    q = estimate_attitude(t, g, f, m, with_decl, q0=q0)
    assert np.degrees(angle_between(q[-1], q_true)) < 0.1
    ignoring_decl = dataclasses.replace(with_decl, declination=0.0)  # then yaw is off by -D
    q_no_decl = estimate_attitude(t, g, f, m, ignoring_decl, q0=q0)
    yaw_offset = to_euler(q_no_decl[-1])[2] - to_euler(q_true)[2]
    assert yaw_offset == pytest.approx(-decl, abs=np.radians(0.1))


def test_rest_detection_learns_gyro_bias():
    bias = np.array([0.01, -0.02, 0.005])
    t, g, f, m = still(from_euler(0.0, 0.0, 0.5), 1500)
    filt = AttitudeFilter(AttitudeSettings())
    for i in range(t.shape[0]):
        filt.step(t[i], g[i] + bias, f[i], m[i])
    assert filt.flags.at_rest
    np.testing.assert_allclose(filt.gyro_bias, bias, atol=1e-4)


def circling(n: int = 6000, rate: float = 100.0, accel: float = 5.0, omega: float = 0.5):
    """Level, not rotating, flown round a circle: centripetal ``accel`` m/s^2 turning at ``omega`` rad/s
    (a fixed wing's turn, whose lagged GPS difference would point the wrong way); GPS velocity at 5 Hz,
    delivered ``AttitudeSettings().gps_delay`` after the time it is valid for."""
    t = np.arange(n) / rate
    speed = accel / omega
    a_ned = -accel * np.column_stack([np.cos(omega * t), np.sin(omega * t), np.zeros(n)])
    f = a_ned - [0.0, 0.0, G]
    v = np.full((n, 3), np.nan)
    fix = np.arange(0, n, int(rate / 5.0))
    valid = t[fix] - AttitudeSettings().gps_delay
    v[fix] = speed * np.column_stack([-np.sin(omega * valid), np.cos(omega * valid), np.zeros(fix.size)])
    return t, np.zeros((n, 3)), f, v


def test_gps_compensation_removes_turn_lean():
    q_true = np.array([1.0, 0.0, 0.0, 0.0])
    t, g, f, v = circling()
    settings = dataclasses.replace(AttitudeSettings(), rest_bias=False)
    leaning = estimate_attitude(t, g, f, None, settings, q0=q_true)
    compensated = estimate_attitude(t, g, f, None, settings, vel_ned=v, q0=q_true)
    second_half = slice(t.size // 2, None)
    lean = {name: np.degrees(attitude_errors(q[second_half], q_true)["inclination"])
            for name, q in (("leaning", leaning), ("compensated", compensated))}
    assert lean["leaning"].max() > 5.0
    assert lean["compensated"].max() < 0.3  # (no compass: the heading is not observed, not scored)


def test_a_steady_turn_over_ground_is_not_rest():
    """Constant rates and specific force look still; a GPS speed says otherwise, so no bias is learned."""
    n, rate, yaw_rate = 2000, 100.0, 0.2
    t = np.arange(n) / rate
    g = np.tile([0.0, 0.0, yaw_rate], (n, 1))
    f = np.tile([0.0, 0.0, -G], (n, 1))
    v = np.full((n, 3), np.nan)
    v[::20] = [20.0, 0.0, 0.0]
    without_gps, with_gps = AttitudeFilter(), AttitudeFilter()
    for i in range(n):
        without_gps.step(t[i], g[i], f[i])
        with_gps.step(t[i], g[i], f[i], None, v[i])
    assert without_gps.gyro_bias[2] > 0.1  # the detector alone takes the turn rate for a bias
    assert abs(with_gps.gyro_bias[2]) < 1e-3 and not with_gps.flags.at_rest


def flapping(n: int = 3000, rate: float = 200.0):
    """Wingbeat at 4 Hz: +-10 deg pitch oscillation, 2 g surge and 2 g heave (zero mean in NED).

    The true attitude is the gyro signal integrated with the filter's own first-order scheme, so the
    discretisation of the wingbeat (a half-sample lag) is not counted as a filter error.
    """
    t = np.arange(n) / rate
    w = 2.0 * np.pi * 4.0
    g = np.zeros((n, 3))
    g[:, 1] = np.radians(10.0) * w * np.cos(w * t)
    q = estimate_attitude(t, g, np.tile([0.0, 0.0, -G], (n, 1)), None, GYRO_ONLY, q0=np.array([1.0, 0, 0, 0]))
    a_ned = np.zeros((n, 3))
    a_ned[:, 0] = 2.0 * G * np.sin(w * t)
    a_ned[:, 2] = -2.0 * G * np.sin(w * t + 0.5)
    f = rotate(q, a_ned - [0.0, 0.0, G], inverse=True)
    m = rotate(q, np.tile(field_ned(), (n, 1)), inverse=True)
    return t, g, f, m, q


def test_inertial_frame_accel_filter_removes_wingbeat_tilt_error():
    t, g, f, m, q_true = flapping()
    last = slice(-400, None)  # the last 2 s
    ours = estimate_attitude(t, g, f, m, AttitudeSettings(), q0=q_true[0])
    paper = estimate_attitude(t, g, f, m, PAPER_SETTINGS, q0=q_true[0])
    err_ours = np.degrees(angle_between(ours[last], q_true[last])).max()
    err_paper = np.degrees(angle_between(paper[last], q_true[last])).max()
    assert err_ours < 0.2
    assert err_paper > 1.0
    no_filter = dataclasses.replace(AttitudeSettings(), accel_tau=0.0)  # the same gains, body frame
    err_body = np.degrees(angle_between(estimate_attitude(t, g, f, m, no_filter, q0=q_true[0])[last],
                                        q_true[last])).max()
    assert err_body > 5.0 * err_ours


def test_magnetic_disturbance_is_rejected():
    q_true = from_euler(0.0, 0.0, 0.3)
    t, g, f, m = still(q_true, 1000)
    m[300:600] += [0.8, 0.5, 0.0]  # a nearby magnet: norm and dip change
    filt = AttitudeFilter(AttitudeSettings())
    filt.set_attitude(q_true)
    rejected = []
    for i in range(t.shape[0]):
        filt.step(t[i], g[i], f[i], m[i])
        rejected.append(filt.flags.mag_rejected)
    assert all(rejected[301:600]) and not any(rejected[650:])
    assert np.degrees(angle_between(filt.q, q_true)) < 0.01
    plain = estimate_attitude(t[:600], g[:600], f[:600], m[:600], PAPER_SETTINGS, q0=q_true)
    assert np.degrees(angle_between(plain[-1], q_true)) > 5.0  # the plain filter follows the magnet


def test_bad_input_raises():
    t, g, f, m = still(np.array([1.0, 0.0, 0.0, 0.0]), 10)
    with pytest.raises(ValueError, match="gyro"):
        estimate_attitude(t, g[:, :2], f, m)
    with pytest.raises(ValueError, match="mag"):
        estimate_attitude(t, g, f, m[:5])
    with pytest.raises(ValueError, match="t contains"):
        estimate_attitude(np.full(10, np.nan), g, f, m)
    with pytest.raises(ValueError, match="accel"):
        AttitudeFilter().step(0.0, np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="kp"):
        AttitudeSettings(kp=-1.0)
    with pytest.raises(ValueError):
        align(np.full(3, np.nan))


def test_heading_from_gps_course_without_a_magnetometer():
    """A wing flying north-east with no compass: the yaw is set from the first fast course, then held to it."""
    n, rate, course = 3000, 100.0, np.radians(45.0)
    t = np.arange(n) / rate
    g = np.zeros((n, 3))
    f = np.tile([0.0, 0.0, -G], (n, 1))
    v = np.full((n, 3), np.nan)
    v[::20] = [10.0 * np.cos(course), 10.0 * np.sin(course), 0.0]
    level = np.array([1.0, 0.0, 0.0, 0.0])
    winged = dataclasses.replace(AttitudeSettings(), gps_heading=True)
    q = estimate_attitude(t, g, f, None, winged, vel_ned=v, q0=level)
    assert to_euler(q[-1])[2] == pytest.approx(course, abs=1e-6)
    rotor = estimate_attitude(t, g, f, None, AttitudeSettings(), vel_ned=v, q0=level)
    assert to_euler(rotor[-1])[2] == pytest.approx(0.0, abs=1e-9)  # a rotor's course is not its heading
    m = np.tile([0.2, 0.0, 0.4], (n, 1))  # a compass saying north: the course is never used
    with_compass = estimate_attitude(t, g, f, m, winged, vel_ned=v, q0=level)
    assert abs(to_euler(with_compass[-1])[2]) < np.radians(0.5)


def test_a_gap_longer_than_max_dt_reanchors_on_the_next_sample():
    """Telemetry-rate IMU streams have gaps the gyro cannot bridge: the sample after one sets the tilt
    from its specific force (and the heading from its field), instead of leaving q frozen."""
    q_before, q_after = from_euler(0.0, 0.0, 0.0), from_euler(0.3, -0.2, 1.0)
    t, g, f, m = still(q_before, 50)
    _, _, f1, m1 = still(q_after, 1)
    t_all = np.concatenate([t, [t[-1] + 2.0]])  # a 2 s gap, longer than max_dt
    q = estimate_attitude(t_all, np.vstack([g, [0.0, 0.0, 0.0]]), np.vstack([f, f1]), np.vstack([m, m1]),
                          AttitudeSettings(), q0=q_before)
    assert np.degrees(angle_between(q[-1], q_after)) < 0.1
    without_field = estimate_attitude(t_all, np.vstack([g, [0.0, 0.0, 0.0]]), np.vstack([f, f1]),
                                      np.vstack([m, np.full((1, 3), np.nan)]), AttitudeSettings(), q0=q_before)
    roll, pitch, yaw = to_euler(without_field[-1])
    assert (roll, pitch) == pytest.approx((0.3, -0.2), abs=1e-3) and yaw == pytest.approx(0.0, abs=1e-3)


def tumbling_flight(bias: np.ndarray, seconds: float = 150.0, rate: float = 200.0, seed: int = 0):
    """Never still: rocking in roll, slowly swinging in yaw, noisy specific force and field (dip 30 deg).
    The truth is the bias-free gyro integrated with the filter's own scheme; the gyro reads ``bias`` more.
    Returns t, gyro, accel, mag, q_true."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    t = np.arange(n) / rate
    w = np.zeros((n, 3))
    w[:, 0] = 0.2 * np.sin(0.7 * t)
    w[:, 2] = 0.1 * np.sin(0.05 * t)
    q = estimate_attitude(t, w, np.tile([0.0, 0.0, -G], (n, 1)), None, GYRO_ONLY, q0=np.array([1.0, 0, 0, 0]))
    f = rotate(q, np.array([0.0, 0.0, -G]), inverse=True) + rng.normal(0.0, 0.3, (n, 3))
    dip = np.radians(30.0)
    m = rotate(q, np.array([np.cos(dip), 0.0, np.sin(dip)]), inverse=True) + rng.normal(0.0, 0.003, (n, 3))
    return t, w + bias, f, m, q


def test_gyro_bias_is_learned_in_motion():
    """No still second: the in-motion bias filter learns 1 deg/s per axis (roll and pitch from gravity,
    yaw from the compass) and its 1-sigma shrinks; without it the estimate stays at zero."""
    bias = np.radians([0.8, -0.6, 0.9])
    t, g, f, m, q_true = tumbling_flight(bias)
    settings = AttitudeSettings()
    track = track_attitude(t, g, f, m, settings, q0=q_true[0])
    assert not track.bias_converged[0] and np.allclose(track.gyro_bias_sigma[0], settings.bias_sigma_init)
    late = t >= 60.0
    assert np.degrees(np.abs(track.gyro_bias[late] - bias)).max() < 0.02
    assert track.bias_converged[late].all() and not track.bias_converged[t < settings.bias_settle_time].any()
    assert np.degrees(angle_between(track.q[late], q_true[late])).max() < 0.5
    np.testing.assert_array_equal(track.q, estimate_attitude(t, g, f, m, settings, q0=q_true[0]))
    without = track_attitude(t, g, f, m, dataclasses.replace(settings, motion_bias=False), q0=q_true[0])
    assert np.array_equal(without.gyro_bias, np.zeros_like(without.gyro_bias))
    assert np.degrees(angle_between(without.q[late], q_true[late])).max() > 5.0  # 0.9 deg/s of yaw drift


def test_the_bias_filter_does_not_depend_on_the_attitude_gains():
    """The bias filter measures through its own loop (gains ``bias_loop_gain``, ``bias_loop_gain_mag``), whose
    misalignment from ours takes up our corrections: what it learns is (nearly) the same whatever kp_mag the
    attitude flies with (0.05 .. 0.3 change it by < 0.002 deg/s), and the memory it averages the references
    over is its own, not the attitude loop's."""
    bias = np.radians([0.8, -0.6, 0.9])
    t, g, f, m, q_true = tumbling_flight(bias, seconds=120.0)
    late = t >= 30.0
    tracks = [track_attitude(t, g, f, m, AttitudeSettings(kp_mag=k), q0=q_true[0]).gyro_bias for k in (0.05, 0.1, 0.3)]
    for track in tracks:
        assert np.degrees(np.abs(track[late] - bias)).max() < 0.05
        assert np.degrees(np.abs(track[late] - tracks[1][late])).max() < 0.002


def test_a_field_pulse_stops_only_its_own_samples():
    """Six samples every 4 s whose field is turned 35 deg about the vertical (norm and dip unchanged, so the
    field test passes them): a heading correction faster than ``bias_max_rate``, not a bias. Those samples
    neither feed the bias filter nor correct its loop; the rest of the flight does (a transient that stopped
    the filter for ``bias_settle_time`` left it unconverged, 1-sigma 0.19 deg/s, with a pulse every 4 s)."""
    bias = np.radians([0.8, -0.6, 0.9])
    t, g, f, m, q_true = tumbling_flight(bias, seconds=120.0)
    hit = np.zeros(t.size, dtype=bool)
    for start in range(600, t.size, 800):
        hit[start:start + 6] = True
    turn = np.tile(from_euler(0.0, 0.0, np.radians(35.0)), (int(hit.sum()), 1))
    pulsed = m.copy()
    pulsed[hit] = rotate(q_true[hit], rotate(turn, rotate(q_true[hit], m[hit])), inverse=True)
    clean = track_attitude(t, g, f, m, AttitudeSettings(), q0=q_true[0])
    track = track_attitude(t, g, f, pulsed, AttitudeSettings(), q0=q_true[0])
    late = t >= 60.0
    assert track.bias_converged[late].all()
    assert np.degrees(np.abs(track.gyro_bias[late] - bias)).max() < 0.02
    np.testing.assert_allclose(track.gyro_bias_sigma[-1], clean.gyro_bias_sigma[-1], rtol=0.01)


def test_a_rate_sampled_at_10_hz_teaches_no_bias_in_motion():
    """Telemetry's IMU (10 Hz or less, ``bias_max_dt``): the rate integrated between its samples misses the
    vehicle's own rate changes, an attitude error the bias filter would take for a bias. Nothing is learned
    in motion from it (from the same flight at 200 Hz the bias is). The rule costs the bias of a slow log
    whose motion is as smooth as this one's, which fed would teach it; on the ArduPlane SITL tlogs (10 Hz)
    and the QuadPlane tlog (4 Hz, 2-8 deg/s of false bias) learning it made the attitude worse."""
    bias = np.radians([0.8, -0.6, 0.9])
    t, g, f, m, q_true = tumbling_flight(bias, seconds=60.0)
    fast = track_attitude(t, g, f, m, AttitudeSettings(), q0=q_true[0])
    assert np.degrees(np.abs(fast.gyro_bias[-1] - bias)).max() < 0.05
    slow = slice(None, None, 20)
    track = track_attitude(t[slow], g[slow], f[slow], m[slow], AttitudeSettings(), q0=q_true[0])
    assert np.array_equal(track.gyro_bias, np.zeros_like(track.gyro_bias))
    fed = track_attitude(t[slow], g[slow], f[slow], m[slow], AttitudeSettings(bias_max_dt=np.inf), q0=q_true[0])
    assert np.degrees(np.abs(fed.gyro_bias[-1] - bias)).max() < 0.05


def test_a_bias_beyond_the_transient_rate_is_learned_in_motion():
    """2.5 deg/s per axis, above ``bias_max_rate`` (2 deg/s): the correction that holds it is steady, not a
    transient, while within ``bias_transient_sigmas`` of the bias's uncertainty, so it is learned without
    a still second; with the bound at the fixed rate alone (``bias_transient_sigmas`` = 0) it never is."""
    bias = np.radians([2.5, -2.5, 2.5])
    t, g, f, m, q_true = tumbling_flight(bias)
    settings = AttitudeSettings()
    assert np.abs(bias).max() > settings.bias_max_rate
    late = t >= 60.0
    track = track_attitude(t, g, f, m, settings, q0=q_true[0])
    assert np.degrees(np.abs(track.gyro_bias[late] - bias)).max() < 0.05 and track.bias_converged[late].all()
    assert np.degrees(angle_between(track.q[late], q_true[late])).max() < 0.5
    fixed = track_attitude(t, g, f, m, dataclasses.replace(settings, bias_transient_sigmas=0.0), q0=q_true[0])
    assert np.degrees(np.abs(fixed.gyro_bias[late] - bias)).min() > 2.0 and not fixed.bias_converged.any()


def flapping_through_a_lossy_link(seconds: float = 60.0, rate: float = 200.0, seed: int = 0):
    """A 4 Hz, 4 deg pitch wingbeat with rocking in roll and a yaw swing, no gyro bias; every 0.2 s a
    link loses 0.05-0.1 s of samples (a third of them). Returns t, gyro, accel, mag, q_true, all kept rows."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    t = np.arange(n) / rate
    w = np.zeros((n, 3))
    w[:, 0] = 0.2 * np.sin(0.7 * t)
    w[:, 1] = 2.0 * np.pi * 4.0 * np.radians(4.0) * np.cos(2.0 * np.pi * 4.0 * t)
    w[:, 2] = 0.1 * np.sin(0.05 * t)
    q = estimate_attitude(t, w, np.tile([0.0, 0.0, -G], (n, 1)), None, GYRO_ONLY, q0=np.array([1.0, 0, 0, 0]))
    f = rotate(q, np.array([0.0, 0.0, -G]), inverse=True) + rng.normal(0.0, 0.3, (n, 3))
    dip = np.radians(30.0)
    m = rotate(q, np.array([np.cos(dip), 0.0, np.sin(dip)]), inverse=True) + rng.normal(0.0, 0.003, (n, 3))
    keep = np.ones(n, dtype=bool)
    for start in range(0, n, int(0.2 * rate)):
        keep[start + 10:start + 10 + rng.integers(10, 20)] = False
    return t[keep], w[keep], f[keep], m[keep], q[keep]


def test_a_lossy_link_teaches_no_false_bias():
    """The gyro integrated across lost samples misses the wingbeat's rates: an attitude error that is not a
    bias. Gaps (``bias_gap_ratio`` x the typical interval) count as transients, so nothing is learned from
    them; fed anyway, the filter learns a bias the gyro does not have."""
    t, g, f, m, q_true = flapping_through_a_lossy_link()
    track = track_attitude(t, g, f, m, AttitudeSettings(), q0=q_true[0])
    assert np.degrees(np.abs(track.gyro_bias)).max() < 0.05
    fed = track_attitude(t, g, f, m, dataclasses.replace(AttitudeSettings(), bias_gap_ratio=np.inf), q0=q_true[0])
    assert np.degrees(np.abs(fed.gyro_bias)).max() > 0.3


def test_a_field_like_its_reference_is_trusted_more_for_the_yaw_bias():
    """The heading's noise for the bias filter runs from ``bias_heading_noise_clean`` (a field like the
    learned reference) to ``bias_heading_noise`` (at the rejection bounds, or with no reference to compare):
    the same clean flight learns the vertical bias with a smaller 1-sigma than without field rejection."""
    bias = np.radians([0.3, -0.2, 0.4])
    t, g, f, m, q_true = tumbling_flight(bias, seconds=60.0)
    settings = AttitudeSettings()
    clean = track_attitude(t, g, f, m, settings, q0=q_true[0])
    blind = track_attitude(t, g, f, m, dataclasses.replace(settings, mag_rejection=False), q0=q_true[0])
    assert clean.gyro_bias_sigma[-1, 2] < 0.7 * blind.gyro_bias_sigma[-1, 2]
    assert np.degrees(abs(clean.gyro_bias[-1, 2] - bias[2])) < 0.02


def test_streaming_equals_batch_for_the_bias():
    bias = np.radians([0.5, 0.4, -0.7])
    t, g, f, m, q_true = tumbling_flight(bias, seconds=30.0)
    batch = track_attitude(t, g, f, m, AttitudeSettings(), q0=q_true[0])
    filt = AttitudeFilter()
    filt.set_attitude(q_true[0])
    rows = []
    for i in range(t.shape[0]):
        filt.step(t[i], g[i], f[i], m[i])
        rows.append((filt.gyro_bias, filt.gyro_bias_sigma, filt.flags.bias_converged))
    b, sigma, converged = (np.array(c) for c in zip(*rows, strict=True))
    np.testing.assert_allclose(b, batch.gyro_bias, rtol=0.0, atol=1e-15)
    np.testing.assert_allclose(sigma, batch.gyro_bias_sigma, rtol=0.0, atol=1e-15)
    np.testing.assert_array_equal(converged, batch.bias_converged)
    assert converged[-1] and np.degrees(np.abs(b[-1] - bias)).max() < 0.05


def test_a_still_start_converges_the_bias_at_once():
    t, g, f, m = still(from_euler(0.0, 0.0, 0.5), 400)  # 4 s
    filt = AttitudeFilter()
    for i in range(t.shape[0]):
        filt.step(t[i], g[i] + 0.01, f[i], m[i])
    assert filt.flags.at_rest and filt.flags.bias_converged
    np.testing.assert_allclose(filt.gyro_bias_sigma, AttitudeSettings().rest_bias_sigma, rtol=1e-3)  # + one walk step


def test_a_gps_dropout_in_a_turn_coasts_on_the_gyro():
    """Fixes stop for 3 s in a 5 m/s^2 turn: coasting keeps the attitude; per-sample updates of the
    reference would lean it towards the turn's uncompensated acceleration."""
    q_true = np.array([1.0, 0.0, 0.0, 0.0])
    t, g, f, v = circling()
    gap = (t >= 40.0) & (t < 43.0)
    v[gap] = np.nan
    settings = dataclasses.replace(AttitudeSettings(), rest_bias=False, motion_bias=False)
    coasting = estimate_attitude(t, g, f, None, settings, vel_ned=v, q0=q_true)
    leaning = estimate_attitude(t, g, f, None, dataclasses.replace(settings, gps_coast_time=0.0), vel_ned=v,
                                q0=q_true)
    assert np.degrees(attitude_errors(coasting[gap], q_true)["inclination"]).max() < 0.3
    assert np.degrees(attitude_errors(leaning[gap], q_true)["inclination"]).max() > 2.0
