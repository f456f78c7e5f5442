"""The ``wingbeat`` command line: the DESIGN.md formats, clear errors, nothing written on failure."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from backend.cli import main
from backend.sim import simulate, write_csv
from backend.sim.params import ImuParams, MagParams, SensorParams
from estimators import quaternion


@pytest.fixture(scope="module")
def static_dir(tmp_path_factory) -> Path:
    """A still vehicle whose sensors need no calibration (noise, bias and pulses only)."""
    out = tmp_path_factory.mktemp("static")
    sensors = SensorParams(imu=ImuParams(accel_offset_sigma=0.0, accel_scale_sigma=0.0, accel_cross_sigma=0.0),
                           mag=MagParams(hard_iron_sigma=0.0, soft_iron_sigma=0.0))
    write_csv(simulate("static", seed=1, duration=60.0, sensors=sensors), out)
    return out


@pytest.fixture(scope="module")
def calibration_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("calibration")
    write_csv(simulate("calibration", seed=2), out)
    return out


def test_sim_writes_the_streams(tmp_path: Path, capsys) -> None:
    assert main(["sim", "--scenario", "static", "--duration", "5", "-o", str(tmp_path)]) == 0
    for name in ("imu.csv", "mag.csv", "baro.csv", "gps.csv", "truth.csv", "attitude_input.csv", "meta.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert "attitude_input.csv" in capsys.readouterr().out


def test_sim_unknown_scenario(tmp_path: Path, capsys) -> None:
    assert main(["sim", "--scenario", "nope", "-o", str(tmp_path / "x")]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_estimate_attitude_matches_truth(static_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "q.csv"
    assert main(["estimate", "attitude", str(static_dir / "attitude_input.csv"), "-o", str(out),
                 "--params", str(_params(tmp_path, {"declination": -0.052}))]) == 0
    est = np.loadtxt(out, delimiter=",", skiprows=1)
    assert open(out).readline().strip() == "t,qw,qx,qy,qz"
    truth = np.genfromtxt(static_dir / "truth.csv", delimiter=",", names=True)
    q_true = np.column_stack([truth[c] for c in ("qw", "qx", "qy", "qz")])
    assert est.shape[0] == q_true.shape[0]
    late = est[:, 0] > 40.0  # the heading gain is slow on purpose (kp_mag): let it converge
    error = np.degrees(quaternion.angle_between(est[late, 1:], q_true[late]))
    assert np.max(error) < 1.0


def _params(tmp_path: Path, payload: object) -> Path:
    path = tmp_path / "params.json"
    path.write_text(json.dumps(payload))
    return path


def test_estimate_attitude_rejects_bad_rows(tmp_path: Path, capsys) -> None:
    src = tmp_path / "in.csv"
    src.write_text("t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z\n"
                   "0,0,0,0,0,0,-9.8,0.3,0,0.2\n"
                   "0.01,0,0,nan,0,0,-9.8,0.3,0,0.2\n"
                   "0.02,0,0,0,abc,0,-9.8,0.3,0,0.2\n"
                   "0.03,0,0,0,0,0,-9.8,0.3,0\n")
    out = tmp_path / "out.csv"
    assert main(["estimate", "attitude", str(src), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "3 bad row(s)" in err
    assert "line 3: gyro_z='nan' is not finite" in err
    assert "line 4: acc_x='abc' is not a number" in err
    assert "line 5: mag_z is missing" in err
    assert not out.exists()


def test_estimate_attitude_missing_column_and_params(tmp_path: Path, capsys) -> None:
    src = tmp_path / "in.csv"
    src.write_text("t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z\n0,0,0,0,0,0,-9.8\n")
    assert main(["estimate", "attitude", str(src), "-o", str(tmp_path / "o.csv")]) == 2
    assert "missing column(s) mag_x, mag_y, mag_z" in capsys.readouterr().err
    good = tmp_path / "good.csv"
    good.write_text("t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z\n0,0,0,0,0,0,-9.8,0.3,0,0.2\n")
    assert main(["estimate", "attitude", str(good), "-o", str(tmp_path / "o.csv"),
                 "--params", str(_params(tmp_path, {"kq": 1.0}))]) == 2
    assert "unknown parameter(s) kq" in capsys.readouterr().err
    assert not (tmp_path / "o.csv").exists()


def test_time_must_increase(tmp_path: Path, capsys) -> None:
    src = tmp_path / "in.csv"
    src.write_text("t,mag_x,mag_y,mag_z\n0,1,0,0\n0.1,0,1,0\n0.1,0,0,1\n")
    assert main(["calibrate", "mag", str(src), "-o", str(tmp_path / "p.json")]) == 2
    assert "does not at line(s) 4" in capsys.readouterr().err


def test_calibrate_mag_and_accel(calibration_dir: Path, tmp_path: Path) -> None:
    meta = json.loads((calibration_dir / "meta.json").read_text())
    out = tmp_path / "mag.json"
    assert main(["calibrate", "mag", str(calibration_dir / "mag.csv"), "-o", str(out)]) == 0
    mag = json.loads(out.read_text())
    assert set(mag) == {"sensor", "offset", "matrix", "fitness", "units", "accepted", "reason"}
    assert mag["accepted"] and mag["reason"] is None and mag["units"] == "gauss"
    hard_iron = np.array(meta["mag_hard_iron_gauss"])
    assert np.max(np.abs(np.array(mag["offset"]) - hard_iron)) < 0.003  # G: pulses and noise included

    out = tmp_path / "accel.json"
    assert main(["calibrate", "accel", str(calibration_dir / "imu.csv"), "-o", str(out)]) == 0
    accel = json.loads(out.read_text())
    assert accel["accepted"] and accel["sensor"] == "accel"
    offset = np.array(meta["accel_offset_m_s2"])
    assert np.max(np.abs(np.array(accel["offset"]) - offset)) < 0.02


def test_calibrate_gyro_accepts_still_and_refuses_motion(static_dir: Path, calibration_dir: Path,
                                                         tmp_path: Path, capsys) -> None:
    out = tmp_path / "gyro.json"
    assert main(["calibrate", "gyro", str(static_dir / "imu.csv"), "-o", str(out)]) == 0
    gyro = json.loads(out.read_text())
    assert gyro["accepted"] and gyro["matrix"] == [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    assert main(["calibrate", "gyro", str(calibration_dir / "imu.csv"), "-o", str(out)]) == 0
    refused = json.loads(out.read_text())
    assert refused["accepted"] is False and refused["reason"]
    assert "REFUSED" in capsys.readouterr().out
