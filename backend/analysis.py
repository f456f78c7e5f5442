"""``wingbeat analyze``: the whole pipeline over a recorded flight, beside the vehicle's own estimate.

Writes ``states.csv`` (DESIGN.md: ``t,qw,qx,qy,qz,pos_n,pos_e,pos_d,vel_n,vel_e,vel_d,height_source``,
then the same names prefixed ``onboard_`` for the vehicle's estimate at that time, empty where absent,
then our gyro bias ``gyro_bias_x,_y,_z`` and its 1-sigma ``gyro_bias_sigma_x,_y,_z`` (rad/s, body) and
``bias_converged`` (1 when every 1-sigma is below ``AttitudeSettings.bias_converged_sigma``, else 0)),
the same table as ``states.parquet`` (NaN where absent; for DuckDB, pandas, Spark) and ``metrics.json``
(ours against the onboard estimate, and against the truth where the log carries it: SITL's SIMSTATE or
DataFlash SIM/SIM2).

Frames: t is the log's own boot time base (s); positions are NED metres about our origin (the first
GPS fix). The onboard and truth positions are placed in that frame from their latitude, longitude and
altitude. Heights differ by design - ours is the barometer's height above the origin, the vehicle's
may be its EKF's AMSL altitude - so the vertical error is reported both as it is and with the median
offset removed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.geomag import WMM_SOURCE, declination_at_fix
from backend.input_check import InputSummary, input_warnings
from backend.link.logs import FlightLog, StateColumns, read_log
from backend.link.replay import DECLINATION_SOURCE
from backend.report import write_report
from backend.tables import CodedText, write_csv, write_json, write_parquet
from backend.vehicle_types import pipeline_settings_for
from estimators.geodesy import lla_to_ned
from estimators.metrics import attitude_metrics, track_errors
from estimators.pipeline import PipelineSettings, StateTrack, attitude_stage, position_stage
from estimators.position import HEIGHT_SOURCES, SOURCE_NAMES
from estimators.quaternion import to_euler
from estimators.resample import hold, latest_index

MAX_AGE = 1.0  # s: a reference sample older than this at one of our times counts as absent
STATE_NAMES = ("qw", "qx", "qy", "qz", "pos_n", "pos_e", "pos_d", "vel_n", "vel_e", "vel_d")
#: ours only, after the onboard columns: the gyro bias (rad/s, body), its 1-sigma and convergence (0 or 1)
BIAS_NAMES = ("gyro_bias_x", "gyro_bias_y", "gyro_bias_z", "gyro_bias_sigma_x", "gyro_bias_sigma_y",
              "gyro_bias_sigma_z", "bias_converged")


@dataclass(frozen=True, slots=True)
class Reference:
    """A reference estimate (onboard or truth) sampled at our times: q (N, 4), pos and vel (N, 3)
    in our NED frame; NaN rows where absent; euler (N, 3): ``to_euler(q)`` (None: not computed)."""

    q: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    sources: dict[str, str]
    euler: np.ndarray | None = None
    placed_by_ours: bool = False  # positions placed by the median offset to ours (they then depend on our track)


def sample_at(src_t: np.ndarray, values: np.ndarray, t: np.ndarray, max_age: float = MAX_AGE) -> np.ndarray:
    """The latest ``values`` row at or before each of ``t`` (s), NaN where none is younger than ``max_age``."""
    return _gather(values, _latest_index(src_t, t, max_age))


def _latest_index(src_t: np.ndarray, t: np.ndarray, max_age: float = MAX_AGE) -> np.ndarray:
    """Per ``t``, the index of the latest ``src_t`` at or before it, -1 where none is younger than ``max_age``
    (one search serves every column of a source: :func:`_gather`)."""
    return latest_index(src_t, t, max_age)


def _gather(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Rows ``idx`` of ``values`` (N, k), NaN rows where ``idx`` is -1."""
    return hold(values, idx)


def reference_at(state: StateColumns, t: np.ndarray, origin_lla: np.ndarray | None,
                 ours_pos: np.ndarray | None = None) -> Reference:
    """Sample an onboard or truth estimate at our times, positions in our NED frame.

    Global positions (lat, lon, alt) are placed about our origin. A source with only local positions
    (EKF1/NKF1/XKF1, LOCAL_POSITION_NED, ULog vehicle_local_position: NED about its own origin, which we do
    not know) is placed by the per-axis median of ``ours_pos - theirs`` (our (N, 3) NED positions at
    ``t``): its errors then show how the two tracks differ in shape, not where their origins lie."""
    held_q = _latest_index(state.att_t, t)
    q = _gather(state.q, held_q)
    euler = _gather(to_euler(state.q).reshape(-1, 3), held_q)  # (per sample: the same as to_euler(q))
    pos = np.full((t.size, 3), np.nan)
    vel = np.full((t.size, 3), np.nan)
    sources = {"attitude": state.att_source}
    placed_by_ours = False
    if state.global_t.size and origin_lla is not None:
        # Placed about our origin at the source's own rate, then held at our times (the same values as
        # placing each held sample: the conversion is per sample).
        lla = np.asarray(state.lla, dtype=float)
        placed = lla_to_ned(np.nan_to_num(lla, nan=origin_lla[2]), origin_lla).reshape(-1, 3)
        placed[np.isnan(lla[:, 0])] = np.nan
        placed[np.isnan(lla[:, 2]), 2] = np.nan
        held = _latest_index(state.global_t, t)
        pos = _gather(placed, held)
        vel = _gather(state.global_vel, held)
        sources["position"] = state.global_source
    elif state.local_t.size and ours_pos is not None:
        local = sample_at(state.local_t, state.pos_ned, t)
        both = np.all(np.isfinite(local), axis=1) & np.all(np.isfinite(ours_pos), axis=1)
        if both.any():
            pos = local + np.median(ours_pos[both] - local[both], axis=0)
            sources["position"] = f"{state.local_source} (local: placed by the median offset to ours)"
            placed_by_ours = True
    if state.local_t.size and np.all(np.isnan(vel)):
        vel = sample_at(state.local_t, state.vel_ned, t)
        sources["velocity"] = state.local_source
    return Reference(q, pos, vel, sources, euler, placed_by_ours)


def compare_attitude(q: np.ndarray, ref: Reference, ours_euler: np.ndarray | None = None) -> dict:
    """Our attitude ``q`` (N, 4) against a reference's: {"attitude_deg" (BROAD metric), "euler_deg",
    "attitude_samples"} (deg; empty where the reference has no attitude). ours_euler: ``to_euler(q)`` when the
    caller has it."""
    finite_q = np.all(np.isfinite(ref.q), axis=1)
    if not finite_q.any():
        return {}
    # (attitude_rmse and euler_rmse in one pass)
    attitude, euler, _ = attitude_metrics(q, ref.q, finite_q, ours_euler, ref.euler)
    return {"attitude_deg": attitude, "euler_deg": euler, "attitude_samples": int(finite_q.sum())}


def compare(track: StateTrack, ref: Reference, ours_euler: np.ndarray | None = None,
            attitude: dict | None = None) -> dict:
    """Ours against a reference: attitude (BROAD metric and Euler, deg), position and velocity (m, m/s).
    ours_euler: ``to_euler(track.q)`` when the caller has it; attitude: ``compare_attitude`` of ``track.q``
    when the caller has it."""
    out: dict = {"sources": ref.sources, "samples": int(track.t.size)}
    out.update(compare_attitude(track.q, ref, ours_euler) if attitude is None else attitude)
    # horizontal_rms, vertical_rms (m), the vertical median offset, the vertical RMS with it removed; velocity_rms
    out["position_m"], out["velocity_rms_mps"] = track_errors(track.pos_ned, ref.pos, track.vel_ned, ref.vel)
    return out


@dataclass(frozen=True, slots=True)
class References:
    """The log's own estimates sampled at a track's times ``t`` (s): the onboard one and the truth (None without
    it), and the onboard estimate's attitude against the truth (deg: ``onboard_vs_truth_attitude_deg``; None
    without truth). They depend on the settings only through ``t`` and, for a local-only source, our positions:
    :meth:`reusable` says whether a run with another track may take them as they are."""

    t: np.ndarray
    onboard: Reference
    truth: Reference | None
    onboard_vs_truth: dict | None

    def reusable(self, t: np.ndarray) -> bool:
        """Whether these are the references at times ``t`` of any track: the same times, no position placed by
        our track."""
        placed = self.onboard.placed_by_ours or (self.truth is not None and self.truth.placed_by_ours)
        return not placed and self.t.shape == t.shape and bool(np.array_equal(self.t, t))


def references_at(log: FlightLog, track: StateTrack) -> References:
    """The onboard estimate and the truth of ``log`` sampled at ``track``'s times (:func:`reference_at`; the
    truth in a second thread: the sampling kernels release the GIL)."""
    if log.truth is None:
        return References(track.t, reference_at(log.onboard, track.t, track.origin_lla, track.pos_ned), None, None)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="truth") as pool:
        sampled = pool.submit(reference_at, log.truth, track.t, track.origin_lla, track.pos_ned)
        onboard = reference_at(log.onboard, track.t, track.origin_lla, track.pos_ned)
        truth = sampled.result()
    return References(track.t, onboard, truth, _reference_attitude(onboard, truth))


def declination_for(log: FlightLog) -> dict | None:
    """The declination a recorded vehicle is flown with, as the server's snapshot gives it: {"rad" (east
    positive), "source"}: the log's own ("log"), else the World Magnetic Model at the first GPS fix (our
    origin; dated by the log's UTC at that fix, ``FlightLog.utc``, else now), else None (no fix: declination 0)."""
    if log.declination is not None:
        return {"rad": log.declination, "source": DECLINATION_SOURCE}
    if log.sensors.gps_t.size:
        when = log.utc(float(log.sensors.gps_t[0]))
        return {"rad": declination_at_fix(log.sensors.gps_lla[0], when), "source": WMM_SOURCE}
    return None


def settings_for(log: FlightLog) -> PipelineSettings:
    """Pipeline settings for a recorded vehicle: those of its type (``pipeline_settings_for``) with its
    declination (``declination_for``)."""
    declination = declination_for(log)
    return pipeline_settings_for(log.vehicle.mav_type, 0.0 if declination is None else declination["rad"])


def data_warnings(log: FlightLog, settings: PipelineSettings) -> list[str]:
    """What in the log limits our estimate, in words for metrics.json and the CLI (the rule of the live
    frames' warnings: :func:`backend.input_check.input_warnings`)."""
    dt = np.diff(log.sensors.imu_t)
    gaps = dt > settings.attitude.max_dt
    summary = InputSummary(1.0 / float(np.median(dt)) if dt.size else None, int(gaps.sum()), float(dt[gaps].sum()),
                           log.sensors.mag_t.size > 0, log.sensors.gps_t.size > 0)
    return input_warnings(summary, settings.attitude)


@dataclass(frozen=True, slots=True)
class Analysis:
    """The pipeline's result over one flight log, in memory: what :func:`analyze` writes.

    columns: the states table (the ``states.csv`` columns in order, 1-D arrays of one length - ``height_source``
    a :class:`~backend.tables.CodedText`, whose ``np.asarray`` is the text; t in s on the
    log's boot clock, positions NED m about ``track.origin_lla``, velocities m/s NED, quaternions body ->
    NED scalar first; NaN where the onboard estimate is absent); metrics: the ``metrics.json`` payload;
    track: our estimate; estimates: (q, pos) of ours, onboard and truth where present, for the report;
    gps_ned: (N, 3) m, the 3D GPS fixes about our origin (empty without an origin); eulers: ``to_euler`` (N, 3)
    rad of each estimate's q (computed for the metrics; the report draws them)."""

    log: FlightLog
    track: StateTrack
    columns: dict[str, np.ndarray]
    metrics: dict
    estimates: dict[str, tuple[np.ndarray, np.ndarray]]
    gps_ned: np.ndarray
    eulers: dict[str, np.ndarray]
    references: References | None = None  # the onboard and truth references (analyze_log's: for the next run)


def innovation_summary(track: StateTrack) -> dict[str, dict]:
    """The position filter's innovation consistency per measurement component (``SOURCE_NAMES``: gps_n,
    gps_e, gps_d, gps_vd, baro): {"mean_nis" (dimensionless; about ``dim`` for a filter whose R and Q match
    the data), "dim", "samples", "rejected" (fraction of those not fused)}. Check-only rows (baro while the
    height source is GPS: infinite test ratio) are left out. Components never fused are absent."""
    innovations = track.position.innovations
    out: dict[str, dict] = {}
    for code, name in enumerate(SOURCE_NAMES):
        rows = (innovations.source == code) & np.isfinite(innovations.nis) & np.isfinite(innovations.test_ratio)
        if rows.any():
            out[name] = {"mean_nis": float(np.mean(innovations.nis[rows])),
                         "dim": int(np.max(innovations.dim[rows])), "samples": int(rows.sum()),
                         "rejected": float(np.mean(~innovations.accepted[rows]))}
    return out


def _named_columns(names: Sequence[str], *blocks: np.ndarray) -> dict[str, np.ndarray]:
    """The columns of (N, k) float blocks side by side, named in order: views, not copies (a one-hour 200 Hz
    states table is 200 MB; its writers copy a chunk at a time)."""
    columns = [block[:, i] for block in blocks for i in range(block.shape[1])]
    if len(columns) != len(names):
        raise ValueError(f"{len(columns)} columns for {len(names)} names")
    return dict(zip(names, columns, strict=True))


@dataclass(frozen=True, slots=True)
class _AttitudeScores:
    """Our Euler angles ((N, 3) rad, ``to_euler(q)``) and :func:`compare_attitude` against the onboard
    estimate and the truth (None without it)."""

    euler: np.ndarray
    vs_onboard: dict
    vs_truth: dict | None


def _attitude_scores(q: np.ndarray, references: References) -> _AttitudeScores:
    """:class:`_AttitudeScores` of our attitude ``q`` (N, 4) against ``references`` (at q's times)."""
    euler = to_euler(q).reshape(-1, 3)  # (once, for every comparison)
    truth = references.truth
    return _AttitudeScores(euler, compare_attitude(q, references.onboard, euler),
                           None if truth is None else compare_attitude(q, truth, euler))


def analyze_log(log: FlightLog, settings: PipelineSettings | None = None,
                references: References | None = None) -> Analysis:
    """Run the pipeline over a flight log already read, beside its onboard estimate (and truth); nothing is
    written (:func:`write_analysis` writes the result). settings: the pipeline's (a re-estimation's), by
    default the vehicle's (:func:`settings_for`); references: the log's references from an earlier analysis
    (``Analysis.references``), taken when :meth:`References.reusable` for this track, else sampled again.

    With such references, our attitude is scored against them in a second thread while this one runs the
    pipeline's position stage (the kernels of both release the GIL): the same figures, on two cores. That thread
    also takes the data warnings and the comparison with the truth (its tasks run in turn: the attitude scores
    are there before the truth's comparison asks for them)."""
    settings = settings_for(log) if settings is None else settings
    stage = attitude_stage(log.sensors, settings)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="attitude-scores") as pool:
        warnings = pool.submit(data_warnings, log, settings)
        known = references is not None and references.reusable(stage.t)
        scoring = pool.submit(_attitude_scores, stage.attitude.q, references) if known else None
        track = position_stage(log.sensors, settings, stage)
        if scoring is None:  # (no references, or not at these times)
            references = references_at(log, track)
            scoring = pool.submit(_attitude_scores, track.q, references)
        onboard = references.onboard
        columns: dict[str, np.ndarray] = {"t": track.t}
        columns.update(_named_columns(STATE_NAMES, track.q, track.pos_ned, track.vel_ned))
        columns["height_source"] = CodedText(np.asarray(track.height_source), HEIGHT_SOURCES)
        columns.update(_named_columns([f"onboard_{name}" for name in STATE_NAMES], onboard.q, onboard.pos,
                                      onboard.vel))
        columns.update(_named_columns(BIAS_NAMES, track.gyro_bias, track.gyro_bias_sigma,
                                      np.asarray(track.bias_converged, dtype=float)[:, None]))
        truth_ref = references.truth
        vs_truth = None if truth_ref is None else pool.submit(
            lambda: compare(track, truth_ref, attitude=scoring.result().vs_truth))
        scores = scoring.result()
        vs_onboard = compare(track, onboard, attitude=scores.vs_onboard)
        metrics = _metrics(log, settings, track, vs_onboard, None if vs_truth is None else vs_truth.result(),
                           warnings.result())
    estimates = {"ours": (track.q, track.pos_ned), "onboard": (onboard.q, onboard.pos)}
    eulers = {"ours": scores.euler, "onboard": onboard.euler}
    if (truth := references.truth) is not None:
        metrics["onboard_vs_truth_attitude_deg"] = references.onboard_vs_truth
        estimates["truth"] = (truth.q, truth.pos)
        eulers["truth"] = truth.euler
    gps_ned = (lla_to_ned(log.sensors.gps_lla, track.origin_lla).reshape(-1, 3) if track.origin_lla is not None
               else np.empty((0, 3)))
    return Analysis(log, track, columns, metrics, estimates, gps_ned, eulers, references)


def _metrics(log: FlightLog, settings: PipelineSettings, track: StateTrack, vs_onboard: dict,
             vs_truth: dict | None, warnings: list[str]) -> dict:
    """metrics.json of :func:`analyze_log` but the onboard estimate's attitude against the truth (warnings:
    :func:`data_warnings`)."""
    metrics = {
        "log": str(log.source), "format": log.format, "duration_s": log.duration,
        "vehicle": {"sysid": log.vehicle.sysid, "mav_type": log.vehicle.mav_type,
                    "firmware": log.vehicle.firmware},
        "origin_lla": None if track.origin_lla is None else track.origin_lla.tolist(),
        "declination": declination_for(log), "periodic_correction": settings.periodic is not None,
        "height_source_switches": [{"t": float(t), "to": HEIGHT_SOURCES[int(c)]}
                                   for t, c in zip(track.position.switch_t, track.position.switch_to,
                                                   strict=True)],
        "rejected_samples": log.rejected, "truncated_at": log.truncated_at, "note": log.note,
        "warnings": warnings,
        "vs_onboard": vs_onboard,
        "nis": innovation_summary(track),
    }
    if vs_truth is not None:
        metrics["vs_truth"] = vs_truth
    return metrics


def write_analysis(result: Analysis, out_dir: Path) -> None:
    """Write ``states.csv``, ``states.parquet``, ``metrics.json`` and ``report.png`` into ``out_dir``.

    The CSV is written by a second thread while this one writes the rest: its text formatting (pyarrow's, the
    largest part of writing: ~2 s of CPU for an hour at 200 Hz) runs without the interpreter lock, on another
    core when one is free. Each file appears whole or not at all; an error of either is raised once both have ended."""
    out_dir = Path(out_dir)
    log = result.log
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="states-csv") as pool:
        csv_written = pool.submit(write_csv, out_dir / "states.csv", result.columns)
        write_parquet(out_dir / "states.parquet", result.columns)
        write_json(out_dir / "metrics.json", result.metrics)
        write_report(out_dir / "report.png", f"{log.source.name} ({log.format}, {log.duration:.0f} s)",
                     result.track.t, result.estimates, result.gps_ned, result.eulers)
        csv_written.result()


def analyze(path: Path, out_dir: Path, progress: Callable[[float], None] | None = None) -> dict:
    """Read ``path``, run the pipeline (:func:`analyze_log`), write ``states.csv`` (and the same table as
    ``states.parquet``), ``metrics.json`` and ``report.png`` into ``out_dir`` (:func:`write_analysis`);
    returns the metrics."""
    result = analyze_log(read_log(path, progress))
    write_analysis(result, out_dir)
    return result.metrics


def _reference_attitude(a: Reference, b: Reference) -> dict | None:
    # (euler_rmse over the rows where both are finite)
    _, euler, scored = attitude_metrics(a.q, b.q, None, a.euler, b.euler, broad=False)
    return euler if scored else None
