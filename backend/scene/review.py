"""ReviewScene: the flight review's 3D scene - a second viser server showing one run of one flight of the
library, posed at the review's cursor time (``PUT /api/review/scene``, :mod:`backend.api.review_scene`).

What it shows (world ENU, z up, metres about the flight's first GPS fix, as the live scene; drawn by
:mod:`backend.scene.model`):

- ``/grid``, ``/home``: the ground and the origin.
- ``/track/ours``, ``/track/onboard``: the whole trajectories of our estimate and of the onboard one (the
  states table's ``pos_*`` and ``onboard_pos_*``), each decimated to at most ``MAX_TRACK_POINTS`` points
  evenly spaced in samples, broken where a position is unknown; ours drawn thick, onboard thin.
  ``/track/gps``: the GPS fixes as points (the run's ``gps.parquet`` beside its states, else the flight's,
  ``series/flight_id=<id>/gps.parquet``: t, pos_n, pos_e, pos_d in the same frame,
  :mod:`backend.flights.derived`; at most ``MAX_TRACK_POINTS``). A flight without that file (imported before
  it was written) shows no GPS track, and the state says why (``has_gps`` false, ``gps_note``).
- Colour (``color_by``): "mode" - each point in the colour of the flight mode flown at its time (the flight
  row's ``modes``; grey where none is known); "error" - the cross-check error, the angle between our attitude
  and the onboard one (degrees), on a fixed scale green 0 -> amber ``ERROR_WARN_DEG`` (the live cross-check's
  warning) -> red ``ERROR_FULL_DEG`` and above, grey where there is no onboard attitude; a track point shows
  the largest error of the samples it stands for (a spike between decimated points is not lost), a GPS fix
  the error of the sample at its time; "track" - the live scene's colours (ours red, onboard blue, GPS
  green). The legend is in the scene's panel and in the state (``legend``).
- ``/vehicle``: the vehicle model posed by our attitude at the cursor time (the states sample at or before
  it) at our position there (at the origin while it is unknown); hidden where our attitude is not known
  (before alignment). ``/ghost``: the onboard attitude at that sample, transparent, at the same place.
  Wings level: the review animates no wingbeat.
- Cameras: with "Follow vehicle" (panel checkbox, on by default: the drawn model is 2.2 m across, a dot in a
  view of a whole flight) every camera looks at the vehicle as the cursor moves, a new flight's from
  ``CAMERA_OFFSET_ENU`` (:class:`backend.scene.camera.CameraFollow`), keeping the user's orbit and zoom after
  that. "Whole flight" stops following and frames the whole trajectory (as does un-ticking the checkbox);
  clients that connect later start from that framing (viser's initial camera).

One scene for the station: every dashboard reviewing a flight poses the same scene (the last request wins).
The flight shown is loaded once (the needed columns of its states table, in memory as float64: 96 bytes a
sample) and kept until another flight, run or GPS file is asked for. Thread-safe (one lock).
"""

from __future__ import annotations

import html
import logging
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import viser

from backend.flights.library import FlightLibrary
from backend.flights.run_tables import RunTables
from backend.scene.camera import CameraFollow, aim
from backend.scene.frames import ned_to_enu
from backend.scene.model import COLORS, VehicleModel, add_ghost, add_ground, add_track, add_vehicle
from estimators.quaternion import angle_between

log = logging.getLogger(__name__)

FloatArray = np.ndarray
Rgb = tuple[int, int, int]
ColorBy = Literal["mode", "error", "track"]

COLOR_BY: tuple[ColorBy, ...] = ("mode", "error", "track")
TRACK_KINDS = ("ours", "onboard", "gps")
MAX_TRACK_POINTS = 4000  # points of one drawn track (a one-hour 200 Hz flight: one every 0.9 s)
THICKNESS_PX = {"ours": 3.5, "onboard": 1.5}
ERROR_WARN_DEG = 5.0  # amber: the live cross-check's warning threshold (frontend/src/view.ts CROSSCHECK_WARN_DEG)
ERROR_FULL_DEG = 10.0  # red from here up
ERROR_STOPS: tuple[tuple[float, Rgb], ...] = ((0.0, (46, 157, 74)), (ERROR_WARN_DEG, (232, 163, 23)),
                                             (ERROR_FULL_DEG, (221, 51, 51)))
NO_VALUE_COLOR: Rgb = (160, 160, 160)  # no mode known / no onboard attitude
MODE_PALETTE: tuple[Rgb, ...] = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (140, 86, 75),
                                 (227, 119, 194), (23, 190, 207), (188, 189, 34), (214, 39, 40), (127, 127, 127))
STATE_COLUMNS = ("t", "qw", "qx", "qy", "qz", "onboard_qw", "onboard_qx", "onboard_qy", "onboard_qz",
                 "pos_n", "pos_e", "pos_d", "onboard_pos_n", "onboard_pos_e", "onboard_pos_d")
GPS_COLUMNS = ("t", "pos_n", "pos_e", "pos_d")
FRAME_MIN_RADIUS_M = 5.0
FRAME_DIRECTION = np.array([-1.0, -1.0, 0.8]) / np.linalg.norm([-1.0, -1.0, 0.8])  # camera from the centre


class TimeOutside(ValueError):
    """A cursor time outside the flight run's states."""


class ReviewDataError(LookupError):
    """A flight run whose series cannot be shown (it failed, or its states table is missing or unreadable)."""


def hex_color(rgb: Rgb | np.ndarray) -> str:
    r, g, b = (int(c) for c in rgb)
    return f"#{r:02x}{g:02x}{b:02x}"


def error_colors(error_deg: FloatArray) -> np.ndarray:
    """(N, 3) uint8 colours of errors (deg) on the fixed scale ``ERROR_STOPS`` (clipped), grey for NaN."""
    error_deg = np.asarray(error_deg, dtype=np.float64)
    xs = [s[0] for s in ERROR_STOPS]
    out = np.empty((error_deg.size, 3))
    for c in range(3):
        out[:, c] = np.interp(error_deg, xs, [s[1][c] for s in ERROR_STOPS])
    out[~np.isfinite(error_deg)] = NO_VALUE_COLOR
    return np.rint(out).astype(np.uint8)


@dataclass(frozen=True)
class Modes:
    """The modes flown: stretch ``k`` is ``names[index[k]]`` over [start[k], end[k]] (s, the log's clock)."""

    names: tuple[str, ...]
    start: FloatArray
    end: FloatArray
    index: np.ndarray

    @classmethod
    def of(cls, modes: list[dict] | None) -> Modes:
        """From a flight row's ``modes`` (:mod:`backend.flights.summary`; None: the log shows none)."""
        spans = sorted(modes or [], key=lambda m: float(m["start"]))
        names = tuple(dict.fromkeys(str(m.get("mode", "?")) for m in spans))
        return cls(names, np.array([float(m["start"]) for m in spans]), np.array([float(m["end"]) for m in spans]),
                   np.array([names.index(str(m.get("mode", "?"))) for m in spans], dtype=np.int64))

    def at(self, t: FloatArray) -> np.ndarray:
        """The index into ``names`` of the mode flown at each ``t`` (s), -1 where none is known."""
        t = np.asarray(t, dtype=np.float64)
        if self.start.size == 0:
            return np.full(t.shape, -1, dtype=np.int64)
        k = np.searchsorted(self.start, t, side="right") - 1
        inside = (k >= 0) & (t <= self.end[np.clip(k, 0, None)])
        return np.where(inside, self.index[np.clip(k, 0, None)], -1)

    def color(self, name_index: int) -> Rgb:
        return NO_VALUE_COLOR if name_index < 0 else MODE_PALETTE[name_index % len(MODE_PALETTE)]


@dataclass(frozen=True)
class Track:
    """One decimated trajectory: points at times ``t`` (s), NED m, and the cross-check error (deg) each stands
    for (NaN where unknown)."""

    t: FloatArray
    ned: FloatArray
    error_deg: FloatArray

    @property
    def points(self) -> int:
        return int(self.t.size)


def decimation(n: int, limit: int = MAX_TRACK_POINTS) -> np.ndarray:
    """At most ``limit`` sample indices of ``n``, evenly spaced, the first and the last included."""
    if n <= limit:
        return np.arange(n)
    return np.unique(np.rint(np.linspace(0, n - 1, limit)).astype(np.int64))


def _bucket_max(values: FloatArray, starts: np.ndarray) -> FloatArray:
    """The largest finite value of each run ``values[starts[k]:starts[k+1]]`` (NaN where a run has none)."""
    if values.size == 0:
        return values.copy()
    with np.errstate(invalid="ignore"):
        return np.fmax.reduceat(values, starts)


@dataclass(frozen=True)
class ReviewFlight:
    """One flight run as the scene shows it: the full-rate samples the pose is read from (t s; q, q_onboard
    body FRD -> NED scalar first; pos_ned m) and the decimated tracks."""

    key: tuple[Any, ...]
    flight_id: int
    run: int
    t: FloatArray
    q: FloatArray
    q_onboard: FloatArray
    pos_ned: FloatArray
    modes: Modes
    tracks: dict[str, Track]
    gps_note: str | None

    @property
    def has_gps(self) -> bool:
        return "gps" in self.tracks

    def sample(self, t: float) -> int:
        """The index of the sample at or before ``t`` (s; the first one before the flight's start)."""
        return int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, self.t.size - 1))


def _read_columns(path: Path, names: tuple[str, ...]) -> dict[str, FloatArray]:
    import pyarrow.parquet as pq  # (imported here: only the review reads Parquet)

    table = pq.read_table(path, columns=list(names))
    return {n: np.asarray(table.column(n).to_numpy(zero_copy_only=False), dtype=np.float64) for n in names}


def gps_file(library: FlightLibrary, flight_id: int, run: int) -> tuple[Path, int] | None:
    """The GPS table shown with a run - the run's own (beside its states), else the flight's (run 0's) - and
    its modification time (ns); None when there is neither."""
    for folder in dict.fromkeys((library.run_dir(flight_id, run), library.series_dir(flight_id))):
        path = folder / "gps.parquet"
        try:
            return path, path.stat().st_mtime_ns
        except OSError:
            continue
    return None


def flight_key(library: FlightLibrary, flight_id: int, run: int) -> tuple[Any, ...]:
    """What identifies the data of a flight's run (its content hash, the run, the GPS file and its version): a
    scene showing that key needs no new load. FlightNotFound, RunNotFound; ReviewDataError for a failed run."""
    flight = library.get(flight_id)
    if run != 0 and (state := library.get_run(flight_id, run).state) != "done":
        raise ReviewDataError(f"run {run} of flight {flight_id} is {state}: it has no series to show")
    return flight.id, flight.sha256, run, gps_file(library, flight_id, run)


def load_flight(library: FlightLibrary, flight_id: int, run: int) -> ReviewFlight:
    """Read what the scene shows of flight ``flight_id``'s run ``run`` (0: the import's analysis) from the
    library. FlightNotFound, RunNotFound; ReviewDataError for a failed run, or when its states table is missing
    or unreadable."""
    key = flight_key(library, flight_id, run)
    flight = library.get(flight_id)
    folder = library.run_dir(flight_id, run)
    path = folder / "states.parquet"
    try:  # (a run's onboard columns may be the flight's: backend.flights.run_tables)
        cols = {n: np.asarray(v, dtype=np.float64) for n, v in RunTables.of(folder).read_states(STATE_COLUMNS).items()}
    except (OSError, KeyError, ValueError) as exc:
        raise ReviewDataError(f"flight {flight_id} run {run}: its states table {path} cannot be read ({exc})") from exc
    t = cols["t"]
    if t.size == 0:
        raise ReviewDataError(f"flight {flight_id} run {run}: its states table {path} has no samples")
    q = np.column_stack([cols[f"q{c}"] for c in "wxyz"])
    q_onboard = np.column_stack([cols[f"onboard_q{c}"] for c in "wxyz"])
    pos = np.column_stack([cols[f"pos_{c}"] for c in "ned"])
    onboard_pos = np.column_stack([cols[f"onboard_pos_{c}"] for c in "ned"])
    with np.errstate(invalid="ignore"):
        error = np.degrees(angle_between(q, q_onboard))
    keep = decimation(t.size)
    tracks = {kind: Track(t[keep], p[keep], _bucket_max(error, keep)) for kind, p in
              (("ours", pos), ("onboard", onboard_pos))}
    gps_note = None
    if key[3] is None:
        gps_note = ("the log has no GPS fix" if flight.gps_fixes == 0 else
                    "no GPS series stored for this flight (gps.parquet is absent: imported before GPS tracks "
                    "were kept)")
    else:
        gps_path = key[3][0]
        try:
            gps = _read_columns(gps_path, GPS_COLUMNS)
        except (OSError, KeyError, ValueError) as exc:
            gps_note = f"the GPS series {gps_path.name} cannot be read ({exc})"
        else:
            ned = np.column_stack([gps[f"pos_{c}"] for c in "ned"])
            placed = np.isfinite(ned).all(axis=1) & np.isfinite(gps["t"])
            if gps["t"].size == 0:
                gps_note = f"the GPS series {gps_path.name} holds no fix"
            elif not placed.any():
                gps_note = f"the GPS series {gps_path.name} places no fix about the origin"
            else:
                g = np.flatnonzero(placed)[decimation(int(placed.sum()))]
                gt = gps["t"][g]
                at = np.clip(np.searchsorted(t, gt, side="right") - 1, 0, t.size - 1)
                tracks["gps"] = Track(gt, ned[g], error[at])
    return ReviewFlight(key, flight_id, run, t, q, q_onboard, pos, Modes.of(flight.modes), tracks, gps_note)


def _finite(x: FloatArray) -> list[float] | None:
    return [float(v) for v in x] if np.isfinite(x).all() else None


def _number(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


@dataclass
class _Shown:
    """What the scene shows now."""

    flight: ReviewFlight | None = None
    color_by: ColorBy = "mode"
    legend: list[dict[str, str]] = field(default_factory=list)
    legend_title: str = ""
    pose: dict[str, Any] | None = None
    poses: int = 0


class ReviewScene:
    """Own viser server on ``host``:``port`` (0: any free port; read ``port``) showing one flight run at a
    time, posed by :meth:`show`; ``stop()`` at the end (also a context manager)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self._shown = _Shown()
        self._lock = threading.RLock()
        self.server = viser.ViserServer(host=host, port=port, label="Wingbeat flight review", verbose=False)
        self.grid, self.home = add_ground(self.server)
        self.vehicle: VehicleModel = add_vehicle(self.server)
        self.ghost: VehicleModel = add_ghost(self.server)
        gui = self.server.gui
        self.follow = gui.add_checkbox("Follow vehicle", initial_value=True)
        self.frame_button = gui.add_button("Whole flight")
        self.legend_html = gui.add_html(self._legend_html())
        self.status_html = gui.add_html("<p>no flight shown: open one in the dashboard's review</p>")
        self._label = self.server.scene.add_label("/vehicle_label", "", visible=False)
        self._tracks: dict[str, Any] = {}
        self._cameras = CameraFollow(self.server)
        self._frame: tuple[FloatArray, FloatArray] | None = None  # (camera position, look-at) of the whole flight
        self.follow.on_update(lambda _: self._follow_changed())
        self.frame_button.on_click(lambda _: self._whole_flight())
        self.server.on_client_connect(self._client_connected)

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        """The port viser actually bound."""
        return self.server.get_port()

    def stop(self) -> None:
        self.server.stop()

    def __enter__(self) -> ReviewScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def drawn(self, kind: str) -> tuple[np.ndarray, np.ndarray] | None:
        """The ``kind`` track as drawn, for inspection: (points, colours) - segment ends (M, 2, 3) ENU m and their
        colours (M, 2, 3) uint8 for a line, (M, 3) and (M, 3) for the GPS points (a colour (3,) when the track
        has one); None when it is not drawn."""
        with self._lock:
            handle = self._tracks.get(kind)
            return None if handle is None else (np.asarray(handle.points), np.asarray(handle.colors))

    # ------------------------------------------------------------------ the API
    def state(self) -> dict[str, Any]:
        """What the scene shows now (the fields of ``backend.api.review_scene.ReviewSceneState``)."""
        with self._lock:
            s = self._shown
            f = s.flight
            return {
                "flight_id": None if f is None else f.flight_id, "run": None if f is None else f.run,
                "color_by": s.color_by, "t_start": None if f is None else float(f.t[0]),
                "t_end": None if f is None else float(f.t[-1]), "has_gps": False if f is None else f.has_gps,
                "gps_note": None if f is None else f.gps_note,
                "tracks": {k: (0 if f is None or k not in f.tracks else f.tracks[k].points) for k in TRACK_KINDS},
                "legend_title": s.legend_title, "legend": list(s.legend), "pose": s.pose, "poses": s.poses,
            }

    def show(self, library: FlightLibrary, flight_id: int, run: int, t: float | None,
             color_by: ColorBy) -> dict[str, Any]:
        """Show flight ``flight_id``'s run ``run`` (loaded when it is not the one shown) coloured by
        ``color_by``, posed at ``t`` (s, log time; None: the flight's start); the new :meth:`state`.
        FlightNotFound, RunNotFound, ReviewDataError; TimeOutside for a ``t`` outside the flight, ValueError for
        an unknown ``color_by`` (nothing changed then)."""
        if color_by not in COLOR_BY:
            raise ValueError(f"color_by must be one of {', '.join(COLOR_BY)}, got {color_by!r}")
        with self._lock:
            shown = self._shown.flight
            key = flight_key(library, flight_id, run)
            flight = shown if shown is not None and shown.key == key else load_flight(library, flight_id, run)
            t_req = float(flight.t[0]) if t is None else float(t)
            lo, hi = float(flight.t[0]), float(flight.t[-1])
            if not (math.isfinite(t_req) and lo <= t_req <= hi):
                raise TimeOutside(f"t = {t_req} s is outside flight {flight_id} run {run}: [{lo}, {hi}] s")
            if flight is not shown or color_by != self._shown.color_by:
                self._draw_tracks(flight, color_by, new_flight=flight is not shown)
            self._pose(flight, t_req)
            return self.state()

    # ------------------------------------------------------------------ drawing
    def _draw_tracks(self, flight: ReviewFlight, color_by: ColorBy, new_flight: bool) -> None:
        with self.server.atomic():
            for kind in TRACK_KINDS:
                if kind not in flight.tracks:
                    if kind in self._tracks:
                        self._tracks.pop(kind).remove()
                    continue
                track = flight.tracks[kind]
                colors = self._colors(flight, track, kind, color_by)
                self._tracks[kind] = add_track(self.server, f"/track/{kind}", kind, ned_to_enu(track.ned), colors,
                                               thickness=THICKNESS_PX.get(kind, 2.0))
        s = self._shown
        s.flight, s.color_by = flight, color_by
        s.legend_title, s.legend = self._legend(flight, color_by)
        self.legend_html.content = self._legend_html()
        if new_flight:
            self._frame = self._framing(flight)
            if self._frame is not None:
                self.server.initial_camera.position, self.server.initial_camera.look_at = self._frame
            self._cameras.forget()
            self.frame_flight()  # (then the pose's camera follow, if on, moves to the vehicle)

    def _colors(self, flight: ReviewFlight, track: Track, kind: str, color_by: ColorBy) -> np.ndarray:
        """(N, 3) uint8, one colour per point - also for one colour a track: viser's page draws a node that was
        coloured per point black when it is replaced by one of a single colour."""
        if color_by == "track":
            return np.tile(np.array(COLORS[kind], dtype=np.uint8), (track.points, 1))
        if color_by == "error":
            return error_colors(track.error_deg)
        palette = np.array([*MODE_PALETTE, NO_VALUE_COLOR], dtype=np.uint8)
        index = flight.modes.at(track.t)
        return palette[np.where(index < 0, len(MODE_PALETTE), index % len(MODE_PALETTE))]

    def _legend(self, flight: ReviewFlight, color_by: ColorBy) -> tuple[str, list[dict[str, str]]]:
        """(title, entries {label, color "#rrggbb"}) of the colours drawn."""
        if color_by == "track":
            names = {"ours": "ours (thick line)", "onboard": "onboard (thin line)", "gps": "GPS fixes (dots)"}
            return "track", [{"label": names[k], "color": hex_color(COLORS[k])} for k in TRACK_KINDS
                             if k in flight.tracks]
        if color_by == "error":
            stops = [0.0, ERROR_WARN_DEG / 2, ERROR_WARN_DEG, (ERROR_WARN_DEG + ERROR_FULL_DEG) / 2, ERROR_FULL_DEG]
            entries = [{"label": f"{'>= ' if x == ERROR_FULL_DEG else ''}{x:g} deg"
                                 f"{' (warning)' if x == ERROR_WARN_DEG else ''}",
                        "color": hex_color(error_colors(np.array([x]))[0])} for x in stops]
            if any(np.isnan(tr.error_deg).any() for tr in flight.tracks.values()):
                entries.append({"label": "no onboard attitude", "color": hex_color(NO_VALUE_COLOR)})
            return "attitude error, ours vs onboard (deg)", entries
        modes = flight.modes
        entries = [{"label": name, "color": hex_color(modes.color(i))} for i, name in enumerate(modes.names)]
        if not modes.names:
            entries = [{"label": "no modes in this log", "color": hex_color(NO_VALUE_COLOR)}]
        elif any((modes.at(tr.t) < 0).any() for tr in flight.tracks.values()):
            entries.append({"label": "no mode known", "color": hex_color(NO_VALUE_COLOR)})
        return "flight mode", entries

    def _legend_html(self) -> str:
        s = self._shown
        if s.flight is None:
            return "<p>no flight shown</p>"
        rows = "".join(f'<div><span style="display:inline-block;width:.9em;height:.9em;background:{e["color"]};'
                       f'margin-right:.4em;vertical-align:middle"></span>{html.escape(e["label"])}</div>'
                       for e in s.legend)
        styles = "ours: thick line, onboard: thin line, GPS: dots" + ("" if s.flight.has_gps else " (no GPS track)")
        note = f"<div><em>{html.escape(s.flight.gps_note)}</em></div>" if s.flight.gps_note else ""
        return (f'<div style="font-size:.8em"><strong>flight {s.flight.flight_id} run {s.flight.run}: '
                f'{html.escape(s.legend_title)}</strong>{rows}<div>{styles}</div>{note}</div>')

    def _pose(self, flight: ReviewFlight, t_req: float) -> None:
        i = flight.sample(t_req)
        q, qo, ned = flight.q[i], flight.q_onboard[i], flight.pos_ned[i]
        known = bool(np.isfinite(ned).all())
        enu = ned_to_enu(ned) if known else np.zeros(3)
        ours_known, onboard_known = bool(np.isfinite(q).all()), bool(np.isfinite(qo).all())
        error = float(np.degrees(angle_between(q, qo))) if ours_known and onboard_known else math.nan
        mode_index = int(flight.modes.at(np.array([flight.t[i]]))[0])
        mode = None if mode_index < 0 else flight.modes.names[mode_index]
        with self.server.atomic():
            if ours_known:
                self.vehicle.place(q, enu)
            else:
                self.vehicle.hide()
            if onboard_known:
                self.ghost.place(qo, enu)
            else:
                self.ghost.hide()
            self._label.position = enu + np.array([0.0, 0.0, 0.6])
            self._label.text = f"{flight.t[i]:.2f} s" + (f" {mode}" if mode else "")
            self._label.visible = ours_known or onboard_known
        s = self._shown
        s.poses += 1
        s.pose = {"t_requested": t_req, "t": float(flight.t[i]), "index": i,
                  "q": _finite(q), "q_onboard": _finite(qo), "position_ned": _finite(ned),
                  "position_enu": [float(v) for v in enu], "position_known": known,
                  "attitude_error_deg": _number(error), "mode": mode}
        parts = [f"t {flight.t[i]:.2f} s", mode or "mode unknown",
                 "no attitude yet" if not ours_known else
                 (f"error {error:.1f} deg" if math.isfinite(error) else "no onboard attitude")]
        self.status_html.content = f'<div style="font-size:.8em">{html.escape(" | ".join(parts))}</div>'
        if self.follow.value and ours_known:
            self._cameras.follow(enu)

    # ------------------------------------------------------------------ cameras
    @staticmethod
    def _framing(flight: ReviewFlight) -> tuple[FloatArray, FloatArray] | None:
        """(camera position, look-at) ENU m seeing every track whole, or None when no position is known."""
        points = np.concatenate([ned_to_enu(tr.ned) for tr in flight.tracks.values()])
        points = points[np.isfinite(points).all(axis=1)]
        if points.shape[0] == 0:
            return None
        lo, hi = points.min(axis=0), points.max(axis=0)
        centre = (lo + hi) / 2.0
        radius = max(float(np.linalg.norm(hi - lo)) / 2.0, FRAME_MIN_RADIUS_M)
        return centre + FRAME_DIRECTION * radius * 2.2, centre

    def frame_flight(self) -> None:
        """Every client's camera sees the whole flight."""
        with self._lock:
            if self._frame is None:
                return
            for client in self.server.get_clients().values():
                aim(client, *self._frame)

    def _whole_flight(self) -> None:
        """The panel's "Whole flight": stop following, frame the flight."""
        with self._lock:
            self.follow.value = False
            self.frame_flight()

    def _follow_changed(self) -> None:
        with self._lock:
            pose = self._shown.pose
            if self.follow.value and pose is not None and pose["q"] is not None:
                self._cameras.forget()
                self._cameras.follow(np.array(pose["position_enu"]))
            elif not self.follow.value:
                self.frame_flight()

    def _client_connected(self, client: viser.ClientHandle) -> None:
        with self._lock:
            pose = self._shown.pose
            if self.follow.value and pose is not None and pose["q"] is not None:
                self._cameras.follow(np.array(pose["position_enu"]))
            elif self._frame is not None:
                aim(client, *self._frame)


__all__ = ["COLOR_BY", "MAX_TRACK_POINTS", "ColorBy", "Modes", "ReviewDataError", "ReviewFlight", "ReviewScene",
           "TimeOutside", "error_colors", "flight_key", "load_flight"]
