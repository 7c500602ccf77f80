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
"""

from __future__ import annotations

import ctypes
import math
import os
import shutil
import tempfile
import time as _time
from collections import deque
from typing import Any, Iterable, Sequence

import numpy as np

from ..errors import FobipedError, ParameterError, SystemError_
from .result import Result
from .system import System, VarInfo, _suggest, split_name

ALGORITHMS = ("jacobi", "gauss-seidel", "event-sync")
_C_TYPES = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int}
_NP_TYPES = {"Real": np.float64, "Integer": np.int32, "Boolean": np.int32}
_STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]


class FmuStepError(FobipedError, RuntimeError):
    """An FMU answered a call (doStep, set/get, state handling) with fmi2Discard/Error/Fatal."""


class _Block:
    """One instantiated FMU with its precomputed transfer plan."""

    def __init__(self, name: str, slave: Any, feedthrough: bool):
        self.name = name
        self.slave = slave
        self.handle = slave.component
        self.feedthrough = feedthrough
        dll = slave.dll
        self.do_step = dll.fmi2DoStep
        self.setters = {"Real": dll.fmi2SetReal, "Integer": dll.fmi2SetInteger, "Boolean": dll.fmi2SetBoolean}
        self.getters = {"Real": dll.fmi2GetReal, "Integer": dll.fmi2GetInteger, "Boolean": dll.fmi2GetBoolean}
        # one entry per type, one FMI call each:
        # (setter, vrs, n, gather (store.take or None), index, buf, ptr, type, store if discrete else None)
        self.inputs: list[tuple] = []
        # Integer/Boolean inputs: their type's whole store as last sent (bytes); a discrete input
        # group is sent again only when that store has changed since (cleared when states are set)
        self.sent: dict[str, bytes] = {}
        self.outputs: list[tuple] = []  # (getter, vrs, n, ptr into the store, type)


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

    def __init__(self, system: System, step: float, t0: float = 0.0, algorithm: str = "gauss-seidel",
                 event_outputs: Sequence[str] | None = None, event_time_variable: str = "last_impact_time",
                 event_tolerance: float = 1e-12, max_event_splits: int = 8, log_capacity: int = 200,
                 checkpoint_every: int = 50):
        if algorithm not in ALGORITHMS:
            raise ParameterError(f"algorithm = {algorithm!r} is not one of {ALGORITHMS}")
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
        self._checkpoint: dict | None = None  # event-sync: rollback point (a snapshot())
        self.warnings = system.validate()
        self.order = system.step_order()
        self.k = 0  # current communication point index
        self.event_times: list[float] = []
        self.log: deque = deque(maxlen=log_capacity)  # (instance, status, category, message)
        self._blocks: dict[str, _Block] = {}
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
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

        log = self.log

        def logger(env, instance, status, category, message):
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
        self._logger_ref = logger
        return cb

    def _build(self, event_outputs, event_time_variable):
        from fmpy import extract
        from fmpy.fmi2 import FMU2Slave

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
            md = info.model_description
            # hook: a system may drive a component itself (cosim.me.MeSystem: an FMI 3.0 ME plant)
            make_slave = getattr(system, "make_slave", None)
            slave = make_slave(comp.name, md, unzipped[key], self.log) if make_slave is not None else None
            if slave is None:
                slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped[key],
                                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=comp.name)
            slave.instantiate(callbacks=self._callbacks, loggingOn=True)
            block = _Block(comp.name, slave, info.has_feedthrough)
            self._blocks[comp.name] = block
            self._init_call(block, "setupExperiment", startTime=self.t0)
            params, _ = system.expanded_parameters(comp, info)
            self._set_values(block, info.variables, params, "parameter")
            # inputs: batched per type, gathered from the store
            for typ in ("Real", "Integer", "Boolean"):
                ins = [v for v in info.inputs if v.type == typ and f"{comp.name}.{v.name}" in source_of]
                if ins:
                    store = self._store[typ]
                    idx = np.array([slots[source_of[f"{comp.name}.{v.name}"]][1] for v in ins], dtype=np.intp)
                    vrs = (ctypes.c_uint * len(ins))(*[v.vr for v in ins])
                    if np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
                        # contiguous sources (e.g. plant.q[1..n] -> fsmc.q[1..n]): no gather
                        take, buf = None, None
                        ptr = ctypes.cast(store.ctypes.data + int(idx[0]) * store.itemsize,
                                          ctypes.POINTER(_C_TYPES[typ]))
                    else:
                        buf = np.zeros(len(ins), dtype=_NP_TYPES[typ])
                        take = store.take
                        ptr = buf.ctypes.data_as(ctypes.POINTER(_C_TYPES[typ]))
                    block.inputs.append((block.setters[typ], vrs, len(ins), take, idx, buf, ptr, typ,
                                         None if typ == "Real" else store))
                outs = [v for v in info.outputs if v.type == typ]
                if outs:
                    first = slots[f"{comp.name}.{outs[0].name}"][1]
                    store = self._store[typ]
                    ptr = ctypes.cast(store.ctypes.data + first * store.itemsize, ctypes.POINTER(_C_TYPES[typ]))
                    vrs = (ctypes.c_uint * len(outs))(*[v.vr for v in outs])
                    block.outputs.append((block.getters[typ], vrs, len(outs), ptr, typ))
        # ---- event watch list
        self._events: list[tuple[str, int, int, str]] = []  # (store type, slot, time slot, instance)
        if self.algorithm == "event-sync":
            names = list(event_outputs) if event_outputs is not None else [
                f"{c.name}.{v.name}" for c in system.components for v in system.info(c.name).outputs
                if v.name == "impact_count" and v.type == "Integer"]
            problems = []
            for full in names:
                inst, _ = split_name(full)
                tname = f"{inst}.{event_time_variable}"
                if slots.get(full, ("", 0))[0] not in ("Integer", "Boolean"):
                    problems.append(f"event output {full!r} is not an Integer/Boolean output"
                                    f"{_suggest(full, slots)}")
                elif slots.get(tname, ("", 0))[0] != "Real":
                    problems.append(f"event time {tname!r} is not a Real output{_suggest(tname, slots)}")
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
        for name in self.order:
            self._init_call(self._blocks[name], "enterInitializationMode")
        for name in self.order:
            self._get_outputs(self._blocks[name], self.t0)
        self._refresh_external(self.t0, constants=True)
        for name in self.order:
            b = self._blocks[name]
            self._set_inputs(b, self.t0)
            if b.feedthrough:
                self._get_outputs(b, self.t0)
        for name in self.order:
            self._init_call(self._blocks[name], "exitInitializationMode")
        for name in self.order:
            self._get_outputs(self._blocks[name], self.t0)
        self._sampled = [self._blocks[n] for n in self.order if self._blocks[n].feedthrough]
        self._integrating = [self._blocks[n] for n in self.order if not self._blocks[n].feedthrough]
        self._gs_plan = [(b, True) for b in self._sampled] + [(b, False) for b in self._integrating]
        self._forget_sent()

    def _set_values(self, block: _Block, variables: dict[str, VarInfo], values: dict[str, Any], what: str):
        slave = block.slave
        for name, value in values.items():
            var = variables[name]
            try:
                if var.type == "Real":
                    slave.setReal([var.vr], [float(value)])
                elif var.type == "Integer":
                    slave.setInteger([var.vr], [int(value)])
                elif var.type == "Boolean":
                    slave.setBoolean([var.vr], [bool(value)])
                else:
                    slave.setString([var.vr], [str(value)])
            except Exception as exc:
                raise FmuStepError(f"{block.name}: setting {what} {name} = {value!r} failed: {exc}"
                                   f"{self._messages(block.name)}") from None

    # ------------------------------------------------------------------ helpers
    def _init_call(self, block: _Block, method: str, **kwargs):
        """Call an fmpy FMU2Slave method; fmpy raises on Discard/Error/Fatal: name the block."""
        try:
            getattr(block.slave, method)(**kwargs)
        except Exception as exc:
            raise FmuStepError(f"{block.name}: {method} failed at t = {self.t0!r}: {exc}"
                               f"{self._messages(block.name)}") from None

    def _messages(self, instance: str) -> str:
        msgs = [m for (inst, st, cat, m) in self.log if inst == instance and st >= 1]
        return ("; FMU log: " + " | ".join(msgs[-5:])) if msgs else ""

    def _check(self, block: _Block, status, call: str, t: float):
        if status is not None and status > 1:
            label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
            raise FmuStepError(f"{block.name}: {call} returned fmi2{label.capitalize()} at t = {t!r}"
                               f"{self._messages(block.name)}")

    def _set_inputs(self, b: _Block, t: float):
        sent = b.sent
        for setter, vrs, n, take, idx, buf, ptr, typ, store in b.inputs:
            if store is not None:  # discrete: only when changed (see _Block.sent)
                now = store.tobytes()
                if sent.get(typ) == now:
                    continue
            if take is not None:
                take(idx, out=buf)
            st = setter(b.handle, vrs, n, ptr)
            if st > 1:
                self._check(b, st, f"fmi2Set{typ}", t)
            if store is not None:
                sent[typ] = now

    def _forget_sent(self):
        """After FMU states are set (their inputs too): send every discrete input again."""
        for b in self._blocks.values():
            b.sent.clear()

    def _get_outputs(self, b: _Block, t: float):
        for getter, vrs, n, ptr, typ in b.outputs:
            st = getter(b.handle, vrs, n, ptr)
            if st > 1:
                self._check(b, st, f"fmi2Get{typ}", t)

    def _refresh_external(self, t: float, constants: bool = False):
        if constants:
            for store, i, value in self._ext_const:
                store[i] = value
        for store, i, f, target in self._ext_funcs:
            try:
                store[i] = f(t)
            except Exception as exc:
                raise SystemError_(f"external input {target}: f({t!r}) failed: {exc}") from exc

    def time_at(self, k: int) -> float:
        """t_k = t0 + k*h."""
        return self.t0 + k * self.h

    def value(self, name: str) -> Any:
        """Current value of an output, an external input, or a connected input (its source)."""
        full = self._source_of.get(name, name)
        if full not in self._slots:
            raise SystemError_(f"cannot read {name!r}: not an output or a connected/external input"
                               f"{_suggest(name, self._slots)}")
        typ, i = self._slots[full]
        v = self._store[typ][i]
        return float(v) if typ == "Real" else (bool(v) if typ == "Boolean" else int(v))

    # ------------------------------------------------------------------ stepping
    def _step(self, t: float, h: float, record_row) -> None:
        """One (sub-)step from t of size h in the master's algorithm; record_row(t) or None."""
        self._refresh_external(t)
        check = self._check
        if self.algorithm == "jacobi":
            blocks = self._sampled + self._integrating
            for b in blocks:
                self._set_inputs(b, t)
            for b in blocks:
                st = b.do_step(b.handle, t, h, 1)
                if st > 1:
                    check(b, st, "fmi2DoStep", t)
            for b in self._sampled:
                self._get_outputs(b, t)
        else:
            # Gauss-Seidel: sampled blocks in order, each read right after its step (its outputs
            # feed the next one); integrating blocks read after all have stepped (below)
            for b, read_now in self._gs_plan:
                self._set_inputs(b, t)
                st = b.do_step(b.handle, t, h, 1)
                if st > 1:
                    check(b, st, "fmi2DoStep", t)
                if read_now:
                    self._get_outputs(b, t)
        if record_row is not None:
            record_row()
        for b in self._integrating:
            self._get_outputs(b, t)

    def snapshot(self) -> dict:
        """Save every FMU's state, the value store and the step index (for restore())."""
        states = {}
        for name, b in self._blocks.items():
            try:
                states[name] = b.slave.getFMUstate()
            except Exception as exc:
                self._free(states)
                raise FmuStepError(f"{name}: fmi2GetFMUstate failed at t = {self.time_at(self.k)!r}: {exc}"
                                   f"{self._messages(name)}") from None
        return {"states": states, "store": {t: s.copy() for t, s in self._store.items()}, "k": self.k}

    def restore(self, snap: dict) -> None:
        """Roll every FMU and the value store back to a snapshot (which stays valid)."""
        self._drop_checkpoint()  # it may lie after the restored point
        self._restore(snap)

    def _restore(self, snap: dict) -> None:
        for name, st in snap["states"].items():
            try:
                self._blocks[name].slave.setFMUstate(st)
            except Exception as exc:
                raise FmuStepError(f"{name}: fmi2SetFMUstate failed: {exc}{self._messages(name)}") from None
        for t, s in snap["store"].items():
            np.copyto(self._store[t], s)
        self.k = snap["k"]
        self._forget_sent()

    def free_snapshot(self, snap: dict) -> None:
        self._free(snap["states"])
        snap["states"] = {}

    def _free(self, states: dict):
        for name, st in states.items():
            self._blocks[name].slave.freeFMUstate(st)

    def _drop_checkpoint(self) -> None:
        if self._checkpoint is not None:
            cp, self._checkpoint = self._checkpoint, None
            self.free_snapshot(cp)

    def _event_step(self, k: int, record_row) -> None:
        """Macro step k in event-sync mode (see the module docstring)."""
        cp = self._checkpoint
        if cp is None or not (0 <= k - cp["k"] < self.checkpoint_every):
            self._drop_checkpoint()
            cp = self._checkpoint = self.snapshot()  # at t_k (self.k == k)
        t_a = self.time_at(k)
        t_b = self.time_at(k + 1)
        h_a = self.h
        tol = self.event_tolerance
        store = self._store
        real = store["Real"]
        splits = 0
        sub = None  # snapshot at the start of a later sub-step (t* of the previous split)
        try:
            while True:
                before = [store[typ][islot] for typ, islot, _tslot, _inst in self._events]
                self._step(t_a, h_a, record_row if sub is None else None)
                t_star = math.inf
                for (typ, islot, tslot, _inst), c0 in zip(self._events, before):
                    if store[typ][islot] != c0:
                        t_star = min(t_star, float(real[tslot]))
                if not (math.isfinite(t_star) and t_a + tol < t_star < t_b - tol) or splits >= self.max_event_splits:
                    if math.isfinite(t_star) and not (self.event_times and abs(self.event_times[-1] - t_star) <= tol):
                        self.event_times.append(t_star)
                    break
                if sub is None:  # back to t_k: the checkpoint, then its steps up to k again
                    self._restore(cp)
                    for j in range(cp["k"], k):
                        self._step(self.time_at(j), self.h, None)
                    self.k = k
                else:
                    self._restore(sub)
                    self.free_snapshot(sub)
                    sub = None
                self._step(t_a, t_star - t_a, record_row if splits == 0 else None)
                self.event_times.append(t_star)
                splits += 1
                t_a = t_star
                h_a = t_b - t_star
                sub = self.snapshot()
        finally:
            if sub is not None:
                self.free_snapshot(sub)
        if splits:
            self._drop_checkpoint()  # the next step saves afresh: a replay never crosses a split

    def advance(self, n_steps: int = 1, record_row=None) -> None:
        """Take n macro steps from the current communication point."""
        if self._finished:
            raise ParameterError("this master has finished its run (its FMUs cannot save state)")
        for _ in range(n_steps):
            self._macro(self.k, record_row)
            self.k += 1

    def _macro(self, k: int, record_row) -> None:
        if self.algorithm == "event-sync":
            self._event_step(k, record_row)
        else:
            self._step(self.t0 + k * self.h, self.h, record_row)

    def _last_row(self, t: float, record_row) -> None:
        """The row at the last point t_N: sampled blocks evaluated at t_N, integrating not stepped.

        As in the reference loop. The sampled blocks' states are saved and restored around it, so
        the master can go on stepping; FMUs that cannot save state end the master instead.
        """
        can_save = all(self.system.info(b.name).model_description.coSimulation.canGetAndSetFMUstate
                       for b in self._sampled)
        snap = None
        if can_save:
            snap = {b.name: b.slave.getFMUstate() for b in self._sampled}
            saved = {typ: s.copy() for typ, s in self._store.items()}
        self._refresh_external(t)
        if self.algorithm == "jacobi":
            for b in self._sampled:
                self._set_inputs(b, t)
        for b in self._sampled:
            if self.algorithm != "jacobi":
                self._set_inputs(b, t)
            self._check(b, b.do_step(b.handle, t, self.h, 1), "fmi2DoStep", t)
            if self.algorithm != "jacobi":
                self._get_outputs(b, t)
        for b in self._sampled:
            self._get_outputs(b, t)
        record_row()
        if snap is None:
            self._finished = True
            return
        for b in self._sampled:
            b.slave.setFMUstate(snap[b.name])
            b.slave.freeFMUstate(snap[b.name])
        for typ, s in saved.items():
            np.copyto(self._store[typ], s)
        self._forget_sent()

    # ------------------------------------------------------------------ recording / run
    def default_record(self) -> list[str]:
        """Every output of every component, then every external input (by target name)."""
        names = [f"{c.name}.{v.name}" for c in self.system.components
                 for v in self.system.info(c.name).outputs if v.type in _C_TYPES]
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
            raise SystemError_("cannot record " + ", ".join(f"{n!r}{_suggest(n, self._slots)}" for n in unknown))
        if stop_on is None:
            stop_on = [f"{c.name}.{v.name}" for c in self.system.components
                       for v in self.system.info(c.name).outputs if v.name == "fallen" and v.type == "Boolean"]
        stops = []
        for name in stop_on:
            typ, slot = self._slots.get(name, ("", 0))
            if typ not in ("Integer", "Boolean"):
                raise SystemError_(f"stop_on {name!r} is not an Integer/Boolean output{_suggest(name, self._slots)}")
            stops.append((self._store[typ], slot, name))
        k_start = self.k
        ks = list(range(k_start, n_total + 1, record_every))
        if ks[-1] != n_total:
            ks.append(n_total)
        rows = len(ks)
        plan = {}
        for t in ("Real", "Integer", "Boolean"):
            cols = [(j, n) for j, n in enumerate(names) if self._slots[self._source_of.get(n, n)][0] == t]
            if cols:
                idx = np.array([self._slots[self._source_of.get(n, n)][1] for _, n in cols], dtype=np.intp)
                plan[t] = (cols, idx, np.zeros((rows, len(cols)), dtype=_NP_TYPES[t]))
        row = [0]
        store = self._store

        takes = [(store[t].take, idx, arr) for t, (_, idx, arr) in plan.items()]

        def record_row():  # may run twice for one row (event-sync rollback): writes row[0]
            r = row[0]
            for take, idx, arr in takes:
                take(idx, out=arr[r])

        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=n_total - k_start, unit="step", desc=f"cosim {self.algorithm}")
        tick = max(1, (n_total - k_start) // 100)
        wall0 = _time.perf_counter()
        macro = self._macro
        stopped = None
        for k in range(k_start, n_total):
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
        row[0] += 1
        wall = _time.perf_counter() - wall0
        if bar is not None:
            bar.update(bar.total - bar.n)
            bar.close()
        columns: dict[str, np.ndarray] = {}
        by_index = {}
        for t, (cols, _, arr) in plan.items():
            for c, (j, n) in enumerate(cols):
                col = arr[:, c]
                col = col[:len(ks)]
                by_index[j] = (n, col.astype(bool) if t == "Boolean" else (col.astype(np.int64) if t == "Integer" else col.copy()))
        for j in range(len(names)):
            n, col = by_index[j]
            columns[n] = col
        times = np.array([self.time_at(k) for k in ks])
        summary = {"event_times": list(self.event_times)} if self.algorithm == "event-sync" else {}
        if stopped:
            summary["stopped_on"] = stopped
            summary["stop_time"] = self.time_at(self.k)
        return Result(time=times, columns=columns, summary=summary, wall_time_s=wall,
                      algorithm=self.algorithm, steps=self.k - k_start)

    # ------------------------------------------------------------------ teardown
    def close(self) -> None:
        """Terminate and free every FMU instance; remove the unpacked FMUs."""
        if self._closed:
            return
        self._closed = True
        try:
            self._drop_checkpoint()
        except Exception:
            pass
        for b in self._blocks.values():
            try:
                b.slave.terminate()
            except Exception:
                pass
            try:
                b.slave.freeInstance()
            except Exception:
                pass
        self._blocks.clear()
        shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> "Master":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
