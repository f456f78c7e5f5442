"""A flight's derived tables beside its states: GPS fixes, barometer heights, innovations, wingbeat, truth.

    write_derived(library.run_dir(7, 0), analysis)   # at import and for each run, beside states.parquet
    present_tables(library.run_dir(7, 0))             # {"gps", "baro", ...}: those a folder holds

One Parquet file per table (pyarrow, zstd), each with its own time column ``t`` (s, the states' time base:
the log's boot clock) and positions NED metres about the states' origin (the first GPS fix):

* ``gps.parquet`` - every GPS fix of the log (the 3D fixes the pipeline reads): ``t``, ``lat_deg``,
  ``lon_deg``, ``alt_m`` (AMSL, as the receiver gives it), ``pos_n``, ``pos_e``, ``pos_d`` (m, about the
  states' origin), ``vel_n``, ``vel_e``, ``vel_d`` (m/s NED).
* ``baro.parquet`` - every barometer sample: ``t``, ``alt_m`` (ISA pressure altitude, m, up: the height our
  pipeline computes from the pressure, before its wingbeat heave is removed), ``wingbeat_m`` (the periodic
  height the pipeline removes at that time, m up; 0 without the periodic correction) and ``height_m``
  (``alt_m`` less the barometer's zero, so that it reads as height above the origin like ours: the zero is
  the mean of ``alt_m - our height`` over the first ``BARO_ANCHOR_S`` s of our estimate, as the position
  filter anchors its own baro offset).
* ``innovations.parquet`` - one row per fusion attempt of the position filter: ``t``, ``component``
  (``estimators.position.SOURCE_NAMES``: gps_n, gps_e, gps_d (position and velocity), gps_vd (velocity),
  baro (down position)), ``dim`` (1 or 2), ``innovation`` (m: the position part, or m/s for gps_vd),
  ``innovation_rate`` (m/s: the velocity part of a 2-D innovation, NaN for 1-D), ``nis``, ``test_ratio``
  (NIS / gate^2; accepted when <= 1; NaN for a check-only row: baro while GPS is the height source) and
  ``accepted`` (0 or 1).
* ``wingbeat.parquet`` - the periodic-equivalent estimator's track at the states' times (only when the run
  has the periodic correction): ``t``, ``wingbeat_hz`` (NaN while not locked on a wingbeat),
  ``amplitude_m``, ``phase_rad`` (the fundamental's instantaneous phase psi, [-pi, pi)), ``height_m`` (the
  periodic height the estimator models at that time, m up: the fuselage's heave about the centroid) and
  ``locked`` (0 or 1).
* ``truth.parquet`` - the log's truth (SITL's SIMSTATE, DataFlash SIM/SIM2) at the states' times, only when
  the log has it: ``t``, ``qw``, ``qx``, ``qy``, ``qz`` (body -> NED), ``pos_n``, ``pos_e``, ``pos_d`` (NaN
  where absent).

A flight imported before these tables existed has only ``states.parquet``: :func:`derive_missing` derives
them from its log when the review first opens it (the log read again and the run's estimation re-run: seconds
for a long flight, once); when that cannot be done (the log is gone) the series (``backend.flights.series``)
say which are absent and why.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from backend.analysis import Analysis, analyze_log, settings_for
from backend.tables import CodedText, write_parquet
from estimators.geodesy import pressure_altitude
from estimators.position import SOURCE_NAMES

if TYPE_CHECKING:
    from backend.flights.library import FlightLibrary

TABLES = ("gps", "baro", "innovations", "wingbeat", "truth")
BARO_ANCHOR_S = 10.0  # s of our estimate's start over which the barometer's zero is taken

FloatArray = np.ndarray


def gps_table(analysis: Analysis) -> dict[str, FloatArray]:
    """``gps.parquet``'s columns (module docstring): the log's fixes, placed about the states' origin."""
    sensors = analysis.log.sensors
    lla = np.asarray(sensors.gps_lla, dtype=float).reshape(-1, 3)
    ned = np.asarray(analysis.gps_ned, dtype=float).reshape(-1, 3)
    if ned.shape[0] != lla.shape[0]:  # (no origin: no fixes either, but keep the table's shape honest)
        ned = np.full_like(lla, np.nan)
    vel = np.asarray(sensors.gps_vel, dtype=float).reshape(-1, 3)
    return {"t": np.asarray(sensors.gps_t, dtype=float), "lat_deg": lla[:, 0], "lon_deg": lla[:, 1],
            "alt_m": lla[:, 2], "pos_n": ned[:, 0], "pos_e": ned[:, 1], "pos_d": ned[:, 2],
            "vel_n": vel[:, 0], "vel_e": vel[:, 1], "vel_d": vel[:, 2]}


def _wingbeat_height_at(analysis: Analysis, t: FloatArray) -> FloatArray:
    """The periodic height (m up) of the estimator at times ``t`` (interpolated from the states' times; 0
    without the periodic correction or before it starts)."""
    height = analysis.track.extras.get("wingbeat_height")
    if height is None or analysis.track.t.size == 0:
        return np.zeros_like(t)
    out = np.interp(t, analysis.track.t, height)
    out[t < analysis.track.t[0]] = 0.0
    return out


def baro_table(analysis: Analysis) -> dict[str, FloatArray]:
    """``baro.parquet``'s columns (module docstring)."""
    sensors = analysis.log.sensors
    t = np.asarray(sensors.baro_t, dtype=float)
    alt = np.asarray(pressure_altitude(np.asarray(sensors.pressure, dtype=float)), dtype=float).reshape(-1)
    wingbeat = _wingbeat_height_at(analysis, t)
    track_t = analysis.track.t
    ours = -analysis.track.pos_ned[:, 2]
    zero = np.nan
    if t.size and track_t.size:
        early = (t >= track_t[0]) & (t <= track_t[0] + BARO_ANCHOR_S)
        if early.any():
            diff = (alt[early] - wingbeat[early]) - np.interp(t[early], track_t, ours)
            diff = diff[np.isfinite(diff)]
            zero = float(np.mean(diff)) if diff.size else np.nan
        if not np.isfinite(zero):  # no baro sample in our estimate's start: the nearest ones in time
            diff = alt - wingbeat - np.interp(t, track_t, ours)
            zero = float(np.nanmedian(diff)) if np.isfinite(diff).any() else 0.0
    return {"t": t, "alt_m": alt, "wingbeat_m": wingbeat, "height_m": alt - (0.0 if not np.isfinite(zero) else zero)}


def innovations_table(analysis: Analysis) -> dict[str, FloatArray | CodedText]:
    """``innovations.parquet``'s columns (module docstring)."""
    inn = analysis.track.position.innovations
    dim = np.asarray(inn.dim, dtype=np.int64)
    nu = np.asarray(inn.nu, dtype=float).reshape(-1, 2)
    ratio = np.asarray(inn.test_ratio, dtype=float)
    return {"t": np.asarray(inn.t, dtype=float),
            "component": CodedText(np.asarray(inn.source, dtype=np.int64).reshape(-1), SOURCE_NAMES),
            "dim": dim, "innovation": nu[:, 0], "innovation_rate": np.where(dim == 2, nu[:, 1], np.nan),
            "nis": np.asarray(inn.nis, dtype=float), "test_ratio": np.where(np.isfinite(ratio), ratio, np.nan),
            "accepted": np.asarray(inn.accepted, dtype=np.int8)}


def wingbeat_table(analysis: Analysis) -> dict[str, FloatArray] | None:
    """``wingbeat.parquet``'s columns, or None for a run without the periodic correction."""
    extras = analysis.track.extras
    if "wingbeat_freq" not in extras:
        return None
    t = analysis.track.t
    locked = np.asarray(extras["wingbeat_locked"], dtype=bool)
    phase = extras.get("wingbeat_phase", np.full(t.size, np.nan))
    height = extras.get("wingbeat_height", np.full(t.size, np.nan))
    return {"t": t, "wingbeat_hz": np.where(locked, extras["wingbeat_freq"], np.nan),
            "amplitude_m": np.asarray(extras["wingbeat_amplitude"], dtype=float),
            "phase_rad": np.asarray(phase, dtype=float), "height_m": np.asarray(height, dtype=float),
            "locked": locked.astype(np.int8)}


def truth_table(analysis: Analysis) -> dict[str, FloatArray] | None:
    """``truth.parquet``'s columns, or None when the log has no truth."""
    if "truth" not in analysis.estimates:
        return None
    q, pos = analysis.estimates["truth"]
    out = {"t": analysis.track.t}
    out.update({f"q{c}": q[:, i] for i, c in enumerate("wxyz")})
    out.update({f"pos_{c}": pos[:, i] for i, c in enumerate("ned")})
    return out


def derived_tables(analysis: Analysis) -> dict[str, dict[str, FloatArray | CodedText]]:
    """Every derived table of an analysis that it has (module docstring), by name."""
    tables: dict[str, dict[str, FloatArray | CodedText] | None] = {
        "gps": gps_table(analysis), "baro": baro_table(analysis), "innovations": innovations_table(analysis),
        "wingbeat": wingbeat_table(analysis), "truth": truth_table(analysis)}
    return {name: table for name, table in tables.items() if table is not None}


def write_derived(folder: Path, analysis: Analysis) -> None:
    """Write the derived tables of ``analysis`` into ``folder`` (beside its ``states.parquet``)."""
    for name, table in derived_tables(analysis).items():
        write_parquet(Path(folder) / f"{name}.parquet", table)


def present_tables(folder: Path) -> set[str]:
    """The derived tables (``TABLES``) that ``folder`` holds."""
    return {name for name in TABLES if (Path(folder) / f"{name}.parquet").is_file()}


def derive_missing(library: FlightLibrary, flight_id: int, run_id: int = 0) -> str | None:
    """Derive the tables of a flight's run kept before they existed (no ``gps.parquet`` beside its states):
    its log read again and estimated with the run's settings (run 0: the vehicle's). None when the folder
    has them (now), else why they could not be derived (the log is gone or unreadable...)."""
    from backend.flights.run_tables import RunTables  # (it imports this module, as library does)
    from backend.flights.settings_schema import settings_from

    folder = library.run_dir(flight_id, run_id)
    if RunTables.of(folder).has("gps"):  # (its own, or the flight's that it shares)
        return None
    try:
        log = library.read_log(flight_id)
        settings = settings_for(log)
        if run_id != 0:
            settings = settings_from(library.get_run(flight_id, run_id).settings, settings)
        write_derived(folder, analyze_log(log, settings))
    except Exception as exc:  # (the review then says what is absent and this)
        return f"not derived for this flight: it was kept before the derived tables, and its log could not be " \
               f"estimated again ({type(exc).__name__}: {exc})"
    return None


__all__ = ["BARO_ANCHOR_S", "TABLES", "baro_table", "derive_missing", "derived_tables", "gps_table",
           "innovations_table", "present_tables", "truth_table", "wingbeat_table", "write_derived"]
