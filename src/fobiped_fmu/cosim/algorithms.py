"""The master's algorithms as objects sharing one step order (semantics: fobiped_fmu.cosim.master).

An algorithm turns the components (sampled ones in ``System.step_order()``, then integrating
ones) into a :class:`StepPlan`: the FMI calls of one (sub-)step from t of size h, in order, split
at the point where the row of t is recorded. The same plan function, given no integrating
blocks, is the last row's evaluation at the stop time (sampled blocks evaluated at t_N, nothing
integrated), so the step order is written once per algorithm:

* :class:`GaussSeidel`: sampled blocks in order: set inputs, doStep, get outputs (they feed the
  next one); then integrating blocks: set inputs (all at t_k), doStep; record; get the integrating
  outputs (at t_{k+1}).
* :class:`Jacobi`: every block sets its inputs (all at t_k), then every block steps; get the
  sampled outputs; record; get the integrating outputs.
* :class:`EventSync`: the Gauss-Seidel plan, with rollback and split at an event
  (:meth:`EventSync.macro`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

from fobiped_fmu import algorithm as names   # the algorithms' names (names.Algorithm), defined once
from fobiped_fmu.cosim.adapter import Block
from fobiped_fmu.cosim.compiled import compile_plan


@dataclass
class StepPlan:
    """One (sub-)step as two lists of FMI-call functions ``f(t, h)``: before and after the row."""

    before: list[Callable]
    after: list[Callable]

    def run(self, t: float, h: float, record_row=None) -> None:
        for op in self.before:
            op(t, h)
        if record_row is not None:
            record_row()
        for op in self.after:
            op(t, h)


class Algorithm:
    """Base: ``plan(sampled, integrating)`` orders the calls; ``macro`` runs macro step k; ``name``
    is the fobiped_fmu.algorithm.Algorithm it steps."""

    name: names.Algorithm

    def plan(self, sampled: Sequence[Block], integrating: Sequence[Block]) -> StepPlan:
        raise NotImplementedError

    def bind(self, master, sampled: Sequence[Block], integrating: Sequence[Block], compiled: bool = True) -> None:
        """The two plans; with ``compiled``, run in C where they can be (fobiped_fmu.cosim.compiled:
        the same calls in the same order; both plans or neither, they share the blocks' state)."""
        self.master = master
        self.step_plan = self.plan(sampled, integrating)
        self.last_plan = self.plan(sampled, [])  # the row at the stop time (see the module docstring)
        self.compiled = False
        if compiled:
            step_c, last_c = compile_plan(self.step_plan), compile_plan(self.last_plan)
            if step_c is not None and last_c is not None:
                self.step_plan, self.last_plan, self.compiled = step_c, last_c, True

    def step(self, t: float, h: float, record_row) -> None:
        """One (sub-)step from t of size h; record_row() at the point of the row of t (or None)."""
        self.master.refresh_external(t)
        self.step_plan.run(t, h, record_row)

    def macro(self, k: int, record_row) -> None:
        m = self.master
        self.step(m.t0 + k * m.h, m.h, record_row)


def _ops(blocks: Sequence[Block], what: str) -> list[Callable]:
    out: list[Callable] = []
    for b in blocks:
        if what == "set":
            out += b.set_ops
        elif what == "step":
            out.append(b.step_op())
        else:
            out += b.get_ops
    return out


class GaussSeidel(Algorithm):
    name = names.Algorithm.GAUSS_SEIDEL

    def plan(self, sampled, integrating):
        before: list[Callable] = []
        for b in sampled:
            before += _ops([b], "set") + _ops([b], "step") + _ops([b], "get")
        for b in integrating:
            before += _ops([b], "set") + _ops([b], "step")
        return StepPlan(before, _ops(integrating, "get"))


class Jacobi(Algorithm):
    name = names.Algorithm.JACOBI

    def plan(self, sampled, integrating):
        blocks = list(sampled) + list(integrating)
        return StepPlan(_ops(blocks, "set") + _ops(blocks, "step") + _ops(sampled, "get"),
                        _ops(integrating, "get"))


class EventSync(GaussSeidel):
    """Gauss-Seidel with rollback to the event instant (see fobiped_fmu.cosim.master).

    Uses the master's public checkpoint API only: ``keep_checkpoint``/``rewind``/``drop_checkpoint``
    (the rolling checkpoint), ``snapshot``/``rollback``/``free_snapshot`` (the state at t* of a
    split) and ``event_counters``/``event_instant`` (the watched event outputs).
    """

    name = names.Algorithm.EVENT_SYNC

    def macro(self, k: int, record_row) -> None:
        m = self.master
        m.keep_checkpoint(k)  # at t_k (m.k == k)
        t_a = m.time_at(k)
        t_b = m.time_at(k + 1)
        h_a = m.h
        tol = m.event_tolerance
        splits = 0
        sub = None  # snapshot at the start of a later sub-step (t* of the previous split)
        try:
            while True:
                before = m.event_counters()
                self.step(t_a, h_a, record_row if sub is None else None)
                t_star = m.event_instant(before)
                if not (math.isfinite(t_star) and t_a + tol < t_star < t_b - tol) or splits >= m.max_event_splits:
                    if math.isfinite(t_star) and not (m.event_times and abs(m.event_times[-1] - t_star) <= tol):
                        m.event_times.append(t_star)
                    break
                if sub is None:  # back to t_k: the checkpoint, then its steps up to k again
                    m.rewind(k)
                else:
                    m.rollback(sub)
                    m.free_snapshot(sub)
                    sub = None
                self.step(t_a, t_star - t_a, record_row if splits == 0 else None)
                m.event_times.append(t_star)
                splits += 1
                t_a = t_star
                h_a = t_b - t_star
                sub = m.snapshot()
        finally:
            if sub is not None:
                m.free_snapshot(sub)
        if splits:
            m.drop_checkpoint()  # the next step saves afresh: a replay never crosses a split


#: fobiped_fmu.algorithm.Algorithm -> the class that steps it
ALGORITHMS: dict = {a.name: a for a in (Jacobi, GaussSeidel, EventSync)}
