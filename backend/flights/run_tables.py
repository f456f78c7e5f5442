"""Where a run's tables are: its own folder, or - for what does not depend on its settings - the flight's.

    tables = RunTables.of(library.run_dir(7, 12))
    tables.path("gps")                                  # series/flight_id=7/gps.parquet (the flight's, shared)
    tables.read_states(["t", "qw", "onboard_qw"])       # its own t and qw, the flight's onboard_qw

A re-estimation changes our estimate, not the log's: the onboard estimate and the truth sampled at our times, and
the GPS fixes placed about the origin (the first fix), are the same for every run whose times are the import's
(its alignment window the same) and whose references are not placed by our track (a local-only source:
:meth:`backend.analysis.References.reusable`). Such a run keeps only its own columns and tables; ``shared.json``
in its folder names the rest, which are read from the flight's folder (run 0's, its parent):
``{"tables": ["gps", "truth"], "states_columns": ["onboard_qw", ...]}`` - derived tables
(:mod:`backend.flights.derived`) whose file is the flight's, and ``states.parquet`` columns that are the
flight's ``states.parquet``'s (the same rows: the same times). A folder without ``shared.json`` (run 0, a run
kept before it existed, a run whose times differ) holds all of its tables itself.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.flights.derived import TABLES
from backend.tables import write_json

SHARED_NAME = "shared.json"  # in a run's folder: what it reads from the flight's


class SharedError(ValueError):
    """A ``shared.json`` that names what the flight's folder does not hold (or is not one)."""


@dataclass(frozen=True, slots=True)
class RunTables:
    """A run's tables (module docstring): folder: the run's; tables, states_columns: those that are the
    flight's (in ``folder.parent``)."""

    folder: Path
    tables: frozenset[str] = frozenset()
    states_columns: tuple[str, ...] = ()

    @classmethod
    def of(cls, folder: Path) -> RunTables:
        """The tables of the run kept in ``folder`` (its ``shared.json`` read; SharedError for one that is not
        valid)."""
        folder = Path(folder)
        path = folder / SHARED_NAME
        if not path.is_file():
            return cls(folder)
        try:
            shared = json.loads(path.read_text())
            tables, columns = shared["tables"], shared["states_columns"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise SharedError(f"{path}: not a list of shared tables and columns ({exc})") from exc
        check_shared(tables, columns)
        return cls(folder, frozenset(tables), tuple(columns))

    @property
    def flight_folder(self) -> Path:
        """The flight's folder (run 0's), where the shared tables and columns are."""
        return self.folder.parent

    def path(self, table: str) -> Path:
        """The Parquet file of ``table`` (``states`` or a derived table's name) this run reads: its own or the
        flight's."""
        return (self.flight_folder if table in self.tables else self.folder) / f"{table}.parquet"

    def has(self, table: str) -> bool:
        """Whether this run has ``table`` (its own or the flight's file exists)."""
        return self.path(table).is_file()

    def present(self) -> set[str]:
        """The derived tables (``TABLES``) this run has."""
        return {name for name in TABLES if self.has(name)}

    def read_states(self, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """``columns`` of the run's states table (all when None: its own and the shared ones) as arrays, each
        from the file that holds it."""
        import pyarrow.parquet as pq  # (imported here: only the review reads Parquet)

        shared = set(self.states_columns)
        own = None if columns is None else [c for c in columns if c not in shared]  # (None: all of its own)
        theirs = list(self.states_columns) if columns is None else [c for c in columns if c in shared]
        out: dict[str, np.ndarray] = {}
        for path, names in ((self.folder / "states.parquet", own), (self.flight_folder / "states.parquet", theirs)):
            if names == []:
                continue
            table = pq.read_table(path, columns=names)
            out.update({n: table.column(n).to_numpy(zero_copy_only=False) for n in table.column_names})
        return out if columns is None else {n: out[n] for n in columns}


def check_shared(tables: Sequence[str], columns: Sequence[str]) -> None:
    """SharedError unless ``tables`` are derived tables' names and ``columns`` plain names (no path in either)."""
    if not (isinstance(tables, list | tuple) and all(t in TABLES for t in tables)):
        raise SharedError(f"shared tables must be some of {', '.join(TABLES)}, not {tables!r}")
    if not (isinstance(columns, list | tuple) and all(isinstance(c, str) and c.isidentifier() for c in columns)):
        raise SharedError(f"shared states columns must be column names, not {columns!r}")


def write_shared(folder: Path, tables: Sequence[str], columns: Sequence[str]) -> None:
    """Write ``shared.json`` into a run's ``folder``: ``tables`` and ``columns`` are the flight's (SharedError for
    names that are not tables or columns)."""
    check_shared(list(tables), list(columns))
    write_json(Path(folder) / SHARED_NAME, {"tables": sorted(tables), "states_columns": list(columns)})


__all__ = ["SHARED_NAME", "RunTables", "SharedError", "check_shared", "write_shared"]
