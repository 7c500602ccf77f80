"""Probe one bug path of a pythonfmu FMU in this process (run as a subprocess by test_reliability).

    python reliability_probe.py FMU PATH

Loads FMU with fmpy, drives it down PATH (a misuse or an exception inside the FMU), prints one
``status <call> <code>`` line per call of interest (0 OK, 2 Discard, 3 Error, 4 Fatal), then makes
5 further calls on the instance, frees it, collects garbage, runs a fresh instance and prints
``survived``. A crash of the host shows as a negative exit status and no ``survived`` line.
"""

import ctypes
import gc
import shutil
import sys
import tempfile

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

MESSAGES = []


def _logger(env, instance, status, category, message):
    MESSAGES.append((status, message.decode(errors="replace") if message else ""))


def instantiate(path, unzipped, name="probe"):
    md = read_model_description(path)
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(_logger)
    from fmpy import calloc, free
    from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE

    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate(callbacks=cb, loggingOn=True)
    fmu._probe_cb = cb  # keep the callbacks alive
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return fmu, vr, md.coSimulation.modelIdentifier


def live_slave(model, name="probe"):
    """The Python slave object of class ``model`` and instance ``name`` living in this process."""
    objs = [o for o in gc.get_objects()
            if type(o).__name__ == model and getattr(o, "instance_name", None) == name]
    return objs[0]


def call(label, f, *args):
    try:
        res = f(*args)
        print(f"status {label} 0", flush=True)
        return res
    except FMICallException as exc:
        print(f"status {label} {exc.status}", flush=True)
        return None


def init(fmu):
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()


def raiser(exc):
    def f(*args, **kwargs):
        raise exc

    return f


def main(path, probe):
    tmp = tempfile.mkdtemp()
    unzipped = extract(path, tmp)
    fmu, vr, model = instantiate(path, unzipped)
    out = vr.get("q[1]", vr.get("u[1]"))  # a Real output
    if probe == "exit_without_enter":
        fmu.setupExperiment(startTime=0.0)
        call("exitInitializationMode", fmu.exitInitializationMode)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
    else:
        init(fmu)
    state = fmu.getFMUstate()
    if probe in ("interrupt_step", "system_exit_step"):
        slave = live_slave(model)
        slave._core.step = raiser(KeyboardInterrupt() if probe == "interrupt_step" else SystemExit(3))
        call("doStep", fmu.doStep, 0.0, 1e-3)
        del slave._core.step, slave  # the host holds no reference of its own
    elif probe == "interrupt_exit_init":
        fmu2, _, _ = instantiate(path, unzipped, "other")
        fmu2.setupExperiment(startTime=0.0)
        fmu2.enterInitializationMode()
        live_slave(model, "other")._build_core = raiser(KeyboardInterrupt())
        call("exitInitializationMode", fmu2.exitInitializationMode)
        fmu2.freeInstance()
        gc.collect()
    elif probe == "exit_without_enter":
        pass
    elif probe == "bad_blob":
        bad = call("deSerializeFMUstate", fmu.deSerializeFMUstate, b"\xffnot a state")
        if bad is not None:
            call("setFMUstate", fmu.setFMUstate, bad)
            fmu.freeFMUstate(bad)
    elif probe == "bad_document":
        bad = call("deSerializeFMUstate", fmu.deSerializeFMUstate, b'{"format": 1, "model": "%s"}' % model.encode())
        if bad is not None:
            call("setFMUstate", fmu.setFMUstate, bad)
            fmu.freeFMUstate(bad)
    elif probe == "type_mismatch":
        call("getInteger", fmu.getInteger, [out])
        call("getReal", fmu.getReal, [vr["impact_count"]])
        call("setBoolean", fmu.setBoolean, [out], [True])
    elif probe == "unknown_vr":
        call("getReal", fmu.getReal, [99999])
        call("setReal", fmu.setReal, [99999], [1.0])
    elif probe == "fixed_parameter":
        call("setReal", fmu.setReal, [vr["a"]], [0.3])
    elif probe == "set_output":
        call("setReal", fmu.setReal, [out], [1.0])
    elif probe == "step_after_terminate":
        fmu.doStep(0.0, 1e-3)
        fmu.terminate()
        call("doStep", fmu.doStep, 1e-3, 1e-3)
    else:
        raise SystemExit(f"unknown probe {probe!r}")
    gc.collect()  # what a host does sooner or later: frees whatever the binary released
    # five further calls on the same instance: a state set back, a step, reads
    fmu.setFMUstate(state)
    call("after-doStep", fmu.doStep, 0.0, 1e-3)
    fmu.getReal([out])
    fmu.getFMUstate()
    call("after-doStep", fmu.doStep, 1e-3, 1e-3)
    fmu.freeFMUstate(state)
    fmu.freeInstance()
    gc.collect()
    fresh, _, _ = instantiate(path, unzipped, "fresh")
    init(fresh)
    fresh.doStep(0.0, 1e-3)
    fresh.terminate()
    fresh.freeInstance()
    gc.collect()
    for st, m in MESSAGES:
        if st >= 3:
            print("log", st, m.splitlines()[0][:200] if m else "", flush=True)
    print("survived", flush=True)
    shutil.rmtree(tmp, ignore_errors=True)


def main_me(path, probe):
    """The same for a pythonfmu3 Model Exchange FMU (probe ``me_bad_blob``)."""
    from fmpy.fmi3 import FMU3Model

    md = read_model_description(path)
    unzipped = extract(path, tempfile.mkdtemp())

    def make(name):
        fmu = FMU3Model(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.modelExchange.modelIdentifier,
                        instanceName=name)
        fmu.instantiate(logMessage=lambda env, st, cat, msg: MESSAGES.append((int(st), msg.decode())))
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        return fmu

    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = make("probe")
    state = fmu.getFMUState()
    if probe == "me_bad_blob":
        bad = call("deserializeFMUState", fmu.deserializeFMUState, b"\xffnot a state")
        if bad is not None:
            call("setFMUState", fmu.setFMUState, bad)
    else:
        raise SystemExit(f"unknown probe {probe!r}")
    gc.collect()
    call("after-setFMUState", fmu.setFMUState, state)
    fmu.getFloat64([vr["q[1]"]])
    buf = (ctypes.c_double * 4)()
    fmu.getContinuousStateDerivatives(buf, 4)
    fmu.getEventIndicators((ctypes.c_double * 2)(), 2)
    fmu.updateDiscreteStates()
    fmu.freeInstance()
    gc.collect()
    fresh = make("fresh")
    fresh.getContinuousStateDerivatives(buf, 4)
    fresh.freeInstance()
    gc.collect()
    print("survived", flush=True)
    # the interpreter tears down normally: fobiped_fmu.fmi.compat bug 5 made that safe


if __name__ == "__main__":
    (main_me if sys.argv[2].startswith("me_") else main)(sys.argv[1], sys.argv[2])
