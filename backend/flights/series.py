"""A flight's series for plots: named columns derived from its states table, decimated for a plot's width.

    series = FlightSeries.load(library.series_dir(7) / "states.parquet")
    series.window(("roll", "onboard_roll"), t0=100.0, t1=400.0, width=800)
    # {"t0": 100.0, "t1": 400.0, "t": [...800 bucket starts...], "columns": {"roll": {"min": [...], "max": [...]}, ...}}

Names (units; frames as in ``wingbeat analyze``'s states: NED metres about the first GPS fix, body FRD):
``roll``, ``pitch``, ``yaw`` in degrees (ZYX Euler of q, body -> NED; yaw unwrapped: continuous, never a
+-180 jump drawn as a spike), ``alt`` m (-pos_d, up), ``pos_n``, ``pos_e`` m, ``vel_n``, ``vel_e``, ``vel_d``
m/s, each also prefixed ``onboard_`` for the vehicle's estimate, and ``attitude_error`` degrees (the angle
of the rotation between ours and onboard). NaN where a value is absent.

From the derived tables (:mod:`backend.flights.derived`), each on its own time base:

* at the states' times: ``truth_roll``, ``truth_pitch``, ``truth_yaw`` (deg, yaw unwrapped), ``truth_alt``,
  ``truth_pos_n``, ``truth_pos_e`` (m) and ``truth_attitude_error`` (deg, ours vs truth) when the log has
  truth; ``wingbeat_hz`` (Hz, NaN while not locked), ``wingbeat_amplitude`` and ``wingbeat_height`` (m: the
  periodic height modelled, the fuselage's heave) and ``wingbeat_phase`` (deg, [0, 360): the flap phase) when
  the run has the periodic correction;
* GPS fixes (~5 Hz): ``alt_gps`` (m, up, about the origin), ``gps_pos_n``, ``gps_pos_e`` (m);
* barometer samples: ``alt_baro`` (m: its height above the origin, ``baro.parquet``'s ``height_m``);
* each fusion attempt of a measurement component C (gps_n, gps_e, gps_d, gps_vd, baro): ``innov_C`` (m, or
  m/s for gps_vd), ``innov_rate_C`` (m/s: the velocity part of gps_n/e/d), ``nis_C`` and ``test_ratio_C``
  (accepted when <= 1; NaN for a check-only row).

A name whose table the flight (or run) lacks is *absent*: ``window`` leaves it out of ``columns`` and says
why in ``absent`` (a run without the periodic correction, a log without truth, a flight kept before the
derived tables whose log could not be estimated again: :class:`SeriesCache` derives the missing tables of
such a flight when it is first opened) - not an error.

Decimation (min/max per pixel column, as plotting tools do for long signals): the window [t0, t1] is cut into
``width`` equal buckets; each bucket gives the minimum and the maximum of each column's finite samples in it
(None where it holds none), so that a one-hour 200 Hz flight draws the same envelope as the raw signal with
``width`` points per line. Windows holding at most ``width`` samples are sent raw (min = max). Names of
several time bases in one request share one ``t``: raw, the union of their sample times when they hold at most
``width`` samples together, else one entry per bucket that any of them has samples in (its earliest sample's
time), each column null where it has none (a 5 Hz GPS line among 200 Hz states is mostly nulls between fixes).
"""

from __future__ import annotations

import dataclasses
import functools
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.flights.derived import derive_missing
from backend.flights.library import FlightLibrary, RunNotFound
from backend.flights.run_tables import RunTables
from estimators.position import SOURCE_NAMES
from estimators.quaternion import angle_between, to_euler

MAX_WIDTH = 10_000  # buckets of one request
FloatArray = np.ndarray


def _unwrapped(angle: FloatArray) -> FloatArray:
    """An angle series (rad) made continuous over its finite samples (NaN kept where it was)."""
    out = angle.copy()
    finite = np.isfinite(out)
    out[finite] = np.unwrap(out[finite])
    return out


def _attitude(q: FloatArray) -> dict[str, FloatArray]:
    euler = np.degrees(to_euler(q))
    return {"roll": euler[:, 0], "pitch": euler[:, 1], "yaw": np.degrees(_unwrapped(np.radians(euler[:, 2])))}


def derive(states: dict[str, FloatArray]) -> dict[str, FloatArray]:
    """The plot columns (module docstring) of a states table (the columns of ``states.parquet``)."""
    out: dict[str, FloatArray] = {}
    for prefix in ("", "onboard_"):
        q = np.column_stack([np.asarray(states[f"{prefix}q{c}"], dtype=float) for c in "wxyz"])
        out.update({f"{prefix}{k}": v for k, v in _attitude(q).items()})
        out[f"{prefix}alt"] = -np.asarray(states[f"{prefix}pos_d"], dtype=float)
        for name in ("pos_n", "pos_e", "vel_n", "vel_e", "vel_d"):
            out[f"{prefix}{name}"] = np.asarray(states[f"{prefix}{name}"], dtype=float)
    ours = np.column_stack([np.asarray(states[f"q{c}"], dtype=float) for c in "wxyz"])
    onboard = np.column_stack([np.asarray(states[f"onboard_q{c}"], dtype=float) for c in "wxyz"])
    out["attitude_error"] = np.degrees(angle_between(ours, onboard))
    return out


STATES_BASE = "states"
TRUTH_NAMES = ("truth_roll", "truth_pitch", "truth_yaw", "truth_alt", "truth_pos_n", "truth_pos_e",
               "truth_attitude_error")
WINGBEAT_NAMES = ("wingbeat_hz", "wingbeat_amplitude", "wingbeat_height", "wingbeat_phase")
GPS_NAMES = ("alt_gps", "gps_pos_n", "gps_pos_e")
BARO_NAMES = ("alt_baro",)
INNOVATION_NAMES = tuple(f"{kind}_{c}" for c in SOURCE_NAMES for kind in ("innov", "innov_rate", "nis", "test_ratio"))
#: every name a derived table gives, by table
DERIVED_NAMES: dict[str, tuple[str, ...]] = {"truth": TRUTH_NAMES, "wingbeat": WINGBEAT_NAMES, "gps": GPS_NAMES,
                                             "baro": BARO_NAMES, "innovations": INNOVATION_NAMES}
Base = tuple[FloatArray, dict[str, FloatArray]]


def derive_truth(truth: dict[str, FloatArray], states: dict[str, FloatArray]) -> dict[str, FloatArray]:
    """The ``truth_*`` plot columns of ``truth.parquet`` (at the states' times)."""
    q = np.column_stack([np.asarray(truth[f"q{c}"], dtype=float) for c in "wxyz"])
    out = {f"truth_{k}": v for k, v in _attitude(q).items()}
    out["truth_alt"] = -np.asarray(truth["pos_d"], dtype=float)
    out["truth_pos_n"] = np.asarray(truth["pos_n"], dtype=float)
    out["truth_pos_e"] = np.asarray(truth["pos_e"], dtype=float)
    ours = np.column_stack([np.asarray(states[f"q{c}"], dtype=float) for c in "wxyz"])
    out["truth_attitude_error"] = np.degrees(angle_between(ours, q))
    return out


def derive_innovations(table: dict[str, FloatArray]) -> dict[str, Base]:
    """One time base per measurement component of ``innovations.parquet``: ``innovations:C`` -> (t, columns)."""
    component = np.asarray(table["component"]).astype(str)
    out: dict[str, Base] = {}
    for c in SOURCE_NAMES:
        rows = component == c
        order = np.argsort(np.asarray(table["t"], dtype=float)[rows], kind="stable")
        pick = {k: np.asarray(table[k], dtype=float)[rows][order]
                for k in ("t", "innovation", "innovation_rate", "nis", "test_ratio")}
        out[f"innovations:{c}"] = (pick["t"], {
            f"innov_{c}": pick["innovation"], f"innov_rate_{c}": pick["innovation_rate"], f"nis_{c}": pick["nis"],
            f"test_ratio_{c}": pick["test_ratio"]})
    return out


def _read(path: Path, columns: Sequence[str] | None = None) -> dict[str, FloatArray]:
    """``columns`` of a Parquet table (all when None) as arrays."""
    import pyarrow.parquet as pq  # (imported here: only the review reads Parquet)

    table = pq.read_table(path, columns=None if columns is None else list(columns))
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


#: the plot columns of the states table by group, each derived from the states columns it names (derive's names)
STATE_GROUPS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {}
for _p in ("", "onboard_"):
    STATE_GROUPS[f"{_p}attitude"] = ((f"{_p}roll", f"{_p}pitch", f"{_p}yaw"), tuple(f"{_p}q{c}" for c in "wxyz"))
    for _name in ("alt", "pos_n", "pos_e", "vel_n", "vel_e", "vel_d"):
        STATE_GROUPS[f"{_p}{_name}"] = ((f"{_p}{_name}",), (f"{_p}{'pos_d' if _name == 'alt' else _name}",))
STATE_GROUPS["attitude_error"] = (("attitude_error",), tuple(f"{p}q{c}" for p in ("", "onboard_") for c in "wxyz"))


def _derive_group(group: str, states: dict[str, FloatArray]) -> dict[str, FloatArray]:
    """One group of :data:`STATE_GROUPS` from its states columns: the values :func:`derive` gives."""
    if group.endswith("attitude"):
        prefix = group[: -len("attitude")]
        q = np.column_stack([np.asarray(states[f"{prefix}q{c}"], dtype=float) for c in "wxyz"])
        return {f"{prefix}{k}": v for k, v in _attitude(q).items()}
    if group == "attitude_error":
        ours = np.column_stack([np.asarray(states[f"q{c}"], dtype=float) for c in "wxyz"])
        onboard = np.column_stack([np.asarray(states[f"onboard_q{c}"], dtype=float) for c in "wxyz"])
        return {"attitude_error": np.degrees(angle_between(ours, onboard))}
    (name,), (source,) = STATE_GROUPS[group]
    values = np.asarray(states[source], dtype=float)
    return {name: -values if source.endswith("pos_d") else values}


class _LazyColumns(Mapping):
    """A series' columns on the states' time base, each group read and derived when first asked for and then
    kept (a one-hour 200 Hz flight's ~35 columns are 200 MB; a plot asks for a few). Thread-safe."""

    def __init__(self, names: Sequence[str], load: Callable[[Sequence[str]], dict[str, FloatArray]],
                 group_of: dict[str, str]) -> None:
        self._names = tuple(names)
        self._known = set(self._names)
        self._load, self._group_of = load, group_of  # load(groups) -> their columns, read together
        self._kept: dict[str, FloatArray] = {}
        self._lock = threading.Lock()

    def prefetch(self, names: Sequence[str]) -> None:
        """Read and derive the groups of ``names`` not yet kept, in one read of each table."""
        with self._lock:
            groups = list(dict.fromkeys(self._group_of[n] for n in names if n in self._known and n not in self._kept))
            if groups:
                self._kept.update(self._load(groups))

    def __getitem__(self, name: str) -> FloatArray:
        if name not in self._known:
            raise KeyError(name)
        if (kept := self._kept.get(name)) is not None:
            return kept
        with self._lock:
            if name not in self._kept:
                self._kept.update(self._load([self._group_of[name]]))
            return self._kept[name]

    def __contains__(self, name: object) -> bool:
        return name in self._known

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


def _absent_reasons(present: set[str]) -> dict[str, str]:
    """Why each derived name a folder's tables do not give is absent."""
    out: dict[str, str] = {}
    for table, names in DERIVED_NAMES.items():
        if table in present:
            continue
        if "gps" not in present:  # (every derived folder has gps.parquet)
            why = "not derived for this flight: it was imported before the derived tables existed"
        elif table == "truth":
            why = "the log has no truth"
        elif table == "wingbeat":
            why = "this run has no periodic correction (no wingbeat estimate)"
        else:
            why = f"no {table} table"
        out.update({n: why for n in names})
    return out


def _listed(x: FloatArray) -> list[float | None]:
    return [None if not np.isfinite(v) else float(v) for v in x.tolist()]


@dataclass(frozen=True)
class FlightSeries:
    """A flight's plot columns over its time ``t`` (s, the log's own time base, increasing)."""

    t: FloatArray
    #: the series at ``t``, by name (``load``: a mapping that reads and derives each when first asked for)
    columns: Mapping[str, FloatArray]
    #: the series on other time bases: base name -> (t, columns); a name is in one base only
    bases: dict[str, Base] = field(default_factory=dict)
    #: names known but absent from this flight's (run's) tables -> why
    absent: dict[str, str] = field(default_factory=dict)

    @classmethod
    def load(cls, states_parquet: Path) -> FlightSeries:
        """Open a flight's ``states.parquet`` and the derived tables beside it: the columns at the states' times
        are read and derived when first asked for (:class:`_LazyColumns`), the other time bases at once."""
        tables = RunTables.of(Path(states_parquet).parent)  # (a run's shared tables and columns: the flight's)
        t = np.asarray(tables.read_states(["t"])["t"], dtype=float)
        present = tables.present()
        bases: dict[str, Base] = {}
        names = [n for _, (derived, _) in STATE_GROUPS.items() for n in derived]
        group_of = {n: group for group, (derived, _) in STATE_GROUPS.items() for n in derived}

        def same_t(path: Path) -> tuple[bool, FloatArray]:
            tt = np.asarray(_read(path, ["t"])["t"], dtype=float)
            return tt.shape == t.shape and np.array_equal(tt, t), tt

        def truth_columns(tt: FloatArray) -> dict[str, FloatArray]:
            truth = _read(tables.path("truth"))
            nearest = np.clip(np.searchsorted(t, tt), 0, t.size - 1)
            ours = tables.read_states([f"q{c}" for c in "wxyz"])
            return derive_truth(truth, {k: np.asarray(v)[nearest] for k, v in ours.items()})

        def wingbeat_columns() -> dict[str, FloatArray]:
            beat = _read(tables.path("wingbeat"), ["wingbeat_hz", "amplitude_m", "height_m", "phase_rad"])
            return {"wingbeat_hz": np.asarray(beat["wingbeat_hz"], dtype=float),
                    "wingbeat_amplitude": np.asarray(beat["amplitude_m"], dtype=float),
                    "wingbeat_height": np.asarray(beat["height_m"], dtype=float),
                    "wingbeat_phase": np.degrees(np.mod(np.asarray(beat["phase_rad"], dtype=float), 2 * np.pi))}

        lazy: dict[str, Callable[[], dict[str, FloatArray]]] = {}  # groups of derived tables at the states' times
        if "truth" in present:
            on_t, tt = same_t(tables.path("truth"))
            if on_t:
                lazy["truth"] = functools.partial(truth_columns, tt)
                names += TRUTH_NAMES
            else:
                bases["truth"] = (tt, truth_columns(tt))
        if "wingbeat" in present:
            on_t, tt = same_t(tables.path("wingbeat"))
            if on_t:
                lazy["wingbeat"] = wingbeat_columns
                names += WINGBEAT_NAMES
            else:
                bases["wingbeat"] = (tt, wingbeat_columns())
        group_of.update({n: "truth" for n in TRUTH_NAMES if "truth" in lazy})
        group_of.update({n: "wingbeat" for n in WINGBEAT_NAMES if "wingbeat" in lazy})

        def load_groups(groups: Sequence[str]) -> dict[str, FloatArray]:
            out: dict[str, FloatArray] = {}
            for group in groups:
                if group in lazy:
                    out.update(lazy[group]())
            states = [g for g in groups if g not in lazy]
            if states:  # (one read of the states columns they need)
                table = tables.read_states(list(dict.fromkeys(c for g in states for c in STATE_GROUPS[g][1])))
                for group in states:
                    out.update(_derive_group(group, table))
            return out

        columns = _LazyColumns(names, load_groups, group_of)
        if "gps" in present:
            gps = _read(tables.path("gps"))
            bases["gps"] = (np.asarray(gps["t"], dtype=float),
                            {"alt_gps": -np.asarray(gps["pos_d"], dtype=float),
                             "gps_pos_n": np.asarray(gps["pos_n"], dtype=float),
                             "gps_pos_e": np.asarray(gps["pos_e"], dtype=float)})
        if "baro" in present:
            baro = _read(tables.path("baro"))
            bases["baro"] = (np.asarray(baro["t"], dtype=float),
                             {"alt_baro": np.asarray(baro["height_m"], dtype=float)})
        if "innovations" in present:
            bases.update(derive_innovations(_read(tables.path("innovations"))))
        return cls(t, columns, bases, _absent_reasons(present))

    @property
    def names(self) -> tuple[str, ...]:
        """Every series this flight has (absent ones not included)."""
        return tuple(self.columns) + tuple(n for _, cols in self.bases.values() for n in cols)

    def base_of(self, name: str) -> str | None:
        """The time base a series is on (``STATES_BASE`` or a derived table's), None if unknown or absent."""
        if name in self.columns:
            return STATES_BASE
        return next((b for b, (_, cols) in self.bases.items() if name in cols), None)

    def _base(self, base: str) -> Base:
        return (self.t, self.columns) if base == STATES_BASE else self.bases[base]

    def window(self, names: Sequence[str], t0: float | None = None, t1: float | None = None,
               width: int = 1000) -> dict[str, Any]:
        """``names`` over [t0, t1] (s; default the whole flight) decimated to ``width`` buckets (module
        docstring), JSON-ready. Raises ValueError naming an unknown column or a bad window."""
        unknown = [n for n in names if self.base_of(n) is None and n not in self.absent]
        if unknown:
            raise ValueError(f"unknown series {', '.join(unknown)}; known: {', '.join(self.names)}")
        if isinstance(self.columns, _LazyColumns):
            self.columns.prefetch(names)
        if not 1 <= width <= MAX_WIDTH:
            raise ValueError(f"width must be 1..{MAX_WIDTH} buckets, got {width}")
        lo = float(self.t[0]) if t0 is None else float(t0)
        hi = float(self.t[-1]) if t1 is None else float(t1)
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise ValueError(f"the window must have t1 > t0, got t0={lo:g}, t1={hi:g}")
        absent = {n: self.absent[n] for n in names if n in self.absent}
        groups: dict[str, list[str]] = {}
        for n in names:
            if (base := self.base_of(n)) is not None:
                groups.setdefault(base, []).append(n)
        if len(groups) <= 1:
            base_t, cols_of = self._base(next(iter(groups), STATES_BASE))
            a, b = int(np.searchsorted(base_t, lo, side="left")), int(np.searchsorted(base_t, hi, side="right"))
            t = base_t[a:b]
            chosen = groups.get(next(iter(groups), STATES_BASE), [])
            if t.size <= width:
                cols = {n: {"min": _listed(cols_of[n][a:b]), "max": _listed(cols_of[n][a:b])} for n in chosen}
                return {"t0": lo, "t1": hi, "t": t.tolist(), "columns": cols, "absent": absent}
            bucket = np.minimum(((t - lo) / (hi - lo) * width).astype(np.int64), width - 1)
            starts = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1]])  # the first sample of each bucket
            cols = {}
            for n in chosen:
                y = cols_of[n][a:b]
                cols[n] = {"min": _listed(np.fmin.reduceat(y, starts)), "max": _listed(np.fmax.reduceat(y, starts))}
            return {"t0": lo, "t1": hi, "t": t[starts].tolist(), "columns": cols, "absent": absent}
        return {"t0": lo, "t1": hi, **self._mixed(groups, lo, hi, width), "absent": absent}

    def _mixed(self, groups: dict[str, list[str]], lo: float, hi: float, width: int) -> dict[str, Any]:
        """Names of several time bases on one ``t`` (module docstring)."""
        spans = {}
        for base in groups:
            base_t, _ = self._base(base)
            spans[base] = (int(np.searchsorted(base_t, lo, side="left")),
                           int(np.searchsorted(base_t, hi, side="right")))
        if sum(b - a for a, b in spans.values()) <= width:  # raw: the union of their sample times
            t = np.unique(np.concatenate([self._base(base)[0][a:b] for base, (a, b) in spans.items()]))
            cols: dict[str, dict[str, list[float | None]]] = {}
            for base, (a, b) in spans.items():
                base_t, cols_of = self._base(base)
                at = np.searchsorted(t, base_t[a:b])
                for n in groups[base]:
                    y = np.full(t.size, np.nan)
                    y[at] = cols_of[n][a:b]
                    cols[n] = {"min": _listed(y), "max": _listed(y)}
            return {"t": t.tolist(), "columns": cols}
        first = np.full(width, np.inf)  # each bucket's earliest sample time, over every base
        lows: dict[str, FloatArray] = {}
        highs: dict[str, FloatArray] = {}
        for base, (a, b) in spans.items():
            base_t, cols_of = self._base(base)
            t = base_t[a:b]
            if t.size == 0:
                for n in groups[base]:
                    lows[n] = highs[n] = np.full(width, np.nan)
                continue
            bucket = np.minimum(((t - lo) / (hi - lo) * width).astype(np.int64), width - 1)
            starts = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1]])
            where = bucket[starts]
            np.minimum.at(first, where, t[starts])
            for n in groups[base]:
                y = cols_of[n][a:b]
                lows[n], highs[n] = np.full(width, np.nan), np.full(width, np.nan)
                lows[n][where] = np.fmin.reduceat(y, starts)
                highs[n][where] = np.fmax.reduceat(y, starts)
        used = np.isfinite(first)
        return {"t": first[used].tolist(),
                "columns": {n: {"min": _listed(lows[n][used]), "max": _listed(highs[n][used])} for n in lows}}


class SeriesCache:
    """The series of the flights (and runs) last asked for (``keep`` of them), loaded once each: a plot
    request reads no Parquet while its flight is open, and plots overlaying a few runs read each once.
    Thread-safe."""

    def __init__(self, library: FlightLibrary, keep: int = 4) -> None:
        self.library = library
        self.keep = keep
        self._loaded: OrderedDict[tuple[int, str, int], FlightSeries] = OrderedDict()
        self._lock = threading.Lock()
        self._derive_lock = threading.Lock()  # one derivation of missing tables at a time

    def get(self, flight_id: int, run: int = 0) -> FlightSeries:
        """The series of flight ``flight_id``'s run ``run`` (0: the import's analysis; FlightNotFound,
        RunNotFound when the library has no such flight or run, or the run failed and has none)."""
        flight = self.library.get(flight_id)
        if run != 0 and self.library.get_run(flight_id, run).state != "done":
            raise RunNotFound(flight_id, run)
        key = (flight.id, flight.sha256, run)  # (run ids are never reused: a deleted run's entry is not found)
        with self._lock:
            if key in self._loaded:
                self._loaded.move_to_end(key)
                return self._loaded[key]
        folder = self.library.run_dir(flight_id, run)
        why = None
        if not RunTables.of(folder).has("gps"):  # kept before the derived tables: derive them now, once
            with self._derive_lock:
                why = derive_missing(self.library, flight_id, run)
        series = FlightSeries.load(folder / "states.parquet")
        if why is not None:
            series = dataclasses.replace(series, absent={name: why for name in series.absent})
        with self._lock:
            self._loaded[key] = series
            while len(self._loaded) > self.keep:
                self._loaded.popitem(last=False)
        return series


__all__ = ["DERIVED_NAMES", "MAX_WIDTH", "STATES_BASE", "FlightSeries", "SeriesCache", "derive", "derive_innovations",
           "derive_truth"]
