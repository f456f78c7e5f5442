"""The flight library over HTTP (real SQLite files, real uploads through the app): import an upload off the
request thread with a job to follow, duplicates, refusals that leave nothing, notes, tags, search, delete."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from tests.backend.test_library import write_sim_tlog
from tests.waiting import wait_until

TOKEN = "flights-api-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
UPLOAD = {**AUTH, "Content-Type": "application/octet-stream"}
DONE = ("added", "duplicate", "refused", "failed")


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory) -> bytes:
    return write_sim_tlog(tmp_path_factory.mktemp("sim") / "circuit.tlog").read_bytes()


def files_under(root: Path) -> set[str]:
    """Files under ``root`` but SQLite's own (its WAL files come and go)."""
    return {str(p.relative_to(root)) for p in root.rglob("*")
            if p.is_file() and not p.name.startswith("library.sqlite")}


def finished(c: TestClient, job: dict) -> dict:
    assert wait_until(lambda: c.get(f"/api/flights/imports/{job['id']}").json()["state"] in DONE, 120.0)
    return c.get(f"/api/flights/imports/{job['id']}").json()


def test_an_upload_is_imported_off_the_request_thread_then_found_changed_and_deleted(tmp_path, sim_log):
    settings = Settings(data_dir=tmp_path / "data", temp_dir=tmp_path / "temp", token=TOKEN)
    with TestClient(create_app(settings)) as c:
        answer = c.post("/api/flights/import?name=circuit.tlog", content=sim_log, headers=UPLOAD)
        assert answer.status_code == 202, answer.json()
        assert answer.json()["state"] in ("queued", "importing") and answer.json()["name"] == "circuit.tlog"
        job = finished(c, answer.json())
        assert job["state"] == "added" and job["progress"] == 1.0 and job["message"] is None, job
        assert os.listdir(tmp_path / "temp") == []  # the upload is not kept beside the library's copy
        [flight] = c.get("/api/flights").json()
        assert flight["id"] == job["flight_id"] and flight["original_name"] == "circuit.tlog"
        assert flight["source"] == "imported" and flight["duration_s"] > 80.0 and flight["distance_m"] > 100.0
        assert Path(flight["file"]).read_bytes() == sim_log

        plot = c.get(f"/api/flights/{flight['id']}/series", params={"names": "roll,onboard_roll,alt", "width": 300})
        assert plot.status_code == 200, plot.json()
        assert 0 < len(plot.json()["t"]) <= 300 and set(plot.json()["columns"]) == {"roll", "onboard_roll", "alt"}
        assert any(v is not None for v in plot.json()["columns"]["onboard_roll"]["max"])
        assert c.get(f"/api/flights/{flight['id']}/series", params={"names": "rol"}).status_code == 422
        assert c.get("/api/flights/999/series", params={"names": "roll"}).status_code == 404

        again = finished(c, c.post("/api/flights/import?name=copy.tlog", content=sim_log, headers=UPLOAD).json())
        assert again["state"] == "duplicate" and again["flight_id"] == flight["id"]

        changed = c.patch(f"/api/flights/{flight['id']}", json={"notes": "gusty day", "tags": ["field-2", "ok"]},
                          headers=AUTH)
        assert changed.status_code == 200 and changed.json()["notes"] == "gusty day"
        assert [f["id"] for f in c.get("/api/flights", params={"q": "FIELD-2"}).json()] == [flight["id"]]
        assert c.get("/api/flights", params={"q": "no such words"}).json() == []
        assert c.patch(f"/api/flights/{flight['id']}", json={"notes": "x"}).status_code == 401  # the token
        assert c.patch(f"/api/flights/{flight['id']}", json={"rating": 5}, headers=AUTH).status_code == 422
        assert [j["id"] for j in c.get("/api/flights/imports").json()] == [again["id"], job["id"]]

        assert c.delete(f"/api/flights/{flight['id']}").status_code == 401
        assert c.delete(f"/api/flights/{flight['id']}", headers=AUTH).status_code == 204
        assert c.get(f"/api/flights/{flight['id']}").status_code == 404
        assert c.get("/api/flights").json() == [] and not Path(flight["file"]).exists()


def test_bad_uploads_are_refused_and_leave_nothing(tmp_path):
    settings = Settings(data_dir=tmp_path / "data", temp_dir=tmp_path / "temp", token=TOKEN, max_upload_mb=0.5)
    with TestClient(create_app(settings)) as c:
        before = files_under(tmp_path / "data")
        junk = finished(c, c.post("/api/flights/import?name=junk.tlog", content=os.urandom(50_000),
                                  headers=UPLOAD).json())
        assert junk["state"] == "refused" and junk["message"].startswith("junk.tlog"), junk
        assert "wingbeat-" not in junk["message"]  # the user's name, never the temporary one
        empty = finished(c, c.post("/api/flights/import?name=empty.bin", content=b"", headers=UPLOAD).json())
        assert empty["state"] == "refused" and "empty.bin" in empty["message"]
        big = c.post("/api/flights/import?name=big.ulg", content=b"\0" * 600_000, headers=UPLOAD)
        assert big.status_code == 413 and "over the limit of 0.5 MiB" in big.json()["detail"]
        form = c.post("/api/flights/import?name=x.tlog", content=b"x", headers={**AUTH, "Content-Type": "text/plain"})
        assert form.status_code == 415
        assert c.post("/api/flights/import?name=notes.txt", content=b"x", headers=UPLOAD).status_code == 415
        assert c.post("/api/flights/import?name=../x.tlog", content=b"x", headers=UPLOAD).status_code == 422
        assert c.post("/api/flights/import?name=x.tlog", content=b"x",
                      headers={"Content-Type": "application/octet-stream"}).status_code == 401
        assert c.get("/api/flights").json() == []
        assert files_under(tmp_path / "data") == before
        assert not (tmp_path / "temp").exists() or os.listdir(tmp_path / "temp") == []


def test_without_a_library_the_routes_say_so_and_the_station_runs(tmp_path):
    (tmp_path / "data").write_text("a file where the data directory should be")
    settings = Settings(data_dir=tmp_path / "data", token=TOKEN)
    with TestClient(create_app(settings)) as c:
        answer = c.get("/api/flights")
        assert answer.status_code == 503 and "flight library could not be opened" in answer.json()["detail"]
        assert c.get("/api/state").status_code == 200
