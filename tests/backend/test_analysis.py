"""``wingbeat analyze``: the pipeline over recorded flights, written as DESIGN.md pins it."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from backend.analysis import BIAS_NAMES, STATE_NAMES, analyze, declination_for, sample_at, settings_for
from backend.cli import main
from backend.geomag import WMM_SOURCE
from backend.link.logs import read_log

LOGS = ["logs/px4-quad-realflight-cubeorange-hop.ulg", "logs/ardupilot-copter-realflight-dronekit-log171.bin",
        "logs/ardupilot-copter-realflight-ubc-mission2.tlog", "logs/ardupilot-plane-realflight-erle-pxf-20141205.bin",
        "logs/ardupilot-quadplane-sitl-uavlogviewer-vtol.tlog", "logs/ardupilot-sub-realdive-ardusub-small.bin",
        "sitl/arduplane_sitl_flight.tlog", "sitl/arduplane_sitl_takeoff_speedup.tlog.gz"]  # every shared log
# (sitl/arduplane_sitl_flight.BIN.gz is analyzed by test_ours_against_the_sitl_truth_on_a_fixed_wing_flight)


@pytest.mark.parametrize("name", LOGS)
def test_analyze_writes_states_and_metrics(shared_data: Path, tmp_path: Path, name: str) -> None:
    metrics = analyze(shared_data / name, tmp_path)
    with open(tmp_path / "states.csv", newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader)
        rows = [next(reader) for _ in range(200)]
    expected = ["t", *STATE_NAMES, "height_source", *(f"onboard_{n}" for n in STATE_NAMES), *BIAS_NAMES]
    assert header == expected
    bias = np.array([[float(r[header.index(n)]) for n in BIAS_NAMES] for r in rows])
    assert np.all(np.isfinite(bias)) and np.all(bias[:, 3:6] > 0.0)  # rad/s and its 1-sigma, every row
    assert set(bias[:, 6]) <= {0.0, 1.0}
    assert {r[header.index("height_source")] for r in rows} <= {"baro", "gps"}
    t = np.array([float(r[0]) for r in rows])
    assert np.all(np.diff(t) > 0)
    q = np.array([[float(r[i]) for i in range(1, 5)] for r in rows])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert (tmp_path / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the plots
    assert saved["vs_onboard"]["attitude_samples"] > 0
    assert saved["vs_onboard"]["euler_deg"]["roll"] == pytest.approx(metrics["vs_onboard"]["euler_deg"]["roll"])
    if name.startswith("sitl"):
        assert "vs_truth" in saved and saved["vs_truth"]["attitude_samples"] > 0
        assert saved["onboard_vs_truth_attitude_deg"]["roll"] < 1.0  # ArduPilot's EKF: the yardstick
    assert isinstance(saved["warnings"], list)
    assert saved["declination"] is None or "rad" in saved["declination"]


def test_analyze_refuses_a_file_that_is_not_a_log(tmp_path: Path, capsys) -> None:
    bogus = tmp_path / "notes.tlog"
    bogus.write_text("this is not a flight log\n" * 50)
    assert main(["analyze", str(bogus), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "notes.tlog" in err
    assert not (tmp_path / "out" / "states.csv").exists()


def test_sample_at_takes_the_latest_young_sample() -> None:
    src_t = np.array([0.0, 1.0, 5.0])
    values = np.array([[1.0], [2.0], [3.0]])
    got = sample_at(src_t, values, np.array([-1.0, 0.5, 1.0, 3.5, 5.2]), max_age=1.0)[:, 0]
    np.testing.assert_array_equal(np.isnan(got), [True, False, False, True, False])
    np.testing.assert_array_equal(got[[1, 2, 4]], [1.0, 2.0, 3.0])


def test_declination_is_the_logs_own_else_the_world_magnetic_model(shared_data: Path) -> None:
    """log171 (Canberra) has no COMPASS_DEC (COMPASS_AUTODEC computed it unlogged): the WMM at its first
    fix stands in, close to what ArduPilot's own tables give there (SITL at the same field, CMAC, logged
    COMPASS_DEC 0.2234 rad in sitl/arduplane_sitl_flight.BIN.gz)."""
    log = read_log(shared_data / "logs/ardupilot-copter-realflight-dronekit-log171.bin")
    assert log.declination is None
    chosen = declination_for(log)
    assert chosen["source"] == WMM_SOURCE
    assert chosen["rad"] == pytest.approx(0.2234, abs=np.radians(1.0))
    assert settings_for(log).attitude.declination == pytest.approx(chosen["rad"], abs=1e-9)

    own = read_log(shared_data / "logs/ardupilot-sub-realdive-ardusub-small.bin")  # COMPASS_DEC 15 deg
    assert declination_for(own) == {"rad": pytest.approx(0.2618, abs=1e-4), "source": "log"}
    assert settings_for(own).attitude.declination == pytest.approx(0.2618, abs=1e-4)


@pytest.mark.parametrize(("name", "bounds"), [
    ("sitl/arduplane_sitl_flight.tlog", (1.5, 1.5, 3.0)),  # measured 0.74 / 0.64 / 1.62 deg (10 Hz: no bias learned)
    # measured 0.42 / 2.31 / 1.52 (take-off pitch); the bounds: issue 9's, no worse than before its bias filter
    ("sitl/arduplane_sitl_flight.BIN.gz", (0.50, 2.38, 2.23)),
])
def test_ours_against_the_sitl_truth_on_a_fixed_wing_flight(shared_data: Path, tmp_path: Path, name: str,
                                                            bounds: tuple[float, float, float]) -> None:
    """55-60 deg banked turns at 25 m/s: only a turn-proof gravity reference (GPS acceleration over
    matched intervals) and a rest detector that knows a steady turn is not rest stay within a few degrees."""
    euler = analyze(shared_data / name, tmp_path)["vs_truth"]["euler_deg"]
    assert all(e <= b for e, b in zip((euler["roll"], euler["pitch"], euler["yaw"]), bounds, strict=True)), euler


def test_local_only_positions_and_the_data_warnings(shared_data: Path, tmp_path: Path) -> None:
    """The erle plane logs EKF1 local positions only and no magnetometer, its IMU at 10 Hz."""
    metrics = analyze(shared_data / "logs/ardupilot-plane-realflight-erle-pxf-20141205.bin", tmp_path)
    vs = metrics["vs_onboard"]
    assert "EKF1 (local" in vs["sources"]["position"] and vs["position_m"]["horizontal_rms"] < 10.0
    warnings = " ".join(metrics["warnings"])
    assert "IMU at 10.0 Hz" in warnings and "no magnetometer: heading from the GPS course" in warnings
    assert vs["euler_deg"]["roll"] < 5.0 and vs["euler_deg"]["pitch"] < 5.0  # measured 2.8 / 2.9 deg


def test_analyze_imports_only_what_it_uses() -> None:
    # (a fresh interpreter: these are seconds of start-up under load; scipy.signal and .optimize serve the
    # sliding filters' siblings and the calibration fits, pyulog only .ulg files - each imported when used)
    import subprocess
    import sys

    heavy = ("scipy.signal", "scipy.optimize", "pyulog")
    code = ("import sys, backend.cli, backend.analysis; "
            f"print(','.join(m for m in {heavy!r} if m in sys.modules))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert loaded == ""


def test_a_csv_write_that_fails_in_its_thread_is_raised(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import backend.analysis
    from backend.sim import simulate
    from bench.logread import write_dataflash

    path = tmp_path / "flight.bin"
    write_dataflash(simulate("static", seed=1, duration=60.0), path)
    result = backend.analysis.analyze_log(read_log(path))

    def disk_full(target: Path, columns: dict) -> None:
        raise OSError(f"{target}: disk full")

    monkeypatch.setattr(backend.analysis, "write_csv", disk_full)
    with pytest.raises(OSError, match="states.csv: disk full"):
        backend.analysis.write_analysis(result, tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["metrics.json", "report.png", "states.parquet"]
