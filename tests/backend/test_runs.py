"""Re-estimation and comparison (issue 8 section 4): the settings form generated from the estimator dataclasses,
per-field validation of overrides, runs of a simulated flight with other settings kept and listed, the
comparison table, the series of a run, and the runs of a deleted flight. The time of a re-run is printed (not
asserted: run with ``-s`` to see it)."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from backend.flights.library import FlightLibrary, FlightNotFound, RunNotFound
from backend.flights.rerun import RunOutput, RunProcess, RunProcessDied, compute_run
from backend.flights.settings_schema import SettingsError, settings_from, settings_schema
from backend.link.log_process import read_log_isolated
from estimators.pipeline import PipelineSettings
from tests.backend.test_library import write_sim_tlog
from tests.waiting import wait_until

TOKEN = "runs-api-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
DONE = ("done", "refused", "failed")
KP = 3.0  # a gravity gain far from the default 1/s


# ------------------------------------------------------------------------------------------- the form
def test_the_schema_lists_the_attitude_gains_and_the_periodic_switch_with_defaults_and_units():
    schema = settings_schema()
    json.dumps(schema, allow_nan=False)  # strict JSON: infinite defaults are spelled "inf"
    attitude = schema["fields"]["attitude"]
    assert attitude["kind"] == "group" and not attitude["optional"]
    kp, kp_mag, ki = (attitude["fields"][n] for n in ("kp", "kp_mag", "ki"))
    assert kp == {**kp, "kind": "value", "type": "number", "default": 1.0, "unit": "1/s"}
    assert "gravity" in kp["help"] and kp_mag["default"] == 0.1 and kp_mag["unit"] == "1/s"
    assert ki["unit"] == "1/s^2" and attitude["fields"]["declination"]["unit"] == "rad"
    assert attitude["fields"]["accel_norm_tolerance"]["default"] == "inf"
    assert attitude["fields"]["gps_compensation"] == {**attitude["fields"]["gps_compensation"], "type": "boolean",
                                                      "default": True}
    periodic = schema["fields"]["periodic"]
    assert periodic["kind"] == "group" and periodic["optional"] and periodic["default_enabled"]
    assert periodic["fields"]["gain"]["default"] == 0.5 and periodic["fields"]["max_freq_hz"]["unit"] == "Hz"
    assert periodic["fields"]["harmonics"]["type"] == "integer"
    position = schema["fields"]["position"]["fields"]
    assert position["variant"]["type"] == "enum" and position["variant"]["choices"] == ["kalman", "fading", "hinf"]
    assert position["r_baro"]["unit"] == "m^2" and position["accel_var"]["type"] == "vector"
    assert position["accel_var"]["default"] == [0.25, 0.25, 0.25] and position["fading_lambda"]["help"]
    assert position["p0_e"]["unit"] and position["p0_e"]["help"]  # (no comment there: the small units map)
    assert schema["fields"]["mag_window"]["fields"]["statistic"]["choices"] == ["mean", "median"]
    assert schema["fields"]["mag_window"]["fields"]["window"]["help"].startswith("samples averaged")
    assert schema["fields"]["align_time"]["unit"] == "s"
    assert schema["fields"]["mag_calibration"] == {**schema["fields"]["mag_calibration"], "kind": "calibration",
                                                   "editable": False}
    for group in ("attitude", "position", "periodic"):  # every setting has its help text
        assert all(f["help"] for f in schema["fields"][group]["fields"].values()), group


def test_overrides_make_settings_and_bad_ones_give_one_message_per_field():
    base = PipelineSettings()
    good = settings_from({"attitude": {"kp": 0.5, "accel_gate": "inf"}, "periodic": None,
                          "position": {"variant": "hinf", "accel_var": [1, 1, 2]}}, base)
    assert good.attitude.kp == 0.5 and good.attitude.kp_mag == base.attitude.kp_mag and good.periodic is None
    assert good.position.variant == "hinf" and good.position.accel_var == (1.0, 1.0, 2.0)
    assert settings_from({}, base) == base
    assert settings_from({"periodic": {"gain": 0.7}}, PipelineSettings(periodic=None)).periodic.gain == 0.7

    with pytest.raises(SettingsError) as caught:
        settings_from({"attitude": {"kp": -1, "kpp": 1, "gps_compensation": 1, "max_dt": "long"},
                       "position": {"variant": "ukf", "accel_var": [1, 2], "baro_fail_count": 0},
                       "periodic": {"min_freq_hz": 9.0}, "mag_window": {"window": 0},
                       "align_time": -1, "mag_calibration": {"offset": [0, 0, 0]}, "bogus": 1,
                       "attitude_": {}}, base)
    errors = caught.value.errors
    assert set(errors) == {"attitude.kp", "attitude.kpp", "attitude.gps_compensation", "attitude.max_dt",
                           "position.variant", "position.accel_var", "position.baro_fail_count",
                           "periodic.min_freq_hz", "mag_window.window", "align_time", "mag_calibration", "bogus",
                           "attitude_"}, errors
    assert errors["attitude.kp"] == "must be >= 0 and not NaN, got -1.0"
    assert "kp_mag" in errors["attitude.kpp"] and "unknown" in errors["attitude.kpp"]
    assert "true or false" in errors["attitude.gps_compensation"] and "number" in errors["attitude.max_dt"]
    assert "'kalman'" in errors["position.variant"] and "3 numbers" in errors["position.accel_var"]
    assert ">= 1" in errors["position.baro_fail_count"] and "max_freq_hz" in errors["periodic.min_freq_hz"]
    assert "positive integer" in errors["mag_window.window"] and ">= 0" in errors["align_time"]
    assert "not editable" in errors["mag_calibration"] and "attitude" in errors["bogus"]
    assert [e["field"] for e in caught.value.to_list()] == list(errors)
    with pytest.raises(SettingsError) as caught:
        settings_from({"attitude": None, "position": [1]}, base)
    assert set(caught.value.errors) == {"attitude", "position"}


# ------------------------------------------------------------------------------------------- runs
@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """A data directory whose library holds the simulated flight (90 s circuit, with the simulator's truth)."""
    root = tmp_path_factory.mktemp("runs")
    tlog = write_sim_tlog(root / "circuit.tlog")
    library = FlightLibrary(root / "data")
    assert library.import_file(tlog).added
    return root / "data"


@pytest.fixture(scope="module")
def client(data_dir, tmp_path_factory):
    settings = Settings(data_dir=data_dir, temp_dir=tmp_path_factory.mktemp("temp"), token=TOKEN, record=False)
    with TestClient(create_app(settings)) as c:
        yield c


def run_job(c: TestClient, flight_id: int, overrides: dict) -> dict:
    answer = c.post(f"/api/flights/{flight_id}/runs", json={"settings": overrides}, headers=AUTH)
    assert answer.status_code == 202, answer.json()
    job = answer.json()
    assert job["kind"] == "run" and job["flight_id"] == flight_id and job["state"] in ("queued", "running")
    assert wait_until(lambda: c.get(f"/api/flights/imports/{job['id']}").json()["state"] in DONE, 300.0)
    job = c.get(f"/api/flights/imports/{job['id']}").json()
    assert job["state"] == "done" and job["progress"] == 1.0 and job["run_id"] > 0, job
    return job


@pytest.fixture(scope="module")
def runs(client) -> dict[str, int]:
    """Two re-estimations of flight 1: a gravity gain changed, and the periodic correction off."""
    [flight] = client.get("/api/flights").json()
    out = {"flight": flight["id"]}
    for name, overrides in (("gain", {"attitude": {"kp": KP}}), ("periodic_off", {"periodic": None})):
        started = time.perf_counter()
        job = run_job(client, flight["id"], overrides)
        run = client.get(f"/api/flights/{flight['id']}/runs/{job['run_id']}").json()
        print(f"\nre-run of the {flight['duration_s']:.0f} s simulated flight ({name}): {run['seconds']:.2f} s in "
              f"the worker (read {run['metrics']['run_timing_s']['read']:.2f} s, estimate "
              f"{run['metrics']['run_timing_s']['estimate']:.2f} s), {time.perf_counter() - started:.2f} s "
              "from the POST to the job done")
        out[name] = job["run_id"]
    return out


def test_runs_with_other_settings_are_kept_listed_and_differ(client, runs, data_dir):
    fid = runs["flight"]
    listed = client.get(f"/api/flights/{fid}/runs").json()
    assert [r["id"] for r in listed] == [0, runs["gain"], runs["periodic_off"]]
    assert [r["settings"] for r in listed] == [{}, {"attitude": {"kp": KP}}, {"periodic": None}]
    assert all(r["state"] == "done" and r["metrics"]["vs_truth"] for r in listed)
    assert listed[0]["seconds"] is None and all(r["seconds"] > 0 for r in listed[1:])
    for run in listed[1:]:  # computed in the server's estimation process, not in the server's own
        worker = run["metrics"]["run_worker"]
        assert worker["pid"] != os.getpid() and worker["peak_rss_mb"] > 0 and worker["host"]
    assert listed[0]["metrics"]["periodic_correction"] and not listed[2]["metrics"]["periodic_correction"]
    truth = [r["metrics"]["vs_truth"]["attitude_deg"]["total"] for r in listed]
    assert truth[1] != pytest.approx(truth[0], rel=1e-3)  # the gravity gain changes the attitude
    baro = [r["metrics"]["nis"]["baro"]["mean_nis"] for r in listed]
    assert baro[2] != pytest.approx(baro[0], rel=1e-3)  # the wingbeat heave is no longer removed from the baro
    for run_id in (runs["gain"], runs["periodic_off"]):
        folder = data_dir / "series" / f"flight_id={fid}" / f"run={run_id}"
        assert (folder / "states.parquet").is_file() and (folder / "metrics.json").is_file()
    assert not list((data_dir / "series").glob(".tmp-*"))
    assert (data_dir / "series" / f"flight_id={fid}" / "states.parquet").is_file()  # run 0 where it was
    assert client.get(f"/api/flights/{fid}/runs/{runs['gain']}").json()["settings"] == {"attitude": {"kp": KP}}
    assert client.get(f"/api/flights/{fid}/runs/99999").status_code == 404


def test_bad_settings_are_a_422_with_one_message_per_field(client, runs):
    fid = runs["flight"]
    body = {"settings": {"attitude": {"kp": -1, "nope": 2}, "periodic": {"harmonics": 1.5}}}
    answer = client.post(f"/api/flights/{fid}/runs", json=body, headers=AUTH)
    assert answer.status_code == 422 and answer.headers["content-type"].startswith("application/problem+json")
    problem = answer.json()
    assert problem["status"] == 422 and problem["title"]
    fields = {d["field"]: d["message"] for d in problem["detail"]}
    assert set(fields) == {"attitude.kp", "attitude.nope", "periodic.harmonics"} and ">= 0" in fields["attitude.kp"]
    assert client.post(f"/api/flights/{fid}/runs", json={"settings": {}}).status_code == 401  # the token
    assert client.post(f"/api/flights/{fid}/runs", json={"setting": {}}, headers=AUTH).status_code == 422
    assert [r["id"] for r in client.get(f"/api/flights/{fid}/runs").json()] == [0, runs["gain"], runs["periodic_off"]]


def test_the_comparison_has_a_row_per_run_asked(client, runs):
    fid = runs["flight"]
    answer = client.get(f"/api/flights/{fid}/compare", params={"runs": f"0,{runs['gain']},{runs['periodic_off']}"})
    assert answer.status_code == 200, answer.json()
    rows = answer.json()["runs"]
    assert [r["run"] for r in rows] == [0, runs["gain"], runs["periodic_off"]]
    for row in rows:
        assert set(row["vs_onboard"]) == {"attitude_deg", "euler_deg", "position_m", "velocity_rms_mps"}
        assert row["vs_truth"]["attitude_deg"]["total"] > 0 and isinstance(row["height_source_switches"], int)
    assert rows[0]["seconds"] is None and rows[1]["seconds"] > 0
    for row in rows[1:]:  # (run 0 was imported by this program, so it has them too)
        assert row["nis"]["baro"]["mean_nis"] > 0 and row["nis"]["gps_n"]["dim"] == 2
    assert rows[1]["vs_truth"] != rows[0]["vs_truth"] and rows[2]["periodic_correction"] is False
    assert [r["run"] for r in client.get(f"/api/flights/{fid}/compare").json()["runs"]] == [r["run"] for r in rows]
    assert client.get(f"/api/flights/{fid}/compare", params={"runs": "0,99999"}).status_code == 404
    assert client.get(f"/api/flights/{fid}/compare", params={"runs": "0,x"}).status_code == 422


def test_the_series_of_a_run_are_its_own(client, runs):
    fid = runs["flight"]

    def roll(run: int) -> np.ndarray:
        answer = client.get(f"/api/flights/{fid}/series", params={"names": "roll,alt", "width": 500, "run": run})
        assert answer.status_code == 200, answer.json()
        assert set(answer.json()["columns"]) == {"roll", "alt"}
        return np.array([np.nan if v is None else v for v in answer.json()["columns"]["roll"]["max"]])

    base, gain = roll(0), roll(runs["gain"])
    assert base.shape == gain.shape and not np.allclose(base, gain, equal_nan=True)
    assert np.array_equal(base, roll(0), equal_nan=True)
    assert client.get(f"/api/flights/{fid}/series", params={"names": "roll", "run": 99999}).status_code == 404


def test_a_run_is_deleted_and_the_runs_of_a_deleted_flight_are_404(client, runs, data_dir):
    fid = runs["flight"]
    extra = run_job(client, fid, {"position": {"variant": "fading"}})["run_id"]
    assert client.delete(f"/api/flights/{fid}/runs/{extra}").status_code == 401
    assert client.delete(f"/api/flights/{fid}/runs/{extra}", headers=AUTH).status_code == 204
    assert client.get(f"/api/flights/{fid}/runs/{extra}").status_code == 404
    assert client.get(f"/api/flights/{fid}/series", params={"names": "roll", "run": extra}).status_code == 404
    assert not (data_dir / "series" / f"flight_id={fid}" / f"run={extra}").exists()
    assert client.delete(f"/api/flights/{fid}/runs/0", headers=AUTH).status_code == 409

    library = FlightLibrary(data_dir)
    with pytest.raises(RunNotFound):
        library.get_run(fid, extra)
    assert client.delete(f"/api/flights/{fid}", headers=AUTH).status_code == 204
    assert client.post(f"/api/flights/{fid}/runs", json={"settings": {}}, headers=AUTH).status_code == 404
    assert client.get(f"/api/flights/{fid}/runs").status_code == 404
    assert client.get(f"/api/flights/{fid}/compare").status_code == 404
    with pytest.raises(FlightNotFound):
        library.add_run(fid, {})
    assert library.list() == [] and not (data_dir / "series" / f"flight_id={fid}").exists()
    import sqlite3

    with sqlite3.connect(data_dir / "library.sqlite") as conn:
        assert conn.execute("SELECT COUNT(*) FROM runs").fetchone()[0] == 0


def test_a_library_re_run_maps_the_stored_log(tmp_path):
    """Neither re-run reads the log: both map the decoded samples stored at import
    (backend/flights/stored_log.py); their timing is printed (run with -s; speed is make bench's)."""
    reads: list[Path] = []

    def counting_reader(path, progress, stop):
        reads.append(Path(path))
        return read_log_isolated(path, progress, stop)

    library = FlightLibrary(tmp_path / "data", reader=counting_reader)
    fid = library.import_file(write_sim_tlog(tmp_path / "circuit.tlog")).flight.id
    assert len(reads) == 1  # the import's
    first = library.add_run(fid, {"attitude": {"kp": 2.0}})
    again = library.add_run(fid, {"attitude": {"kp": 2.0}})
    assert first.state == again.state == "done"
    assert len(reads) == 1, f"a re-run read the log again: {reads}"
    # the same settings, the same run (to 1e-6: without a declination in the log, the World Magnetic Model's is
    # taken dated now, and it drifts by ~1e-10 rad between two runs seconds apart)
    assert again.metrics["vs_truth"]["attitude_deg"] == pytest.approx(first.metrics["vs_truth"]["attitude_deg"],
                                                                      rel=1e-6)
    print(f"\nlibrary re-run of a 90 s simulated flight: first {first.seconds:.2f} s (read "
          f"{first.metrics['run_timing_s']['read']:.2f} s, estimate {first.metrics['run_timing_s']['estimate']:.2f} "
          f"s), again {again.seconds:.2f} s (estimate "
          f"{again.metrics['run_timing_s']['estimate']:.2f} s)")
    with pytest.raises(SettingsError):
        library.add_run(fid, {"attitude": {"kp": "fast"}})
    assert [r.id for r in library.list_runs(fid)] == [0, first.id, again.id]


def test_the_estimation_process_computes_the_runs_and_one_that_dies_is_replaced(tmp_path):
    """The server's runs are computed in a child (RunProcess): a run there is the run of this process, and a
    child killed (as the kernel kills one over its memory) fails that run with a clear error, not the next."""
    library = FlightLibrary(tmp_path / "data")
    fid = library.import_file(write_sim_tlog(tmp_path / "circuit.tlog")).flight.id
    here = library.add_run(fid, {"attitude": {"kp": 2.0}})
    child = RunProcess()
    try:
        there = library.add_run(fid, {"attitude": {"kp": 2.0}}, compute=child.compute)
        pid = there.metrics["run_worker"]["pid"]
        assert pid != os.getpid() and there.state == "done"
        assert there.metrics["vs_truth"]["attitude_deg"] == pytest.approx(here.metrics["vs_truth"]["attitude_deg"],
                                                                          rel=1e-6)  # (WMM dated now: ~1e-10 rad)
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(RunProcessDied, match="ended without an answer"):
            library.add_run(fid, {}, compute=child.compute)
        again = library.add_run(fid, {}, compute=child.compute)
        assert again.state == "done" and again.metrics["run_worker"]["pid"] not in (pid, os.getpid())
    finally:
        child.stop()
    assert [r.id for r in library.list_runs(fid)] == [0, here.id, there.id, again.id]  # (nothing of the lost one)
    assert not list((tmp_path / "data" / "series").glob(".tmp-*"))


def test_a_computed_run_from_elsewhere_names_only_its_own_tables(tmp_path):
    """store_run keeps what a worker (perhaps on another host) sends only under plain *.parquet names beside its
    states: a name reaching out of the run's folder, or a run without states, is refused and nothing is kept."""
    library = FlightLibrary(tmp_path / "data")
    fid = library.import_file(write_sim_tlog(tmp_path / "circuit.tlog")).flight.id
    good = compute_run(library.stored_log_dir(fid), {})
    for tables in ({**good.tables, "../escaped.parquet": b"x"}, {**good.tables, "metrics.json": b"{}"},
                   {"gps.parquet": good.tables["gps.parquet"]}):
        with pytest.raises(ValueError, match="plain"):
            library.store_run(fid, {}, RunOutput(tables, (), good.metrics, None), time.perf_counter())
    assert [r.id for r in library.list_runs(fid)] == [0]
    assert not (tmp_path / "data" / "escaped.parquet").exists() and not (tmp_path / "data" / "series" /
                                                                          "escaped.parquet").exists()
    run = library.store_run(fid, {}, good, time.perf_counter())
    assert run.state == "done" and sorted(p.name for p in library.run_dir(fid, run.id).iterdir()) == sorted(
        [*good.tables, "metrics.json"])
