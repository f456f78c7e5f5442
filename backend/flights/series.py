"""A flight's series for plots: named columns derived from its states table, decimated for a plot's width.

    series = FlightSeries.load(library.series_dir(7) / "states.parquet")
    series.window(("roll", "onboard_roll"), t0=100.0, t1=400.0, width=800)
    # {"t0": 100.0, "t1": 400.0, "t": [...800 bucket starts...], "columns": {"roll": {"min": [...], "max": [...]}, ...}}

Names (units; frames as in ``wingbeat analyze``'s states: NED metres about the first GPS fix, body FRD):
``roll``, ``pitch``, ``yaw`` in degrees (ZYX Euler of q, body -> NED; yaw unwrapped: continuous, never a
+-180 jump drawn as a spike), ``alt`` m (-pos_d, up), ``pos_n``, ``pos_e`` m, ``vel_n``, ``vel_e``, ``vel_d``
m/s, each also prefixed ``onboard_`` for the vehicle's estimate, and ``attitude_error`` degrees (the angle
of the rotation between ours and onboard). NaN where a value is absent.

Decimation (min/max per pixel column, as plotting tools do for long signals): the window [t0, t1] is cut into
``width`` equal buckets; each bucket gives the minimum and the maximum of each column's finite samples in it
(None where it holds none), so that a one-hour 200 Hz flight draws the same envelope as the raw signal with
``width`` points per line. Windows holding at most ``width`` samples are sent raw (min = max).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from backend.flights.library import FlightLibrary, RunNotFound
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


def _listed(x: FloatArray) -> list[float | None]:
    return [None if not np.isfinite(v) else float(v) for v in x.tolist()]


@dataclass(frozen=True)
class FlightSeries:
    """A flight's plot columns over its time ``t`` (s, the log's own time base, increasing)."""

    t: FloatArray
    columns: dict[str, FloatArray]

    @classmethod
    def load(cls, states_parquet: Path) -> FlightSeries:
        """Read a flight's ``states.parquet`` and derive its plot columns."""
        import pyarrow.parquet as pq  # (imported here: only the review reads Parquet)

        table = pq.read_table(states_parquet)
        states = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names
                  if name != "height_source"}
        return cls(np.asarray(states["t"], dtype=float), derive(states))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.columns)

    def window(self, names: Sequence[str], t0: float | None = None, t1: float | None = None,
               width: int = 1000) -> dict[str, Any]:
        """``names`` over [t0, t1] (s; default the whole flight) decimated to ``width`` buckets (module
        docstring), JSON-ready. Raises ValueError naming an unknown column or a bad window."""
        unknown = [n for n in names if n not in self.columns]
        if unknown:
            raise ValueError(f"unknown series {', '.join(unknown)}; known: {', '.join(self.names)}")
        if not 1 <= width <= MAX_WIDTH:
            raise ValueError(f"width must be 1..{MAX_WIDTH} buckets, got {width}")
        lo = float(self.t[0]) if t0 is None else float(t0)
        hi = float(self.t[-1]) if t1 is None else float(t1)
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise ValueError(f"the window must have t1 > t0, got t0={lo:g}, t1={hi:g}")
        a, b = int(np.searchsorted(self.t, lo, side="left")), int(np.searchsorted(self.t, hi, side="right"))
        t = self.t[a:b]
        if t.size <= width:
            cols = {n: {"min": _listed(self.columns[n][a:b]), "max": _listed(self.columns[n][a:b])} for n in names}
            return {"t0": lo, "t1": hi, "t": t.tolist(), "columns": cols}
        bucket = np.minimum(((t - lo) / (hi - lo) * width).astype(np.int64), width - 1)
        starts = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1]])  # the first sample of each bucket
        cols = {}
        for n in names:
            y = self.columns[n][a:b]
            cols[n] = {"min": _listed(np.fmin.reduceat(y, starts)), "max": _listed(np.fmax.reduceat(y, starts))}
        return {"t0": lo, "t1": hi, "t": t[starts].tolist(), "columns": cols}


class SeriesCache:
    """The series of the flights (and runs) last asked for (``keep`` of them), loaded once each: a plot
    request reads no Parquet while its flight is open, and plots overlaying a few runs read each once.
    Thread-safe."""

    def __init__(self, library: FlightLibrary, keep: int = 4) -> None:
        self.library = library
        self.keep = keep
        self._loaded: OrderedDict[tuple[int, str, int], FlightSeries] = OrderedDict()
        self._lock = threading.Lock()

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
        series = FlightSeries.load(self.library.run_dir(flight_id, run) / "states.parquet")
        with self._lock:
            self._loaded[key] = series
            while len(self._loaded) > self.keep:
                self._loaded.popitem(last=False)
        return series


__all__ = ["MAX_WIDTH", "FlightSeries", "SeriesCache", "derive"]
