"""The exported controller as a native FMU (``fobiped export-controller SCENARIO OUT.fmu --native``).

The native controller FMU declares the pythonfmu controller FMU's variables (generated from them) and
its one kernel (kernels/controller_stack.c) composes the native kernels of gait, FOPID, FSMC and
estimator in the loop table's order and wiring, with the scenario bound inside. Checks:

* the same variables (names, value references, types, causality, variability, start values) and
  output dependencies as the pythonfmu controller FMU; fmpy validation clean; no Python needed.
* the same torques: both controller FMUs stepped on the same recorded plant outputs (the pythonfmu
  controller FMU + plant FMU run in a plain fmpy Gauss-Seidel loop in a child process, 2 s through
  the impacts), and the native controller beside the native plant in the same loop; per step
  |Δτ_i| <= 1e-9 · max(1, |τ_i|). Not bit for bit: each native kernel differs from its Python core
  by round-off order (tests/native: ~1e-16 relative per block), and the two-link chain amplifies it
  (gait q_d 1e-15 -> FOPID qdot_r 1e-13 -> FSMC s 1e-11 -> the boundary layer sat(s/Φ) with Ks/Φ = 500
  -> τ). Measured over 2 s (``python3 -m pytest tests/loop/test_controller_native.py -m slow -s``):
  two_link_fractional 7.4e-10 (5.2e-9 N m absolute on τ of up to ~14 N m) on the recorded outputs,
  4.6e-10 beside the native plant; rabbit_fractional 1.1e-14.
* the C host (native/c/host/fob_host.c) runs it with no libpython mapped, outputs equal to fmpy's.
* FMU state: get/set and serialise/deserialise reproduce the steps bit for bit; a malformed
  controller blob is fmi2Error keeping the state; a non-finite input is fmi2Discard and the
  instance lives on.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from fobiped_fmu.app.cli import main as cli_main
from fobiped_fmu.fmi.build import validate
from fobiped_fmu.loop.controller import ControllerStack, export_controller
from fobiped_fmu.native import toolchain
from fobiped_fmu.scenario.file import load_scenario

TAU_REL = 1e-9        # N m, relative to max(1, |tau|) per step (module docstring)
STOP = 2.0
H = 1e-3

try:
    toolchain.find_compiler()
    HAVE_CC = True
except toolchain.NoCompilerError:
    HAVE_CC = False
pytestmark = pytest.mark.skipif(not HAVE_CC, reason="no C compiler")

# a plain fmpy Gauss-Seidel loop: controller FMU + plant FMU; records what the controller got and gave
LOOP = r"""
import sys
import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fobiped_fmu.scenario.file import load_scenario
from fobiped_fmu.loop.fmu_system import system_from_scenario

ctrl_path, plant_path, fmu_dir, scenario, stop, out = sys.argv[1:7]
sc = load_scenario(scenario, {"time.stop": float(stop)})
system = system_from_scenario(sc, fmu_dir)           # only for the plant's parameter values
plant_params, problems = system.expanded_parameters(system.component("plant"), system.info("plant"))
assert not problems, problems

def open_fmu(path, name):
    md = read_model_description(path)
    f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
    f.instantiate()
    return f, md, {v.name: (v.valueReference, v.type) for v in md.modelVariables}

plant, pmd, pvr = open_fmu(plant_path, "plant")
ctrl, cmd, cvr = open_fmu(ctrl_path, "controller")
for f in (plant, ctrl):
    f.setupExperiment(startTime=sc.start)
    f.enterInitializationMode()
for name, value in plant_params.items():
    r, typ = pvr[name]
    {"Real": plant.setReal, "Integer": plant.setInteger, "Boolean": plant.setBoolean}[typ](
        [r], [{"Real": float, "Integer": int, "Boolean": bool}[typ](value)])
for f in (plant, ctrl):
    f.exitInitializationMode()
n = sum(1 for k in pvr if k.startswith("q["))
cin = [v for v in cmd.modelVariables if v.causality == "input"]
cout = [v for v in cmd.modelVariables if v.causality == "output"]
m = sum(1 for k in cvr if k.startswith("tau["))
tau_c = [cvr[f"tau[{i}]"][0] for i in range(1, m + 1)]
tau_p = [pvr[f"tau[{i}]"][0] for i in range(1, m + 1)]
d_ext = [pvr[f"d_ext[{j}]"][0] for j in range(1, n + 1)]
U, Y = [], []
for k in range(sc.n_steps):
    t = sc.start + k * sc.step
    u = []
    for v in cin:
        r, typ = pvr[v.name]
        x = plant.getReal([r])[0] if typ == "Real" else plant.getInteger([r])[0]
        (ctrl.setReal if v.type == "Real" else ctrl.setInteger)([v.valueReference], [x])
        u.append(float(x))
    ctrl.doStep(currentCommunicationPoint=t, communicationStepSize=sc.step)
    U.append(u)
    Y.append(ctrl.getReal([v.valueReference for v in cout]))
    plant.setReal(tau_p, ctrl.getReal(tau_c))
    plant.setReal(d_ext, [float(x) for x in sc.d_ext(t, n)])
    plant.doStep(currentCommunicationPoint=t, communicationStepSize=sc.step)
np.savez(out, u=np.array(U), y=np.array(Y), impacts=plant.getInteger([pvr["impact_count"][0]])[0],
         inputs=[v.name for v in cin], outputs=[v.name for v in cout])
"""


def _child(code, *args):
    proc = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


class Fmu:
    """One FMU through fmpy's FMU2Slave (in this process: only native FMUs here)."""

    def __init__(self, path, name="ctrl"):
        self.md = read_model_description(str(path))
        self.dir = extract(str(path))
        self.f = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                           modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.f.instantiate()
        self.v = {x.name: x for x in self.md.modelVariables}

    def start(self):
        self.f.setupExperiment(startTime=0.0)
        self.f.enterInitializationMode()
        self.f.exitInitializationMode()
        return self

    def put(self, names, row):
        reals = [(self.v[n].valueReference, float(x)) for n, x in zip(names, row) if self.v[n].type == "Real"]
        ints = [(self.v[n].valueReference, int(x)) for n, x in zip(names, row) if self.v[n].type != "Real"]
        if reals:
            self.f.setReal([r for r, _ in reals], [x for _, x in reals])
        if ints:
            self.f.setInteger([r for r, _ in ints], [x for _, x in ints])

    def get(self, names):
        return self.f.getReal([self.v[n].valueReference for n in names])

    def replay(self, rec, k0=0, k1=None):
        ins, outs = list(rec["inputs"]), list(rec["outputs"])
        Y = []
        for k in range(k0, len(rec["u"]) if k1 is None else k1):
            self.put(ins, rec["u"][k])
            self.f.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
            Y.append(self.get(outs))
        return np.array(Y)

    def close(self):
        self.f.terminate()
        self.f.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


def _rel(y, ref):
    return np.abs(y - ref) / np.maximum(1.0, np.abs(ref))


def _tau_columns(rec):
    return [j for j, n in enumerate(rec["outputs"]) if str(n).startswith("tau[")]


def _in_process_recording(scenario, stop):
    """The controller's inputs and outputs of the in-process loop: ControllerStack (the pythonfmu
    controller FMU's core, bit-identical to it: tests/loop/test_controller.py) + the plant core."""
    from fobiped_fmu.loop.reference import build_blocks
    sc = load_scenario(scenario, {"time.stop": stop})
    stack = ControllerStack(sc)
    plant = build_blocks(sc)["plant"]
    ins = [n for p in stack.input_ports() for n in p.element_names()]
    outs = [n for p in stack.output_ports() for n in p.element_names()]
    U, Y = [], []
    for k in range(sc.n_steps):
        t = sc.start + k * sc.step
        y = plant.outputs
        u = {p.name: y[p.name] for p in stack.input_ports()}
        o = stack.step(t, sc.step, u)
        U.append(np.concatenate([np.ravel(np.asarray(u[p.name], dtype=float)) for p in stack.input_ports()]))
        Y.append(np.concatenate([np.ravel(np.asarray(o[p.name], dtype=float)) for p in stack.output_ports()]))
        plant.step(t, sc.step, {"tau": o["tau"], "d_ext": sc.d_ext(t, plant.model.n)})
    return {"u": np.array(U), "y": np.array(Y), "inputs": ins, "outputs": outs,
            "impacts": int(plant.outputs["impact_count"])}


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """scenario -> (native FMU, pythonfmu FMU), built on first use."""
    cache = {}

    def get(scenario, python=True):
        if scenario not in cache:
            d = tmp_path_factory.mktemp(scenario)
            native = d / "native" / "Ctrl.fmu"
            assert cli_main(["export-controller", scenario, str(native), "--native"]) == 0
            cache[scenario] = [native, None]
        if python and cache[scenario][1] is None:
            py = cache[scenario][0].parent.parent / "python" / "Ctrl.fmu"
            export_controller(scenario, py)
            cache[scenario][1] = py
        return tuple(cache[scenario])
    return get


# ------------------------------------------------------------------------------------------------
def test_native_controller_runs_the_stack_on_the_in_process_loop(exported):
    """Fast check: the native controller FMU on the in-process loop's plant outputs (0.5 s, no
    impact yet) gives the ControllerStack's outputs (the pythonfmu FMU's core) within TAU_REL."""
    native, _ = exported("two_link_fractional", python=False)
    rec = _in_process_recording("two_link_fractional", 0.5)
    f = Fmu(native).start()
    y = f.replay(rec)
    f.close()
    assert y.shape == rec["y"].shape == (500, 11)
    rel = _rel(y, rec["y"])
    print(f"\ntwo_link_fractional 0.5 s in-process: max rel-ish {rel.max():.2e} (tau {rel[:, :2].max():.2e})")
    assert rel.max() <= TAU_REL
    assert rel.max() > 0.0 or np.array_equal(y, rec["y"])   # (a figure, not a vacuous pass)


def test_native_controller_declares_the_pythonfmu_variables(exported):
    native, py = exported("two_link_fractional")
    a, b = read_model_description(str(native)), read_model_description(str(py))
    assert a.coSimulation.modelIdentifier == b.coSimulation.modelIdentifier == "Ctrl"
    assert not a.coSimulation.needsExecutionTool
    key = [(v.name, v.valueReference, v.type, v.causality, v.variability, v.initial,
            None if v.start is None else float(v.start), v.declaredType, v.unit) for v in a.modelVariables]
    assert key == [(v.name, v.valueReference, v.type, v.causality, v.variability, v.initial,
                    None if v.start is None else float(v.start), v.declaredType, v.unit) for v in b.modelVariables]
    assert len(key) == 6 + 11    # q, p (2 each), impact_count, last_impact_time; 11 outputs
    deps = lambda md: {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}   # noqa: E731
    assert deps(a) == deps(b)
    assert not [v for v in a.modelVariables if v.causality == "parameter"]   # the scenario is bound inside
    assert validate(native, "native") == []
    with zipfile.ZipFile(native) as zf:
        names = set(zf.namelist())
    assert {"sources/controller_stack.c", "sources/controller_table.c", "sources/model.c",
            "sources/fsmc.c", "binaries/linux64/Ctrl.so", "documentation/build.txt"} <= names
    assert not [n for n in names if n.startswith("resources/")]   # no Python package inside


def test_both_controllers_start_at_the_scenarios_first_torque(exported, tmp_path):
    """Issue 25: the exported controller's inputs start at the scenario plant's initial outputs
    (declared and inside), so with no input set its Initialization-Mode torque is the scenario's
    first torque (-48.48 N m on the paper case), not the (503.7, -511.7) N m of q = p = 0: the
    pythonfmu FMU bit for bit (the same cores), the native one within TAU_REL (the C kernels)."""
    from fobiped_fmu.loop.starts import controller_starts, scenario_starts

    sc = load_scenario("two_link_fractional")
    tau0 = [scenario_starts(sc, "gauss-seidel")["plant"][f"tau[{i}]"] for i in (1, 2)]
    want = controller_starts(sc)
    for path in exported("two_link_fractional"):
        md = read_model_description(str(path))
        var = {v.name: v for v in md.modelVariables}
        assert {n: float(var[n].start) for n in want} == {n: float(v) for n, v in want.items()}
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path), str(tmp_path / path.parent.name)),
                      modelIdentifier="Ctrl", instanceName="c")
        f.instantiate()
        f.setupExperiment(startTime=sc.start)
        f.enterInitializationMode()
        f.exitInitializationMode()
        tau = f.getReal([var["tau[1]"].valueReference, var["tau[2]"].valueReference])
        f.terminate()
        f.freeInstance()
        if path.parent.name == "python":
            assert tau == tau0
        else:
            assert all(abs(a - b) <= TAU_REL * max(1.0, abs(b)) for a, b in zip(tau, tau0)), (tau, tau0)
        assert tau[0] == pytest.approx(-48.48, abs=0.01)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["two_link_fractional", "rabbit_fractional"])
def test_native_controller_torques_equal_the_pythonfmu_controller(exported, fmu_dir, tmp_path, scenario):
    """Both controller FMUs on the same plant outputs: the pythonfmu controller + plant FMU loop
    recorded in a child process over 2 s, the native controller stepped on its inputs here."""
    native, py = exported(scenario)
    plant = fmu_dir / ("TwoLinkWalker.fmu" if scenario.startswith("two_link") else "Rabbit.fmu")
    _child(LOOP, py, plant, fmu_dir, scenario, STOP, tmp_path / "rec.npz")
    rec = np.load(tmp_path / "rec.npz")
    assert int(rec["impacts"]) >= 1 and rec["u"].shape[0] == int(round(STOP / H))
    f = Fmu(native).start()
    y = f.replay(rec)
    f.close()
    tau = _tau_columns(rec)
    rel = _rel(y, rec["y"])
    print(f"\n{scenario} {STOP} s on the recorded plant outputs ({int(rec['impacts'])} impacts): tau max rel-ish "
          f"{rel[:, tau].max():.2e}, max abs {np.abs(y - rec['y'])[:, tau].max():.2e} N m; every output "
          f"{rel.max():.2e}")
    assert rel[:, tau].max() <= TAU_REL
    assert rel.max() <= TAU_REL


@pytest.mark.slow
def test_native_controller_beside_the_native_plant(exported, fmu_dir, tmp_path):
    """No Python block at all in the loop: native controller + native plant (built here) in the same
    fmpy loop against the pythonfmu pair; torques per step within TAU_REL, same impacts."""
    from fobiped_fmu.native.build import build_native
    native, py = exported("two_link_fractional")
    nplant = build_native("TwoLinkWalker", tmp_path / "native")
    _child(LOOP, py, fmu_dir / "TwoLinkWalker.fmu", fmu_dir, "two_link_fractional", STOP, tmp_path / "py.npz")
    _child(LOOP, native, nplant, fmu_dir, "two_link_fractional", STOP, tmp_path / "nat.npz")
    a, b = np.load(tmp_path / "nat.npz"), np.load(tmp_path / "py.npz")
    assert int(a["impacts"]) == int(b["impacts"]) >= 1
    tau = _tau_columns(b)
    rel = _rel(a["y"], b["y"])
    print(f"\ntwo_link_fractional {STOP} s, native controller + native plant vs the pythonfmu pair: tau max "
          f"rel-ish {rel[:, tau].max():.2e}; plant outputs max |diff| {np.abs(a['u'] - b['u']).max():.2e}")
    assert rel[:, tau].max() <= TAU_REL


# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def host(tmp_path_factory):
    """The C test host (as tests/native/test_host.py compiles it)."""
    out = tmp_path_factory.mktemp("host") / "fob_host"
    cc = toolchain.find_compiler()
    src = toolchain.C_DIR / "host" / "fob_host.c"
    proc = subprocess.run(cc.split() + ["-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic",
                                        f"-I{toolchain.C_DIR / 'fmi2'}", str(src), "-o", str(out), "-ldl"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.mark.parametrize("scenario", ["two_link_fractional",
                                      pytest.param("rabbit_fractional", marks=pytest.mark.slow)])
def test_native_controller_in_the_c_host_without_python(exported, host, tmp_path, scenario):
    """The native controller in fob_host.c (no Python in that process) on recorded inputs: outputs
    equal to fmpy's run of the same FMU in this process, bit for bit."""
    native, _ = exported(scenario, python=False)
    steps = 300
    rec = _in_process_recording(scenario, steps * H)
    md = read_model_description(str(native))
    unpacked = tmp_path / "fmu"
    with zipfile.ZipFile(native) as zf:
        zf.extractall(unpacked)
    so = unpacked / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    v = {x.name: x for x in md.modelVariables}
    T = {"Real": "R", "Integer": "I", "Boolean": "B"}
    outs = list(rec["outputs"])
    lines = [f"so {so}", f"guid {md.guid}", "name ctrl", f"steps {steps}", f"h {H!r}", "t0 0.0", "maps"]
    lines += [f"in {v[n].valueReference} {T[v[n].type]}" for n in rec["inputs"]]
    lines += [f"out {v[n].valueReference} {T[v[n].type]} {n}" for n in outs]
    (tmp_path / "plan.txt").write_text("\n".join(lines) + "\n")
    (tmp_path / "inputs.txt").write_text("\n".join(
        " ".join(repr(float(x)) if v[n].type == "Real" else str(int(x)) for n, x in zip(rec["inputs"], row))
        for row in rec["u"]) + "\n")
    proc = subprocess.run([str(host), str(tmp_path / "plan.txt"), str(tmp_path / "inputs.txt")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "LIBPYTHON_MAPPED 0" in proc.stderr, proc.stderr[-3000:]
    ldd = subprocess.run(["ldd", str(so)], capture_output=True, text=True)
    assert "python" not in ldd.stdout.lower(), ldd.stdout
    rows = proc.stdout.strip().splitlines()
    assert rows[0] == "time," + ",".join(outs)
    host_y = np.array([[float(x) for x in r.split(",")[1:]] for r in rows[2:]])   # after each step
    f = Fmu(native).start()
    y = f.replay(rec)
    f.close()
    assert host_y.shape == y.shape == (steps, len(outs))
    assert np.array_equal(host_y, y)
    assert np.all(np.isfinite(y)) and np.max(np.abs(y[:, _tau_columns(rec)])) > 1.0   # it controls


def test_native_controller_state_and_errors(exported):
    """FMU state (get/set, serialise/deserialise) replays bit for bit; a corrupted controller blob
    is refused (fmi2Error) keeping the state; a non-finite input is fmi2Discard, the next step works."""
    from fmpy.fmi1 import FMICallException
    native, _ = exported("two_link_fractional", python=False)
    rec = _in_process_recording("two_link_fractional", 0.3)
    f = Fmu(native).start()
    f.replay(rec, 0, 100)
    state = f.f.getFMUstate()
    blob = bytes(f.f.serializeFMUstate(state))
    first = f.replay(rec, 100, 200)
    f.f.setFMUstate(state)
    assert np.array_equal(f.replay(rec, 100, 200), first)
    restored = f.f.deSerializeFMUstate(blob)
    f.f.setFMUstate(restored)
    assert np.array_equal(f.replay(rec, 100, 200), first)
    # the stack's own blob is the tail of the shell's; corrupt its tag: the stack refuses it
    at = blob.index(b"fob:stack")
    bad = f.f.deSerializeFMUstate(blob[:at] + b"X" + blob[at + 1:])
    with pytest.raises(FMICallException):
        f.f.setFMUstate(bad)
    f.f.setFMUstate(restored)   # still usable, and the refused blob changed nothing
    assert np.array_equal(f.replay(rec, 100, 200), first)
    # a non-finite input: Discard, the instance lives on
    q1 = f.v["q[1]"].valueReference
    f.put(list(rec["inputs"]), rec["u"][200])
    f.f.setReal([q1], [math.nan])
    with pytest.raises(FMICallException) as exc:
        f.f.doStep(currentCommunicationPoint=0.2, communicationStepSize=H)
    assert exc.value.status == 2   # fmi2Discard
    f.f.setFMUstate(restored)
    assert np.array_equal(f.replay(rec, 100, 200), first)
    for s in (state, restored, bad):
        f.f.freeFMUstate(s)
    f.close()


def test_native_export_errors(tmp_path):
    assert cli_main(["export-controller", "two_link_fractional", str(tmp_path / "x.zip"), "--native"]) == 2
    assert cli_main(["export-controller", "two_link_fractional", str(tmp_path / "y.fmu"), "--native",
                     "--set", "cosim.latency=2"]) == 2
    assert not list(tmp_path.iterdir())
