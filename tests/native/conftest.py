"""Fixtures of the native tests: the native FMUs (built once per session) and the pythonfmu ones
they are checked against (only the models that have a native kernel, built in a subprocess so that
this process imports none of the FMU scripts by their module names)."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def native_models():
    """Model identifiers whose C kernel exists (the others are being written)."""
    from fobiped_fmu.native.build import buildable_models
    return buildable_models()


@pytest.fixture(scope="session")
def native_build(tmp_path_factory):
    """(folder, {model: NativeReport}): every native FMU whose kernel exists, built once."""
    from fobiped_fmu.native.build import build_all_native
    dest = tmp_path_factory.mktemp("native_fmus")
    reports = {r.name: r for r in build_all_native(dest, echo=print, check=False)}
    return dest, reports


@pytest.fixture(scope="session")
def native_dir(native_build):
    return native_build[0]


@pytest.fixture(scope="session")
def native_reports(native_build):
    return native_build[1]


@pytest.fixture(scope="session")
def python_fmu_dir(tmp_path_factory):
    """The pythonfmu FMUs of the models with a native kernel, by ``build_fmus.py --dest``."""
    dest = tmp_path_factory.mktemp("python_fmus")
    names = native_models()
    proc = subprocess.run([sys.executable, str(REPO / "build_fmus.py"), "--fmus", "python", "--dest", str(dest), *names],
                          capture_output=True, text=True, cwd=REPO, timeout=600)
    if proc.returncode != 0:
        pytest.fail(f"build_fmus.py failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return dest


class NativeFmu:
    """One native FMU through fmpy's FMU2Slave with a logger that keeps every message."""

    def __init__(self, path, instance_name="inst"):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, calloc, free)
        self.path = Path(path)
        self.md = read_model_description(str(path))
        self.dir = extract(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.var = {v.name: v for v in self.md.modelVariables}
        self.log = []

        def logger(env, name, status, category, message):
            self.log.append((status, (category or b"").decode(), (message or b"").decode()))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.callbacks = cb
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance_name)
        self.fmu.instantiate(callbacks=cb, loggingOn=False)

    def names(self, causality, kind=None):
        return [v.name for v in self.md.modelVariables
                if v.causality == causality and (kind is None or v.type == kind)]

    def init(self, params=None, start=0.0):
        f = self.fmu
        f.setupExperiment(startTime=start)
        f.enterInitializationMode()
        for name, value in (params or {}).items():
            self.set(name, value)
        f.exitInitializationMode()

    def set(self, name, value):
        t = self.var[name].type
        vr = [self.vr[name]]
        if t == "Real":
            self.fmu.setReal(vr, [float(value)])
        elif t == "Integer":
            self.fmu.setInteger(vr, [int(value)])
        elif t == "Boolean":
            self.fmu.setBoolean(vr, [bool(value)])
        else:
            self.fmu.setString(vr, [str(value)])

    def get(self, names):
        out = []
        for n in names:
            t = self.var[n].type
            vr = [self.vr[n]]
            out.append({"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
                        "Boolean": self.fmu.getBoolean, "String": self.fmu.getString}[t](vr)[0])
        return out

    def outputs(self):
        return self.get(self.names("output"))

    def close(self):
        try:
            self.fmu.freeInstance()
        except Exception:  # noqa: BLE001
            pass
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture
def open_native():
    """open_native(path) -> NativeFmu (freed at teardown)."""
    opened = []

    def opener(path, **kw):
        f = NativeFmu(path, **kw)
        opened.append(f)
        return f

    yield opener
    for f in opened:
        f.close()


def status_of(call):
    """The fmi2Status of an fmpy call: OK (0) when it returns, else the status fmpy raised with."""
    from fmpy.fmi1 import FMICallException
    try:
        call()
    except FMICallException as exc:
        return exc.status
    return 0


def built_fmu(native_reports, model):
    """The native FMU of ``model``, or pytest.skip when its kernel is missing or does not compile
    (another helper's kernel in progress: its own tests report it)."""
    r = native_reports[model]
    if r.skipped:
        pytest.skip(f"{model}: {r.skipped}")
    if r.problems or r.path is None:
        pytest.skip(f"{model}: native build failed: {'; '.join(r.problems)[:300]}")
    return r.path
