"""The master algorithms, named once (a foundation module: the scenario layer, the master and the
command line all read it; it imports nothing of the package).

    Algorithm.JACOBI | Algorithm.GAUSS_SEIDEL | Algorithm.EVENT_SYNC   (str values: the file/CLI names)
    ALGORITHMS                     their names, ("jacobi", "gauss-seidel", "event-sync")
    as_algorithm(value, error)     the Algorithm of a name, or ``error`` naming the value and the choices
"""

from __future__ import annotations

from enum import Enum


class Algorithm(str, Enum):
    """How a master steps the blocks (docs/architecture.md, discrete-time semantics)."""

    JACOBI = "jacobi"                # every block reads the others' outputs of the previous point
    GAUSS_SEIDEL = "gauss-seidel"    # the sampled blocks in feedthrough order, then the integrating ones
    EVENT_SYNC = "event-sync"        # Gauss-Seidel, with steps cut at the plant's impacts

    def __str__(self) -> str:
        return self.value


ALGORITHMS: tuple[str, ...] = tuple(a.value for a in Algorithm)


def as_algorithm(value, error: type[Exception] = ValueError) -> Algorithm:
    """``value`` (an Algorithm or its name) as an Algorithm; ``error`` naming it and the choices."""
    try:
        return Algorithm(value)
    except ValueError:
        raise error(f"algorithm = {value!r} is not one of {ALGORITHMS}") from None


__all__ = ["Algorithm", "ALGORITHMS", "as_algorithm"]
