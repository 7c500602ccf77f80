"""Reliability (issue 13): no host crash on any FMU path, no half-written results, errors before work.

Crash-prone paths run in a subprocess (tests/reliability_probe.py) so that a segfault fails one
test instead of killing the session; the probe prints each status and ``survived`` at the end.
"""

import ctypes
import math
import subprocess
import sys
from pathlib import Path

import pytest

from fobiped_fmu.fmi import compat

HERE = Path(__file__).resolve().parent
PROBE = HERE / "reliability_probe.py"
OK, DISCARD, ERROR, FATAL = 0, 2, 3, 4


def _probe(fmu: Path, path: str) -> dict:
    proc = subprocess.run([sys.executable, str(PROBE), str(fmu), path], capture_output=True, text=True,
                          timeout=120)
    lines = proc.stdout.splitlines()
    assert proc.returncode == 0 and "survived" in lines, (
        f"probe {path}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr[-2000:]}")
    statuses: dict = {}
    for ln in lines:
        if ln.startswith("status "):
            _, call, code = ln.split()
            statuses.setdefault(call, []).append(int(code))
    logs = [ln for ln in lines if ln.startswith("log ")]
    return {"status": statuses, "logs": logs}


# ---- 1. the compatibility module ------------------------------------------------------------------
def test_compat_refuses_unmeasured_versions():
    compat.check_version("pythonfmu", "0.7.0")
    compat.check_version("pythonfmu3", "0.3.4")
    compat.require("pythonfmu")  # the installed ones are the measured ones
    compat.require("pythonfmu3")
    for pkg, v in (("pythonfmu", "0.7.1"), ("pythonfmu", "0.6.9"), ("pythonfmu3", "0.3.5")):
        with pytest.raises(compat.UnsupportedVersion, match=f"{pkg} {v}.*measured on {pkg} "):
            compat.check_version(pkg, v)


def test_compat_state_decoding_never_raises():
    assert compat.decode_state(b'{"a": 1}') == {"a": 1}
    for blob in (b"\xff\xfe", b"not json", b"[1, 2]", b""):
        st = compat.decode_state(blob)
        assert isinstance(st, compat.InvalidState) and compat.rejected_state(st), blob
    assert compat.rejected_state(compat.decode_state(compat.encode_state(object(), lambda s: s)))


def test_compat_balance_adds_one_reference_each():
    class Slave:
        def __init__(self):
            self.log_queue = []

    s = Slave()
    before = [sys.getrefcount(o) for o in (Slave, s, s.log_queue)]
    compat.balance_fatal(s)
    after = [sys.getrefcount(o) for o in (Slave, s, s.log_queue)]
    assert [a - b for a, b in zip(after, before)] == [1, 1, 1]
    for o in (Slave, s, s.log_queue):  # give them back
        ctypes.pythonapi.Py_DecRef(ctypes.py_object(o))


# one test per bug path of the binary (statuses: what pythonfmu 0.7.0 can give, docs/architecture.md)
@pytest.mark.parametrize("path, expect", [
    ("interrupt_step", {"doStep": [FATAL]}),          # KeyboardInterrupt inside the core's step
    ("system_exit_step", {"doStep": [FATAL]}),        # another BaseException
    ("interrupt_exit_init", {"exitInitializationMode": [FATAL]}),
    ("bad_blob", {"deSerializeFMUstate": [OK], "setFMUstate": [FATAL]}),   # malformed state bytes
    ("bad_document", {"deSerializeFMUstate": [OK], "setFMUstate": [FATAL]}),  # JSON, not a state
    ("type_mismatch", {"getInteger": [FATAL], "getReal": [FATAL], "setBoolean": [FATAL]}),
    ("unknown_vr", {"getReal": [FATAL], "setReal": [FATAL]}),
    ("fixed_parameter", {"setReal": [FATAL]}),
    ("set_output", {"setReal": [FATAL]}),             # was OK (silently ignored)
    ("exit_without_enter", {"exitInitializationMode": [FATAL]}),  # was OK
    ("step_after_terminate", {"doStep": [DISCARD]}),  # was OK
])
def test_fmu_bug_path_is_balanced_and_host_survives(fmu_dir, path, expect):
    res = _probe(fmu_dir / "TwoLinkWalker.fmu", path)
    for call, codes in expect.items():
        assert res["status"].get(call) == codes, (path, res)
    # the instance keeps working afterwards (a state set back, two steps), except after terminate
    after = [DISCARD, DISCARD] if path == "step_after_terminate" else [OK, OK]
    assert res["status"]["after-doStep"] == after, res
    if path not in ("interrupt_step", "system_exit_step", "interrupt_exit_init"):
        assert any(ln.startswith("log 3 ") for ln in res["logs"]), res  # an error-status message names it


def test_me_fmu_malformed_state_is_balanced_and_host_survives(fmu_dir):
    res = _probe(fmu_dir / "TwoLinkWalkerME.fmu", "me_bad_blob")
    assert res["status"] == {"deserializeFMUState": [OK], "setFMUState": [FATAL], "after-setFMUState": [OK]}, res


# ---- 5. Model Exchange: discrete state changes only in Event Mode ---------------------------------
def test_me_plant_outputs_are_pure_and_fall_latches_only_in_event_mode(fmu_dir):
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Model

    path = str(fmu_dir / "TwoLinkWalkerME.fmu")
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU3Model(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.modelExchange.modelIdentifier,
                    instanceName="me")
    fmu.instantiate()
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    x0 = list(fmu.getFloat64([vr["q[1]"], vr["q[2]"], vr["p[1]"], vr["p[2]"]]))
    der = (ctypes.c_double * 4)()
    ind = (ctypes.c_double * 2)()
    trial = [1.3, -2.6, 0.0, 0.0]  # legs splayed: the hip far below fall_height (a solver's trial point)
    fmu.setContinuousStates((ctypes.c_double * 4)(*trial), 4)
    fmu.getEventIndicators(ind, 2)
    assert ind[1] < 0.0  # fall_indicator says "fallen" there ...
    assert fmu.getBoolean([vr["fallen"]]) == [False]  # ... but reading outputs changes nothing
    fmu.setContinuousStates((ctypes.c_double * 4)(*x0), 4)  # the solver goes back
    fmu.getContinuousStateDerivatives(der, 4)
    assert any(abs(d) > 1e-6 for d in der), list(der)  # not frozen (derivatives were 0 once latched)
    assert fmu.getFloat64([vr["q[1]"]]) == [x0[0]]
    # at the trial point in Event Mode the fall is taken
    fmu.setContinuousStates((ctypes.c_double * 4)(*trial), 4)
    fmu.enterEventMode()
    res = fmu.updateDiscreteStates()
    assert fmu.getBoolean([vr["fallen"]]) == [True]
    assert res[1]  # terminateSimulation
    fmu.freeInstance()


# ---- 2. Ctrl-C -------------------------------------------------------------------------------------
def _env(fmu_dir):
    import os

    return {**os.environ, "FOBIPED_FMU_DIR": str(fmu_dir)}


def test_sigint_during_stepping_exits_130_without_crash(fmu_dir, tmp_path):
    """10 tries: SIGINT 0.3 s after the progress bar shows stepping -> 10 x exit 130, one line."""
    import os
    import signal
    import time

    codes, lines = [], []
    for i in range(10):
        p = subprocess.Popen([sys.executable, "-m", "fobiped_fmu", "run", "two_link_fractional",
                              "--out", str(tmp_path / f"r{i}")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             env=_env(fmu_dir))
        buf = b""
        t0 = time.monotonic()
        while b"step/s" not in buf and p.poll() is None and time.monotonic() - t0 < 60:
            buf += os.read(p.stderr.fileno(), 4096)
        time.sleep(0.3)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
        codes.append(p.returncode)
        lines.append((buf + err).decode(errors="replace").replace("\r", "\n").strip().splitlines()[-1])
        assert not (tmp_path / f"r{i}").exists()  # nothing written for an interrupted run
    assert codes == [130] * 10, (codes, lines)
    assert all(ln.startswith("fobiped run: interrupted at t = ") and ln.endswith(" s") for ln in lines), lines


API_INTERRUPT = r"""
import gc, os, signal, threading, sys
import fobiped_fmu
from fobiped_fmu.interrupts import RunInterrupted
threading.Timer(float(sys.argv[1]), os.kill, (os.getpid(), signal.SIGINT)).start()
try:
    fobiped_fmu.run("two_link_fractional", fmu_dir=sys.argv[2])
    print("not interrupted")
except RunInterrupted as exc:
    print("interrupted", exc.t, isinstance(exc, KeyboardInterrupt))
gc.collect()
res = fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 0.05}, fmu_dir=sys.argv[2])
gc.collect()
print("second run", res.steps)
"""


def test_sigint_through_the_api_raises_keyboardinterrupt_and_process_lives(fmu_dir):
    proc = subprocess.run([sys.executable, "-c", API_INTERRUPT, "2.5", str(fmu_dir)], capture_output=True,
                          text=True, timeout=120)
    out = proc.stdout.split()
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr[-2000:])
    assert out[0] == "interrupted" and 0.0 < float(out[1]) < 10.0 and out[2] == "True", proc.stdout
    assert out[-2:] == ["run", "50"], proc.stdout
