"""Our calibration model <-> ArduPilot's COMPASS_* / INS_ACC* parameters, both ways, against ArduPilot's formulas."""

from __future__ import annotations

import numpy as np
import pytest

from backend.calibration.ardupilot_params import (
    NotRepresentable,
    accel_corrected,
    accel_model,
    accel_names,
    accel_parameters,
    accel_raw,
    compass_corrected,
    compass_model,
    compass_names,
    compass_parameters,
    compass_raw,
)
from estimators.calibration import calibrate_mag

RNG = np.random.default_rng(12)
OFFSET_MG = np.array([120.0, -85.0, 40.0])  # hard iron as our model has it: calibrated = M @ (raw - offset)
SOFT = np.array([[1.04, 0.03, -0.02], [0.03, 0.97, 0.015], [-0.02, 0.015, 1.01]])


def ardupilot_correct_field(raw: np.ndarray, p: dict[str, float]) -> np.ndarray:
    """AP_Compass_Backend::correct_field written out from the parameter names: mag += offsets; mag = mat * mag."""
    mag = raw + np.array([p["COMPASS_OFS_X"], p["COMPASS_OFS_Y"], p["COMPASS_OFS_Z"]])
    mat = np.array([[p["COMPASS_DIA_X"], p["COMPASS_ODI_X"], p["COMPASS_ODI_Y"]],
                    [p["COMPASS_ODI_X"], p["COMPASS_DIA_Y"], p["COMPASS_ODI_Z"]],
                    [p["COMPASS_ODI_Y"], p["COMPASS_ODI_Z"], p["COMPASS_DIA_Z"]]])
    return mat @ mag


def test_compass_parameters_correct_the_field_as_our_model_does() -> None:
    params = compass_parameters(OFFSET_MG, SOFT)
    assert set(params) == set(compass_names())
    assert params["COMPASS_OFS_X"] == pytest.approx(-120.0)  # ArduPilot adds its offsets
    for raw in RNG.normal(0.0, 400.0, (20, 3)):
        assert ardupilot_correct_field(raw, params) == pytest.approx(SOFT @ (raw - OFFSET_MG), abs=1e-9)
    assert compass_corrected(RNG.normal(0.0, 400.0, (5, 3)), params).shape == (5, 3)


def test_compass_model_is_the_inverse_of_compass_parameters() -> None:
    offset, matrix = compass_model(compass_parameters(OFFSET_MG, SOFT, instance=2), instance=2)
    assert offset == pytest.approx(OFFSET_MG)
    assert matrix == pytest.approx(SOFT)
    assert compass_names(2)[0] == "COMPASS_OFS2_X" and compass_names(3)[3] == "COMPASS_DIA3_X"


def test_compass_raw_undoes_what_the_vehicle_applies() -> None:
    params = compass_parameters(OFFSET_MG, SOFT)
    raw = RNG.normal(0.0, 400.0, (50, 3))
    assert compass_raw(compass_corrected(raw, params), params) == pytest.approx(raw, abs=1e-9)
    assert compass_raw(compass_corrected(raw[0], params), params) == pytest.approx(raw[0], abs=1e-9)


def test_zero_diagonals_are_taken_as_one_as_ardupilot_does() -> None:
    params = dict.fromkeys(compass_names(), 0.0)
    offset, matrix = compass_model(params)
    assert matrix == pytest.approx(np.eye(3)) and offset == pytest.approx(np.zeros(3))


def test_an_asymmetric_matrix_or_bad_numbers_are_refused() -> None:
    skew = SOFT.copy()
    skew[0, 1] += 0.05
    with pytest.raises(NotRepresentable, match="not symmetric"):
        compass_parameters(OFFSET_MG, skew)
    with pytest.raises(ValueError, match="3 finite"):
        compass_parameters([1.0, np.nan, 0.0], SOFT)
    with pytest.raises(ValueError, match="instance"):
        compass_names(4)
    with pytest.raises(KeyError, match="COMPASS_ODI_Z"):
        compass_model({k: 1.0 for k in compass_names()[:-1]})


def test_a_fit_uploaded_as_parameters_leaves_a_constant_field_norm() -> None:
    """The whole conversion on a fit: raw samples of a 500 mG field with hard and soft iron, fitted by our
    ellipsoid fit, uploaded as parameters: ArduPilot's correction then gives a field of constant norm."""
    directions = RNG.normal(size=(2000, 3))
    true_field = 500.0 * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    raw = true_field @ np.linalg.inv(SOFT).T + OFFSET_MG + RNG.normal(0.0, 1.0, true_field.shape)
    fit = calibrate_mag(raw, units="mgauss", expected_strength=500.0)
    assert fit.accepted, fit.reason
    params = compass_parameters(fit.offset, fit.matrix)
    norms = np.linalg.norm(np.array([ardupilot_correct_field(r, params) for r in raw]), axis=1)
    before = np.linalg.norm(raw, axis=1)
    assert np.ptp(before) / before.mean() > 0.3
    assert np.ptp(norms) / norms.mean() < 0.03  # the 1 mG noise alone spans ~1 %
    assert norms.std() / norms.mean() < 0.004


def test_accel_parameters_both_ways_and_the_ardupilot_formula() -> None:
    offset, scales = np.array([0.12, -0.08, 0.3]), np.array([1.01, 0.99, 1.02])
    params = accel_parameters(offset, np.diag(scales))
    assert set(params) == set(accel_names())
    raw = np.array([0.4, 0.1, -9.7])
    # AP_InertialSensor_Backend::_rotate_and_correct_accel: accel -= offset; accel *= scale (per axis)
    expected = (raw - [params[f"INS_ACCOFFS_{a}"] for a in "XYZ"]) * [params[f"INS_ACCSCAL_{a}"] for a in "XYZ"]
    assert accel_corrected(raw, params) == pytest.approx(expected)
    back_offset, back_matrix = accel_model(accel_parameters(offset, np.diag(scales), instance=3), instance=3)
    assert back_offset == pytest.approx(offset) and back_matrix == pytest.approx(np.diag(scales))
    assert accel_names(2)[0] == "INS_ACC2OFFS_X"


def test_accel_raw_undoes_what_the_vehicle_applies() -> None:
    params = accel_parameters([0.12, -0.08, 0.3], np.diag([1.01, 0.99, 1.02]))
    raw = RNG.normal(0.0, 9.8, (50, 3))
    assert accel_raw(accel_corrected(raw, params), params) == pytest.approx(raw, abs=1e-12)
    assert accel_raw(accel_corrected(raw[0], params), params) == pytest.approx(raw[0], abs=1e-12)
    with pytest.raises(ValueError, match="zero scale"):
        accel_raw(raw[0], {**params, "INS_ACCSCAL_Y": 0.0})


def test_accel_cross_axis_terms_are_not_representable() -> None:
    matrix = np.diag([1.0, 1.0, 1.0])
    matrix[0, 1] = 0.01
    with pytest.raises(NotRepresentable, match="cross-axis"):
        accel_parameters(np.zeros(3), matrix)
    assert accel_parameters(np.zeros(3), matrix, tolerance=0.02)["INS_ACCSCAL_X"] == 1.0
