"""Issue 2's acceptance figures on the simulated circuit, through the whole pipeline, for several vehicles."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from backend.evaluation import evaluate, format_report
from backend.sim import simulate
from backend.sim.scenarios import SCENARIO_SENSORS


@pytest.fixture(scope="module", params=[0, 1, 2, 3], ids=lambda s: f"seed{s}")
def evaluation(request):
    return evaluate(simulate("circuit", seed=request.param))


def test_attitude_within_the_bar(evaluation) -> None:
    assert evaluation.roll_rms <= 1.0
    assert evaluation.pitch_rms <= 1.0
    assert evaluation.yaw_rms <= 2.0


def test_position_within_the_bar(evaluation) -> None:
    assert evaluation.horizontal_rms <= 1.0
    assert evaluation.vertical_rms <= 0.5


def test_barometer_fault_switches_to_gps_height(evaluation) -> None:
    assert evaluation.switch_delay is not None and 0.0 <= evaluation.switch_delay <= 1.0
    assert evaluation.fault_vertical_max <= 1.5


def test_periodic_correction_removes_the_heave(evaluation) -> None:
    """Without it the estimate rides the fuselage's heave (0.5 m/s RMS of vertical velocity at 4 Hz)."""
    assert evaluation.climb_rms_without_periodic > 0.4
    assert evaluation.periodic_climb_gain >= 0.8
    assert evaluation.vertical_rms <= evaluation.vertical_rms_without_periodic * 1.1


def test_report_names_every_figure(evaluation) -> None:
    report = format_report(evaluation)
    for label in ("roll RMS", "yaw RMS", "horizontal position RMS", "vertical position RMS",
                  "cut by the periodic correction", "baro fault -> GPS height after"):
        assert label in report


@pytest.fixture(scope="module", params=range(8), ids=lambda s: f"seed{s}")
def hand_launch(request):
    return evaluate(simulate("handlaunch", seed=request.param))


def test_hand_launch_learns_the_bias_in_flight(hand_launch) -> None:
    """Issue 9: recorded from the throw, the gyro bias up to 1 deg/s per axis off its calibration and
    drifting; scored from 60 s after the launch. Inclination 0.25-0.33 deg and heading 0.28-0.51 deg RMS;
    the bias error at 120 s is 0.012-0.040 deg/s (the issue's bar: < 0.05; seeds 2, 6 and 7 were 0.064,
    0.050 and 0.054, all on the vertical axis), within 0.1 deg/s by 60 s and from 120 s on. The largest
    error from 120 s on, 0.060-0.085 deg/s, is the simulated gyro's bias random walk (1e-4 rad/s per
    sqrt(s)) tracked from these references: a linear Kalman filter fed ideal angle measurements with the
    same reference errors reaches 0.057-0.079 (README, "handlaunch")."""
    ev = hand_launch
    assert ev.scored_from == pytest.approx(60.0)
    assert ev.inclination_rms <= 0.5
    assert ev.heading_rms <= 2.0
    errors = dict(ev.bias_error)
    assert errors[10.0] > 0.1  # at first the bias is not known ...
    assert errors[120.0] < 0.05  # ... by 120 s it is within the bar on every axis ...
    assert max(abs(e) for e in ev.bias_axis_error) == pytest.approx(errors[120.0])
    assert errors[60.0] < 0.1 and ev.bias_error_after_deadline < 0.1  # ... and it is tracked
    assert ev.bias_converged_at is not None and ev.bias_converged_at < 60.0


@pytest.mark.parametrize("seed", [2, 3, 5])
def test_hand_launch_learns_a_bias_beyond_the_transient_rate(seed: int) -> None:
    """This power-up's bias up to 2.5 deg/s per axis off its calibration (these seeds draw more than
    2 deg/s on an axis, the transient guard's bias_max_rate): learned in flight all the same, the attitude
    within the issue's bars."""
    imu = replace(SCENARIO_SENSORS["handlaunch"].imu, gyro_turn_on=float(np.radians(2.5)))
    flight = simulate("handlaunch", seed=seed, sensors=replace(SCENARIO_SENSORS["handlaunch"], imu=imu))
    ev = evaluate(flight)
    assert np.degrees(np.abs(flight.truth.gyro_bias[0] - ev.calibrations.gyro.offset)).max() > 2.0
    assert ev.inclination_rms <= 0.5 and ev.heading_rms <= 2.0
    assert ev.bias_error_after_deadline < 0.1


def test_report_names_the_bias_figures(hand_launch) -> None:
    report = format_report(hand_launch)
    for label in ("inclination RMS", "heading RMS", "gyro bias error 120 s after launch", "body x / y / z",
                  "largest from 120 s on", "reported converged", "scored from t = 60 s"):
        assert label in report
    assert "baro fault" not in report  # the hand launch scripts none
