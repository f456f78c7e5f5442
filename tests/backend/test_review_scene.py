"""The flight review's 3D scene (backend/scene/review.py, PUT/GET /api/review/scene, /viser-review/): the pose
drawn at a cursor time is the states table's sample at or before it (ours and the onboard ghost, at our
position), for run 0 and for a re-estimation; the whole tracks are bounded and coloured by mode, by the
cross-check error on its scale, or by track, with the legend; a flight without its GPS table shows no GPS
track and says so; bad requests are refused with problems and change nothing; the bridge serves the scene."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import viser
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from backend.flights.library import FlightLibrary
from backend.scene.frames import attitude_to_enu, ned_to_enu
from backend.scene.review import (
    ERROR_FULL_DEG,
    ERROR_WARN_DEG,
    MAX_TRACK_POINTS,
    MODE_PALETTE,
    NO_VALUE_COLOR,
    Modes,
    ReviewScene,
    decimation,
    error_colors,
)
from estimators.quaternion import angle_between
from tests.backend.test_library import write_sim_tlog

TOKEN = "review-scene-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
# The simulated circuit flies AUTO only: its row is given three stretches so that colours by mode differ
MODES = [{"mode": "STABILIZE", "custom_mode": 0, "start": 0.0, "end": 30.0, "duration_s": 30.0},
         {"mode": "AUTO", "custom_mode": 10, "start": 30.0, "end": 60.0, "duration_s": 30.0},
         {"mode": "RTL", "custom_mode": 11, "start": 60.0, "end": 90.0, "duration_s": 30.0}]


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """A library holding the simulated flight (with its GPS table) and one re-estimation of it."""
    root = tmp_path_factory.mktemp("review-scene")
    library = FlightLibrary(root / "data")
    result = library.import_file(write_sim_tlog(root / "circuit.tlog"))
    assert result.added
    with sqlite3.connect(root / "data" / "library.sqlite") as conn:
        conn.execute("UPDATE flights SET modes = ? WHERE id = ?", (json.dumps(MODES), result.flight.id))
    run = library.add_run(result.flight.id, {"attitude": {"kp": 3.0}})
    assert run.state == "done", run
    return root / "data"


@pytest.fixture(scope="module")
def library(data_dir) -> FlightLibrary:
    return FlightLibrary(data_dir)


@pytest.fixture(scope="module")
def client(data_dir, tmp_path_factory):
    settings = Settings(data_dir=data_dir, temp_dir=tmp_path_factory.mktemp("temp"), token=TOKEN, record=False)
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture(scope="module")
def flight_id(library) -> int:
    (flight,) = library.list()
    return flight.id


def states(library: FlightLibrary, flight_id: int, run: int = 0) -> dict[str, np.ndarray]:
    table = pq.read_table(library.run_dir(flight_id, run) / "states.parquet")
    return {n: table.column(n).to_numpy(zero_copy_only=False) for n in table.column_names if n != "height_source"}


def put(client: TestClient, **body) -> dict:
    answer = client.put("/api/review/scene", json=body, headers=AUTH)
    assert answer.status_code == 200, answer.json()
    return answer.json()


def test_a_new_scene_shows_nothing_yet():
    with ReviewScene() as scene:
        state = scene.state()
        assert scene.port > 0
        assert state["flight_id"] is None and state["pose"] is None and state["poses"] == 0
        assert state["tracks"] == {"ours": 0, "onboard": 0, "gps": 0} and not state["has_gps"]
        assert not scene.vehicle.root.visible and not scene.ghost.root.visible


def test_the_pose_at_t_is_the_states_sample_at_or_before_it(client, library, flight_id):
    s = states(library, flight_id)
    t = s["t"]
    scene = client.app.state.review_scene
    for i in (0, 1234, t.size // 2, t.size - 1):
        t_asked = float(t[i]) if i == t.size - 1 else float(t[i] + 0.4 * (t[i + 1] - t[i]))  # between samples
        state = put(client, flight_id=flight_id, t=t_asked, color_by="mode")
        pose = state["pose"]
        assert pose["t_requested"] == t_asked and pose["t"] == t[i] and pose["index"] == i
        q = np.array([s[f"q{c}"][i] for c in "wxyz"])
        q_onboard = np.array([s[f"onboard_q{c}"][i] for c in "wxyz"])
        ned = np.array([s[f"pos_{c}"][i] for c in "ned"])
        np.testing.assert_allclose(pose["q"], q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(pose["q_onboard"], q_onboard, rtol=0, atol=1e-12)
        np.testing.assert_allclose(pose["position_ned"], ned, rtol=0, atol=1e-9)
        np.testing.assert_allclose(pose["position_enu"], ned_to_enu(ned), rtol=0, atol=1e-9)
        assert pose["position_known"]
        assert pose["attitude_error_deg"] == pytest.approx(float(np.degrees(angle_between(q, q_onboard))), abs=1e-9)
        assert pose["mode"] == [m["mode"] for m in MODES if m["start"] <= t[i] <= m["end"]][-1]
        # the scene drew that: our model by our attitude, the ghost by the onboard one, both at our position
        assert scene.vehicle.root.visible and scene.ghost.root.visible
        np.testing.assert_allclose(scene.vehicle.root.wxyz, attitude_to_enu(q), atol=1e-6)
        np.testing.assert_allclose(scene.ghost.root.wxyz, attitude_to_enu(q_onboard), atol=1e-6)
        np.testing.assert_allclose(scene.vehicle.root.position, ned_to_enu(ned), atol=1e-5)
        np.testing.assert_allclose(scene.ghost.root.position, ned_to_enu(ned), atol=1e-5)
        assert client.get("/api/review/scene").json() == state
    assert state["flight_id"] == flight_id and state["run"] == 0 and state["scene"] == "/viser-review/"
    assert state["t_start"] == t[0] and state["t_end"] == t[-1]
    # no t: the flight's start; the counter of poses drawn goes on
    start = put(client, flight_id=flight_id)
    assert start["pose"]["t"] == t[0] and start["color_by"] == "mode" and start["poses"] == state["poses"] + 1


def test_a_reestimation_is_posed_from_its_own_states(client, library, flight_id):
    (run,) = [r for r in library.list_runs(flight_id) if r.id != 0]
    s0, s1 = states(library, flight_id), states(library, flight_id, run.id)
    i = s1["t"].size // 3
    pose = put(client, flight_id=flight_id, run=run.id, t=float(s1["t"][i]))["pose"]
    q1 = np.array([s1[f"q{c}"][i] for c in "wxyz"])
    np.testing.assert_allclose(pose["q"], q1, atol=1e-12)
    q0 = np.array([s0[f"q{c}"][i] for c in "wxyz"])
    assert float(np.degrees(angle_between(q0, q1))) > 0.01  # (another gain: another attitude)
    assert client.get("/api/review/scene").json()["run"] == run.id


def test_the_tracks_are_whole_bounded_and_coloured_by_mode_error_or_track(client, library, flight_id):
    s = states(library, flight_id)
    scene = client.app.state.review_scene
    gps = pq.read_table(library.series_dir(flight_id) / "gps.parquet").to_pydict()
    fixes = int(np.isfinite(np.array(gps["pos_n"], dtype=float)).sum())
    assert fixes > 100

    state = put(client, flight_id=flight_id, t=45.0, color_by="mode")
    assert state["tracks"] == {"ours": MAX_TRACK_POINTS, "onboard": MAX_TRACK_POINTS,
                               "gps": min(fixes, MAX_TRACK_POINTS)}
    assert state["has_gps"] and state["gps_note"] is None
    assert state["legend_title"] == "flight mode"
    assert [e["label"] for e in state["legend"]] == ["STABILIZE", "AUTO", "RTL"]
    assert [e["color"] for e in state["legend"]] == ["#{:02x}{:02x}{:02x}".format(*c) for c in MODE_PALETTE[:3]]
    # the whole flight is drawn: the first and last decimated points are the first and last samples
    ends, colors = scene.drawn("ours")
    assert ends.shape == (MAX_TRACK_POINTS - 1, 2, 3)
    first = ned_to_enu(np.array([s[f"pos_{c}"][0] for c in "ned"]))
    last = ned_to_enu(np.array([s[f"pos_{c}"][-1] for c in "ned"]))
    np.testing.assert_allclose(ends[0, 0], first, atol=1e-3)
    np.testing.assert_allclose(ends[-1, 1], last, atol=1e-3)
    # each point in its mode's colour (a new mode from its start on): the track's times are the decimated states'
    t_points = s["t"][decimation(s["t"].size)]
    expected = np.array([MODE_PALETTE[0] if t < 30.0 else MODE_PALETTE[1] if t < 60.0 else MODE_PALETTE[2]
                         for t in t_points])
    np.testing.assert_array_equal(colors[:, 0], expected[:-1])
    np.testing.assert_array_equal(colors[:, 1], expected[1:])

    # by the cross-check error: the legend is the scale, each point coloured by its largest error
    state = put(client, flight_id=flight_id, t=45.0, color_by="error")
    assert state["color_by"] == "error" and "error" in state["legend_title"] and "deg" in state["legend_title"]
    labels = [e["label"] for e in state["legend"]]
    assert labels[0] == "0 deg" and labels[2] == f"{ERROR_WARN_DEG:g} deg (warning)"
    assert labels[4] == f">= {ERROR_FULL_DEG:g} deg"
    assert state["legend"][0]["color"] == "#2e9d4a" and state["legend"][4]["color"] == "#dd3333"
    q = np.column_stack([s[f"q{c}"] for c in "wxyz"])
    qo = np.column_stack([s[f"onboard_q{c}"] for c in "wxyz"])
    error = np.degrees(angle_between(q, qo))
    keep = decimation(error.size)
    worst = np.fmax.reduceat(error, keep)
    _, colors = scene.drawn("ours")
    np.testing.assert_array_equal(colors[:, 0], error_colors(worst)[:-1])
    assert state["pose"]["t"] <= 45.0  # the pose is kept through a change of colours

    state = put(client, flight_id=flight_id, t=45.0, color_by="track")
    assert [e["label"] for e in state["legend"]] == ["ours (thick line)", "onboard (thin line)", "GPS fixes (dots)"]
    points, colors = scene.drawn("gps")
    assert points.shape == (min(fixes, MAX_TRACK_POINTS), 3) and (colors == (40, 180, 70)).all()
    assert (scene.drawn("ours")[1] == (230, 60, 40)).all() and (scene.drawn("onboard")[1] == (40, 110, 230)).all()


def test_error_scale_and_modes():
    np.testing.assert_array_equal(error_colors(np.array([0.0, ERROR_WARN_DEG, ERROR_FULL_DEG, 90.0, np.nan])),
                                  [(46, 157, 74), (232, 163, 23), (221, 51, 51), (221, 51, 51), NO_VALUE_COLOR])
    modes = Modes.of([MODES[1], MODES[0], {**MODES[0], "start": 60.0, "end": 90.0}])  # (out of order)
    assert modes.names == ("STABILIZE", "AUTO")
    np.testing.assert_array_equal(modes.at(np.array([-1.0, 5.0, 30.0, 45.0, 75.0, 91.0])), [-1, 0, 1, 1, 0, -1])
    assert Modes.of(None).at(np.array([1.0])).tolist() == [-1]
    assert decimation(10, 4).tolist() == [0, 3, 6, 9] and decimation(3, 4).tolist() == [0, 1, 2]


def test_without_the_gps_table_no_gps_track_and_the_state_says_so(client, library, flight_id, tmp_path):
    scene = client.app.state.review_scene
    path = library.series_dir(flight_id) / "gps.parquet"
    shutil.move(path, tmp_path / "gps.parquet")
    try:
        state = put(client, flight_id=flight_id, t=20.0, color_by="mode")
        assert not state["has_gps"] and state["tracks"]["gps"] == 0
        assert "gps.parquet is absent" in state["gps_note"]
        assert scene.drawn("gps") is None and scene.drawn("ours") is not None
        assert state["pose"]["q"] is not None
    finally:
        shutil.move(tmp_path / "gps.parquet", path)
    state = put(client, flight_id=flight_id, t=20.0, color_by="mode")  # back: drawn again
    assert state["has_gps"] and state["tracks"]["gps"] > 0 and state["gps_note"] is None


def test_bad_requests_are_problems_and_change_nothing(client, flight_id):
    before = put(client, flight_id=flight_id, t=33.0, color_by="error")

    def refused(status: int, body=None, headers=AUTH, content=None) -> str:
        if content is not None:
            answer = client.put("/api/review/scene", content=content,
                                headers={**headers, "Content-Type": "application/json"})
        else:
            answer = client.put("/api/review/scene", json=body, headers=headers)
        assert answer.status_code == status, answer.json()
        assert answer.headers["content-type"].startswith("application/problem+json")
        return answer.json()["detail"]

    good = {"flight_id": flight_id, "t": 40.0}
    assert "token" in refused(401, good, headers={})  # posing the scene is a change: the token, as a seek
    assert "wrong" in refused(403, good, headers={"Authorization": "Bearer nope"})
    assert client.get("/api/review/scene").status_code == 200  # viewing is open on loopback
    assert "no flight 999" in refused(404, {"flight_id": 999, "t": 1.0})
    assert "no flight" in refused(404, {"flight_id": 2**70})  # (ids are unbounded: one no row can have)
    assert f"no run 77 of flight {flight_id}" in refused(404, {"flight_id": flight_id, "run": 77})
    detail = refused(409, {"flight_id": flight_id, "t": 1e6})  # (a right request; the flight is in the way)
    assert "outside" in detail and "1000000.0" in detail
    assert "color_by" in refused(422, {"flight_id": flight_id, "color_by": "rainbow"})
    assert "flight_id" in refused(422, {"t": 3.0})
    assert "flight_id" in refused(422, {"flight_id": 0})
    assert "run" in refused(422, {"flight_id": flight_id, "run": -1})
    assert "zoom" in refused(422, {**good, "zoom": 2})
    assert "t" in refused(422, content=f'{{"flight_id": {flight_id}, "t": NaN}}')
    assert "t" in refused(422, {"flight_id": flight_id, "t": "soon"})
    assert "flight_id" in refused(422, {"flight_id": str(flight_id)})  # JSON's own types only
    assert "flight_id" in refused(422, {"flight_id": True})
    after = client.get("/api/review/scene").json()
    assert after == before


def test_the_bridge_serves_the_review_scene(client):
    page = client.get("/viser-review/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    redirect = client.get("/viser-review", follow_redirects=False)
    assert redirect.status_code == 307 and redirect.headers["location"] == "/viser-review/"
    assert client.get("/viser-review/no-such-file.js").status_code == 404
    with client.websocket_connect("/viser-review", subprotocols=[f"viser-v{viser.__version__}"]) as ws:
        assert ws.accepted_subprotocol == f"viser-v{viser.__version__}"
        assert len(ws.receive_bytes()) > 0  # the scene's state (msgpack)
    assert client.app.state.review_scene.port != client.app.state.scene.port
    assert client.get("/viser/").status_code == 200  # the live scene too, by the same routes
