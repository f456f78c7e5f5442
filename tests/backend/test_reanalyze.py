"""Fleet re-analysis (issue 8 section 6): ``wingbeat flights reanalyze`` over three simulated flights on a
process pool and on a local Ray instance (two CPUs, no dashboard), the runs stored in the library with their
settings, ``--where`` selecting, and a bad settings file, bad SQL and a failing flight reported with exit
status 2 (the other flights' runs still stored)."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import socket
import subprocess
import sys
import types
from pathlib import Path

import pytest

from backend.cli import main
from backend.flights.library import FlightLibrary
from backend.flights.reanalyze import reanalyze, select_flights
from backend.flights.rerun import RunOutput, RunSourceError, compute_run
from backend.flights.stored_log import pack_stored_log
from tests.backend.test_library import write_sim_tlog
from tests.conftest import REPO_ROOT

SETTINGS = {"attitude": {"kp": 2.5}, "periodic": None}  # a gravity gain off its default, no periodic correction
RAY_TIMEOUT_S = 600.0  # s for the whole Ray command on a loaded 2-core machine (a local instance starts in ~5 s)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    """A data directory holding three simulated 90 s circuits (seeds 1, 2, 3; flights 1, 2, 3)."""
    root = tmp_path_factory.mktemp("fleet")
    library = FlightLibrary(root / "data")
    for seed in (1, 2, 3):
        result = library.import_file(write_sim_tlog(root / f"circuit-{seed}.tlog", seed=seed))
        assert result.added and result.flight.id == seed
    return root / "data"


@pytest.fixture
def data_dir(fleet, tmp_path, monkeypatch) -> Path:
    """A copy of the fleet's data directory for one test (its runs its own), as WINGBEAT_DATA_DIR."""
    copy = tmp_path / "data"
    shutil.copytree(fleet, copy)
    monkeypatch.setenv("WINGBEAT_DATA_DIR", str(copy))
    monkeypatch.setenv("WINGBEAT_TEMP_DIR", str(tmp_path / "temp"))
    return copy


@pytest.fixture
def settings_file(tmp_path) -> Path:
    path = tmp_path / "P.json"
    path.write_text(json.dumps(SETTINGS))
    return path


def runs_of(data_dir: Path) -> dict[int, list]:
    """Each flight's re-estimations (run 0, the import's analysis, left out)."""
    library = FlightLibrary(data_dir)
    return {f.id: library.list_runs(f.id)[1:] for f in library.list()}


def reanalyze_json(capsys, *args: str) -> tuple[int, dict, str]:
    status = main(["flights", "reanalyze", *args, "--json"])
    out, err = capsys.readouterr()
    return status, json.loads(out), err


def assert_stored(data_dir: Path, results: list[dict], settings: dict) -> None:
    """Every "done" result is a run of its flight in the library, with the settings and its series."""
    library = FlightLibrary(data_dir)
    for result in results:
        if result["state"] != "done":
            continue
        run = library.get_run(result["flight_id"], result["run_id"])
        assert run.state == "done" and run.settings == settings and run.metrics["periodic_correction"] is False
        assert (library.run_dir(run.flight_id, run.id) / "states.parquet").is_file()
        assert result["summary"]["vs_onboard"]["attitude_deg"]["total"] > 0
        assert result["summary"]["vs_truth"]["attitude_deg"]["total"] > 0  # (the simulator's truth is in the log)


# ------------------------------------------------------------------------------------------- the process pool
def test_every_flight_is_re_estimated_on_a_process_pool_and_stored_with_the_settings(data_dir, settings_file,
                                                                                      capsys):
    status, answer, err = reanalyze_json(capsys, "--settings", str(settings_file), "--workers", "2")
    assert status == 0, err
    assert answer["settings"] == SETTINGS and answer["backend"] == "processes"
    results = answer["results"]
    assert [r["flight_id"] for r in results] == [1, 2, 3]
    assert all(r["state"] == "done" and r["error"] is None and r["seconds"] > 0 for r in results), results
    assert len({r["run_id"] for r in results}) == 3
    assert_stored(data_dir, results, SETTINGS)
    assert {f: [r.id for r in runs] for f, runs in runs_of(data_dir).items()} == \
        {r["flight_id"]: [r["run_id"]] for r in results}
    assert "re-estimating" in err  # the progress bar (stderr)

    assert main(["flights", "reanalyze", "--where", "id = 1"]) == 0  # the vehicle's own settings; the table
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["flight", "run", "state", "seconds", "attitude_rmse_deg", "horizontal_rmse_m",
                              "error"]
    assert out[1].split()[:3] == ["1", "4", "done"] and len(out) == 2
    assert runs_of(data_dir)[1][-1].settings == {}


def test_where_selects_and_a_failing_flight_is_reported_with_the_others_stored(data_dir, settings_file, capsys):
    library = FlightLibrary(data_dir)
    library.get(3).file.unlink()  # flight 3's kept log is gone, and all that was derived from it (a decoded copy
    shutil.rmtree(library.series_dir(3))  # its runs would read instead): it cannot be re-estimated
    status, answer, err = reanalyze_json(capsys, "--where", "original_name LIKE 'circuit-2%' OR id = 3",
                                         "--settings", str(settings_file))
    assert status == 2
    assert "1 of 2 flights failed (flight 3)" in err and "the others' runs are stored" in err
    done, failed = answer["results"]
    assert done["flight_id"] == 2 and done["state"] == "done"
    assert failed["flight_id"] == 3 and failed["state"] == "error" and failed["run_id"] is None
    assert "circuit-3" in failed["error"], failed["error"]  # it names the file that is missing
    assert_stored(data_dir, [done], SETTINGS)
    assert {f: len(runs) for f, runs in runs_of(data_dir).items()} == {1: 0, 2: 1, 3: 0}  # flight 1: not selected

    assert select_flights(library, "WHERE id >= 2") == [2, 3]  # (a leading WHERE is allowed)
    assert main(["flights", "reanalyze", "--where", "id > 99"]) == 0  # nothing selected is not an error
    assert "no flight selected" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------- refused before work
def test_a_bad_settings_file_is_refused_per_field_before_any_work(data_dir, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"attitude": {"kp": -1, "kpp": 1}, "periodic": 3, "bogus": True}))
    assert main(["flights", "reanalyze", "--settings", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "invalid settings" in err
    for field in ("attitude.kp: must be >= 0", "attitude.kpp: unknown setting", "periodic: must be an object",
                  "bogus: unknown setting"):
        assert field in err, err
    for text, why in (("{\"attitude\": ", "not JSON"), ("[1, 2]", "must be a JSON object")):
        bad.write_text(text)
        assert main(["flights", "reanalyze", "--settings", str(bad)]) == 2
        assert why in capsys.readouterr().err
    assert main(["flights", "reanalyze", "--settings", str(tmp_path / "missing.json")]) == 2
    assert "cannot read the settings" in capsys.readouterr().err
    assert runs_of(data_dir) == {1: [], 2: [], 3: []}


def test_bad_sql_is_refused_before_any_work(data_dir, capsys):
    for where, why in (("nosuchcolumn = 1", "query failed"), ("id = ", "query failed"),
                       ("1 = 1; DELETE FROM flights", "without ';'")):
        assert main(["flights", "reanalyze", "--where", where]) == 2
        err = capsys.readouterr().err
        assert "--where" in err and why in err, err
    assert runs_of(data_dir) == {1: [], 2: [], 3: []}


def test_ray_not_installed_is_a_clear_error(data_dir, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # (import ray raises ImportError)
    assert main(["flights", "reanalyze", "--ray", "local"]) == 2
    err = capsys.readouterr().err
    assert "cluster" in err and "pip install" in err, err
    assert runs_of(data_dir) == {1: [], 2: [], 3: []}


class FakeRay:
    """A stand-in for Ray answering as a cluster whose workers are on other hosts: each task runs when its result
    is asked for, with the data directory moved away (a worker elsewhere cannot see it) and another working
    directory; what it was given is recorded."""

    def __init__(self, data_dir: Path, elsewhere: Path) -> None:
        self.data_dir, self.elsewhere = data_dir, elsewhere
        self.given: list[object] = []
        self.calls: list[str] = []
        self.util = types.SimpleNamespace(get_node_ip_address=lambda: "10.0.0.5")

    def init(self, **kw):
        self.calls.append(f"init {kw.get('address')}")

    def cluster_resources(self):
        return {"CPU": 2.0}

    def put(self, value):
        self.given.append(value)
        return ("ref", len(self.given) - 1)

    def remote(self, **kw):
        assert kw == {"num_cpus": 1, "max_retries": 0}

        class Task:
            @staticmethod
            def remote(ref, overrides, name):
                return ("task", ref[1], json.dumps(overrides), name)

        def task(function):
            assert function is compute_run  # (the one per-flight function)
            return Task

        return task

    def wait(self, handles, num_returns):
        return handles[:num_returns], handles[num_returns:]

    def get(self, handle):
        _, index, overrides, name = handle
        cwd = Path.cwd()
        self.data_dir.rename(self.elsewhere)  # the worker's host has no data directory
        try:
            os.chdir(self.elsewhere.parent)
            return compute_run(self.given[index], json.loads(overrides), name)
        finally:
            os.chdir(cwd)
            self.elsewhere.rename(self.data_dir)

    def shutdown(self):
        self.calls.append("shutdown")


def test_ray_workers_on_other_hosts_get_the_stored_logs_bytes_and_this_process_stores(data_dir, tmp_path,
                                                                                      monkeypatch):
    """Nothing but the bytes shipped through the object store is used by a worker: the data directory is not
    where the library is while each task computes, and the runs are stored here, the same as the pool's."""
    fake = FakeRay(data_dir, tmp_path / "moved")
    monkeypatch.setitem(sys.modules, "ray", fake)
    results = reanalyze(data_dir, [1, 2], SETTINGS, ray_address="10.0.0.5:6379")
    assert fake.calls == ["init 10.0.0.5:6379", "shutdown"]
    assert [(r.flight_id, r.state) for r in results] == [(1, "done"), (2, "done")], results
    assert all(isinstance(given, bytes) for given in fake.given) and len(fake.given) == 2
    assert_stored(data_dir, [r.to_json() for r in results], SETTINGS)
    library = FlightLibrary(data_dir)
    on_folder = compute_run(library.stored_log_dir(1), SETTINGS, str(library.get(1).file))
    shipped = library.get_run(1, results[0].run_id)
    assert shipped.metrics["vs_truth"]["attitude_deg"] == pytest.approx(
        on_folder.metrics["vs_truth"]["attitude_deg"], rel=1e-6)  # (WMM dated now: ~1e-10 rad)
    assert sorted(p.name for p in library.run_dir(1, shipped.id).iterdir()) == sorted(
        [*on_folder.tables, "metrics.json"])


def test_a_ray_address_nothing_answers_at_is_a_clear_error_at_once(data_dir, capsys):
    pytest.importorskip("ray", reason="the cluster extra (pip install -e '.[cluster]'; make setup installs it)")
    with socket.socket() as s:  # a port nothing listens on (Ray itself would wait for minutes)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["flights", "reanalyze", "--ray", f"127.0.0.1:{port}"]) == 2
    assert f"cannot reach the Ray cluster at 127.0.0.1:{port}" in capsys.readouterr().err
    assert runs_of(data_dir) == {1: [], 2: [], 3: []}


# ------------------------------------------------------------------------------------------- the function itself
def test_the_per_flight_function_is_picklable_and_refuses_what_is_not_a_stored_log(data_dir):
    assert pickle.loads(pickle.dumps(compute_run)) is compute_run  # (by name: workers import it)
    packed = pack_stored_log(FlightLibrary(data_dir).stored_log_dir(1))
    output = compute_run(packed, {"periodic": None})
    assert isinstance(output, RunOutput) and output.failed is None and "states.parquet" in output.tables
    assert "wingbeat.parquet" not in output.tables  # (no periodic correction: no wingbeat table)
    assert pickle.loads(pickle.dumps(output)) == output
    for bad in (b"not a stored log", packed[: len(packed) // 2]):
        with pytest.raises(RunSourceError, match="not a usable stored log"):
            compute_run(bad, {})
    with pytest.raises(RunSourceError):
        compute_run(data_dir / "nowhere", {})


# ------------------------------------------------------------------------------------------- Ray
def test_every_selected_flight_is_re_estimated_on_a_local_ray_instance(data_dir, settings_file):
    """The command in a process of its own (WINGBEAT_DATA_DIR: the fixture's copy), so that its Ray instance
    starts and ends with it."""
    pytest.importorskip("ray", reason="the cluster extra (pip install -e '.[cluster]'; make setup installs it)")
    done = subprocess.run([sys.executable, "-m", "backend.cli", "flights", "reanalyze", "--ray", "local",
                           "--workers", "2", "--where", "id <= 2", "--settings", str(settings_file), "--json"],
                          env=os.environ, cwd=REPO_ROOT, capture_output=True, text=True, timeout=RAY_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    answer = json.loads(done.stdout)
    assert answer["backend"] == "ray" and answer["settings"] == SETTINGS
    results = answer["results"]
    assert [(r["flight_id"], r["state"]) for r in results] == [(1, "done"), (2, "done")], results
    assert all(r["host"] for r in results)
    assert_stored(data_dir, results, SETTINGS)
    assert {f: [r.id for r in runs] for f, runs in runs_of(data_dir).items()} == \
        {1: [results[0]["run_id"]], 2: [results[1]["run_id"]], 3: []}
