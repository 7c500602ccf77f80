"""The one FMI 2.0 shell through fmpy, on every native FMU that builds (Delay2 always).

Comparisons of FMU outputs with the harness (same kernel, other host) and with the Python delay
core are exact (==): the shell only moves numbers, so any difference is a plumbing bug.
"""

import ctypes
import math
import os
import struct
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from fobiped_fmu.fmi.table import FMU_NAMES
from fobiped_fmu.native.build import buildable_models
from fobiped_fmu.native.harness import NativeCore, python_core

from .conftest import NativeFmu, built_fmu

MODELS = buildable_models(FMU_NAMES)
H = 1e-3


def _status(exc_info):
    return exc_info.value.status


def _real_inputs(f):
    return f.names("input", "Real")


def _drive(f, k):
    """Deterministic Real inputs for step k: start value + a small wiggle (same for every host)."""
    vals = {}
    for j, n in enumerate(_real_inputs(f)):
        start = float(f.var[n].start or 0.0)
        vals[n] = start + 1e-3 * math.sin(0.37 * k + j)
    return vals


def _harness_inputs(core, vals, f):
    """The harness's input dict: the driven Real values, and every Integer input at the start value
    the FMU declares (its default loop's t0 value, fobiped_fmu.loop.starts), which the FMU holds
    when the host sets none."""
    out = {}
    for p in core.input_ports():
        names = p.element_names()
        if p.kind == "Real":
            arr = np.array([vals[n] for n in names]) if p.size else vals[names[0]]
        else:
            starts = [int(f.var[n].start) for n in names]
            arr = np.array(starts) if p.size else starts[0]
        out[p.name] = arr
    return out


@pytest.mark.parametrize("model", MODELS)
def test_fmpy_validate(native_reports, model):
    from fmpy.validation import validate_fmu
    path = built_fmu(native_reports, model)
    assert validate_fmu(str(path)) == []


def test_delay2_builds(native_reports):
    r = native_reports["Delay2"]
    assert not r.skipped and not r.problems and r.path.is_file()


def _var_rows(md, skip=frozenset()):
    return [(v.name, v.valueReference, v.causality, v.variability, v.initial, v.type, v.unit, v.start,
             v.description, v.declaredType) for v in md.modelVariables if v.name not in skip]


def _me_only(md):
    """The variables only the Model Exchange interface has: a native plant is an FMI 2.0 ME FMU too,
    whose state derivatives der(q[i]), der(p[i]) follow every CS variable with new value references
    (docs/model-exchange.md); the co-simulation interface is everything else."""
    return frozenset(u.variable.name for u in md.derivatives)


@pytest.mark.parametrize("model", MODELS)
def test_same_variables_as_pythonfmu(native_reports, python_fmu_dir, model):
    from fmpy import read_model_description
    nat = read_model_description(str(built_fmu(native_reports, model)))
    py = read_model_description(str(python_fmu_dir / f"{model}.fmu"))
    me_only = _me_only(nat)   # compare the CS variables (the ME-only ones come after them all)
    assert _var_rows(nat, me_only) == _var_rows(py)
    assert [(u.variable.name, [d.name for d in (u.dependencies or [])]) for u in nat.outputs] == \
        [(u.variable.name, [d.name for d in (u.dependencies or [])]) for u in py.outputs]
    assert [(u.variable.name, [d.name for d in (u.dependencies or [])]) for u in nat.initialUnknowns
            if u.variable.name not in me_only] == \
        [(u.variable.name, [d.name for d in (u.dependencies or [])]) for u in py.initialUnknowns]
    de_n, de_p = nat.defaultExperiment, py.defaultExperiment
    assert (de_n.startTime, de_n.stopTime, de_n.stepSize) == (de_p.startTime, de_p.stopTime, de_p.stepSize) \
        == ("0.0", "1.0", "0.001")
    assert [u.name for u in nat.unitDefinitions] == [u.name for u in py.unitDefinitions]
    assert nat.modelName == py.modelName and nat.description == py.description
    cs = nat.coSimulation
    assert (cs.needsExecutionTool, cs.canGetAndSetFMUstate, cs.canSerializeFMUstate,
            cs.canHandleVariableCommunicationStepSize) == (False, True, True, True)
    sources = nat.buildConfigurations[0].sourceFileSets[0].sourceFiles
    assert {"model.c", "fob_fmi2.c", "fob_common.c"} <= set(sources)
    import zipfile
    with zipfile.ZipFile(built_fmu(native_reports, model)) as zf:
        names = set(zf.namelist())
    assert {f"sources/{n}" for n in sources} <= names and "documentation/build.txt" in names


@pytest.mark.parametrize("model", MODELS)
def test_steps_equal_the_harness(native_reports, open_native, model):
    """FMU (shell + model.c table) and NativeCore (harness) run the same kernel: equal outputs bit
    for bit, in Initialization Mode and over 50 steps with the same inputs."""
    f = open_native(built_fmu(native_reports, model))
    core = NativeCore(model)
    f.fmu.setupExperiment(startTime=0.0)
    f.fmu.enterInitializationMode()
    vals = _drive(f, 0)
    for n, x in vals.items():
        f.set(n, x)
    init = f.outputs()
    f.fmu.exitInitializationMode()
    assert f.outputs() == init
    if core.sampled:   # step-0 evaluation at t0 with h = 1 ms, nothing committed
        blob = core.get_state()
        expect = dict(core.step(0.0, H, _harness_inputs(core, vals, f)))
        core.set_state(blob)
    else:
        expect = core.outputs
    assert init == _flat(core, expect)
    t = 0.0
    for k in range(50):
        vals = _drive(f, k)
        for n, x in vals.items():
            f.set(n, x)
        f.fmu.doStep(t, H)
        out = core.step(t, H, _harness_inputs(core, vals, f))
        assert f.outputs() == _flat(core, out), k
        t += H


def _flat(core, out):
    flat = []
    for p in core.output_ports():
        v = out[p.name]
        vals = np.ravel(v).tolist() if p.size else [v.item() if hasattr(v, "item") else v]
        flat.extend(float(x) if p.kind == "Real" else (bool(x) if p.kind == "Boolean" else int(x)) for x in vals)
    return flat


def test_delay2_equals_python_core(native_reports, open_native):
    f = open_native(built_fmu(native_reports, "Delay2"))
    f.init({"samples": 3})
    ref = python_core("Delay2", samples=3)
    rng = np.random.default_rng(1)
    t = 0.0
    assert f.outputs() == ref.outputs["y"].tolist()
    for k in range(300):
        u = rng.normal(size=2) * 10.0 ** rng.integers(-8, 6)   # |u| < 1e6: inside the input range (Port.range)
        f.fmu.setReal([f.vr["u[1]"], f.vr["u[2]"]], u.tolist())
        f.fmu.doStep(t, H)
        assert f.outputs() == ref.step(t, H, {"u": u})["y"].tolist(), k
        t += H


@pytest.mark.parametrize("model", MODELS)
def test_nonfinite_input_discards_and_recovers(native_reports, open_native, model):
    path = built_fmu(native_reports, model)
    f, twin = open_native(path), open_native(path, instance_name="twin")
    names = _real_inputs(f)
    if not names:
        pytest.skip(f"{model} has no Real input")
    for x in (f, twin):
        x.init()
    t = 0.0
    for k in range(3):
        for x in (f, twin):
            for n, v in _drive(x, k).items():
                x.set(n, v)
            x.fmu.doStep(t, H)
        t += H
    before = f.outputs()
    for bad in (float("nan"), float("inf"), -float("inf")):
        f.set(names[-1], bad)
        f.log.clear()
        with pytest.raises(FMICallException) as exc:
            f.fmu.doStep(t, H)
        assert _status(exc) == 2   # fmi2Discard
        assert f.outputs() == before
        msgs = [m for s, c, m in f.log if s == 2]
        assert msgs and "fmi2DoStep" in msgs[0] and "non-finite" in msgs[0], f.log
        assert names[-1].split("[")[0] in msgs[0] or any(n.split("[")[0] in msgs[0] for n in names), msgs[0]
    # fix the input: the instance carries on exactly as one that never saw the bad value
    for k in range(3, 8):
        for x in (f, twin):
            for n, v in _drive(x, k).items():
                x.set(n, v)
            x.fmu.doStep(t, H)
        assert f.outputs() == twin.outputs()
        t += H


@pytest.mark.parametrize("model", MODELS)
def test_fmu_state_round_trip_bit_exact(native_reports, open_native, model):
    f = open_native(built_fmu(native_reports, model))
    f.init()
    t = 0.0

    def run(k0, n):
        nonlocal t
        outs = []
        for k in range(k0, k0 + n):
            for name, v in _drive(f, k).items():
                f.set(name, v)
            f.fmu.doStep(t, H)
            outs.append(f.outputs())
            t += H
        return outs

    run(0, 20)
    t_saved = t
    state = f.fmu.getFMUstate()
    blob = f.fmu.serializeFMUstate(state)
    first = run(20, 30)
    # in-memory state
    f.fmu.setFMUstate(state)
    t = t_saved
    assert run(20, 30) == first
    # serialised state, into this instance and into a fresh one
    s2 = f.fmu.deSerializeFMUstate(blob)
    f.fmu.setFMUstate(s2)
    assert f.fmu.serializeFMUstate(f.fmu.getFMUstate()) == blob
    t = t_saved
    assert run(20, 30) == first
    orig = f
    g = open_native(built_fmu(native_reports, model), instance_name="fresh")
    g.init()
    s3 = g.fmu.deSerializeFMUstate(blob)
    g.fmu.setFMUstate(s3)
    f, t = g, t_saved
    assert run(20, 30) == first
    for st in (state, s2):
        orig.fmu.freeFMUstate(st)
    g.fmu.freeFMUstate(s3)


@pytest.mark.parametrize("model", MODELS)
def test_malformed_state_is_an_error_and_keeps_the_state(native_reports, open_native, model):
    f = open_native(built_fmu(native_reports, model))
    f.init()
    for k in range(5):
        for n, v in _drive(f, k).items():
            f.set(n, v)
        f.fmu.doStep(k * H, H)
    good = f.fmu.serializeFMUstate(f.fmu.getFMUstate())
    bad_blobs = {"empty": b"", "garbage": b"x" * len(good), "truncated": good[:-1], "longer": good + b"\0",
                 "magic": b"X" + good[1:], "guid": good[:20] + bytes([good[20] ^ 1]) + good[21:]}
    for what, blob in bad_blobs.items():
        f.log.clear()
        with pytest.raises(FMICallException) as exc:
            f.fmu.deSerializeFMUstate(blob)
        assert _status(exc) == 3, what   # fmi2Error
        assert any("fmi2DeSerializeFMUstate" in m for _, _, m in f.log), (what, f.log)
    # a kernel blob the kernel refuses: corrupt the kernel part's first byte (its tag)
    kernel_at = next(i for i in range(len(good) - 8, 0, -1)
                     if struct.unpack("<Q", good[i - 8:i])[0] == len(good) - i)
    corrupt = good[:kernel_at] + bytes([good[kernel_at] ^ 0xFF]) + good[kernel_at + 1:]
    s = f.fmu.deSerializeFMUstate(corrupt)
    f.log.clear()
    with pytest.raises(FMICallException) as exc:
        f.fmu.setFMUstate(s)
    assert _status(exc) == 3
    assert any("fmi2SetFMUstate" in m and "state kept" in m for _, _, m in f.log), f.log
    assert f.fmu.serializeFMUstate(f.fmu.getFMUstate()) == good


def test_wrong_call_order_is_an_error(native_reports, open_native):
    f = open_native(built_fmu(native_reports, "Delay2"))
    fm = f.fmu

    def error(call, *args):
        f.log.clear()
        with pytest.raises(FMICallException) as exc:
            call(*args)
        assert _status(exc) == 3
        assert f.log and f.log[-1][0] == 3, f.log
        return f.log[-1][2]

    assert "fmi2DoStep: not allowed in Instantiated" in error(fm.doStep, 0.0, H)
    assert "fmi2ExitInitializationMode: not allowed in Instantiated" in error(fm.exitInitializationMode)
    assert "fmi2Terminate: not allowed in Instantiated" in error(fm.terminate)
    fm.setupExperiment(startTime=0.0)
    fm.enterInitializationMode()
    assert "fmi2EnterInitializationMode: not allowed in Initialization Mode" in error(fm.enterInitializationMode)
    assert "fmi2SetupExperiment: not allowed in Initialization Mode" in error(fm.setupExperiment)
    assert "fmi2DoStep: not allowed in Initialization Mode" in error(fm.doStep, 0.0, H)
    fm.exitInitializationMode()
    assert "fmi2ExitInitializationMode: not allowed in Step Mode" in error(fm.exitInitializationMode)
    fm.doStep(0.0, H)
    fm.terminate()
    assert "fmi2DoStep: not allowed in Terminated" in error(fm.doStep, H, H)
    assert "fmi2SetReal: not allowed in Terminated" in error(fm.setReal, [0], [1.0])
    # reading after terminate is allowed: one step of samples = 1 delays the inputs, never set, so
    # held at the start values the FMU declares (the default loop's t0 values, not 0)
    assert fm.getReal([2, 3]) == [float(f.var["u[1]"].start), float(f.var["u[2]"].start)]
    fm.reset()   # back to Instantiated, starts reloaded: a full run again
    f.init({"samples": 2})
    fm.setReal([0], [5.0])
    fm.doStep(0.0, H)
    fm.doStep(H, H)
    assert fm.getReal([2]) == [5.0]


def test_access_errors_name_the_variable(native_reports, open_native):
    f = open_native(built_fmu(native_reports, "Delay2"))
    fm = f.fmu

    def error(call, *args):
        f.log.clear()
        with pytest.raises(FMICallException) as exc:
            call(*args)
        assert _status(exc) == 3
        return f.log[-1][2]

    assert "unknown value reference 99" in error(fm.getReal, [99])
    assert "u[1] (value reference 0) is Real, not Integer" in error(fm.getInteger, [0])
    assert "y[1] (value reference 2) is an output: it cannot be set" in error(fm.setReal, [2], [1.0])
    assert "samples (value reference 4) is an Integer: a Real accessor gave 2.5" in error(fm.setReal, [4], [2.5])
    assert "gave 1e+300" in error(fm.setReal, [4], [1e300])   # out of the Integer range
    assert "gave nan" in error(fm.setReal, [4], [float("nan")])
    fm.setReal([4], [3.0])   # a Real accessor sets an Integer parameter from an integral value
    assert fm.getInteger([4]) == [3] and fm.getReal([4]) == [3.0]
    # a refused multi-set changes nothing (checked in full first)
    with pytest.raises(FMICallException):
        fm.setReal([0, 4], [7.0, 2.5])
    assert fm.getReal([0]) == [float(f.var["u[1]"].start)]   # still its declared start value
    f.init()
    assert "parameter samples = 4 cannot be changed after initialisation (fixed)" in error(fm.setInteger, [4], [4])
    fm.setInteger([4], [3])   # the value it holds: accepted (no-op)
    # a parameter out of its range in Initialization Mode: the setter refuses it (Error naming the
    # value and the range, not set; issue 26's range checks, before the kernel's own check at
    # exitInitializationMode), the instance alive and fixable
    g = open_native(built_fmu(native_reports, "Delay2"), instance_name="g")
    g.fmu.setupExperiment(startTime=0.0)
    g.fmu.enterInitializationMode()
    with pytest.raises(FMICallException) as exc:
        g.fmu.setInteger([4], [0])
    assert _status(exc) == 3
    assert "fmi2SetInteger: parameter samples = 0 is outside [1, 50]" in g.log[-1][2] and "not set" in g.log[-1][2]
    assert g.fmu.getInteger([4]) == [int(g.var["samples"].start)]
    g.fmu.setInteger([4], [1])
    g.fmu.exitInitializationMode()
    g.fmu.doStep(0.0, H)


def test_instantiate_refuses_wrong_guid_and_type(native_reports):
    from fmpy.fmi2 import fmi2CoSimulation, fmi2ModelExchange
    f = NativeFmu(built_fmu(native_reports, "Delay2"))
    try:
        cb = ctypes.byref(f.callbacks)
        inst = f.fmu.fmi2Instantiate
        assert inst(b"x", fmi2CoSimulation, b"{not-the-guid}", b"", cb, 0, 0) is None
        assert "GUID" in f.log[-1][2]
        assert inst(b"x", fmi2ModelExchange, f.md.guid.encode(), b"", cb, 0, 0) is None
        assert "co-simulation" in f.log[-1][2]
    finally:
        f.close()


def test_call_on_freed_instance_is_reported_not_a_crash(native_reports, tmp_path):
    """Double free and a call on a freed instance, in a child process (a crash would kill it)."""
    path = built_fmu(native_reports, "Delay2")
    code = textwrap.dedent(f"""
        import ctypes, sys
        sys.path.insert(0, {str(os.path.dirname(__file__))!r})
        from conftest import NativeFmu
        f = NativeFmu({str(path)!r})
        c = f.fmu.component
        f.fmu.fmi2FreeInstance(c)
        f.fmu.fmi2FreeInstance(c)                   # double free
        st = f.fmu.fmi2DoStep(c, 0.0, 1e-3, 1)      # call on a freed instance (fmpy raises on status)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert proc.returncode in (0, 1), proc.stderr   # 1: fmpy's exception for the Error status; no signal
    assert "fmi2FreeInstance called on an unknown or freed instance" in proc.stderr
    assert "fmi2DoStep called on an unknown or freed instance" in proc.stderr
    assert "status 3" in proc.stderr


def _rss_kb():
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def test_instantiate_step_free_cycles_rss(native_reports):
    """10 000 instantiate / init / 10 steps / free cycles: RSS growth per cycle (goal 0.1 kB; the
    assertion is a generous 1 kB per cycle, the Python loop itself allocates a little)."""
    f = NativeFmu(built_fmu(native_reports, "Delay2"))
    fm = f.fmu
    try:
        cb = ctypes.byref(f.callbacks)
        guid = f.md.guid.encode()
        vr = (ctypes.c_uint * 2)(0, 1)
        u = (ctypes.c_double * 2)(1.0, 2.0)
        # fmpy's wrappers check the status (raise on failure); the component is a raw pointer
        inst, free = fm.fmi2Instantiate, fm.fmi2FreeInstance

        def cycle():
            c = inst(b"cycle", 1, guid, b"", cb, 0, 0)
            fm.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 1.0)
            fm.fmi2EnterInitializationMode(c)
            fm.fmi2ExitInitializationMode(c)
            for k in range(10):
                fm.fmi2SetReal(c, vr, 2, u)
                fm.fmi2DoStep(c, k * 1e-3, 1e-3, 1)
            fm.fmi2Terminate(c)
            free(c)

        for _ in range(1000):   # warm-up (allocator arenas, ctypes caches)
            cycle()
        r0 = _rss_kb()
        n = 10_000
        for _ in range(n):
            cycle()
        growth = (_rss_kb() - r0) / n
        print(f"\nRSS growth over {n} instantiate/step/free cycles: {growth:.4f} kB per cycle "
              f"(goal <= 0.1 kB)")
        assert growth < 1.0
    finally:
        f.close()
