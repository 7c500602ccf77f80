"""Reliability (issue 13): no host crash on any FMU path, no half-written results, errors before work.

Crash-prone paths run in a subprocess (tests/fmi/reliability_probe.py) so that a segfault fails one
test instead of killing the session; the probe prints each status and ``survived`` at the end.
"""

import ctypes
import math
import os
import re
import shutil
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
    # getReal of an Integer scalar is served on purpose (hosts that read every variable as Real,
    # issue 17: tests/interop/test_fmi_hosts.py); the other mismatches are rejected naming the variable
    ("type_mismatch", {"getInteger": [FATAL], "getReal": [OK], "setBoolean": [FATAL]}),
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


# ---- bug 5: the binary's interpreter-state holder, released twice at process exit -------------------
EXIT_CHILD = r"""
import sys
from fmpy import extract, read_model_description
from fmpy.fmi3 import FMU3Model

sys.path.insert(0, sys.argv[3])
from reliability_probe import init, instantiate

cs, me = sys.argv[1], sys.argv[2]
fmu, _, _ = instantiate(cs, extract(cs), "cs")
init(fmu)
fmu.doStep(0.0, 1e-3); fmu.terminate(); fmu.freeInstance()
md3 = read_model_description(me)
fmu3 = FMU3Model(guid=md3.guid, unzipDirectory=extract(me), modelIdentifier=md3.modelExchange.modelIdentifier,
                 instanceName="me")
fmu3.instantiate(); fmu3.enterInitializationMode(); fmu3.exitInitializationMode()
# the ME instance is left alive, as a host that exits without freeing it does: freeing it would
# unload pythonfmu3's library (it can be unloaded, in the safe destructor order); pythonfmu's
# library stays loaded after freeInstance (measured in /proc/self/maps)
if "--release-now" in sys.argv:
    from fobiped_fmu.fmi import compat
    for label in ("released", "again"):  # a second call finds the holders empty and is harmless
        done = compat.release_holders()
        print(label, len(done), " ".join(p.rsplit("/", 1)[-1] for p in done))
print("done", flush=True)
"""  # ends normally: the interpreter and the C++ exit handlers run (no os._exit)


def test_exit_holder_release_finds_both_binaries(fmu_dir):
    """compat.release_holders reaches the loaded pythonfmu (CS) and pythonfmu3 (ME) binaries (the
    FMUs registered themselves at instantiation) and may be called again (the holder is empty)."""
    proc = subprocess.run([sys.executable, "-c", EXIT_CHILD, str(fmu_dir / "TwoLinkWalker.fmu"),
                           str(fmu_dir / "TwoLinkWalkerME.fmu"), str(HERE), "--release-now"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for label in ("released", "again"):
        line = next(ln for ln in proc.stdout.splitlines() if ln.startswith(label + " "))
        assert line.split()[1] == "2" and "TwoLinkWalker.so" in line and "TwoLinkWalkerME.so" in line, line


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_normal_exit_writes_no_freed_memory_in_the_binaries(fmu_dir):
    """Bug 5 (fobiped_fmu.fmi.compat): without the release at exit, valgrind reports the binaries'
    ``finalizePythonInterpreter`` reading (and decrementing) a count in the PyState block the C++
    exit handlers freed: measured, one such error (in pythonfmu's binary; none was reported for
    pythonfmu3's), and a glibc abort ("corrupted double-linked list") in 1 of 20 plain runs of the
    malformed-state probe. With it, no valgrind error has a frame in an
    FMU binary. (valgrind: ~30-60 s; its glibc strncmp/dl-load reports are not ours and ignored.)"""
    env = dict(os.environ, PYTHONMALLOC="malloc")
    proc = subprocess.run(["valgrind", "--error-limit=no", "--num-callers=40", sys.executable, "-c", EXIT_CHILD,
                           str(fmu_dir / "TwoLinkWalker.fmu"), str(fmu_dir / "TwoLinkWalkerME.fmu"), str(HERE)],
                          capture_output=True, text=True, timeout=900, env=env)
    assert proc.returncode == 0 and "done" in proc.stdout, proc.stderr[-3000:]
    records = re.split(r"\n==\d+== *\n", proc.stderr)  # valgrind separates its reports by an empty line
    ours = [r for r in records if re.search(r"Invalid (read|write)|free'd", r) and "/binaries/" in r]
    assert not ours, "\n".join(ours)[:4000]


# ---- 5. Model Exchange: discrete state changes only in Event Mode ---------------------------------
ME_PURE = r"""
import ctypes, sys
from fmpy import extract, read_model_description
from fmpy.fmi3 import FMU3Model

path = sys.argv[1]
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
fmu = FMU3Model(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.modelExchange.modelIdentifier,
                instanceName="me")
fmu.instantiate()
fmu.enterInitializationMode()
fmu.exitInitializationMode()
x0 = list(fmu.getFloat64([vr["q[1]"], vr["q[2]"], vr["p[1]"], vr["p[2]"]]))
der, ind = (ctypes.c_double * 4)(), (ctypes.c_double * 2)()
trial = [1.3, -2.6, 0.0, 0.0]  # legs splayed: the hip far below fall_height (a solver's trial point)
fmu.setContinuousStates((ctypes.c_double * 4)(*trial), 4)
fmu.getEventIndicators(ind, 2)
print("fall_indicator_at_trial", ind[1])
print("fallen_after_read", fmu.getBoolean([vr["fallen"]])[0])
fmu.setContinuousStates((ctypes.c_double * 4)(*x0), 4)  # the solver goes back
fmu.getContinuousStateDerivatives(der, 4)
print("max_abs_derivative_after_going_back", max(abs(d) for d in der))
print("q1_after_going_back", fmu.getFloat64([vr["q[1]"]])[0] == x0[0])
fmu.setContinuousStates((ctypes.c_double * 4)(*trial), 4)
fmu.enterEventMode()
res = fmu.updateDiscreteStates()
print("fallen_after_event_mode", fmu.getBoolean([vr["fallen"]])[0], "terminate", bool(res[1]))
fmu.freeInstance()
"""


def test_me_plant_outputs_are_pure_and_fall_latches_only_in_event_mode(fmu_dir):
    """A host reading outputs at a trial state past the fall (variable-step solvers do) changes no
    discrete state; the fall is taken in Event Mode (update_discrete_states). Subprocess: the
    pythonfmu3 binary is loaded in no test process of its own."""
    proc = subprocess.run([sys.executable, "-c", ME_PURE, str(fmu_dir / "TwoLinkWalkerME.fmu")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, (proc.stdout, proc.stderr[-2000:])
    got = {ln.split()[0]: ln.split()[1:] for ln in proc.stdout.splitlines()}
    assert float(got["fall_indicator_at_trial"][0]) < 0.0  # the indicator says "fallen" there ...
    assert got["fallen_after_read"] == ["False"]  # ... but reading outputs latched nothing
    assert float(got["max_abs_derivative_after_going_back"][0]) > 1e-6  # not frozen (was 0 once latched)
    assert got["q1_after_going_back"] == ["True"]
    assert got["fallen_after_event_mode"] == ["True", "terminate", "True"]


# ---- 2. Ctrl-C -------------------------------------------------------------------------------------
def _env(fmu_dir):
    import os

    return {**os.environ, "FOBIPED_FMU_DIR": str(fmu_dir)}


@pytest.mark.slow
def test_sigint_during_stepping_exits_130_without_crash(fmu_dir, tmp_path):
    """10 tries: SIGINT 0.3 s after the progress bar shows stepping -> 10 x exit 130, one line."""
    import os
    import signal
    import time

    codes, lines = [], []
    for i in range(10):
        # 60 s simulated: the run must still be stepping when the signal comes, however fast it steps
        p = subprocess.Popen([sys.executable, "-m", "fobiped_fmu", "run", "two_link_fractional", "--set", "time.stop=60",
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
from fobiped_fmu.cosim.interrupts import RunInterrupted
# a short run first: every import and the first instantiation are done before the timer starts
# (under load the imports alone took more than 2.5 s, and the SIGINT then landed in an import)
fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 0.01}, fmu_dir=sys.argv[2])
threading.Timer(float(sys.argv[1]), os.kill, (os.getpid(), signal.SIGINT)).start()
try:   # 60 s simulated: still stepping when the timer fires, however fast the loop is
    fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 60.0}, fmu_dir=sys.argv[2])
    print("not interrupted")
except RunInterrupted as exc:
    print("interrupted", exc.t, isinstance(exc, KeyboardInterrupt))
gc.collect()
res = fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 0.05}, fmu_dir=sys.argv[2])
gc.collect()
print("second run", res.steps)
"""


@pytest.mark.slow
def test_sigint_through_the_api_raises_keyboardinterrupt_and_process_lives(fmu_dir):
    proc = subprocess.run([sys.executable, "-c", API_INTERRUPT, "2.5", str(fmu_dir)], capture_output=True,
                          text=True, timeout=120)
    out = proc.stdout.split()
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr[-2000:])
    assert out[0] == "interrupted" and 0.0 < float(out[1]) < 60.0 and out[2] == "True", proc.stdout
    assert out[-2:] == ["run", "50"], proc.stdout


@pytest.mark.slow
def test_1000_instantiate_step_free_cycles_report_memory_growth(fmu_dir):
    """1000 cycles in one process (the script's top level reruns each time: pinned globals).
    Measured: 3.8 kB per cycle, the same before and after issue 13 (the binary's own leaks in
    findClass and its log buffer); bound 20 kB/cycle, 5x that, so a per-instance leak of the core
    (tens of kB) would fail."""
    proc = subprocess.run([sys.executable, str(HERE / "reliability_cycles.py"), str(fmu_dir / "Fopid2.fmu"), "1000"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "survived" in proc.stdout, (proc.returncode, proc.stdout, proc.stderr[-2000:])
    words = proc.stdout.split()
    per_cycle = float(words[words.index("per_cycle_kb") + 1])
    print(proc.stdout.splitlines()[0])
    assert per_cycle < 20.0, proc.stdout


# ---- 3. results written atomically, locked; FMU builds atomic; SIGTERM cleans up -----------------
def _folder(d: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


@pytest.mark.slow
def test_interrupted_write_leaves_the_previous_folder_intact(tmp_path, monkeypatch):
    import fobiped_fmu
    from fobiped_fmu.results import plots

    out = tmp_path / "res"
    fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 0.6}, reference=True, out_dir=out)
    before = _folder(out)
    real = plots.plot_all

    def interrupted(res, folder, **kw):  # the CSV is written, one plot, then Ctrl-C
        real(res, folder, **kw)
        (Path(folder) / "joint_angles.png").write_bytes(b"\x89PNG truncated")
        raise KeyboardInterrupt

    monkeypatch.setattr(plots, "plot_all", interrupted)
    with pytest.raises(KeyboardInterrupt):
        fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 0.7}, reference=True, out_dir=out)
    assert _folder(out) == before  # bit for bit the complete previous folder
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]  # no staging folder, no lock left


CONCURRENT = [sys.executable, "-m", "fobiped_fmu", "run", "two_link_fractional", "--reference", "--no-progress"]


@pytest.mark.slow
def test_two_runs_into_one_folder_one_refused_or_both_complete(tmp_path):
    import json

    out = tmp_path / "res"
    procs = [subprocess.Popen(CONCURRENT + ["--stop", stop, "--out", str(out)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for stop in ("1.0", "1.2")]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    codes = sorted(rc for rc, _ in results)
    assert codes in ([0, 0], [0, 2]), results
    if codes == [0, 2]:
        assert any("another run is writing into it" in err for _, err in results), results
    summary = json.loads((out / "summary.json").read_text())
    rows = (out / "results.csv").read_text().count("\n") - 1
    assert rows == summary["steps"] + 1  # CSV and summary from the same run
    assert sorted(summary["files"]) == sorted(p.name for p in out.iterdir())


@pytest.mark.slow
def test_concurrent_builds_into_one_folder_both_succeed(tmp_path):
    from fobiped_fmu.fmi.build import validate

    cmd = [sys.executable, str(HERE.parents[1] / "build_fmus.py"), "--fmus", "python", "--dest", str(tmp_path), "Pid2"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    assert [rc for rc, _ in results] == [0, 0], results
    assert validate(tmp_path / "Pid2.fmu") == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["Pid2.fmu"]  # no temporary left


def test_sigterm_during_a_run_removes_temporary_folders(fmu_dir, tmp_path):
    import os
    import signal
    import time

    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    p = subprocess.Popen([sys.executable, "-m", "fobiped_fmu", "run", "two_link_fractional", "--out",
                          str(tmp_path / "res")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env={**_env(fmu_dir), "TMPDIR": str(tmpdir)})
    buf = b""
    t0 = time.monotonic()
    while b"step/s" not in buf and p.poll() is None and time.monotonic() - t0 < 60:
        buf += os.read(p.stderr.fileno(), 4096)
    assert any(tmpdir.iterdir())  # the master's unpacked FMUs
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 128 + signal.SIGTERM, (p.returncode, err[-500:])
    assert "fobiped run: terminated at t = " in err.decode()
    assert list(tmpdir.iterdir()) == [] and not (tmp_path / "res").exists()


# ---- 4. everything checked before work, one line naming file and key -----------------------------
@pytest.mark.parametrize("args, text", [
    (["run", "two_link_fractional", "--set", "plant.substep=1e-12"], "two_link_fractional.toml: plant.substep"),
    (["run", "two_link_fractional", "--set", "plant.substep=2"], "two_link_fractional.toml: plant.substep"),
    (["run", "two_link_fractional", "--set", "fopid.Kp=[40, 30]"], "fopid.Kp: [40, 30]: a gain is one positive number"),
    (["run", "two_link_fractional", "--reference", "--set", "fopid.Kp=[40, 30]"], "fopid.Kp: [40, 30]"),
    # (a --stop before the window runs with "no metric", issue 26: tests/scenario/test_hardening_scenario.py)
    (["run", "two_link_fractional", "--set", "metrics.window=[-10, -5]"],
     "two_link_fractional.toml: metrics.window: [-10, -5] starts before time.start"),
    (["run", "BAD_UTF8"], "bad.toml: not UTF-8 text"),
    (["run", "A_FOLDER"], "is a folder, not a scenario file"),
    (["run", "two_link_fractional", "--out", "A_FILE"], "--out"),
    (["run", "two_link_fractional", "--fmu-dir", "A_FILE"], "--fmu-dir"),
    (["run", "two_link_fractional", "--reference", "--out", "A_HOME"], "holds other files than a previous run's"),
    (["build", "--dest", "A_FILE"], "--dest"),
    (["report", "--out", "A_FOLDER"], "is a folder"),
    (["export-ssp", "two_link_fractional", "A_FOLDER"], "is a folder"),
    (["export-ssp", "two_link_fractional", "x.ssp", "--param", "fopid.Kp=-5"], "fopid: Kp = -5"),
    (["export-ssp", "two_link_fractional", "x.ssp", "--swap", "fopid=Pid2"], "Kd = 5.0 (default of Pid2: 0.2)"),
])
def test_user_errors_are_one_line_before_any_work(fmu_dir, tmp_path, capsys, args, text):
    from fobiped_fmu.app.cli import main

    (tmp_path / "bad.toml").write_bytes(b'robot = "\xff"\n')
    (tmp_path / "folder.toml").mkdir()
    (tmp_path / "file").write_text("x")
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "notes.txt").write_text("mine")
    subst = {"A_HOME": str(tmp_path / "home"), "BAD_UTF8": str(tmp_path / "bad.toml"), "A_FOLDER": str(tmp_path / "folder.toml"),
             "A_FILE": str(tmp_path / "file"), "x.ssp": str(tmp_path / "x.ssp")}
    argv = [subst.get(a, a) for a in args]
    if argv[0] in ("run", "export-ssp") and "--fmu-dir" not in argv:
        argv += ["--fmu-dir", str(fmu_dir)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0], err
    assert not (tmp_path / "x.ssp").exists()
    assert (tmp_path / "home" / "notes.txt").read_text() == "mine"


def test_list_survives_unreadable_scenario_files(tmp_path, capsys, monkeypatch):
    from fobiped_fmu.app.cli import main

    (tmp_path / "bad.toml").write_bytes(b'robot = "\xff"\n')
    (tmp_path / "folder.toml").mkdir()
    (tmp_path / "good.toml").write_text('name = "good"\ndescription = "fine"\nrobot = "two_link"\n'   # what a closed
                                        '[time]\nstop = 1.0\nstep = 0.001\n[plant]\n[gait]\n[fopid]\n[fsmc]\n')  # loop states
    monkeypatch.setenv("FOBIPED_SCENARIOS", str(tmp_path))
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    lines = {ln.split()[0]: " ".join(ln.split()[1:]) for ln in out.splitlines()}
    assert lines["bad"].startswith("INVALID: bad.toml: not UTF-8") and lines["folder"].startswith("INVALID"), out
    assert lines["good"] == "fine", out


def test_metrics_window_is_clipped_to_the_run_and_said_so():
    import fobiped_fmu

    s = fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 0.8}, reference=True).summary
    assert s["window"] == [0.5, 0.8] and s["window_requested"] == [0.5, 10.0] and not s["window_empty"]
    assert all(math.isfinite(v) for v in s["rmse"].values())


def test_fall_message_tells_the_heights_apart():
    import numpy as np

    from fobiped_fmu.blocks.plant import HybridPlant
    from fobiped_fmu.blocks.robots import get_robot

    plant = HybridPlant(get_robot("two_link"), q0=[0.2, -0.4], qdot0=[0.0, 0.0])
    fh = plant.params.fall_height
    for q1 in np.linspace(0.2, 1.5, 2000):  # the first posture with the hip just under fall_height
        if plant.set_continuous_state([q1, -2 * q1, 0.0, 0.0]):
            break
    m = plant.fall_reason
    hip, limit = [float(w) for w in m.replace("(", " ").split() if w[:1].isdigit()][:2]
    assert hip < limit == pytest.approx(fh, rel=1e-9) and str(hip) != str(limit), m
