"""The co-simulation master (fmpy): Jacobi, Gauss-Seidel and event-synchronised fixed-step algorithms.

Time is counted in integer steps: the k-th communication point is t_k = t0 + k*h, never accumulated.
Every FMU is stepped with the macro step h itself (doStep(t_k, h)), except the sub-steps of the
event-synchronised mode, which end exactly at t* and at t_{k+1} = t0 + (k+1)*h.

Semantics (docs/architecture.md, "Discrete-time semantics"):

* ``"gauss-seidel"``: the sampled components (direct feedthrough), in the order of
  ``System.step_order()``, each get their inputs from the latest outputs and step; then the
  integrating components get their inputs (all values at t_k, since no integrating output has
  been refreshed yet) and step; only then are the integrating outputs (at t_{k+1}) read.
  With the project's blocks this is gait -> fopid -> fsmc -> estimator -> plant.
* ``"jacobi"``: every component gets its inputs from the outputs at t_k, then every one steps.
  A sampled component therefore sees other sampled components' outputs one step late.
* ``"event-sync"``: Gauss-Seidel, and if an event output (default: every Integer output named
  ``impact_count``) changed during the step, every FMU is rolled back to t_a (FMU states saved
  before the step), stepped to the event instant t* (the ``last_impact_time`` output of the
  component whose counter changed; the earliest if several) and then from t* to t_{k+1}, each
  sub-step in the Gauss-Seidel order; a further event in the remainder is split the same way.
  No split when t* is not finite or within ``event_tolerance`` (1e-12 s) of either end.
  The state at t_a is not saved before every step: the master keeps a checkpoint (all FMU states
  and the value store) at most ``checkpoint_every`` macro steps old, and on an event restores it
  and replays the steps from it to t_a (the same deterministic calls, so the same state bit for
  bit; ``checkpoint_every=1`` saves before every step). A new checkpoint is taken after every
  split step, so a replay never crosses a split.

Recording: row k holds every signal *at t_k*: integrating outputs at t_k and the sampled
outputs computed from the samples at t_k (held over [t_k, t_k + h)); external inputs as applied at
t_k (recorded under their target's name, e.g. ``plant.d_ext[1]``). The last row, at the stop time
t_N, is made as in the reference loop: the sampled blocks are evaluated at t_N (their FMU states
saved and restored around it), the integrating ones are not stepped.

Hot loop: one fmi2SetReal/Integer/Boolean call per component and type, one doStep, one Get call
per type, made on the FMU's ctypes functions with value-reference arrays and numpy buffers built
once; Integer/Boolean inputs are sent only when their store has changed since they were last sent
(FMU inputs keep their values; after an FMU state is set, everything is sent again). Values live in one numpy store per type; connections are index arrays into it.
Where a C compiler is found, an algorithm's plan of these calls (and the recorder's row) runs in
C, one ctypes call per step (:mod:`.compiled`; the same calls, the same results; ``plan_kind``
says which ran); otherwise, or with ``FOBIPED_COMPILED_PLAN=0``, the Python closures do.

Layout (one module per idea): :mod:`.adapter` (the slave-adapter protocol, the transfer plan of
one FMU and the one error choke point, FmuStepError), :mod:`.algorithms` (Jacobi, Gauss-Seidel,
event-sync: the step order written once), :mod:`.recorder` (preallocated columns, also used by
in-process loops); this module sets the system up, initialises it and runs it.
"""

from __future__ import annotations

import ctypes
import math
import os
import shutil
import tempfile
import time as _time
from collections import deque
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

from fobiped_fmu.algorithm import ALGORITHMS, Algorithm, as_algorithm
from fobiped_fmu.cosim import interrupts
from fobiped_fmu.errors import ParameterError, SystemError_
from fobiped_fmu.cosim.adapter import NP_TYPES as _NP_TYPES
from fobiped_fmu.cosim.adapter import TYPES, Block, FmuStepError, open_slave
from fobiped_fmu.cosim.algorithms import ALGORITHMS as _ALGORITHM_CLASSES
from fobiped_fmu.results.recorder import Recorder
from fobiped_fmu.results.result import Result
from fobiped_fmu.cosim.system import System, suggest, split_name


__all__ = ["Master", "Checkpoint", "FmuStepError", "ALGORITHMS"]


@dataclass
class Checkpoint:
    """A point the master can roll back to (:meth:`Master.snapshot`): every FMU's state, the value
    store (every output and external input) and the communication-point index ``k`` (the clock:
    t = t0 + k*h). The recorder is not part of it: a run's row index moves only when a macro step
    is complete, and a row written again after a rollback overwrites itself."""

    states: dict
    store: dict
    k: int


#: every master's FMI callbacks and logger, kept for the life of the process (see
#: Master._make_callbacks: fmpy's logger proxy may call the last one registered at any time)
_KEPT_CALLBACKS: list = []


class Master:
    """Run a :class:`System` with a fixed macro step.

    Master(system, step, t0=0.0, algorithm="gauss-seidel", event_outputs=None,
           event_time_variable="last_impact_time", event_tolerance=1e-12, max_event_splits=8,
           checkpoint_every=50)

    event_outputs: ``"<instance>.<variable>"`` Integer outputs watched in "event-sync" mode;
        default every Integer output named ``impact_count``. The event time is read from
        ``<instance>.<event_time_variable>``.
    checkpoint_every: "event-sync" only: how many macro steps a rollback checkpoint may be old (see
        the module docstring; 1 = save every FMU's state before every step).

    Use as a context manager (or call close()) to free the FMU instances and unpacked files.
    ``run(stop_time, record=None, record_every=1, progress=False) -> Result``.
    """

    def __init__(self, system: System, step: float, t0: float = 0.0, algorithm: str | Algorithm = Algorithm.GAUSS_SEIDEL,
                 event_outputs: Sequence[str] | None = None, event_time_variable: str = "last_impact_time",
                 event_tolerance: float = 1e-12, max_event_splits: int = 8, log_capacity: int = 200,
                 checkpoint_every: int = 50):
        algorithm = as_algorithm(algorithm, ParameterError)   # the master's own boundary (a name or an Algorithm)
        if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0):
            raise ParameterError(f"step = {step!r} must be a finite number > 0")
        if not (isinstance(t0, (int, float)) and math.isfinite(t0)):
            raise ParameterError(f"t0 = {t0!r} is not a finite number")
        self.system = system
        self.h = float(step)
        self.t0 = float(t0)
        self.algorithm = algorithm
        self.event_tolerance = float(event_tolerance)
        self.max_event_splits = int(max_event_splits)
        if not (isinstance(checkpoint_every, int) and checkpoint_every >= 1):
            raise ParameterError(f"checkpoint_every = {checkpoint_every!r} must be an integer >= 1")
        self.checkpoint_every = checkpoint_every
        self._checkpoint: Checkpoint | None = None  # event-sync: the rolling rollback point
        self.warnings = system.validate()
        self.order = system.step_order()
        self.k = 0  # current communication point index
        self.event_times: list[float] = []
        self.log: deque = deque(maxlen=log_capacity)  # (instance, status, category, message)
        self._blocks: dict[str, Block] = {}
        self._algo = _ALGORITHM_CLASSES[algorithm]()
        self._tmpdir = tempfile.mkdtemp(prefix="fobiped_cosim_")
        self._closed = False
        self._finished = False
        try:
            self._build(event_outputs, event_time_variable)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ setup
    def _make_callbacks(self):
        """The FMI callbacks of this master's FMUs: their log messages go to ``self.log``.

        fmpy's logger proxy (fmpy.logging.addLoggerProxy) keeps ONE process-wide pointer to the
        last logger registered with it, which every FMU instantiated with fmpy's default callbacks
        then calls too; a logger freed with its master would make the next such message a call
        into freed memory (a segfault, measured). So the callbacks and the logger live as long as
        the process (:data:`_KEPT_CALLBACKS`, a few hundred bytes per master) and the logger holds
        the log only weakly: messages after the master is gone are dropped."""
        import weakref

        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

        log_ref = weakref.ref(self.log)

        def logger(env, instance, status, category, message):
            log = log_ref()
            if log is not None:
                log.append((instance.decode(errors="replace") if instance else "", int(status),
                            category.decode(errors="replace") if category else "",
                            message.decode(errors="replace") if message else ""))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(cb))  # formats the FMU's printf-style messages
        except Exception:  # pragma: no cover - proxy unavailable: messages arrive unformatted
            pass
        _KEPT_CALLBACKS.append((cb, logger))
        self._logger_ref = logger
        return cb

    def _build(self, event_outputs, event_time_variable):
        from fmpy import extract

        system = self.system
        self._callbacks = self._make_callbacks()
        unzipped: dict[str, str] = {}
        # ---- value store layout: every output, every external input, per type
        slots: dict[str, tuple[str, int]] = {}
        counts = {"Real": 0, "Integer": 0, "Boolean": 0}
        for comp in system.components:
            info = system.info(comp.name)
            for var in info.outputs:
                if var.type in counts:
                    slots[f"{comp.name}.{var.name}"] = (var.type, counts[var.type])
                    counts[var.type] += 1
        ext_slots = []
        for ext in system.inputs:
            inst, vname = split_name(ext.target)
            var = system.info(inst).variables[vname]
            slots[ext.target] = (var.type, counts[var.type])
            ext_slots.append((var.type, counts[var.type], ext))
            counts[var.type] += 1
        self._slots = slots
        self._store = {t: np.zeros(max(n, 1), dtype=_NP_TYPES[t]) for t, n in counts.items()}
        self._ext_const = [(self._store[t], i, e.value) for t, i, e in ext_slots if e.is_constant]
        self._ext_funcs = [(self._store[t], i, e.value, e.target) for t, i, e in ext_slots if not e.is_constant]
        source_of = {c.target: c.source for c in system.connections}
        source_of.update({e.target: e.target for e in system.inputs})
        self._source_of = source_of

        for comp in system.components:
            info = system.info(comp.name)
            key = os.fspath(comp.fmu)
            if key not in unzipped:
                unzipped[key] = extract(key, unzipdir=os.path.join(self._tmpdir, f"fmu{len(unzipped)}"))
            slave = open_slave(system, comp.name, info.model_description, unzipped[key], self.log,
                               self._callbacks)
            block = Block(comp.name, slave, info.has_feedthrough, self.log)
            self._blocks[comp.name] = block
            block.lifecycle("setupExperiment", self.t0, startTime=self.t0)
            params, _ = system.expanded_parameters(comp, info)
            block.set_values(info.variables, params, "parameter")
            # inputs: batched per type, gathered from the store; outputs straight into it
            for typ in TYPES:
                ins = [v for v in info.inputs if v.type == typ and f"{comp.name}.{v.name}" in source_of]
                if ins:
                    idx = np.array([slots[source_of[f"{comp.name}.{v.name}"]][1] for v in ins], dtype=np.intp)
                    block.add_inputs(typ, [v.vr for v in ins], self._store[typ], idx)
                outs = [v for v in info.outputs if v.type == typ]
                if outs:
                    block.add_outputs(typ, [v.vr for v in outs], self._store[typ],
                                      slots[f"{comp.name}.{outs[0].name}"][1])
        # ---- event watch list
        self._events: list[tuple[str, int, int, str]] = []  # (store type, slot, time slot, instance)
        if self.algorithm == Algorithm.EVENT_SYNC:
            names = list(event_outputs) if event_outputs is not None else [
                f"{c.name}.{v.name}" for c in system.components for v in system.info(c.name).outputs
                if v.name == "impact_count" and v.type == "Integer"]
            problems = []
            for full in names:
                inst, _ = split_name(full)
                tname = f"{inst}.{event_time_variable}"
                if slots.get(full, ("", 0))[0] not in ("Integer", "Boolean"):
                    problems.append(f"event output {full!r} is not an Integer/Boolean output"
                                    f"{suggest(full, slots)}")
                elif slots.get(tname, ("", 0))[0] != "Real":
                    problems.append(f"event time {tname!r} is not a Real output{suggest(tname, slots)}")
                else:
                    store = "Integer" if slots[full][0] == "Integer" else "Boolean"
                    self._events.append((store, slots[full][1], slots[tname][1], inst))
            for comp in system.components:
                cs = system.info(comp.name).model_description.coSimulation
                if not cs.canGetAndSetFMUstate:
                    problems.append(f"component {comp.name!r} cannot get/set its FMU state "
                                    "(canGetAndSetFMUstate is false), needed by event-sync")
            if not names:
                problems.append("event-sync: no event output (no Integer output named 'impact_count')")
            if problems:
                raise SystemError_("event-sync setup:\n  " + "\n  ".join(problems))
        # ---- initialise, propagating initial values (every algorithm): the integrating blocks'
        # outputs (their initial state), then each sampled block in Gauss-Seidel order gets its
        # inputs and answers with outputs computed from them (initial="calculated"), then exit
        blocks = [self._blocks[name] for name in self.order]
        for b in blocks:
            b.lifecycle("enterInitializationMode", self.t0)
        for b in blocks:
            b.get_outputs(self.t0)
        self.refresh_external(self.t0, constants=True)
        for b in blocks:
            b.set_inputs(self.t0)
            if b.feedthrough:
                b.get_outputs(self.t0)
        for b in blocks:
            b.lifecycle("exitInitializationMode", self.t0)
        for b in blocks:
            b.get_outputs(self.t0)
        self._sampled = [b for b in blocks if b.feedthrough]
        self._integrating = [b for b in blocks if not b.feedthrough]
        self._algo.bind(self, self._sampled, self._integrating)
        #: "c" when the step plan runs in C (fobiped_fmu.cosim.compiled), else "python"
        self.plan_kind = "c" if self._algo.compiled else "python"
        self._forget_sent()

    # ------------------------------------------------------------------ helpers
    def refresh_external(self, t: float, constants: bool = False):
        """Write the external inputs at t into the value store (the constant ones too when asked)."""
        if constants:
            for store, i, value in self._ext_const:
                store[i] = value
        for store, i, f, target in self._ext_funcs:
            try:
                store[i] = f(t)
            except Exception as exc:
                raise SystemError_(f"external input {target}: f({t!r}) failed: {exc}") from exc

    def _forget_sent(self):
        """After FMU states are set (their inputs too): send every discrete input again."""
        for b in self._blocks.values():
            b.forget_sent()

    def time_at(self, k: int) -> float:
        """t_k = t0 + k*h."""
        return self.t0 + k * self.h

    def value(self, name: str) -> Any:
        """Current value of an output, an external input, or a connected input (its source)."""
        full = self._source_of.get(name, name)
        if full not in self._slots:
            raise SystemError_(f"cannot read {name!r}: not an output or a connected/external input"
                               f"{suggest(name, self._slots)}")
        typ, i = self._slots[full]
        v = self._store[typ][i]
        return float(v) if typ == "Real" else (bool(v) if typ == "Boolean" else int(v))

    # ------------------------------------------------------------------ state
    def snapshot(self) -> Checkpoint:
        """Save every FMU's state, the value store and the step index (for restore()/rollback())."""
        states = {}
        t = self.time_at(self.k)
        try:
            for name, b in self._blocks.items():
                states[name] = b.get_state(t)
        except BaseException:
            self._free(states)
            raise
        return Checkpoint(states, {t: s.copy() for t, s in self._store.items()}, self.k)

    def restore(self, snap: Checkpoint) -> None:
        """Roll every FMU and the value store back to a snapshot (which stays valid); the
        event-sync rolling checkpoint is dropped (it may lie after the restored point)."""
        self.drop_checkpoint()
        self.rollback(snap)

    def rollback(self, snap: Checkpoint) -> None:
        """Roll every FMU, the value store and k back to a snapshot (which stays valid); the
        rolling checkpoint is kept (an algorithm's rollback within a macro step)."""
        for name, st in snap.states.items():
            self._blocks[name].set_state(st)
        for t, s in snap.store.items():
            np.copyto(self._store[t], s)
        self.k = snap.k
        self._forget_sent()

    def free_snapshot(self, snap: Checkpoint) -> None:
        """Free the FMU states a snapshot holds (it cannot be restored afterwards)."""
        self._free(snap.states)
        snap.states = {}

    def _free(self, states: dict):
        for name, st in states.items():
            self._blocks[name].free_state(st)

    # ---- the rolling checkpoint of event-sync (module docstring)
    def keep_checkpoint(self, k: int) -> None:
        """At t_k (self.k == k): keep the rolling checkpoint if it is at most checkpoint_every - 1
        macro steps old, else take a new one here."""
        cp = self._checkpoint
        if cp is None or not (0 <= k - cp.k < self.checkpoint_every):
            self.drop_checkpoint()
            self._checkpoint = self.snapshot()

    def rewind(self, k: int) -> None:
        """Back to t_k (k between the rolling checkpoint's index and the current one): the checkpoint
        restored, then its macro steps up to k taken again with the algorithm's plain step (the same
        deterministic calls, so the same state bit for bit; no event handling, nothing recorded)."""
        cp = self._checkpoint
        if cp is None or not cp.k <= k:
            raise ParameterError(f"rewind to k = {k}: no checkpoint at or before it")
        self.rollback(cp)
        for j in range(cp.k, k):
            self._algo.step(self.time_at(j), self.h, None)
        self.k = k

    def drop_checkpoint(self) -> None:
        """Free the rolling checkpoint (the next keep_checkpoint takes a new one)."""
        if self._checkpoint is not None:
            cp, self._checkpoint = self._checkpoint, None
            self.free_snapshot(cp)

    # ---- event outputs (event-sync)
    def event_counters(self) -> tuple:
        """The current values of the watched event outputs (compare with :meth:`event_instant`)."""
        store = self._store
        return tuple(store[typ][islot] for typ, islot, _tslot, _inst in self._events)

    def event_instant(self, before: tuple) -> float:
        """The earliest event time (``event_time_variable``) of the event outputs whose value
        differs from ``before`` (an :meth:`event_counters`); inf when none changed."""
        store = self._store
        real = store["Real"]
        t_star = math.inf
        for (typ, islot, tslot, _inst), c0 in zip(self._events, before):
            if store[typ][islot] != c0:
                t_star = min(t_star, float(real[tslot]))
        return t_star

    # ------------------------------------------------------------------ stepping
    def advance(self, n_steps: int = 1, record_row=None) -> None:
        """Take n macro steps from the current communication point."""
        if self._finished:
            raise ParameterError("this master has finished its run (its FMUs cannot save state)")
        for _ in range(n_steps):
            self._algo.macro(self.k, record_row)
            self.k += 1

    def _last_row(self, t: float, record_row) -> None:
        """The row at the last point t_N: sampled blocks evaluated at t_N, integrating not stepped.

        As in the reference loop: the algorithm's own step order without the integrating blocks
        (algorithms.Algorithm.last_plan). The sampled blocks' states are saved and restored
        around it, so the master can go on stepping; FMUs that cannot save state end the master.
        """
        can_save = all(self.system.info(b.name).model_description.coSimulation.canGetAndSetFMUstate
                       for b in self._sampled)
        snap = None
        if can_save:
            snap = {b.name: b.get_state(t) for b in self._sampled}
            saved = {typ: s.copy() for typ, s in self._store.items()}
        self.refresh_external(t)
        self._algo.last_plan.run(t, self.h, record_row)
        if snap is None:
            self._finished = True
            return
        for b in self._sampled:
            b.set_state(snap[b.name])
            b.free_state(snap[b.name])
        for typ, s in saved.items():
            np.copyto(self._store[typ], s)
        self._forget_sent()

    # ------------------------------------------------------------------ recording / run
    def default_record(self) -> list[str]:
        """Every output of every component, then every external input (by target name)."""
        names = [f"{c.name}.{v.name}" for c in self.system.components
                 for v in self.system.info(c.name).outputs if v.type in _NP_TYPES]
        return names + [e.target for e in self.system.inputs]

    def run(self, stop_time: float, record: Iterable[str] | None = None, record_every: int = 1,
            progress: bool = False, stop_on: Iterable[str] | None = None) -> Result:
        """Step from the current point to stop_time (= t0 + N*h) and return the recorded Result.

        Rows: every record_every-th communication point from the current one, plus the last.
        stop_on: Integer/Boolean outputs that end the run when nonzero after a step (the row of
            that point is recorded, then the run stops); default every Boolean output named
            ``fallen`` (the plant's fall flag). ``summary["stopped_on"]`` names it.
        """
        if self._finished:
            raise ParameterError("this master has finished its run (its FMUs cannot save state): "
                                 "build a new Master")
        n_total = round((stop_time - self.t0) / self.h)
        if not math.isfinite(stop_time) or abs(self.time_at(n_total) - stop_time) > 1e-9 * max(1.0, abs(stop_time)):
            raise ParameterError(f"stop_time = {stop_time!r} is not t0 + N*h (t0 = {self.t0}, h = {self.h})")
        if n_total < self.k:
            raise ParameterError(f"stop_time = {stop_time!r} is before the current time {self.time_at(self.k)!r}")
        if not (isinstance(record_every, int) and record_every >= 1):
            raise ParameterError(f"record_every = {record_every!r} must be an integer >= 1")
        names = self.default_record() if record is None else list(record)
        unknown = [n for n in names if self._source_of.get(n, n) not in self._slots]
        if unknown:
            raise SystemError_("cannot record " + ", ".join(f"{n!r}{suggest(n, self._slots)}" for n in unknown))
        if stop_on is None:
            stop_on = [f"{c.name}.{v.name}" for c in self.system.components
                       for v in self.system.info(c.name).outputs if v.name == "fallen" and v.type == "Boolean"]
        stops = []
        for name in stop_on:
            typ, slot = self._slots.get(name, ("", 0))
            if typ not in ("Integer", "Boolean"):
                raise SystemError_(f"stop_on {name!r} is not an Integer/Boolean output{suggest(name, self._slots)}")
            stops.append((self._store[typ], slot, name))
        k_start = self.k
        ks = list(range(k_start, n_total + 1, record_every))
        if ks[-1] != n_total:
            ks.append(n_total)
        rec = Recorder(len(ks))
        store = self._store
        unique = list(dict.fromkeys(names))
        takes, gathers = [], []
        for typ in TYPES:
            cols = [n for n in unique if self._slots[self._source_of.get(n, n)][0] == typ]
            if cols:
                idx = np.array([self._slots[self._source_of.get(n, n)][1] for n in cols], dtype=np.intp)
                block = rec.add(cols, typ)
                takes.append((store[typ].take, idx, block))
                gathers.append((store[typ], idx, block))
        row = [0]

        def record_row():  # may run twice for one row (event-sync rollback): writes row[0]
            r = row[0]
            for take, idx, block in takes:
                take(idx, out=block[r])

        # a compiled step plan writes the same row itself (fobiped_fmu.cosim.compiled): one C call a step
        attach = getattr(self._algo.step_plan, "attach_record", None)
        if attach is not None:
            attach(record_row, gathers, row)

        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n_total - k_start, unit="step", desc=f"cosim {self.algorithm}")
        tick = max(1, (n_total - k_start) // 100)
        wall0 = _time.perf_counter()
        macro = self._algo.macro
        stopped = None
        try:
            for k in interrupts.steps(range(k_start, n_total), self.time_at, bar):  # Ctrl-C between steps
                if (k - k_start) % record_every == 0:
                    macro(k, record_row)
                    row[0] += 1
                else:
                    macro(k, None)
                self.k = k + 1
                if bar is not None and (k + 1 - k_start) % tick == 0:
                    bar.update(tick)
                for store_, slot, name in stops:
                    if store_[slot]:
                        stopped = name
                if stopped:
                    ks = ks[:row[0]] + [k + 1]
                    break
            self._last_row(self.time_at(self.k), record_row)
        finally:
            if attach is not None:
                self._algo.step_plan.detach_record()
        row[0] += 1
        wall = _time.perf_counter() - wall0
        if bar is not None:
            bar.update(bar.total - bar.n)
            bar.close()
        rec.truncate(len(ks))
        recorded = rec.columns
        columns = {n: recorded[n] for n in names}
        times = np.array([self.time_at(k) for k in ks])
        summary = {"event_times": list(self.event_times)} if self.algorithm == Algorithm.EVENT_SYNC else {}
        if stopped:
            summary["stopped_on"] = stopped
            summary["stop_time"] = self.time_at(self.k)
        return Result(time=times, columns=columns, summary=summary, wall_time_s=wall,
                      algorithm=self.algorithm.value, steps=self.k - k_start)

    # ------------------------------------------------------------------ teardown
    def close(self) -> None:
        """Terminate and free every FMU instance; remove the unpacked FMUs."""
        if self._closed:
            return
        self._closed = True
        try:
            self.drop_checkpoint()
        except Exception:
            pass
        for b in self._blocks.values():
            b.close()
        self._blocks.clear()
        shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> "Master":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
