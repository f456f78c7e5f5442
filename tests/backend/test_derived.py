"""A flight's derived tables (issue 8 section 2): gps, baro, innovations, wingbeat and truth Parquet beside its
states, at import and for each run, checked against the log and the analysis they come from; the plot series
they give (issue 8 section 3: altitude by source, innovations, wingbeat, truth; names absent with why; several
time bases decimated on one t); the phase-averaged view on a synthetic phase-locked heave; the review routes."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient

from backend.analysis import analyze_log
from backend.app import create_app
from backend.config import Settings
from backend.flights.derived import present_tables
from backend.flights.library import FlightLibrary
from backend.flights.phase import bin_by_phase, phase_centres, phase_view
from backend.flights.run_tables import RunTables
from backend.flights.series import DERIVED_NAMES, FlightSeries, SeriesCache
from backend.link.logs import read_log
from estimators.geodesy import lla_to_ned, pressure_altitude
from estimators.position import SOURCE_NAMES
from tests.backend.test_library import write_sim_tlog


@pytest.fixture(scope="module")
def imported(tmp_path_factory) -> tuple[FlightLibrary, int, Path]:
    """A library holding the simulated circuit (with the simulator's truth), and the log's path."""
    root = tmp_path_factory.mktemp("derived")
    tlog = write_sim_tlog(root / "circuit.tlog")
    library = FlightLibrary(root / "data")
    result = library.import_file(tlog)
    assert result.added
    return library, result.flight.id, tlog


@pytest.fixture(scope="module")
def analysis(imported):
    return analyze_log(read_log(imported[2]))


def table(folder: Path, name: str) -> dict[str, np.ndarray]:
    t = pq.read_table(folder / f"{name}.parquet")
    return {n: t.column(n).to_numpy(zero_copy_only=False) for n in t.column_names}


def test_gps_holds_every_fix_of_the_log_in_lla_and_about_the_states_origin(imported, analysis):
    library, flight_id, _ = imported
    folder = library.series_dir(flight_id)
    assert {"gps", "baro", "innovations", "wingbeat", "truth"} <= present_tables(folder)
    gps = table(folder, "gps")
    sensors = analysis.log.sensors
    assert list(gps)[:7] == ["t", "lat_deg", "lon_deg", "alt_m", "pos_n", "pos_e", "pos_d"]
    assert gps["t"].size == sensors.gps_t.size > 100
    assert np.array_equal(gps["t"], sensors.gps_t)
    assert np.array_equal(np.column_stack([gps["lat_deg"], gps["lon_deg"], gps["alt_m"]]), sensors.gps_lla)
    states = table(folder, "states")
    origin = sensors.gps_lla[0]
    ned = lla_to_ned(sensors.gps_lla, origin)
    assert np.allclose(np.column_stack([gps["pos_n"], gps["pos_e"], gps["pos_d"]]), ned, atol=1e-6)
    assert gps["pos_n"][0] == pytest.approx(0.0, abs=1e-9) and gps["pos_d"][0] == pytest.approx(0.0, abs=1e-9)
    # the same time base as the states: the fixes fall inside the states' span, and our track follows them
    assert states["t"][0] - 2.0 < gps["t"][0] < states["t"][-1] and gps["t"][-1] <= states["t"][-1] + 2.0
    inside = (gps["t"] > states["t"][0] + 10.0)
    ours_n = np.interp(gps["t"][inside], states["t"], states["pos_n"])
    assert np.sqrt(np.mean((ours_n - gps["pos_n"][inside]) ** 2)) < 5.0


def test_baro_innovations_wingbeat_and_truth_match_the_analysis(imported, analysis):
    library, flight_id, _ = imported
    folder = library.series_dir(flight_id)
    sensors, track = analysis.log.sensors, analysis.track
    baro = table(folder, "baro")
    assert np.array_equal(baro["t"], sensors.baro_t) and baro["t"].size > 1000
    assert np.allclose(baro["alt_m"], pressure_altitude(sensors.pressure))
    # height_m reads as height above the origin: it follows our height (the baro's zero taken at the start)
    ours = np.interp(baro["t"], track.t, -track.pos_ned[:, 2])
    inside = (baro["t"] > track.t[0]) & (baro["t"] < track.t[0] + 30.0)
    assert abs(np.median(baro["height_m"][inside] - ours[inside])) < 1.0
    assert np.max(np.abs(baro["wingbeat_m"])) < 0.2 and np.std(baro["wingbeat_m"]) > 0.005  # ~3 cm heave
    inn = table(folder, "innovations")
    log = track.position.innovations
    assert inn["t"].size == log.t.size and set(inn["component"]) <= set(SOURCE_NAMES)
    # (the import ran in the reader's child process: the same numbers to rounding)
    assert np.allclose(inn["nis"], log.nis, rtol=1e-6, atol=1e-9, equal_nan=True)
    assert np.allclose(inn["innovation"], log.nu[:, 0], rtol=1e-6, atol=1e-9, equal_nan=True)
    ratio = inn["test_ratio"]
    assert np.array_equal(np.isnan(ratio), ~np.isfinite(log.test_ratio))  # check-only rows: NaN, not inf
    assert np.mean((inn["accepted"] == 1) == log.accepted) > 0.999
    assert np.all(np.isnan(inn["innovation_rate"][inn["dim"] == 1]))
    beat = table(folder, "wingbeat")
    assert np.array_equal(beat["t"], track.t)
    locked = beat["locked"] == 1
    assert locked.mean() > 0.5 and np.all(np.isnan(beat["wingbeat_hz"][~locked]))
    assert np.nanmedian(beat["wingbeat_hz"]) == pytest.approx(4.0, abs=0.5)  # the simulator flaps at 3-5 Hz
    assert np.median(beat["amplitude_m"][locked]) == pytest.approx(0.03, abs=0.01)  # its 3 cm heave
    assert np.all((beat["phase_rad"] >= -np.pi) & (beat["phase_rad"] <= np.pi))
    truth = table(folder, "truth")
    q, pos = analysis.estimates["truth"]
    assert np.array_equal(truth["t"], track.t)
    assert np.allclose(np.column_stack([truth[f"q{c}"] for c in "wxyz"]), q, atol=1e-9, equal_nan=True)
    assert np.allclose(np.column_stack([truth[f"pos_{c}"] for c in "ned"]), pos, atol=1e-6, equal_nan=True)


def test_a_run_has_its_own_tables_and_one_without_the_periodic_correction_says_so(imported):
    library, flight_id, _ = imported
    run = library.add_run(flight_id, {"periodic": None})
    assert run.state == "done"
    folder = library.run_dir(flight_id, run.id)
    assert RunTables.of(folder).present() == {"gps", "baro", "innovations", "truth"}  # (gps, truth: the flight's)
    assert np.all(table(folder, "baro")["wingbeat_m"] == 0.0)
    series = FlightSeries.load(folder / "states.parquet")
    assert "wingbeat_hz" not in series.names and "no periodic correction" in series.absent["wingbeat_hz"]
    out = series.window(["alt", "wingbeat_hz"], width=200)
    assert set(out["columns"]) == {"alt"} and "periodic" in out["absent"]["wingbeat_hz"]


def test_a_flight_imported_before_the_derived_tables_names_what_is_absent(imported, tmp_path):
    library, flight_id, _ = imported
    old = tmp_path / "old"
    old.mkdir()
    shutil.copy(library.series_dir(flight_id) / "states.parquet", old)
    series = FlightSeries.load(old / "states.parquet")
    assert set(series.absent) == {n for names in DERIVED_NAMES.values() for n in names}
    out = series.window(["roll", "alt_gps", "truth_roll", "test_ratio_baro"], width=100)
    assert set(out["columns"]) == {"roll"} and set(out["absent"]) == {"alt_gps", "truth_roll", "test_ratio_baro"}
    assert "imported before the derived tables" in out["absent"]["alt_gps"]
    with pytest.raises(ValueError, match="unknown series nonsense"):
        series.window(["nonsense"])
    assert phase_view(series)["note"].startswith("no phase-averaged view: not derived")


def test_the_new_series_come_from_their_tables_and_altitude_by_source_agrees(imported):
    library, flight_id, _ = imported
    folder = library.series_dir(flight_id)
    series = FlightSeries.load(folder / "states.parquet")
    gps, baro = table(folder, "gps"), table(folder, "baro")
    assert series.base_of("alt_gps") == "gps" and series.base_of("alt_baro") == "baro"
    assert series.base_of("truth_roll") == series.base_of("wingbeat_hz") == "states"
    assert np.array_equal(series.bases["gps"][1]["alt_gps"], -gps["pos_d"])
    assert np.array_equal(series.bases["baro"][1]["alt_baro"], baro["height_m"])
    late = series.t > series.t[0] + 10.0
    truth_err = series.columns["truth_attitude_error"][late]
    assert np.nanmedian(truth_err) < 10.0  # ours against the simulator's truth
    assert np.nanmax(np.abs(np.diff(series.columns["truth_yaw"][late]))) < 5.0  # unwrapped: no +-360 jump
    # altitude by source: GPS, baro and ours tell the same height within metres
    for name in ("alt_gps", "alt_baro"):
        t, cols = series.bases[name.split("_")[1]]
        ours = np.interp(t, series.t, series.columns["alt"])
        keep = t > series.t[0] + 10.0
        assert np.sqrt(np.nanmean((cols[name][keep] - ours[keep]) ** 2)) < 5.0, name  # (the simulated baro drifts)
    # innovations: one base per fused component, each row's own time
    t, cols = series.bases["innovations:baro"]
    assert np.all(np.diff(t) >= 0) and t.size > 1000 and np.nanmax(cols["test_ratio_baro"]) < 50.0


def test_names_of_several_time_bases_share_one_t_decimated_or_raw():
    t = np.arange(0.0, 600.0, 0.005)  # 200 Hz states
    tg = np.arange(0.1013, 600.0, 0.2)  # 5 Hz GPS (no fix at a state's time)
    series = FlightSeries(t, {"x": np.sin(t)}, {"gps": (tg, {"g": np.cos(tg)})})
    out = series.window(["x", "g"], 100.0, 400.0, width=500)
    assert len(out["t"]) == 500 and out["absent"] == {}
    x, g = out["columns"]["x"], out["columns"]["g"]
    assert len(x["min"]) == len(g["min"]) == 500
    def bucket(times: np.ndarray) -> np.ndarray:  # the 0.6 s bucket of each time
        return np.minimum(((times - 100.0) / 300.0 * 500).astype(int), 499)

    tw, tgw = t[(t >= 100.0) & (t <= 400.0)], tg[(tg >= 100.0) & (tg <= 400.0)]
    for k in (0, 123, 498, 499):  # every bucket holds 1.5 fixes on average: each fix is in one bucket's envelope
        inside = tgw[bucket(tgw) == k]
        if inside.size:
            assert g["min"][k] == np.cos(inside).min() and g["max"][k] == np.cos(inside).max()
        else:
            assert g["min"][k] is None
        states = tw[bucket(tw) == k]
        assert x["min"][k] == np.sin(states).min() and x["max"][k] == np.sin(states).max()
        assert out["t"][k] == min(states.min(), inside.min() if inside.size else np.inf)  # its earliest sample
    raw = series.window(["x", "g"], 10.0, 11.0, width=1000)  # 201 + 5 samples: raw, the union of their times
    n_states, n_fixes = int(((t >= 10.0) & (t <= 11.0)).sum()), int(((tg >= 10.0) & (tg <= 11.0)).sum())
    assert (n_states, n_fixes) == (201, 5) and len(raw["t"]) == 206 and raw["t"] == sorted(raw["t"])
    fixes = [i for i, v in enumerate(raw["columns"]["g"]["min"]) if v is not None]
    assert [raw["t"][i] for i in fixes] == pytest.approx(tg[(tg >= 10.0) & (tg <= 11.0)].tolist())
    assert sum(v is not None for v in raw["columns"]["x"]["min"]) == 201


# --------------------------------------------------------------------------- the phase-averaged view
def synthetic(delta_deg: float = 0.0, amplitude: float = 0.03, ripple: float = 0.0) -> FlightSeries:
    """A 120 s flight flapping at 3.5..4.5 Hz: the fuselage heaves amplitude * sin(psi) about a climbing centroid;
    our model of the heave lags by ``delta_deg``; the baro (50 Hz) sees the heave (plus a ``ripple`` at 2 psi),
    an offset and noise."""
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 120.0, 0.005)
    freq = 4.0 + 0.5 * np.sin(2 * np.pi * t / 40.0)
    psi = 2 * np.pi * np.cumsum(freq) * 0.005
    centroid = 10.0 + 0.2 * t + 2.0 * np.sin(2 * np.pi * t / 30.0)
    model = amplitude * np.sin(psi - np.radians(delta_deg))
    tb = np.arange(0.013, 120.0, 0.02)
    psi_b = np.interp(tb, t, psi)
    baro = (np.interp(tb, t, centroid) + amplitude * np.sin(psi_b) + ripple * np.sin(2 * psi_b) + 35.0
            + rng.normal(0.0, 0.01, tb.size))
    hz = np.where(t > 5.0, freq, np.nan)  # locked after 5 s
    cols = {"alt": centroid, "wingbeat_hz": hz, "wingbeat_phase": np.degrees(np.mod(psi, 2 * np.pi)),
            "wingbeat_height": model, "wingbeat_amplitude": np.full(t.size, amplitude)}
    return FlightSeries(t, cols, {"baro": (tb, {"alt_baro": baro})})


def test_bin_by_phase_gives_the_mean_spread_and_count_per_bin():
    phase = np.radians(np.array([5.0, 15.0, 355.0, 365.0, 725.0, -5.0]))
    out = bin_by_phase(phase, np.array([1.0, 2.0, 3.0, 5.0, 7.0, np.nan]), bins=36)
    assert out["count"][0] == 3 and out["mean"][0] == pytest.approx((1 + 5 + 7) / 3)  # 5, 365, 725 deg: bin 0
    assert out["std"][0] == pytest.approx(np.std([1.0, 5.0, 7.0]))
    assert out["mean"][1] == 2.0 and out["mean"][35] == 3.0 and out["count"][35] == 1  # (NaN left out)
    assert out["mean"][2] is None and out["count"][2] == 0 and sum(out["count"]) == 5
    assert phase_centres(4) == [45.0, 135.0, 225.0, 315.0]


def test_a_phase_locked_heave_is_recovered_bin_by_bin_and_a_fitting_model_leaves_no_residual():
    view = phase_view(synthetic(), 10.0, 110.0, bins=36)
    centres = np.radians(view["phase_deg"])
    width = np.sinc(1.0 / 36)  # a bin's mean of a sine: the sine at its centre times sinc(bin width)
    assert view["source"] == "baro" and view["note"] is None and view["samples"] == 5000
    assert view["freq_hz"] == pytest.approx(4.0, abs=0.1) and view["amplitude_m"] == pytest.approx(0.03)
    fuselage = np.array(view["fuselage"]["mean"], dtype=float)
    estimate = np.array(view["estimate"]["mean"], dtype=float)
    residual = np.array(view["residual"]["mean"], dtype=float)
    assert np.allclose(estimate, 0.03 * width * np.sin(centres), atol=3e-4)  # (1 % of the heave)
    assert np.allclose(fuselage, 0.03 * width * np.sin(centres), atol=0.004)  # 1 cm noise, ~140 samples a bin
    assert np.max(np.abs(residual)) < 0.004
    assert min(view["fuselage"]["count"]) > 100 and np.max(np.array(view["residual"]["std"], dtype=float)) < 0.015


def test_a_lagging_model_and_a_ripple_show_in_the_residual():
    lag = phase_view(synthetic(delta_deg=90.0), 10.0, 110.0, bins=36)
    centres = np.radians(lag["phase_deg"])
    residual = np.array(lag["residual"]["mean"], dtype=float)
    expected = 0.03 * np.sinc(1.0 / 36) * (np.sin(centres) - np.sin(centres - np.pi / 2))
    assert np.allclose(residual, expected, atol=0.004)
    ripple = phase_view(synthetic(ripple=0.02), 10.0, 110.0, bins=36)
    residual = np.array(ripple["residual"]["mean"], dtype=float)
    assert np.allclose(residual, 0.02 * np.sinc(2.0 / 36) * np.sin(2 * centres), atol=0.004)


def test_an_unlocked_window_and_bad_requests_say_why():
    series = synthetic()
    assert "not locked" in phase_view(series, 0.0, 4.0)["note"]
    with pytest.raises(ValueError, match="bins"):
        phase_view(series, bins=1)
    with pytest.raises(ValueError, match="t1 > t0"):
        phase_view(series, 5.0, 5.0)
    no_baro = FlightSeries(series.t, series.columns)
    assert "no measured height" in phase_view(no_baro, 10.0, 20.0)["note"]


# --------------------------------------------------------------------------- the routes
@pytest.fixture(scope="module")
def client(imported, tmp_path_factory):
    library, _, _ = imported
    settings = Settings(data_dir=library.data_dir, temp_dir=tmp_path_factory.mktemp("temp"), token="derived-token",
                        record=False, map_tiles_url="http://127.0.0.1:9/{z}/{x}/{y}.png")
    with TestClient(create_app(settings)) as c:
        yield c


def test_the_routes_give_the_map_tracks_phase_view_and_the_series_names(client, imported):
    library, flight_id, _ = imported
    assert client.get("/api/review/map").json() == {"tiles_url": "http://127.0.0.1:9/{z}/{x}/{y}.png",
                                                    "attribution": "&copy; OpenStreetMap contributors"}
    answer = client.get(f"/api/flights/{flight_id}/track?points=300").json()
    gps = table(library.series_dir(flight_id), "gps")
    assert answer["origin_lla"] == pytest.approx([gps["lat_deg"][0], gps["lon_deg"][0], gps["alt_m"][0]])
    assert set(answer["tracks"]) == {"ours", "onboard", "gps"} and answer["note"] is None
    for name, track in answer["tracks"].items():
        assert 100 < len(track["t"]) <= 300 and len(track["lat"]) == len(track["lon"]) == len(track["t"]), name
    g = answer["tracks"]["gps"]
    assert g["lat"][0] == pytest.approx(gps["lat_deg"][0], abs=1e-9) and g["t"][-1] == gps["t"][-1]
    ours = answer["tracks"]["ours"]
    k = len(g["t"]) // 2  # ours follows the fixes (within metres: 1e-4 deg is ~11 m)
    j = int(np.searchsorted(ours["t"], g["t"][k]))
    assert abs(ours["lat"][j] - g["lat"][k]) < 1e-4 and abs(ours["lon"][j] - g["lon"][k]) < 1e-4
    view = client.get(f"/api/flights/{flight_id}/phase", params={"t0": 20, "t1": 80, "bins": 24}).json()
    assert view["bins"] == 24 and len(view["fuselage"]["mean"]) == 24 and view["source"] == "baro"
    assert view["estimate_samples"] > 1000 and view["samples"] > 100 and view["flight_id"] == flight_id
    assert client.get(f"/api/flights/{flight_id}/phase", params={"t0": 5, "t1": 5}).status_code == 422
    assert client.get(f"/api/flights/{flight_id}/phase", params={"bins": 1}).status_code == 422
    assert client.get("/api/flights/999/phase").status_code == 404
    assert client.get(f"/api/flights/{flight_id}/track", params={"run": 999}).status_code == 404
    names = client.get(f"/api/flights/{flight_id}/series/names").json()
    assert {"alt_gps", "alt_baro", "truth_roll", "wingbeat_hz", "test_ratio_gps_n"} <= set(names["names"])
    assert names["absent"] == {}
    window = client.get(f"/api/flights/{flight_id}/series",
                        params={"names": "alt,onboard_alt,alt_gps,alt_baro,truth_alt", "width": 400}).json()
    assert set(window["columns"]) == {"alt", "onboard_alt", "alt_gps", "alt_baro", "truth_alt"}
    assert len(window["t"]) == 400 and window["absent"] == {}


def test_a_flight_kept_before_the_derived_tables_gets_them_when_first_opened(imported):
    library, flight_id, _ = imported
    folder = library.series_dir(flight_id)
    before = table(folder, "gps"), table(folder, "innovations")
    for name in ("gps", "baro", "innovations", "wingbeat", "truth"):
        (folder / f"{name}.parquet").unlink()
    series = SeriesCache(library).get(flight_id)  # (the log read again and estimated: the tables derived)
    assert present_tables(folder) == {"gps", "baro", "innovations", "wingbeat", "truth"} and series.absent == {}
    gps, innovations = table(folder, "gps"), table(folder, "innovations")
    assert all(np.array_equal(gps[k], before[0][k], equal_nan=True) for k in gps)
    assert np.allclose(innovations["nis"], before[1]["nis"], rtol=1e-6, atol=1e-9, equal_nan=True)
    assert {"alt_gps", "truth_roll", "wingbeat_hz"} <= set(series.names)


def test_a_flight_whose_log_is_gone_says_so_in_what_is_absent(imported, tmp_path):
    library = FlightLibrary(tmp_path / "data")
    flight = library.import_file(imported[2]).flight  # (its copy in the library's imports/, removed below)
    folder = library.series_dir(flight.id)
    for name in ("gps", "baro", "innovations", "wingbeat", "truth"):
        (folder / f"{name}.parquet").unlink()
    flight.file.unlink()
    series = SeriesCache(library).get(flight.id)
    assert set(series.absent) == {n for names in DERIVED_NAMES.values() for n in names}
    why = series.window(["alt", "alt_gps"])["absent"]["alt_gps"]
    assert "kept before the derived tables" in why and "could not be estimated again" in why


def test_duckdb_queries_the_derived_tables_of_the_archive(imported):
    library, flight_id, _ = imported
    gps = table(library.series_dir(flight_id), "gps")
    rows = library.query("SELECT flight_id, count(*) AS fixes, min(t) AS t0 FROM gps GROUP BY flight_id").to_pylist()
    assert rows == [{"flight_id": flight_id, "fixes": gps["t"].size, "t0": gps["t"][0]}]
    ratio = library.query("SELECT component, max(test_ratio) AS worst FROM innovations GROUP BY component "
                          "ORDER BY component").to_pylist()
    assert [r["component"] for r in ratio] == sorted({"gps_n", "gps_e", "gps_d", "gps_vd", "baro"})
    assert library.query("SELECT count(*) AS n FROM wingbeat WHERE locked = 1").to_pylist()[0]["n"] > 1000
