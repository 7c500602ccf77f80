"""Fuzzing the native FMUs' FMI 2.0 entry points (the one shell, every kernel behind it).

1. Python fuzz (default tier): for every native co-simulation FMU a worker subprocess (so a
   segfault or abort fails the test instead of killing pytest; a timeout catches hangs) runs
   seeded random episodes through fmpy's raw ctypes calls (``FMU2Slave._functions``, no status
   checking): random values (±1e300, NaN, ±inf, 5e-324, -0.0, huge/negative integers, random
   strings and gait files) on every input and parameter (fixed ones in Instantiated and
   Initialization Mode, tunable ones also in Step Mode), random call orders including wrong ones
   (doStep before initialisation, double terminate, setupExperiment after init, get/set of FMU
   states in any mode, setFMUstate of freed/foreign/deserialised random, truncated and bit-flipped
   blobs), random step sizes (0, < 0, NaN, inf, 1e300, 1e-300). The worker counts and the test
   asserts:
     - crashes 0 (worker exit status), hangs 0 (worker timeout),
     - ``ok_nonfinite`` 0: an fmi2OK fmi2DoStep after which a Real output is not finite (every
       Real output read after every OK step),
     - ``wrong_order_ok`` 0: a call that FMI 2.0 forbids in the current mode (doStep outside
       Step Mode, terminate twice, exitInitializationMode outside it, setting an output, a set
       through the accessor of another type (Integer/Boolean/String on a Real variable, ...),
       an unknown value reference, setupExperiment after Instantiated) that returned fmi2OK,
     - ``bad_blob_ok`` 0: a random or truncated blob that fmi2DeSerializeFMUstate accepted,
     - ``silent_failures`` 0: a Discard/Error of a live instance with no message to the logger,
     - ``bad_status`` 0: a status outside fmi2OK..fmi2Fatal; ``fatal`` 0,
     - ``multi_line_refusals`` 0: every Discard/Error of a live instance is one log line,
     - host misuse (issue 26, item 9): at the end of some episodes a double fmi2FreeInstance and
       calls on the freed instance (doStep, get/setReal, getFMUstate, reset, terminate), and a
       freed FMU state freed again and set: ``dead_ok`` / ``dead_state_ok`` 0 (every one
       fmi2Error, no crash), and exactly one stderr line per call on a freed instance,
     - and that the fuzz did reach OK steps (the non-finite check is not vacuous).
   Values outside a variable's range (Port.range / ParamSpec.range) are refused by the setters
   (counted in ``refusals``); ``nonfinite_output_discards`` counts the steps refused for a
   non-finite output (rolled back to the state before the step).
   The counts are printed (``pytest -s``).
2. (slow) the shell + one kernel built with ``-fsanitize=address,undefined`` into the C host
   (c/host/fob_host.c) and in c/host/fuzz_fmi2.c run stand-alone on 300 generated malformed-state
   cases (-gen): clean under ASan/UBSan.
3. (slow) a libFuzzer target (c/host/fuzz_fmi2.c, ``clang -fsanitize=fuzzer``) on
   fmi2DeSerializeFMUstate + fmi2SetFMUstate + fmi2SetReal + fmi2DoStep for -runs=20000.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import random
import shutil
import struct
import subprocess
import sys
import time
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve()
EPISODES = 60          # per FMU in the default tier
BUDGET_S = 4.0         # wall-time budget per FMU worker (the episodes stop early when reached)
WORKER_TIMEOUT_S = 120  # a worker still running then has hung

OK, WARNING, DISCARD, ERROR, FATAL = range(5)
CS, ME = 1, 0   # fmi2Type: fmi2ModelExchange = 0, fmi2CoSimulation = 1


# ===================================================================================== worker ==
def _value_pool(rng: random.Random, start: float) -> float:
    r = rng.random()
    if r < 0.45:    # near the start value: enough sane inputs that steps succeed
        return start + rng.gauss(0.0, 0.05 * max(1.0, abs(start)))
    if r < 0.55:
        return start
    special = [math.nan, -math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300, -1e-300, 5e-324, -0.0, 0.0,
               1.0, -1.0, 1e15, -1e15, 1e154, 2.0 ** 31, -(2.0 ** 31) - 1, 0.5, 1e-8]
    if r < 0.9:
        return rng.choice(special)
    return rng.uniform(-1, 1) * 10.0 ** rng.uniform(-20, 20)


def _int_pool(rng: random.Random, start: int) -> int:
    r = rng.random()
    if r < 0.5:
        return start
    if r < 0.7:
        return start + rng.randint(-3, 3)
    return rng.choice([0, 1, -1, 2, 3, 4, 5, 7, 10, 100, 2 ** 31 - 1, -2 ** 31, 12345678])


class Worker:
    """One native FMU in this process, driven through fmpy's raw (unchecked) FMI 2.0 functions."""

    def __init__(self, fmu_path: str, seed: int, tmp: Path):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, calloc, free)
        self.rng = random.Random(seed)
        self.tmp = tmp
        self.md = read_model_description(fmu_path)
        self.dir = extract(fmu_path, unzipdir=str(tmp / "unzipped"))
        self.model = self.md.coSimulation.modelIdentifier
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir, modelIdentifier=self.model,
                               instanceName="fuzz")
        self.F = self.slave._functions
        self.vars = list(self.md.modelVariables)
        self.nvr = len(self.vars)
        self.messages = 0
        self.last_message = ""

        def logger(env, name, status, category, message):
            self.messages += 1
            self.last_message = (message or b"").decode("utf-8", "replace")

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.cb = cb
        self.res_uri = Path(self.dir, "resources").as_uri().encode()
        self.c = None
        self.mode = None           # what the worker expects: inst / init / step / term
        self.states: list = []     # FMU states got from this instance (live)
        self.blobs: list[bytes] = []
        self.gait_files = self._gait_files() if any(v.type == "String" for v in self.vars) else []
        self.counts = {k: 0 for k in ("episodes", "calls", "steps_ok", "steps_discard", "steps_error",
                                      "ok_nonfinite", "wrong_order_ok", "bad_blob_ok", "silent_failures",
                                      "bad_status", "fatal", "deserialize_ok", "deserialize_refused",
                                      "set_state_ok", "set_state_refused", "instantiate_refused",
                                      "refusals", "multi_line_refusals", "dead_calls", "dead_ok",
                                      "dead_state_calls", "dead_state_ok", "nonfinite_output_discards")}
        self.examples: list[str] = []
        #: FOBIPED_FUZZ_TRACE=1: every call of the episode, printed on stderr at its first violation
        self.tracing = os.environ.get("FOBIPED_FUZZ_TRACE") == "1"
        self.trace: list[str] = []
        self.by = {c: [v for v in self.vars if v.causality == c] for c in ("input", "output", "parameter")}

    # -- helpers ----------------------------------------------------------------------------
    def _gait_files(self) -> list[str]:
        """Gait JSON files for a String parameter: the packaged one, truncated, mutated, junk."""
        from fobiped_fmu.blocks.gait import rabbit as _r  # noqa: F401  (the package is importable)
        src = Path(_r.__file__).resolve().parent / "data" / "rabbit_gait.json"
        text = src.read_text() if src.is_file() else "{}"
        rng = self.rng
        variants = [text, text[: len(text) // 2], text[:10], "", "{", "[]", "null", '{"alpha": [[1e999]]}',
                    text.replace("0.", "NaN", 3), text.replace("[", "[[", 1), text.replace(",", "", 5),
                    '{"alpha": ' + "[" * 5000 + "]" * 5000 + "}", "\x00\xff garbage", '"\\u12"']
        for _ in range(6):
            b = bytearray(text.encode())
            for _ in range(rng.randint(1, 20)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            variants.append(b.decode("latin-1"))
        paths = []
        for i, v in enumerate(variants):
            p = self.tmp / f"gait_{i}.json"
            p.write_bytes(v.encode("latin-1", "replace") if isinstance(v, str) else v)
            paths.append(str(p))
        return paths + ["", str(self.tmp / "missing.json"), "/", "x" * 5000]

    def call(self, name, *args):
        self.counts["calls"] += 1
        before = self.messages
        st = self.F[name](*args)
        if self.tracing:
            self.trace.append(f"{name}{self._args(args[1:])} -> {st}")
        if st is not None and not (0 <= st <= 4):
            self.counts["bad_status"] += 1
            self.note(f"{name} returned status {st}")
        if st == FATAL:
            self.counts["fatal"] += 1
            self.note(f"{name} returned fmi2Fatal")
        if st in (DISCARD, ERROR) and self.messages == before and self.c is not None:
            self.counts["silent_failures"] += 1
            self.note(f"{name} returned {st} without a message")
        if st in (DISCARD, ERROR) and self.c is not None:
            self.counts["refusals"] += 1
            if self.messages - before > 1:
                self.counts["multi_line_refusals"] += 1
                self.note(f"{name} returned {st} with {self.messages - before} log lines")
            if name == "fmi2DoStep" and st == DISCARD and "non-finite output" in self.last_message:
                self.counts["nonfinite_output_discards"] += 1
        return st

    @staticmethod
    def _args(args):
        out = []
        for a in args:
            if isinstance(a, ctypes.Array):
                out.append(list(a))
            else:
                out.append(getattr(a, "value", a))
        return tuple(out)

    def note(self, text):
        if len(self.examples) < 20:
            self.examples.append(f"[{self.model}] {text}")
        if self.tracing and self.trace:
            print(f"TRACE of the episode up to: {text}", *self.trace, sep="\n  ", file=sys.stderr)
            self.tracing = False

    def expect_not_ok(self, st, what):
        if st == OK:
            self.counts["wrong_order_ok"] += 1
            self.note(f"wrong call accepted: {what}")

    @staticmethod
    def vr_array(vrs):
        return (ctypes.c_uint * max(len(vrs), 1))(*vrs)

    # -- FMI operations ---------------------------------------------------------------------
    def instantiate(self):
        rng = self.rng
        guid = self.md.guid.encode()
        if rng.random() < 0.05:   # a wrong GUID: refused (NULL)
            c = self.F["fmi2Instantiate"](b"fuzz", CS, b"{not-the-guid}", self.res_uri, ctypes.byref(self.cb),
                                          0, 0)
            self.counts["calls"] += 1
            if c:
                self.note("fmi2Instantiate accepted a wrong GUID")
                self.counts["wrong_order_ok"] += 1
                self.F["fmi2FreeInstance"](c)
            else:
                self.counts["instantiate_refused"] += 1
        self.c = self.F["fmi2Instantiate"](b"fuzz", CS, guid, self.res_uri, ctypes.byref(self.cb),
                                           0, int(rng.random() < 0.5))
        self.counts["calls"] += 1
        if not self.c:
            raise RuntimeError("fmi2Instantiate with the right GUID failed")
        self.mode = "inst"

    def free(self):
        rng = self.rng
        if self.states and rng.random() < 0.3:   # a freed FMU state freed again / set (through a copy)
            s = self.states.pop()
            dead = ctypes.c_void_p(s.value)
            self.call("fmi2FreeFMUstate", self.c, ctypes.byref(s))
            for name, args in (("fmi2FreeFMUstate", (ctypes.byref(dead),)), ("fmi2SetFMUstate", (dead,))):
                self.counts["dead_state_calls"] += 1
                if self.call(name, self.c, *args) != ERROR:
                    self.counts["dead_state_ok"] += 1
                    self.note(f"{name} of a freed FMU state did not return fmi2Error")
        for s in self.states:
            self.call("fmi2FreeFMUstate", self.c, ctypes.byref(s))
        self.states.clear()
        c = self.c
        self.F["fmi2FreeInstance"](c)
        self.c = None
        self.mode = None
        if rng.random() < 0.3:   # host misuse: a double free, calls on the freed instance
            vr = self.vr_array([0])
            val = (ctypes.c_double * 1)(rng.choice([0.0, math.nan, 1e300]))
            s = ctypes.c_void_p()
            misuse = [("fmi2FreeInstance", ()), ("fmi2DoStep", (0.0, 1e-3, 1)), ("fmi2GetReal", (vr, 1, val)),
                      ("fmi2SetReal", (vr, 1, val)), ("fmi2GetFMUstate", (ctypes.byref(s),)), ("fmi2Reset", ()),
                      ("fmi2Terminate", ())]
            for name, args in rng.sample(misuse, k=rng.randint(1, len(misuse))):
                self.counts["dead_calls"] += 1
                self.counts["calls"] += 1
                st = self.F[name](c, *args)
                if name != "fmi2FreeInstance" and st != ERROR:
                    self.counts["dead_ok"] += 1
                    self.note(f"{name} on a freed instance returned {st}")

    def op_setup(self):
        t0 = self.rng.choice([0.0, 0.0, 0.0, 1.5, -2.0, 1e300, math.nan, math.inf])
        stop_def = int(self.rng.random() < 0.3)
        stop = self.rng.choice([10.0, t0 - 1.0, math.nan])
        st = self.call("fmi2SetupExperiment", self.c, 0, 0.0, t0, stop_def, stop)
        if self.mode != "inst":
            self.expect_not_ok(st, f"fmi2SetupExperiment in {self.mode}")
        if not math.isfinite(t0):
            self.expect_not_ok(st, f"fmi2SetupExperiment(startTime={t0})")
        if st == OK:
            self.t = t0

    def op_enter(self):
        st = self.call("fmi2EnterInitializationMode", self.c)
        if self.mode != "inst":
            self.expect_not_ok(st, f"fmi2EnterInitializationMode in {self.mode}")
        elif st == OK:
            self.mode = "init"

    def op_exit(self):
        st = self.call("fmi2ExitInitializationMode", self.c)
        if self.mode != "init":
            self.expect_not_ok(st, f"fmi2ExitInitializationMode in {self.mode}")
        elif st == OK:
            self.mode = "step"

    def op_terminate(self):
        st = self.call("fmi2Terminate", self.c)
        if self.mode != "step":
            self.expect_not_ok(st, f"fmi2Terminate in {self.mode}")
        elif st == OK:
            self.mode = "term"

    def op_reset(self):
        st = self.call("fmi2Reset", self.c)
        if st == OK:
            self.mode = "inst"
            self.t = 0.0

    def op_set(self, kind=None):
        rng = self.rng
        pool = self.by["input"] + self.by["parameter"]
        if rng.random() < 0.05:
            pool = pool + self.by["output"]
        if not pool:
            return
        chosen = rng.sample(pool, k=min(len(pool), rng.randint(1, 6)))
        kind = kind or rng.choice(["Real", "Real", "Integer", "Boolean", "String", "RealForInt", "WrongType"])
        if kind == "RealForInt":   # the Real accessor on Integer/Boolean variables (served, as pythonfmu does)
            chosen = [v for v in chosen if v.type in ("Integer", "Boolean")]
            kind = "Real"
        elif kind == "WrongType":   # an accessor of another type (Integer/Boolean/String on a Real, ...): Error
            v = chosen[0]
            fn, ct, val = rng.choice([c for c in (("fmi2SetInteger", ctypes.c_int, 1), ("fmi2SetBoolean", ctypes.c_int, 1),
                                                    ("fmi2SetString", ctypes.c_char_p, b"1e300"))
                                      if not (v.type == "Integer" and c[0] == "fmi2SetInteger")
                                      and not (v.type == "Boolean" and c[0] == "fmi2SetBoolean")
                                      and not (v.type == "String" and c[0] == "fmi2SetString")])
            st = self.call(fn, self.c, self.vr_array([v.valueReference]), 1, (ct * 1)(val))
            self.expect_not_ok(st, f"{fn} on {v.type} variable {v.name}")
            return
        else:
            chosen = [v for v in chosen if v.type == kind]
        if not chosen:
            return
        vrs = [v.valueReference for v in chosen]
        bad_vr = rng.random() < 0.05
        if bad_vr:
            vrs[0] = rng.choice([self.nvr, self.nvr + 7, 2 ** 32 - 1])
        n = len(vrs)
        if kind == "Real":
            vals = [(_value_pool(rng, float(v.start or 0.0)) if v.type == "Real"
                     else float(_int_pool(rng, int(float(v.start or 0) if v.start not in ("true", "false")
                                                   else v.start == "true")))) for v in chosen]
            if rng.random() < 0.1:
                vals = [rng.choice([math.nan, 0.5, 1e300]) for _ in vals]
            st = self.call("fmi2SetReal", self.c, self.vr_array(vrs), n, (ctypes.c_double * n)(*vals))
        elif kind in ("Integer", "Boolean"):
            vals = [_int_pool(rng, int(v.start == "true") if kind == "Boolean" else int(v.start or 0))
                    for v in chosen]
            fn = "fmi2SetInteger" if kind == "Integer" else "fmi2SetBoolean"
            st = self.call(fn, self.c, self.vr_array(vrs), n, (ctypes.c_int * n)(*vals))
        else:
            vals = [rng.choice(self.gait_files or [""]).encode("utf-8", "replace") for _ in chosen]
            st = self.call("fmi2SetString", self.c, self.vr_array(vrs), n, (ctypes.c_char_p * n)(*vals))
        if bad_vr:
            self.expect_not_ok(st, "set with an unknown value reference")
        if any(v.causality == "output" for v in chosen):
            self.expect_not_ok(st, "set of an output")
        if self.mode in ("term", None):
            self.expect_not_ok(st, f"set in {self.mode}")

    def op_get(self):
        rng = self.rng
        outs = self.by["output"] + (self.by["input"] + self.by["parameter"] if rng.random() < 0.3 else [])
        for kind, fn, ct in (("Real", "fmi2GetReal", ctypes.c_double), ("Integer", "fmi2GetInteger", ctypes.c_int),
                             ("Boolean", "fmi2GetBoolean", ctypes.c_int)):
            vs = [v for v in outs if v.type == kind]
            if not vs:
                continue
            vrs = [v.valueReference for v in vs]
            bad_vr = rng.random() < 0.03
            if bad_vr:
                vrs[-1] = self.nvr + 1
            buf = (ct * len(vrs))()
            st = self.call(fn, self.c, self.vr_array(vrs), len(vrs), buf)
            if bad_vr:
                self.expect_not_ok(st, f"{fn} of an unknown value reference")

    def real_outputs_finite(self):
        vs = [v for v in self.by["output"] if v.type == "Real"]
        if not vs:
            return True, []
        vrs = [v.valueReference for v in vs]
        buf = (ctypes.c_double * len(vrs))()
        st = self.call("fmi2GetReal", self.c, self.vr_array(vrs), len(vrs), buf)
        if st != OK:
            self.note(f"fmi2GetReal of the outputs after an OK step returned {st}")
            return False, ["(getReal failed)"]
        bad = [f"{v.name}={x}" for v, x in zip(vs, buf) if not math.isfinite(x)]
        return not bad, bad

    def op_step(self, n=1):
        rng = self.rng
        for _ in range(n):
            h = 1e-3 if rng.random() < 0.85 else rng.choice(
                [0.0, -1e-3, math.nan, math.inf, 1e300, 1e-300, 5e-324, 0.5, 2.0, 1e-9])
            t = self.t if rng.random() < 0.95 else rng.choice([math.nan, -math.inf, self.t - 1.0, 1e300])
            st = self.call("fmi2DoStep", self.c, t, h, int(rng.random() < 0.5))
            if self.mode != "step":
                self.expect_not_ok(st, f"fmi2DoStep in {self.mode}")
                return
            if st == OK:
                self.counts["steps_ok"] += 1
                good, bad = self.real_outputs_finite()
                if not good:
                    self.counts["ok_nonfinite"] += 1
                    self.note(f"fmi2DoStep(t={t}, h={h}) OK with non-finite outputs {bad[:4]}")
                if math.isfinite(t + h):
                    self.t = t + h
            elif st == DISCARD:
                self.counts["steps_discard"] += 1
            elif st == ERROR:
                self.counts["steps_error"] += 1
                if rng.random() < 0.5:
                    self.op_reset()
                    return

    def op_get_state(self):
        s = ctypes.c_void_p()
        if self.states and self.rng.random() < 0.3:   # update an existing state in place
            s = self.states.pop(self.rng.randrange(len(self.states)))
        st = self.call("fmi2GetFMUstate", self.c, ctypes.byref(s))
        if st == OK and s:
            self.states.append(s)
            if len(self.states) > 6:
                old = self.states.pop(0)
                self.call("fmi2FreeFMUstate", self.c, ctypes.byref(old))

    def op_set_state(self):
        if not self.states:
            bogus = ctypes.c_void_p(0)
            st = self.call("fmi2SetFMUstate", self.c, bogus)
            self.expect_not_ok(st, "fmi2SetFMUstate(NULL)")
            return
        s = self.rng.choice(self.states)
        st = self.call("fmi2SetFMUstate", self.c, s)
        self._after_set_state(st)

    def _after_set_state(self, st):
        if st == OK:
            self.counts["set_state_ok"] += 1
            # the mode is the state's: find it by probing nothing; re-read through a harmless call
            self.mode = self._probe_mode()
        else:
            self.counts["set_state_refused"] += 1

    def _probe_mode(self):
        """The instance's mode after fmi2SetFMUstate (the state's mode), read through the
        serialised header (BLOB_MAGIC[8], u32 version, u32 glen, guid, i32 mode)."""
        s = ctypes.c_void_p()
        if self.call("fmi2GetFMUstate", self.c, ctypes.byref(s)) != OK:
            return self.mode
        blob = self.serialize(s)
        self.call("fmi2FreeFMUstate", self.c, ctypes.byref(s))
        if blob is None:
            return self.mode
        glen = struct.unpack_from("I", blob, 12)[0]
        mode = struct.unpack_from("i", blob, 16 + glen)[0]
        return ["inst", "init", "step", "term"][mode]

    def serialize(self, s):
        size = ctypes.c_size_t()
        if self.call("fmi2SerializedFMUstateSize", self.c, s, ctypes.byref(size)) != OK:
            return None
        buf = ctypes.create_string_buffer(size.value)
        if self.rng.random() < 0.05:   # a buffer too small: refused
            st = self.call("fmi2SerializeFMUstate", self.c, s, buf, max(size.value - 1, 0))
            self.expect_not_ok(st, "fmi2SerializeFMUstate into a short buffer")
        if self.call("fmi2SerializeFMUstate", self.c, s, buf, size.value) != OK:
            return None
        return buf.raw

    def op_serialize(self):
        if not self.states:
            self.op_get_state()
        if not self.states:
            return
        blob = self.serialize(self.rng.choice(self.states))
        if blob is not None:
            self.blobs.append(blob)
            del self.blobs[:-8]

    def op_deserialize(self):
        rng = self.rng
        kind = rng.choice(["valid", "truncated", "random", "flip", "flip", "extended", "header"])
        base = rng.choice(self.blobs) if self.blobs else None
        if base is None and kind != "random":
            kind = "random"
        if kind == "valid":
            blob = base
        elif kind == "truncated":
            blob = base[: rng.randrange(len(base))]
        elif kind == "random":
            blob = bytes(rng.randrange(256) for _ in range(rng.choice([0, 1, 8, 16, 64, 300, 4096])))
        elif kind == "extended":
            blob = base + bytes(rng.randint(1, 16))
        elif kind == "header":   # a valid header, then junk
            glen = struct.unpack_from("I", base, 12)[0]
            cut = 16 + glen
            blob = base[:cut] + bytes(rng.randrange(256) for _ in range(len(base) - cut))
        else:
            b = bytearray(base)
            for _ in range(rng.randint(1, 8)):
                i = rng.randrange(len(b))
                b[i] ^= 1 << rng.randrange(8)
            if rng.random() < 0.5:   # a double in the payload set to NaN / huge
                i = rng.randrange(0, max(len(b) - 8, 1))
                b[i:i + 8] = struct.pack("d", rng.choice([math.nan, math.inf, 1e300, -1e300]))[: len(b) - i]
            blob = bytes(b)
        s = ctypes.c_void_p()
        buf = ctypes.create_string_buffer(blob, len(blob)) if blob else None
        st = self.call("fmi2DeSerializeFMUstate", self.c, buf, len(blob), ctypes.byref(s))
        if kind in ("truncated", "random", "extended"):
            if st == OK:
                self.counts["bad_blob_ok"] += 1
                self.note(f"fmi2DeSerializeFMUstate accepted a {kind} blob of {len(blob)} bytes")
        if st != OK or not s:
            self.counts["deserialize_refused"] += 1
            return
        self.counts["deserialize_ok"] += 1
        st = self.call("fmi2SetFMUstate", self.c, s)
        self._after_set_state(st)
        self.call("fmi2FreeFMUstate", self.c, ctypes.byref(s))

    def op_misc(self):
        """Functions a co-simulation host rarely calls: status queries, unsupported functions."""
        rng = self.rng
        which = rng.randrange(6)
        v = ctypes.c_double()
        i = ctypes.c_int()
        if which == 0:
            self.call("fmi2GetRealStatus", self.c, rng.randrange(5), ctypes.byref(v))
        elif which == 1:
            self.call("fmi2GetBooleanStatus", self.c, rng.randrange(5), ctypes.byref(i))
        elif which == 2:
            st = self.call("fmi2CancelStep", self.c)
            self.expect_not_ok(st, "fmi2CancelStep (no asynchronous step)")
        elif which == 3:
            vr = self.vr_array([0])
            order = (ctypes.c_int * 1)(1)
            val = (ctypes.c_double * 1)(1.0)
            self.call("fmi2SetRealInputDerivatives", self.c, vr, 1, order, val)
        elif which == 4:
            cats = (ctypes.c_char_p * 2)(b"logAll", rng.choice([b"logStatusError", b"bogus"]))
            self.call("fmi2SetDebugLogging", self.c, int(rng.random() < 0.5), 2, cats)
        else:
            self.call("fmi2GetStatus", self.c, rng.randrange(5), ctypes.byref(i))

    # -- episodes ---------------------------------------------------------------------------
    def episode(self):
        rng = self.rng
        self.counts["episodes"] += 1
        self.t = 0.0
        self.trace.clear()
        self.instantiate()
        ops = [(self.op_setup, 3), (self.op_enter, 6), (self.op_exit, 6), (self.op_terminate, 3),
               (self.op_reset, 1), (self.op_set, 25), (self.op_get, 8), (lambda: self.op_step(rng.randint(1, 20)), 25),
               (self.op_get_state, 4), (self.op_set_state, 4), (self.op_serialize, 3), (self.op_deserialize, 6),
               (self.op_misc, 2)]
        fns, weights = zip(*ops)
        # half the episodes start on the normal path, so steps are reached often
        if rng.random() < 0.5:
            self.op_setup() if rng.random() < 0.5 else None
            self.op_enter()
            for _ in range(rng.randint(0, 3)):
                self.op_set()
            self.op_exit()
        for _ in range(rng.randint(5, 60)):
            rng.choices(fns, weights)[0]()
        if self.mode == "step" and rng.random() < 0.5:
            self.op_terminate()
            self.op_terminate()   # the second one: Error
        self.free()

    def run(self, episodes, budget):
        t0 = time.perf_counter()
        for _ in range(episodes):
            if time.perf_counter() - t0 > budget:
                break
            self.episode()
        self.counts["seconds"] = round(time.perf_counter() - t0, 3)
        return self.counts


def worker_main(argv):
    import tempfile
    fmu, seed, episodes, budget = argv[0], int(argv[1]), int(argv[2]), float(argv[3])
    with tempfile.TemporaryDirectory(prefix="fobiped_fuzz_") as tmp:
        w = Worker(fmu, seed, Path(tmp))
        counts = w.run(episodes, budget)
        counts["examples"] = w.examples
        print("FUZZ_RESULT " + json.dumps(counts), flush=True)


if __name__ == "__main__":
    worker_main(sys.argv[1:])
    sys.exit(0)


# ====================================================================================== tests ==
import pytest  # noqa: E402

from fobiped_fmu.fmi.table import FMU_NAMES  # noqa: E402
from fobiped_fmu.native import toolchain  # noqa: E402
from fobiped_fmu.native.build import buildable_models  # noqa: E402

from .conftest import status_of as _status_of  # noqa: E402

MODELS = buildable_models(FMU_NAMES)


def _fmu(native_reports, model):
    r = native_reports[model]
    if r.skipped:
        pytest.skip(f"{model}: {r.skipped}")
    if r.problems or r.path is None:
        pytest.skip(f"{model}: native build failed: {'; '.join(r.problems)[:300]}")
    return r.path


def run_worker(fmu, seed, episodes=EPISODES, budget=BUDGET_S, timeout=WORKER_TIMEOUT_S):
    """(counts, stderr) of one fuzz worker subprocess; fails the test on a crash or a hang."""
    try:
        proc = subprocess.run([sys.executable, str(HERE), str(fmu), str(seed), str(episodes), str(budget)],
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"fuzz worker hung (> {timeout} s) on {fmu.name}, seed {seed}:\n{(exc.stderr or '')[-3000:]}")
    if proc.returncode != 0:
        pytest.fail(f"fuzz worker crashed on {fmu.name}, seed {seed}: exit status {proc.returncode}\n"
                    f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("FUZZ_RESULT ")), None)
    assert line is not None, proc.stdout[-2000:] + proc.stderr[-2000:]
    return json.loads(line[len("FUZZ_RESULT "):]), proc.stderr


#: the default tier fuzzes one plant, one controller and one estimator; the slow tier every FMU
DEFAULT_TIER = ("TwoLinkWalker", "FsmcRabbit", "FractionalEstimator2")


@pytest.mark.parametrize("model", [pytest.param(m, marks=() if m in DEFAULT_TIER else pytest.mark.slow)
                                   for m in MODELS])
def test_fuzz_fmi_entry_points(native_reports, model):
    fmu = _fmu(native_reports, model)
    seed = 24_000 + MODELS.index(model)
    counts, stderr = run_worker(fmu, seed)
    examples = counts.pop("examples")
    print(f"\nfuzz {model} (seed {seed}): {counts}")
    for ex in examples:
        print("   ", ex)
    bad = {k: counts[k] for k in ("ok_nonfinite", "wrong_order_ok", "bad_blob_ok", "silent_failures",
                                   "bad_status", "fatal", "multi_line_refusals", "dead_ok", "dead_state_ok")}
    assert all(v == 0 for v in bad.values()), (bad, examples)
    # every call on a freed instance: one line on stderr (there is no logger left), naming the call
    dead_lines = [ln for ln in stderr.splitlines() if ln.startswith(f"fobiped native FMU {model}: ")
                  and " called on " in ln]
    assert len(dead_lines) == counts["dead_calls"] >= 1, (counts["dead_calls"], stderr[-2000:])
    assert counts["episodes"] >= 10, counts
    assert counts["steps_ok"] >= 50, counts            # the non-finite check saw real steps
    assert counts["steps_discard"] >= 1, counts        # and the non-finite inputs reached the step
    assert counts["deserialize_refused"] >= 1 and counts["set_state_ok"] >= 1, counts


# -- the C side: sanitizers, libFuzzer -------------------------------------------------------------
SAN = ["-fsanitize=address,undefined", "-fno-sanitize-recover=undefined", "-fno-omit-frame-pointer"]
SAN_ENV = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:exitcode=23",
           "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1"}
FUZZ_C = toolchain.C_DIR / "host" / "fuzz_fmi2.c"


def _sanitizer_compiler():
    """(cc, '') when the C compiler links a -fsanitize=address,undefined program, else (None, reason)."""
    import tempfile
    cc = toolchain.find_compiler()
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "t.c"
        src.write_text("int main(void) { return 0; }\n")
        proc = subprocess.run(cc.split() + SAN + [str(src), "-o", str(Path(d) / "t")], capture_output=True, text=True)
    if proc.returncode != 0:
        return None, f"{cc} cannot build with -fsanitize=address,undefined: {proc.stderr.strip()[:300]}"
    return cc, ""


def _sources(fmu, dest):
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(dest)
    src = dest / "sources"
    return src, sorted(src.glob("*.c"))


def _clean_sanitizer_run(proc, what):
    out = proc.stdout[-3000:] + proc.stderr[-6000:]
    assert proc.returncode == 0, f"{what}: exit status {proc.returncode}\n{out}"
    assert "ERROR: AddressSanitizer" not in proc.stderr and "ERROR: LeakSanitizer" not in proc.stderr, out
    assert "runtime error:" not in proc.stderr, out


@pytest.mark.slow
@pytest.mark.parametrize("model", ["Fopid2", "TwoLinkWalker"])
def test_asan_ubsan_host_and_malformed_states(native_reports, tmp_path, model):
    """The FMU's shell + kernel rebuilt from its sources/ with -fsanitize=address,undefined, run
    (a) by the C host (c/host/fob_host.c, also sanitised) on the plan of tests/native/test_host.py
    (300 steps, inputs wiggled) plus 20 instantiate/free cycles, and (b) linked into
    c/host/fuzz_fmi2.c run stand-alone on 300 generated malformed-state cases (truncated,
    overwritten bytes and doubles, random blobs, then random set/step): clean (no ASan/LSan/UBSan
    report, exit 0)."""
    cc, reason = _sanitizer_compiler()
    if cc is None:
        pytest.skip(reason)
    from fmpy import read_model_description
    from .test_host import _plan, _unpack
    fmu = _fmu(native_reports, model)
    md = read_model_description(str(fmu))
    unpacked = _unpack(fmu, tmp_path / "fmu")
    src = unpacked / "sources"
    cfiles = sorted(src.glob("*.c"))
    lib = unpacked / "binaries" / "linux64" / f"{model}.so"
    common = ["-std=c99", "-g", "-O1", *SAN, f"-I{src}"]
    proc = subprocess.run(cc.split() + common + ["-fPIC", "-shared", *map(str, cfiles), "-o", str(lib), "-lm"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    host = tmp_path / "fob_host_san"
    proc = subprocess.run(cc.split() + common + [f"-I{toolchain.C_DIR / 'fmi2'}",
                                                 str(toolchain.C_DIR / "host" / "fob_host.c"), "-o", str(host), "-ldl"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    plan, inputs, *_ = _plan(md, unpacked, model, tmp_path, steps=300, extra=["cycles 20"])
    env = {**os.environ, **SAN_ENV}
    proc = subprocess.run([str(host), str(plan), str(inputs)], capture_output=True, text=True, timeout=600, env=env)
    _clean_sanitizer_run(proc, f"{model} in the sanitised C host")
    assert len(proc.stdout.strip().splitlines()) == 302   # header, t0, 300 steps
    fz = tmp_path / "fuzz_fmi2_san"
    proc = subprocess.run(cc.split() + common + ["-Wall", "-Wextra", "-pedantic", "-DFOB_FUZZ_MAIN",
                                                 *map(str, cfiles), str(FUZZ_C), "-o", str(fz), "-lm"],
                          capture_output=True, text=True)
    assert proc.returncode == 0 and "warning" not in proc.stderr, proc.stderr
    proc = subprocess.run([str(fz), "-gen", "300", "24"], capture_output=True, text=True, timeout=900, env=env)
    _clean_sanitizer_run(proc, f"{model}: fuzz_fmi2 -gen 300")
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("FUZZ_CASES"))
    print(f"\n{model} sanitised malformed-state cases: {line}")
    f = line.split()
    counts = dict(zip(f[2::2], map(int, f[3::2])))
    assert int(f[1]) == 300 and counts["accepted"] >= 10 and counts["steps_ok"] >= 100, line


@pytest.mark.slow
@pytest.mark.parametrize("model", ["TwoLinkWalker", "FractionalEstimator2", "RabbitGait", "Delay2"])
def test_libfuzzer_deserialize_set_step(native_reports, tmp_path, model):
    """libFuzzer (clang -fsanitize=fuzzer,address,undefined) on c/host/fuzz_fmi2.c linked with the
    FMU's sources/: fmi2DeSerializeFMUstate of raw/truncated/overwritten blobs, fmi2SetFMUstate,
    fmi2SetReal + fmi2DoStep, -runs=20000 -seed=1: no crash, no sanitizer report, no fmi2OK step
    with a non-finite output (the target aborts on one). Fopid2 is left to the stand-alone run
    above: every FMU state with other tunable gains re-creates its kernel (the SOE fit, ~15 ms)."""
    clang = shutil.which("clang")
    if clang is None:
        pytest.skip("clang is not installed (libFuzzer needs clang -fsanitize=fuzzer; apt-get install clang)")
    fmu = _fmu(native_reports, model)
    src, cfiles = _sources(fmu, tmp_path / "fmu")
    exe = tmp_path / "fuzz_fmi2"
    proc = subprocess.run([clang, "-std=c99", "-g", "-O1", "-fsanitize=fuzzer,address,undefined",
                           "-fno-sanitize-recover=undefined", f"-I{src}", *map(str, cfiles), str(FUZZ_C),
                           "-o", str(exe), "-lm"], capture_output=True, text=True)
    if proc.returncode != 0 and "libclang_rt.fuzzer" in proc.stderr + proc.stdout:
        pytest.skip(f"clang has no libFuzzer runtime (apt-get install libclang-rt-dev): {proc.stderr[-300:]}")
    assert proc.returncode == 0, proc.stderr
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    proc = subprocess.run([str(exe), "-runs=20000", "-seed=1", "-max_len=1024", "-len_control=0", "-timeout=20",
                           f"-artifact_prefix={tmp_path}/", str(corpus)],
                          capture_output=True, text=True, timeout=1200, env={**os.environ, **SAN_ENV})
    _clean_sanitizer_run(proc, f"{model}: libFuzzer")
    assert "Done 20000 runs" in proc.stderr, proc.stderr[-3000:]
    done = next(ln for ln in proc.stderr.splitlines() if "DONE" in ln)
    print(f"\n{model} libFuzzer: {done.strip()}")


# -- regressions of what the fuzz found ----------------------------------------------------------
@pytest.mark.parametrize("model, name, value", [
    ("TwoLinkWalker", "a", 1e300),          # M(q0) overflows: qdot = M^-1 p is NaN
    ("TwoLinkWalker", "t0", math.nan),      # last_impact_time = t0 was not checked
    ("TwoLinkWalker", "qdot0[1]", 1e200),   # p = M qdot0 finite, H = p.qdot / 2 = inf
    ("TwoLinkWalker", "kappa", 1e15),       # the 1 ms RK4 step ran away to H = inf
    ("Rabbit", "L_femur", 1e154),
])
def test_plant_refuses_extreme_parameters_at_the_setter(native_reports, open_native, model, name, value):
    """Found by the fuzz: finite but extreme plant parameters (and t0 = NaN) were accepted and the
    plant then stepped with NaN/inf outputs (first refused at fmi2ExitInitializationMode or by a
    Discard of the step). Now each is outside its range (ParamSpec.range, the model table): the
    setter is fmi2Error naming the variable, the value and the range, the value is not taken, and
    the instance initialises and steps with finite outputs."""
    f = open_native(_fmu(native_reports, model))
    f.fmu.setupExperiment(startTime=0.0)
    f.fmu.enterInitializationMode()
    before = f.get([name])
    assert _status_of(lambda: f.set(name, value)) == ERROR
    st, _, msg = f.log[-1]
    assert st == ERROR and f"parameter {name} = " in msg and "is outside" in msg and "not set" in msg, f.log[-3:]
    assert f.get([name]) == before
    f.fmu.exitInitializationMode()
    for k in range(20):
        f.fmu.doStep(k * 1e-3, 1e-3)
        assert all(math.isfinite(x) for x in f.get(f.names("output", "Real")))
