"""Preallocated recording of a fixed-step run: the master's and an in-process loop's recorder.

    rec = Recorder(rows)                                  # rows: the run's number of rows
    q = rec.add(["plant.q[1]", "plant.q[2]"], "Real")     # a (rows, 2) block of columns
    n = rec.add(["plant.impact_count"], "Integer")
    ...
    rec.time[row] = t; q[row] = core.outputs["q"]; n[row] = core.outputs["impact_count"]
    ...                                                   # (or rec.record(row, t, {"plant.q[1]": ...}))
    rec.truncate(rows_done)                               # a run that stopped early
    rec.columns                                           # {name: 1-D array}, in the order added

Each :meth:`add` call allocates one 2-D block (rows x columns) of the kind's storage type
(Real: float64; Integer and Boolean: int32, the master's value-store types, so that the master
fills a row with one ``store.take(index, out=block[row])``); :attr:`columns` hands out contiguous
1-D columns of the recorded rows, Real as float64, Integer as int64 and Boolean as bool. A row
may be written more than once (the master's event-sync rollback rewrites it): the last write
counts.
"""

from __future__ import annotations

from typing import Iterable, Mapping

import numpy as np

#: storage type of a block and type of the columns handed out, per kind
STORAGE = {"Real": np.float64, "Integer": np.int32, "Boolean": np.int32}
COLUMN = {"Real": np.float64, "Integer": np.int64, "Boolean": bool}


class Recorder:
    """Preallocated columns of ``rows`` rows (see the module docstring)."""

    def __init__(self, rows: int):
        if not (isinstance(rows, (int, np.integer)) and rows >= 1):
            raise ValueError(f"Recorder: rows = {rows!r} must be an integer >= 1")
        self.rows = int(rows)
        self.time = np.zeros(self.rows)
        self._blocks: list[tuple[list[str], str, np.ndarray]] = []
        self._where: dict[str, tuple[np.ndarray, int]] = {}  # name -> (block, column)
        self._done = self.rows

    def add(self, names: Iterable[str], kind: str = "Real") -> np.ndarray:
        """A block of columns ``names`` of ``kind`` ("Real", "Integer", "Boolean"): (rows, len(names))."""
        names = list(names)
        if kind not in STORAGE:
            raise ValueError(f"Recorder.add: kind = {kind!r} is not one of {tuple(STORAGE)}")
        dup = [n for n in names if n in self._where] + [n for i, n in enumerate(names) if n in names[:i]]
        if dup:
            raise ValueError(f"Recorder.add: column(s) {sorted(set(dup))} added twice")
        block = np.zeros((self.rows, len(names)), dtype=STORAGE[kind])
        self._blocks.append((names, kind, block))
        for j, n in enumerate(names):
            self._where[n] = (block, j)
        return block

    def record(self, row: int, t: float, values: Mapping[str, float] | None = None) -> None:
        """Row ``row`` at time t; ``values`` by column name (the slow, convenient form)."""
        self.time[row] = t
        if values:
            where = self._where
            for name, v in values.items():
                block, j = where[name]
                block[row, j] = v

    def truncate(self, rows: int) -> None:
        """Keep the first ``rows`` rows only (a run that ended early)."""
        if not (0 <= rows <= self.rows):
            raise ValueError(f"Recorder.truncate: rows = {rows!r} outside 0..{self.rows}")
        self._done = int(rows)
        self.time = self.time[:rows]

    @property
    def names(self) -> list[str]:
        return [n for names, _, _ in self._blocks for n in names]

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """{name: contiguous 1-D column of the recorded rows}, in the order the columns were added."""
        out = {}
        r = self._done
        for names, kind, block in self._blocks:
            typed = block[:r].astype(COLUMN[kind])  # a copy: later writes do not reach it
            for j, n in enumerate(names):
                out[n] = np.ascontiguousarray(typed[:, j])
        return out
