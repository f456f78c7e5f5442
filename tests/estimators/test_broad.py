"""BROAD acceptance: one parameter set (the AttitudeSettings defaults) over the nine shared trials.

Errors are BROAD's (estimators/metrics.py) over the movement samples, the estimate converted from
NED to BROAD's ENU earth frame; the IMU data are given to the filter unchanged (specific force,
IMU body axes). Bar: mean total RMSE <= 3.0 deg and mean inclination RMSE <= 1.0 deg (VQF: 2.91 /
0.66), and since issue 9 (in-flight gyro bias) no worse than before it: 2.17 / 0.72 deg; the plain paper
filter must be clearly worse.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.io

from estimators.attitude import PAPER_SETTINGS, AttitudeSettings, estimate_attitude
from estimators.metrics import attitude_rmse, ned_to_enu


def broad_rmse(directory: Path, settings: AttitudeSettings) -> np.ndarray:
    """(trials, 3) total / heading / inclination RMSE in degrees."""
    rows = []
    for path in sorted(directory.glob("*.mat")):
        d = scipy.io.loadmat(path, squeeze_me=True)
        t = np.arange(d["imu_gyr"].shape[0]) / float(d["sampling_rate"])
        q = estimate_attitude(t, d["imu_gyr"], d["imu_acc"], d["imu_mag"], settings)
        r = attitude_rmse(ned_to_enu(q), d["opt_quat"], d["movement"] == 1)
        rows.append([r["total"], r["heading"], r["inclination"]])
    return np.array(rows)


@pytest.fixture(scope="module")
def broad(shared_data: Path) -> Path:
    directory = shared_data / "broad"
    if not any(directory.glob("*.mat")):
        pytest.skip(f"no BROAD trials in {directory}")
    return directory


def test_defaults_meet_the_broad_bar(broad: Path):
    rmse = broad_rmse(broad, AttitudeSettings())
    assert rmse.shape[0] == 9
    total, _, inclination = rmse.mean(axis=0)
    assert total <= 2.17, f"mean total RMSE {total:.2f} deg"
    assert inclination <= 0.72, f"mean inclination RMSE {inclination:.3f} deg"


def test_plain_paper_filter_is_worse(broad: Path):
    ours = broad_rmse(broad, AttitudeSettings()).mean(axis=0)
    paper = broad_rmse(broad, PAPER_SETTINGS).mean(axis=0)
    assert paper[0] > 2.0 * ours[0]
    assert paper[2] > 2.0 * ours[2]
