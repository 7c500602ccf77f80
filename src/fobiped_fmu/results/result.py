"""Result of a closed-loop run, shared by the co-simulation master and the monolithic reference loop.

No fmpy, no pythonfmu: only numpy. Column names are ``<instance>.<variable>`` with FMI structured
names (``plant.q[1]``); ``time`` is kept separately and written first by :meth:`Result.to_csv`.
"""

from __future__ import annotations

import csv
import difflib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class Result:
    """Recorded signals of one run.

    time: (N,) communication points t0 + k*h of the recorded rows (s).
    columns: ``<instance>.<variable>`` -> (N,) array (float for Real, int for Integer, bool for
        Boolean), in recording order.
    summary: free-form figures of the run (metrics, event times, ...), JSON-serialisable.
    scenario: the Scenario object (or name) the run came from, if any.
    wall_time_s: wall-clock time of the stepping loop (s), excluding FMU loading.
    algorithm: "jacobi" | "gauss-seidel" | "event-sync" | "reference" (monolithic loop).
    steps: number of macro steps taken.
    """

    time: np.ndarray
    columns: dict[str, np.ndarray]
    summary: dict[str, Any] = field(default_factory=dict)
    scenario: Any = None
    wall_time_s: float = 0.0
    algorithm: str = ""
    steps: int = 0

    def __post_init__(self):
        self.time = np.asarray(self.time, dtype=float)
        for name, col in self.columns.items():
            if len(col) != len(self.time):
                raise ValueError(f"Result column {name!r} has {len(col)} rows, time has {len(self.time)}")

    def column(self, name: str) -> np.ndarray:
        """The column ``name``; KeyError with the closest names when it does not exist."""
        if name == "time":
            return self.time
        try:
            return self.columns[name]
        except KeyError:
            close = difflib.get_close_matches(name, list(self.columns), n=5, cutoff=0.5)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise KeyError(f"no column {name!r} in the result{hint}") from None

    def __len__(self) -> int:
        return len(self.time)

    def to_csv(self, path: str | Path) -> Path:
        """Write ``time`` then every column, one row per recorded point; returns the path.

        Reals are written with repr() precision (round-trip exact), integers and booleans as ints.
        """
        path = Path(path)
        names = list(self.columns)
        cols = [self.time] + [self.columns[n] for n in names]
        converters = []
        for col in cols:
            if col.dtype.kind == "f":
                converters.append(lambda v: repr(float(v)) if math.isfinite(v) else str(float(v)))
            else:
                converters.append(lambda v: str(int(v)))
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["time"] + names)
            for i in range(len(self.time)):
                writer.writerow([conv(col[i]) for conv, col in zip(converters, cols)])
        return path
