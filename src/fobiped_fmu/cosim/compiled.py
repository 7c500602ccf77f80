"""An algorithm's step plan run by a few lines of C: one ctypes call makes all its FMI calls.

With native FMUs a block's doStep costs 0.1-3 µs, and the master's own Python (one closure and
one ctypes call with argument conversion per Set/Get/doStep, the discrete-input change test) was
most of a step. :class:`CompiledPlan` takes the same :class:`~fobiped_fmu.cosim.algorithms.StepPlan`
(the same calls in the same order, built by the same ``plan()``) and hands its two halves (before
and after the row) to ``fob_plan_run`` below: per call the FMU's own C function pointer, its
instance, its value-reference array and value buffer (those the Python closures pass, built once
by :class:`~fobiped_fmu.cosim.adapter.Block`), the gather of a Set's values from the value store,
and for Integer/Boolean inputs the change test of the Python closure (the type's whole store
against its bytes when last sent, the same buffers, see Block.add_inputs). Nothing is allocated
and nothing is looked up per step. A call returning more than fmi2Warning stops the plan there,
and Python raises the same FmuStepError the closure would have raised (Block.check).

The C is compiled on first use with the native toolchain's compiler (``$CC``, cc, gcc, clang) into
the user cache (``<cache>/fobiped_fmu/master/``, keyed by the source's hash); where no compiler
is found, a compile fails, a slave's calls are not C functions (an ME driver, an instrumented dll)
or ``FOBIPED_COMPILED_PLAN=0`` is set, the master runs the Python closures: the same calls, the
same results (tests/cosim/test_compiled_plan.py compares both bit for bit).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
from pathlib import Path
from typing import Sequence

import numpy as np

SOURCE = r"""
#include <stddef.h>
#include <stdint.h>
#include <string.h>

typedef int (*fob_set_fn)(void *c, const unsigned int *vr, size_t n, const void *v);
typedef int (*fob_get_fn)(void *c, const unsigned int *vr, size_t n, void *v);
typedef int (*fob_step_fn)(void *c, double t, double h, int no_set_prior);

enum { FOB_SET = 0, FOB_SET_DISCRETE = 1, FOB_STEP = 2, FOB_GET = 3, FOB_RECORD = 4 };

typedef struct {
    int kind;
    int elem;                 /* bytes per value: 8 (Real) or 4 (Integer, Boolean) */
    void *fn;                 /* the FMU's fmi2SetX, fmi2GetX or fmi2DoStep */
    void *comp;               /* its fmi2Component */
    const unsigned int *vrs;
    size_t n;
    const char *store;        /* SET*, RECORD: the type's value store */
    const intptr_t *idx;      /* SET*, RECORD: gather buf[i] = store[idx[i]]; NULL: buf points into the store */
    char *buf;                /* the values passed to the call; RECORD: row 0 of the recorder's block */
    char *last;               /* SET_DISCRETE: the whole store as last sent */
    size_t store_bytes;       /* SET_DISCRETE: bytes of the store; RECORD: bytes of one row of the block */
    int32_t *valid;           /* SET_DISCRETE: nonzero when last holds a sent store */
} fob_op;

static void gather(const fob_op *op, char *dest)
{
    size_t i;
    if (op->elem == 8) {
        const uint64_t *s = (const uint64_t *)op->store;
        uint64_t *d = (uint64_t *)dest;
        for (i = 0; i < op->n; i++) d[i] = s[op->idx[i]];
    } else {
        const uint32_t *s = (const uint32_t *)op->store;
        uint32_t *d = (uint32_t *)dest;
        for (i = 0; i < op->n; i++) d[i] = s[op->idx[i]];
    }
}

/* Run ops[0..n_ops) at (t, h); RECORD ops write row ``row`` of their block (none when row < 0).
   Returns 0, or i + 1 when ops[i] returned a status > fmi2Warning (stored in *status); the ops
   after it are not run. */
int fob_plan_run(const fob_op *ops, int n_ops, double t, double h, long row, int *status)
{
    int i, st = 0;
    for (i = 0; i < n_ops; i++) {
        const fob_op *op = &ops[i];
        switch (op->kind) {
        case FOB_SET_DISCRETE:
            if (*op->valid && memcmp(op->store, op->last, op->store_bytes) == 0) continue;
            if (op->idx) gather(op, op->buf);
            st = ((fob_set_fn)op->fn)(op->comp, op->vrs, op->n, op->buf);
            if (st > 1) break;
            memcpy(op->last, op->store, op->store_bytes);
            *op->valid = 1;
            continue;
        case FOB_SET:
            if (op->idx) gather(op, op->buf);
            st = ((fob_set_fn)op->fn)(op->comp, op->vrs, op->n, op->buf);
            break;
        case FOB_STEP:
            st = ((fob_step_fn)op->fn)(op->comp, t, h, 1);
            break;
        case FOB_RECORD:
            if (row >= 0) gather(op, op->buf + (size_t)row * op->store_bytes);
            continue;
        default:
            st = ((fob_get_fn)op->fn)(op->comp, op->vrs, op->n, op->buf);
            break;
        }
        if (st > 1) {
            *status = st;
            return i + 1;
        }
    }
    return 0;
}
"""

SET, SET_DISCRETE, STEP, GET, RECORD = 0, 1, 2, 3, 4


class _Op(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_int), ("elem", ctypes.c_int), ("fn", ctypes.c_void_p),
                ("comp", ctypes.c_void_p), ("vrs", ctypes.c_void_p), ("n", ctypes.c_size_t),
                ("store", ctypes.c_void_p), ("idx", ctypes.c_void_p), ("buf", ctypes.c_void_p),
                ("last", ctypes.c_void_p), ("store_bytes", ctypes.c_size_t), ("valid", ctypes.c_void_p)]


_LIB: list = []   # [the loaded library or None], once per process


def _cache_dir() -> Path:
    from fobiped_fmu.resources import user_cache_dir

    return user_cache_dir().parent / "master"


def library():
    """The compiled ``fob_plan_run`` (ctypes function), or None (no compiler, a failed compile, or
    ``FOBIPED_COMPILED_PLAN=0``). Compiled once into the user cache, loaded once per process."""
    if os.environ.get("FOBIPED_COMPILED_PLAN", "1").strip() == "0":
        return None
    if _LIB:
        return _LIB[0]
    fn = None
    try:
        from fobiped_fmu.native import toolchain

        cc = toolchain.find_compiler()
        flags = ("-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra")
        key = hashlib.sha256("\0".join([SOURCE, cc, *flags]).encode()).hexdigest()[:16]
        out = _cache_dir() / f"fob_plan-{key}.so"
        if not out.exists():
            src = out.with_suffix(".c")
            out.parent.mkdir(parents=True, exist_ok=True)
            tmp = src.with_name(f".{src.name}.{os.getpid()}")
            tmp.write_text(SOURCE)
            os.replace(tmp, src)
            toolchain.compile_shared([src], out, flags=flags, include_dirs=(), cc=cc)
        fn = ctypes.CDLL(str(out)).fob_plan_run
        fn.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_double, ctypes.c_long,
                       ctypes.POINTER(ctypes.c_int)]
        fn.restype = ctypes.c_int
    except Exception:   # no compiler, no writable cache, a failed compile: the Python closures run
        fn = None
    _LIB.append(fn)
    return fn


class _Half:
    """A list of ops (a plan's half, or a whole step with the recorder's row) as a C array."""

    def __init__(self, specs: Sequence, run):
        self.specs = list(specs)
        self.n = len(self.specs)
        self.array = (_Op * max(self.n, 1))()
        for slot, s in zip(self.array, self.specs):
            for name, value in s.fields.items():
                setattr(slot, name, value)
        self.ptr = ctypes.cast(self.array, ctypes.c_void_p)
        self.status = ctypes.c_int(0)
        self.status_ref = ctypes.byref(self.status)
        self.run_c = run

    def run(self, t: float, h: float, row: int = -1) -> None:
        if self.n:
            failed = self.run_c(self.ptr, self.n, t, h, row, self.status_ref)
            if failed:
                self.specs[failed - 1].fail(self.status.value, t)


class _RecordSpec:
    """A row of the recorder as a C op: ``block[row] = store[idx]`` (block: (rows, n), C order)."""

    def __init__(self, store, idx, block):
        self.keep = (store, idx, block)
        self.fields = dict(kind=RECORD, elem=store.itemsize, n=len(idx), store=store.ctypes.data,
                           idx=idx.ctypes.data, buf=block.ctypes.data, store_bytes=block.strides[0])

    def fail(self, status, t):  # pragma: no cover - a record op makes no FMI call
        raise AssertionError("a record op cannot fail")


class CompiledPlan:
    """A StepPlan run in C: ``run(t, h, record_row=None)`` as StepPlan.run.

    :meth:`attach_record` (the master's run) adds the recorder's row to the C ops: a step with that
    ``record_row`` is then one C call (its ops, the row ``record_row.row[0]`` written between the
    halves as the Python record_row does); any other record_row is called from Python."""

    def __init__(self, plan, run):
        self._run = run
        self._before_specs = [op.spec for op in plan.before]
        self._after_specs = [op.spec for op in plan.after]
        self.before = _Half(self._before_specs, run)
        self.after = _Half(self._after_specs, run)
        self.whole = _Half(self._before_specs + self._after_specs, run)
        self._record_fn = None
        self._recorded = None

    def attach_record(self, record_row, takes, row: list) -> None:
        """``takes``: [(store, idx, block)] that ``record_row()`` copies into row ``row[0]``."""
        if any(not (b.flags.c_contiguous and b.dtype == s.dtype and len(i) == b.shape[1]) for s, i, b in takes):
            return   # not the layout the C gather writes: record_row runs in Python
        recs = [_RecordSpec(s, np.ascontiguousarray(i, dtype=np.intp), b) for s, i, b in takes]
        self._recorded = _Half(self._before_specs + recs + self._after_specs, self._run)
        self._record_fn, self._row = record_row, row

    def detach_record(self) -> None:
        self._record_fn = self._recorded = None

    def run(self, t: float, h: float, record_row=None) -> None:
        if record_row is None:
            self.whole.run(t, h)
        elif record_row is self._record_fn:
            self._recorded.run(t, h, self._row[0])
        else:
            self.before.run(t, h)
            record_row()
            self.after.run(t, h)


def compile_plan(plan):
    """The CompiledPlan of ``plan`` (a StepPlan), or None when it cannot run in C (see the module
    docstring): then the plan's Python closures run."""
    ops = list(plan.before) + list(plan.after)
    if not all(getattr(op, "spec", None) is not None for op in ops):
        return None
    run = library()
    if run is None:
        return None
    return CompiledPlan(plan, run)


__all__ = ["CompiledPlan", "compile_plan", "library", "SOURCE"]
