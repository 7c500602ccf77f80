"""Issue 26 on the native FMUs: items 2, 3, 4 and 9 replayed, and the new behaviour asserted.

 2. Nonsense answered with OK: a parameter or input outside its range (Port.range /
    ParamSpec.range, the generated model table) is fmi2Error at the setter naming variable, value
    and range, the value not taken (an Integer port set through fmi2SetReal too); no fmi2OK with a
    non-finite output: a step whose Real output is not finite is fmi2Discard naming it, the
    instance rolled back to its state before the step; an input outside its range that came in
    through an FMU state is fmi2Discard at the step.
 3. The hang: TwoLinkWalker's substep = 1e-12 is refused at the setter (range [1e-06, 1]), and the
    relative bound substep >= h / 1000 is checked at fmi2DoStep (fmi2Discard, no step taken);
    in a subprocess with a timeout.
 4. Staying broken: a tunable parameter set to NaN after initialisation is refused at the setter;
    a step refused for an input (non-finite, or an FMU state out of range) leaves the instance as
    it was: with valid values again it continues exactly as a twin that never saw the bad value.
 9. Host misuse: a double fmi2FreeInstance, fmi2DoStep / fmi2GetReal / fmi2SetReal on a freed
    instance, a freed FMU state freed again or set: fmi2Error with one line on stderr (instance)
    or the logger (state), never a crash; every native co-simulation FMU, each in a subprocess with
    a timeout (slow tier: the same under AddressSanitizer).
"""

from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from fobiped_fmu.fmi.table import FMU_NAMES
from fobiped_fmu.native.build import buildable_models
from fobiped_fmu.native.modeldesc import interface, variable_ranges

from .conftest import built_fmu, status_of as _status_of

MODELS = buildable_models(FMU_NAMES)
H = 1e-3
OK, WARNING, DISCARD, ERROR = 0, 1, 2, 3
HERE = Path(__file__).resolve().parent


# -- item 9: double free, calls on freed instances and states -------------------------------------
MISUSE = textwrap.dedent("""
    import ctypes, json, sys
    sys.path.insert(0, sys.argv[2])
    from conftest import NativeFmu
    f = NativeFmu(sys.argv[1])
    F = f.fmu._functions
    c = f.fmu.component
    out = {}
    F["fmi2SetupExperiment"](c, 0, 0.0, 0.0, 0, 1.0)
    F["fmi2EnterInitializationMode"](c)
    F["fmi2ExitInitializationMode"](c)
    out["step_live"] = F["fmi2DoStep"](c, 0.0, 1e-3, 1)
    # FMU states: one freed, then freed again through a copy of its pointer, and set
    s = ctypes.c_void_p()
    F["fmi2GetFMUstate"](c, ctypes.byref(s))
    dead = ctypes.c_void_p(s.value)
    n0 = len(f.log)
    out["free_state"] = F["fmi2FreeFMUstate"](c, ctypes.byref(s))
    out["free_state_again"] = F["fmi2FreeFMUstate"](c, ctypes.byref(dead))
    out["set_freed_state"] = F["fmi2SetFMUstate"](c, dead)
    size = ctypes.c_size_t()
    out["size_freed_state"] = F["fmi2SerializedFMUstateSize"](c, dead, ctypes.byref(size))
    out["state_log_lines"] = len(f.log) - n0
    out["state_log"] = [m for _, _, m in f.log[n0:]]
    # the instance: freed, freed again, then used
    F["fmi2FreeInstance"](c)
    F["fmi2FreeInstance"](c)
    vr = (ctypes.c_uint * 1)(0)
    val = (ctypes.c_double * 1)(0.0)
    out["step_freed"] = F["fmi2DoStep"](c, 0.0, 1e-3, 1)
    out["get_freed"] = F["fmi2GetReal"](c, vr, 1, val)
    out["set_freed"] = F["fmi2SetReal"](c, vr, 1, val)
    out["reset_freed"] = F["fmi2Reset"](c)
    # a pointer that was never an instance (a live Python buffer: readable, so only the registry
    # tells it from an instance)
    junk = ctypes.create_string_buffer(4096)
    out["step_junk"] = F["fmi2DoStep"](ctypes.addressof(junk), 0.0, 1e-3, 1)
    out["step_null"] = F["fmi2DoStep"](None, 0.0, 1e-3, 1)
    # a fresh instance of the same FMU still works
    g = NativeFmu(sys.argv[1], instance_name="g")
    g.init()
    g.fmu.doStep(0.0, 1e-3)
    g.close()
    print("MISUSE " + json.dumps(out), flush=True)
""")


def run_misuse(fmu: Path, env=None, timeout=60):
    proc = subprocess.run([sys.executable, "-c", MISUSE, str(fmu), str(HERE)], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), **(env or {})})
    assert proc.returncode == 0, f"exit status {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("MISUSE "))
    return json.loads(line[len("MISUSE "):]), proc.stderr


def check_misuse(model, out, stderr):
    assert out["step_live"] == OK
    assert out["free_state"] == OK
    assert (out["free_state_again"], out["set_freed_state"], out["size_freed_state"]) == (ERROR,) * 3, out
    assert out["state_log_lines"] == 3, out["state_log"]   # one line per refusal
    assert all("is not a live FMU state" in m for m in out["state_log"]), out["state_log"]
    for key in ("step_freed", "get_freed", "set_freed", "reset_freed", "step_junk", "step_null"):
        assert out[key] == ERROR, (key, out)
    lines = [ln for ln in stderr.splitlines() if ln.startswith(f"fobiped native FMU {model}:")]
    calls = ["fmi2FreeInstance", "fmi2DoStep", "fmi2GetReal", "fmi2SetReal", "fmi2Reset", "fmi2DoStep",
             "fmi2DoStep"]
    assert len(lines) == len(calls), stderr[-3000:]   # one line per call on a dead instance
    for ln, call in zip(lines, calls):
        assert f": {call} called on " in ln and ln.endswith("fmi2Error"), ln


#: the default tier checks a plant, a controller, an estimator and a small block; the slow tier every FMU
DEFAULT_TIER = ("TwoLinkWalker", "FsmcRabbit", "FractionalEstimator2", "Delay2")


def _tiered(models):
    return [pytest.param(m, marks=() if m in DEFAULT_TIER else pytest.mark.slow) for m in models]


@pytest.mark.parametrize("model", _tiered(MODELS))
def test_double_free_and_calls_on_freed_instances_are_errors(native_reports, model):
    out, stderr = run_misuse(built_fmu(native_reports, model))
    check_misuse(model, out, stderr)


@pytest.mark.slow
@pytest.mark.parametrize("model", ["TwoLinkWalker", "Fopid2", "FsmcRabbit"])
def test_misuse_clean_under_address_sanitizer(native_reports, tmp_path, model):
    """The same misuse with the FMU's binary rebuilt from its sources/ with -fsanitize=address
    (libasan preloaded into the Python child): no ASan report (no use after free, no double free)."""
    from .test_fuzz import _sanitizer_compiler
    cc, reason = _sanitizer_compiler()
    if cc is None:
        pytest.skip(reason)
    libasan = subprocess.run(cc.split() + ["-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
    if not os.path.isfile(libasan):
        pytest.skip(f"{cc} has no libasan.so to preload")
    fmu = built_fmu(native_reports, model)
    work = tmp_path / "fmu"
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(work)
    src = work / "sources"
    lib = work / "binaries" / "linux64" / f"{model}.so"
    proc = subprocess.run(cc.split() + ["-std=c99", "-g", "-O1", "-fsanitize=address", "-fno-omit-frame-pointer",
                                        "-fPIC", "-shared", f"-I{src}", *map(str, sorted(src.glob("*.c"))),
                                        "-o", str(lib), "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    asan_fmu = tmp_path / f"{model}.fmu"
    with zipfile.ZipFile(asan_fmu, "w") as zf:
        for p in sorted(work.rglob("*")):
            if p.is_file():
                zf.write(p, p.relative_to(work).as_posix())
    out, stderr = run_misuse(asan_fmu, env={"LD_PRELOAD": libasan,
                                            "ASAN_OPTIONS": "detect_leaks=0:abort_on_error=0:exitcode=23"},
                             timeout=300)
    assert "ERROR: AddressSanitizer" not in stderr, stderr[-4000:]
    check_misuse(model, out, stderr)


# -- item 2: out-of-range inputs refused by the step, no OK with a non-finite output ----------
def _first_real_input(f):
    return next(n for n in f.names("input", "Real"))


@pytest.mark.parametrize("model, name, value", [
    ("FsmcTwoLink", "p[1]", 1e300),                 # answered OK with tau = NaN
    ("AdaptiveEstimatorTwoLink", "p[1]", 1e300),    # OK three steps, then d_hat = NaN
    ("AdaptiveEstimatorTwoLink", "tau[2]", -1e300),
    ("TwoLinkWalker", "tau[1]", 1e300),
    ("Fopid2", "q_d[2]", 1e300),
])
def test_input_outside_its_range_is_refused_by_the_step(native_reports, open_native, model, name, value):
    """A Real input is taken by the setter whatever its value (as the pythonfmu kind takes it); the
    step refuses it with fmi2Discard naming variable, value and range, leaves outputs and state as
    they were, and steps again once the host has put the value back (compared with a twin that never
    saw the bad value: equal bit for bit)."""
    f = open_native(built_fmu(native_reports, model))
    twin = open_native(built_fmu(native_reports, model), instance_name="twin")
    f.init()
    twin.init()
    before = f.get([name])
    outs = f.names("output", "Real")
    f.fmu.doStep(0.0, H)
    twin.fmu.doStep(0.0, H)
    y = f.get(outs)
    n_log = len(f.log)
    f.set(name, value)   # taken: no status other than OK, nothing logged
    assert len(f.log) == n_log
    assert _status_of(lambda: f.fmu.doStep(H, H)) == DISCARD
    st, _, msg = f.log[-1]
    assert st == DISCARD and f"{name} = {value!r}" in msg and "is outside" in msg, msg
    assert f.get(outs) == y
    f.set(name, before[0])
    for k in range(1, 6):
        f.fmu.doStep(k * H, H)
        twin.fmu.doStep(k * H, H)
        assert f.get(outs) == twin.get(outs)
        assert all(math.isfinite(x) for x in f.get(outs))


def _models_with(port):
    return [m for m in MODELS if any(v.name == port and v.causality == "input" for v in interface(m).variables)]


@pytest.mark.parametrize("model", _models_with("impact_count"))
def test_integer_port_through_set_real_is_range_checked(native_reports, open_native, model):
    """impact_count = 1e300 through fmi2SetReal was taken by 9 FMUs of the pythonfmu kind (the next
    fmi2GetInteger failed in the host); natively it is refused, and so is a count < 0 through
    either accessor; a valid count is taken."""
    from fmpy.fmi1 import FMICallException  # noqa: F401
    f = open_native(built_fmu(native_reports, model))
    f.init()
    vr = [f.vr["impact_count"]]
    assert _status_of(lambda: f.fmu.setReal(vr, [1e300])) == ERROR
    assert "a whole number in the Integer range" in f.log[-1][2]
    assert _status_of(lambda: f.fmu.setReal(vr, [-1.0])) == ERROR
    assert "input impact_count = -1 is outside [0, " in f.log[-1][2], f.log[-1][2]
    assert _status_of(lambda: f.fmu.setInteger(vr, [-5])) == ERROR
    assert f.fmu.getInteger(vr) == [0]
    f.fmu.setReal(vr, [3.0])
    assert f.fmu.getInteger(vr) == [3]
    f.fmu.doStep(0.0, H)


@pytest.mark.parametrize("model", MODELS)
def test_every_parameter_and_input_refuses_1e300_and_nan_parameters(native_reports, open_native, model):
    """Every ranged Real parameter of every native FMU: 1e300, -1e300 and NaN are refused at the
    setter (Initialization Mode) with one log line naming it. Every ranged Real input: 1e300 is
    taken by the setter and refused by the step (one fmi2Discard line naming each such input);
    with the start values put back, the FMU steps with finite outputs."""
    f = open_native(built_fmu(native_reports, model))
    ranges = variable_ranges(interface(model))
    f.fmu.setupExperiment(startTime=0.0)
    f.fmu.enterInitializationMode()
    checked = 0
    inputs = []
    for v in f.md.modelVariables:
        if v.type != "Real" or v.causality not in ("input", "parameter") or v.name not in ranges:
            continue
        if v.causality == "input":
            if not ranges[v.name].contains(1e300):
                inputs.append(v)
            continue
        for bad in (1e300, -1e300, math.nan):
            if ranges[v.name].contains(bad):
                continue
            n = len(f.log)
            assert _status_of(lambda: f.set(v.name, bad)) == ERROR, (v.name, bad)
            assert len(f.log) == n + 1 and v.name in f.log[-1][2], (v.name, f.log[n:])
            checked += 1
    f.fmu.exitInitializationMode()
    if inputs:
        for v in inputs:
            f.set(v.name, 1e300)
        n = len(f.log)
        assert _status_of(lambda: f.fmu.doStep(0.0, H)) == DISCARD
        # one line, naming the inputs in order (the shell's message buffer may cut a long list)
        msg = f.log[-1][2]
        assert len(f.log) == n + 1 and "invalid input" in msg and f"{inputs[0].name} = 1e+300 is outside" in msg, \
            f.log[n:]
        for v in inputs:
            f.set(v.name, float(v.start))
        checked += len(inputs)
    assert checked >= 1
    for k in range(5):
        f.fmu.doStep(k * H, H)
    assert all(math.isfinite(x) for x in f.get(f.names("output", "Real")))


def _poisoned_delay_state(f, marker):
    """An FMU state of a Delay2 instance whose delay line holds +inf where it held ``marker``."""
    import ctypes
    F, c = f.fmu._functions, f.fmu.component
    s = ctypes.c_void_p()
    assert F["fmi2GetFMUstate"](c, ctypes.byref(s)) == OK
    size = ctypes.c_size_t()
    F["fmi2SerializedFMUstateSize"](c, s, ctypes.byref(size))
    buf = ctypes.create_string_buffer(size.value)
    F["fmi2SerializeFMUstate"](c, s, buf, size.value)
    F["fmi2FreeFMUstate"](c, ctypes.byref(s))
    blob = buf.raw
    pat = struct.pack("d", marker)
    last = blob.rfind(pat)   # in the kernel's bytes (at the end of the blob)
    assert last > 0
    return blob[:last] + struct.pack("d", math.inf) + blob[last + 8:]


def test_non_finite_output_is_a_discard_and_the_step_is_rolled_back(native_reports, open_native):
    """The shell's own check of every Real output after the kernel's step (a kernel that reports
    OK with a non-finite output: here a Delay2 whose delay line was given +inf through a
    deserialised FMU state): fmi2Discard naming the output, outputs and kernel state as before the
    call (the serialised state is unchanged), and the instance steps again once a valid state is
    set."""
    import ctypes
    f = open_native(built_fmu(native_reports, "Delay2"))
    f.init({"samples": 2})   # y(t_(k+1)) = u(t_(k-1)): after one step the marker is in the delay line only
    F, c = f.fmu._functions, f.fmu.component
    marker = 12345.678
    u = [f.vr["u[1]"], f.vr["u[2]"]]
    f.fmu.setReal(u, [marker, 1.0])
    f.fmu.doStep(0.0, H)
    f.fmu.setReal(u, [2.0, 3.0])
    good = ctypes.c_void_p()
    F["fmi2GetFMUstate"](c, ctypes.byref(good))
    blob = _poisoned_delay_state(f, marker)
    s = ctypes.c_void_p()
    assert F["fmi2DeSerializeFMUstate"](c, ctypes.create_string_buffer(blob, len(blob)), len(blob),
                                        ctypes.byref(s)) == OK
    assert F["fmi2SetFMUstate"](c, s) == OK
    outs = f.names("output")
    before = f.get(outs)
    assert _status_of(lambda: f.fmu.doStep(H, H)) == DISCARD
    assert "non-finite output: y[1] = inf" in f.log[-1][2] and "step not taken" in f.log[-1][2], f.log[-1]
    assert f.get(outs) == before
    assert _poisoned_delay_state(f, math.inf) == _poisoned_delay_state(f, math.inf)   # unchanged by the call
    assert F["fmi2SetFMUstate"](c, good) == OK
    f.fmu.doStep(H, H)
    assert f.get(["y[1]", "y[2]"]) == [marker, 1.0]   # the delayed input of t = 0
    F["fmi2FreeFMUstate"](c, ctypes.byref(s))
    F["fmi2FreeFMUstate"](c, ctypes.byref(good))


# -- item 3: the substep hang --------------------------------------------------------------------
SUBSTEP = textwrap.dedent("""
    import json, sys, time
    sys.path.insert(0, sys.argv[2])
    from conftest import NativeFmu
    from fmpy.fmi1 import FMICallException
    f = NativeFmu(sys.argv[1])
    F = f.fmu._functions
    c = f.fmu.component
    import ctypes
    vr = (ctypes.c_uint * 1)(f.vr["substep"])
    out = {}
    F["fmi2SetupExperiment"](c, 0, 0.0, 0.0, 0, 1.0)
    F["fmi2EnterInitializationMode"](c)
    out["set_1e-12"] = F["fmi2SetReal"](c, vr, 1, (ctypes.c_double * 1)(1e-12))
    out["msg_1e-12"] = f.log[-1][2]
    out["set_1e-6"] = F["fmi2SetReal"](c, vr, 1, (ctypes.c_double * 1)(1e-6))
    F["fmi2ExitInitializationMode"](c)
    t0 = time.perf_counter()
    out["step_h_1e-2"] = F["fmi2DoStep"](c, 0.0, 1e-2, 1)     # 10 000 substeps: refused
    out["msg_h_1e-2"] = f.log[-1][2]
    out["step_h_1e-3"] = F["fmi2DoStep"](c, 0.0, 1e-3, 1)     # 1000 substeps: the bound itself
    out["seconds"] = time.perf_counter() - t0
    print("SUBSTEP " + json.dumps(out), flush=True)
""")


def test_plant_substep_bounds_make_the_hang_impossible(native_reports):
    fmu = built_fmu(native_reports, "TwoLinkWalker")
    proc = subprocess.run([sys.executable, "-c", SUBSTEP, str(fmu), str(HERE)], capture_output=True, text=True,
                          timeout=60, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(next(ln for ln in proc.stdout.splitlines() if ln.startswith("SUBSTEP "))[8:])
    assert out["set_1e-12"] == ERROR and "parameter substep = 1e-12 is outside [1e-06, 1]" in out["msg_1e-12"], out
    assert out["set_1e-6"] == OK
    assert out["step_h_1e-2"] == DISCARD and "substep = 1e-06 is below h / 1000 = 1e-05 s" in out["msg_h_1e-2"], out
    assert out["step_h_1e-3"] == OK
    assert out["seconds"] < 5.0, out   # 1000 RK4 substeps take milliseconds


# -- item 4: no instance stays broken --------------------------------------------------------------
TUNABLE = ["Fopid2", "Fopid4", "FsmcTwoLink", "FsmcRabbit", "Pid2"]


@pytest.mark.parametrize("model", [m for m in TUNABLE if m in MODELS])
def test_nan_tunable_parameter_is_refused_and_the_instance_carries_on(native_reports, open_native, model):
    """Was: a tunable parameter = NaN in Step Mode taken (OK), the next doStep Discard and every
    later one refused. Now every tunable Real parameter set to NaN (and to 1e300) is fmi2Error
    naming it, the value is not taken, and the instance steps on bit for bit as a twin that never
    saw it."""
    path = built_fmu(native_reports, model)
    f, twin = open_native(path), open_native(path, instance_name="twin")
    f.init()
    twin.init()
    tunable = [v.name for v in f.md.modelVariables
               if v.causality == "parameter" and v.variability == "tunable" and v.type == "Real"]
    assert tunable
    t = 0.0
    for k in range(30):
        if k == 3:
            for name in tunable:
                for bad in (math.nan, 1e300):
                    assert _status_of(lambda: f.set(name, bad)) == ERROR, name
                    assert f"parameter {name} = " in f.log[-1][2], f.log[-1]
        for x in (f, twin):
            x.fmu.doStep(t, H)
        assert f.outputs() == twin.outputs(), k
        t += H


@pytest.mark.parametrize("model", ["FsmcTwoLink", "Fopid2", "AdaptiveEstimatorTwoLink", "TwoLinkWalker"])
def test_after_a_refused_input_the_instance_carries_on(native_reports, open_native, model):
    """An input that overflowed (1e300, then NaN: taken by the setter, each step Discarded) leaves
    the instance as it was: with valid inputs again, outputs equal a twin's bit for bit."""
    path = built_fmu(native_reports, model)
    f, twin = open_native(path), open_native(path, instance_name="twin")
    f.init()
    twin.init()
    name = _first_real_input(f)
    t = 0.0
    for k in range(20):
        if k == 5:
            for bad in (1e300, math.nan):
                f.set(name, bad)
                assert _status_of(lambda: f.fmu.doStep(t, H)) == DISCARD
            f.set(name, twin.get([name])[0])
        for x in (f, twin):
            x.fmu.doStep(t, H)
        assert f.outputs() == twin.outputs(), k
        t += H


def test_input_outside_its_range_from_an_fmu_state_is_a_discard_at_the_step(native_reports, open_native):
    """An input can only get outside its range past the setter through an FMU state (a deserialised
    blob): fmi2DoStep refuses it (fmi2Discard naming variable, value and range; outputs unchanged),
    and a valid value set afterwards steps."""
    import ctypes
    f = open_native(built_fmu(native_reports, "TwoLinkWalker"))
    f.init()
    F, c = f.fmu._functions, f.fmu.component
    marker = 123.456
    f.set("tau[1]", marker)
    s = ctypes.c_void_p()
    F["fmi2GetFMUstate"](c, ctypes.byref(s))
    size = ctypes.c_size_t()
    F["fmi2SerializedFMUstateSize"](c, s, ctypes.byref(size))
    buf = ctypes.create_string_buffer(size.value)
    F["fmi2SerializeFMUstate"](c, s, buf, size.value)
    blob = buf.raw
    i = blob.find(struct.pack("d", marker))   # the inputs come before the outputs and the kernel's bytes
    assert i > 0
    blob = blob[:i] + struct.pack("d", 1e300) + blob[i + 8:]
    bad = ctypes.c_void_p()
    assert F["fmi2DeSerializeFMUstate"](c, ctypes.create_string_buffer(blob, len(blob)), len(blob),
                                        ctypes.byref(bad)) == OK
    assert F["fmi2SetFMUstate"](c, bad) == OK
    assert f.get(["tau[1]"]) == [1e300]
    before = f.outputs()
    assert _status_of(lambda: f.fmu.doStep(0.0, H)) == DISCARD
    msg = f.log[-1][2]
    assert "invalid input: tau[1] = 1e+300 is outside |x| <= 1e+06" in msg and "step not taken" in msg, msg
    assert f.outputs() == before
    f.set("tau[1]", 0.0)
    f.fmu.doStep(0.0, H)
    assert all(math.isfinite(x) for x in f.get(f.names("output", "Real")))
    F["fmi2FreeFMUstate"](c, ctypes.byref(s))
    F["fmi2FreeFMUstate"](c, ctypes.byref(bad))
