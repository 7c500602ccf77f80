"""Drive one pythonfmu co-simulation FMU in this process (run as a subprocess by test_fuzz_fmus and
test_hardening, so that a crash or a hang of the host is seen from outside).

    python fmu_fuzz_probe.py fuzz FMU SEED CASES     seeded random calls; prints a JSON count line
    python fmu_fuzz_probe.py substep FMU             issue 26 item 3: substep = 1e-12 and a step
                                                     needing 1e4 substeps, each refused at once

The fuzz: per case a fresh instance; before initialisation, after it, and between steps, random
values (normal ones, +-1e300, NaN, +-inf, non-whole and out-of-range Integers through setReal,
wrong-type calls: setInteger/setBoolean/setString on a Real, setReal on an output) on every input
and tunable parameter (fixed parameters too, before initialisation), random step sizes (also 0,
negative, NaN, 1e300), FMU state get/set, calls out of order (doStep before initialisation,
enter/exitInitializationMode and setupExperiment after it), in random orders. Counted: each call's status, and the
anomalies: an OK step with a non-finite Real output, a refused call (non-OK) without a new
error-status log line of the FMU's own, one of those lines holding a line break, any other
exception than fmpy's FMICallException. The last line printed is ``counts {json}``.
"""

from __future__ import annotations

import ctypes
import gc
import json
import math
import random
import shutil
import sys
import tempfile

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.logging import addLoggerProxy

OK, DISCARD, ERROR, FATAL = 0, 2, 3, 4
LOGS: list[tuple[int, str]] = []
_KEEP = []


def _logger(env, inst, status, cat, msg):
    LOGS.append((status, (msg or b"").decode(errors="replace")))


def instantiate(path, unzipped, name):
    md = read_model_description(path)
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(_logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(ctypes.byref(cb))
    _KEEP.append(cb)   # fmpy's logger proxy keeps a process-wide pointer to the last logger
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate(callbacks=cb, loggingOn=True)
    return fmu, md


def our_errors(start: int) -> list[str]:
    """The FMU's own error lines logged since index ``start`` (not the binary's "Fatal py
    exception encountered" line, which pythonfmu's C++ code adds after any exception)."""
    return [m for st, m in LOGS[start:] if st == ERROR]


class Fuzz:
    def __init__(self, path, seed):
        self.path, self.rng = path, random.Random(seed)
        self.dir = tempfile.mkdtemp()
        self.unzipped = extract(path, self.dir)
        self.counts = {k: 0 for k in ("cases", "calls", "ok", "discard", "fatal", "error_status", "steps_ok",
                                      "steps_refused", "nonfinite_ok_output", "refused_without_log",
                                      "multiline_log", "other_exception", "recoveries", "stuck",
                                      "nonfinite_output_refused")}
        self.anomalies: list[str] = []

    # -- values -----------------------------------------------------------------------------------
    def value(self, var):
        r = self.rng.random()
        if r < 0.45:   # an ordinary value near the start
            start = float(var.start) if var.start not in (None, "") else 0.0
            return start + self.rng.gauss(0.0, 0.2 * (abs(start) + 1.0))
        return self.rng.choice([1e300, -1e300, math.nan, math.inf, -math.inf, 1e6, -1e6, 1e-300, 0.0, 2.5, -1.0])

    def call(self, label, f, *args):
        """Call f, count its status, check the refusal was logged (one line each); the result."""
        self.counts["calls"] += 1
        start = len(LOGS)
        try:
            res = f(*args)
            self.counts["ok"] += 1
            return True, res
        except FMICallException as exc:
            key = {DISCARD: "discard", FATAL: "fatal", ERROR: "error_status"}.get(exc.status, "other_exception")
            self.counts[key] += 1
            lines = our_errors(start)
            if any("non-finite output" in m for m in lines):
                self.counts["nonfinite_output_refused"] += 1
            if not lines:
                self.counts["refused_without_log"] += 1
                self.anomalies.append(f"{label}: status {exc.status} without an error line")
            for m in lines:
                if "\n" in m.strip():
                    self.counts["multiline_log"] += 1
                    self.anomalies.append(f"{label}: multi-line log {m!r}")
            return False, None
        except Exception as exc:   # a host-side failure: a ctypes error, a SystemError, ...
            self.counts["other_exception"] += 1
            self.anomalies.append(f"{label}: {type(exc).__name__}: {exc}")
            return False, None

    def poke(self, fmu, var, before_init: bool):
        vr = [var.valueReference]
        kind = self.rng.random()
        if kind < 0.1:   # a wrong-type call
            f = self.rng.choice([lambda: fmu.setInteger(vr, [3]), lambda: fmu.setBoolean(vr, [True]),
                                 lambda: fmu.setString(vr, ["x"])])
            self.call(f"wrong-type {var.name}", f)
        elif var.type == "Real":
            self.call(f"setReal {var.name}", fmu.setReal, vr, [self.value(var)])
        elif var.type == "Integer":
            if self.rng.random() < 0.5:   # through setReal: non-whole, huge, NaN, ... (hosts that set every variable as Real)
                self.call(f"setReal(Integer) {var.name}", fmu.setReal, vr, [self.value(var)])
            else:
                self.call(f"setInteger {var.name}", fmu.setInteger, vr,
                          [self.rng.choice([0, 1, 2, -1, 7, 2 ** 31 - 1, -2 ** 31])])
        elif var.type == "Boolean":
            self.call(f"setBoolean {var.name}", fmu.setBoolean, vr, [self.rng.random() < 0.5])

    def check_outputs(self, fmu, md, label):
        reals = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        ok, vals = self.call(f"getReal outputs after {label}", fmu.getReal, [v.valueReference for v in reals])
        if ok:
            bad = [f"{v.name} = {x!r}" for v, x in zip(reals, vals) if not math.isfinite(x)]
            if bad:
                self.counts["nonfinite_ok_output"] += 1
                self.anomalies.append(f"{label} OK with {', '.join(bad)}")

    def recover(self, fmu, md, variables, t):
        """Issue 26 item 4: valid values again (the start values), then a 1 ms step must be OK."""
        for v in variables:
            vr, x = [v.valueReference], v.start
            {"Real": lambda: fmu.setReal(vr, [float(x)]), "Integer": lambda: fmu.setInteger(vr, [int(x)]),
             "Boolean": lambda: fmu.setBoolean(vr, [x in (True, "true", "1", 1)])}[v.type]()
        ok, _ = self.call(f"doStep after recovery (t = {t})", fmu.doStep, t, 1e-3)
        self.counts["recoveries"] += 1
        if ok:
            self.counts["steps_ok"] += 1
            self.check_outputs(fmu, md, f"doStep after recovery (t = {t})")
        else:
            self.counts["stuck"] += 1
            self.anomalies.append(f"still refused after valid values at t = {t}: {our_errors(len(LOGS) - 1)}")

    def case(self, k):
        self.counts["cases"] += 1
        fmu, md = instantiate(self.path, self.unzipped, f"fuzz{k}")
        inputs = [v for v in md.modelVariables if v.causality == "input"]
        tunable = [v for v in md.modelVariables if v.causality == "parameter" and v.variability == "tunable"]
        params = [v for v in md.modelVariables if v.causality == "parameter"]
        outputs = [v for v in md.modelVariables if v.causality == "output"]
        rng = self.rng
        if rng.random() < 0.1:
            self.call("doStep before init", fmu.doStep, 0.0, 1e-3)
        self.call("setupExperiment", fmu.setupExperiment, None, 0.0)
        self.call("enterInitializationMode", fmu.enterInitializationMode)
        for _ in range(rng.randrange(0, 4)):
            self.poke(fmu, rng.choice(params + inputs), True)
        if not self.call("exitInitializationMode", fmu.exitInitializationMode)[0]:
            fmu.freeInstance()
            return
        t, state = 0.0, None
        for j in range(rng.randrange(10, 30)):
            r = rng.random()
            if r < 0.35 and inputs:
                self.poke(fmu, rng.choice(inputs), False)
            elif r < 0.45 and tunable:
                self.poke(fmu, rng.choice(tunable), False)
            elif r < 0.5 and outputs:   # setting an output: refused
                self.call("setReal output", fmu.setReal, [rng.choice(outputs).valueReference], [1.0])
            elif r < 0.55:
                ok, st = self.call("getFMUstate", fmu.getFMUstate)
                if ok:
                    state = st
            elif r < 0.6 and state is not None:
                self.call("setFMUstate", fmu.setFMUstate, state)
            elif r < 0.63:   # a call out of order (after initialisation): refused, the instance usable
                label, f = rng.choice([("enterInitializationMode", fmu.enterInitializationMode),
                                       ("exitInitializationMode", fmu.exitInitializationMode),
                                       ("setupExperiment", lambda: fmu.setupExperiment(None, 0.0))])
                self.call(f"{label} after initialisation", f)
            else:
                h = 1e-3 if rng.random() < 0.85 else rng.choice([1e-4, 1e-2, 0.0, -1e-3, math.nan, 1e300])
                ok, _ = self.call(f"doStep(t = {t}, h = {h})", fmu.doStep, t, h)
                if ok:
                    self.counts["steps_ok"] += 1
                    self.check_outputs(fmu, md, f"doStep(t = {t}, h = {h})")
                    t += h
                else:
                    self.counts["steps_refused"] += 1
                    if rng.random() < 0.6:   # the host fixes every input and tunable parameter: the next step must succeed
                        self.recover(fmu, md, inputs + tunable, t)
        if state is not None:
            fmu.freeFMUstate(state)
        fmu.terminate()
        fmu.freeInstance()
        gc.collect()


def fuzz(path, seed, cases):
    f = Fuzz(path, seed)
    for k in range(cases):
        f.case(k)
    for a in f.anomalies[:20]:
        print("anomaly", a, flush=True)
    shutil.rmtree(f.dir, ignore_errors=True)
    print("counts " + json.dumps(f.counts), flush=True)


def substep(path):
    """TwoLinkWalker: substep = 1e-12 is refused by the setter (the value not taken); substep =
    1e-6 taken, then a step of 0.01 s (1e4 substeps) is refused at once, a 1 ms step runs."""
    d = tempfile.mkdtemp()
    fmu, md = instantiate(path, extract(path, d), "sub")
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    for x in (1e-12, 1e-8):
        try:
            fmu.setReal([vr["substep"]], [x])
            print(f"substep {x!r} taken")
        except FMICallException as exc:
            print(f"substep {x!r} refused {exc.status} value now {fmu.getReal([vr['substep']])[0]!r}")
    fmu.setReal([vr["substep"]], [1e-6])
    fmu.exitInitializationMode()
    for h in (1e-2, 1e-3):
        try:
            fmu.doStep(0.0, h)
            print(f"step {h!r} ok")
        except FMICallException as exc:
            print(f"step {h!r} refused {exc.status}")
    for st, m in LOGS:
        if st == ERROR:
            print("log", m)
    fmu.terminate()
    fmu.freeInstance()
    shutil.rmtree(d, ignore_errors=True)
    print("done", flush=True)


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "fuzz":
        fuzz(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
    elif mode == "substep":
        substep(sys.argv[2])
    else:
        raise SystemExit(f"unknown mode {mode!r}")
