"""The exported controller FMU (fobiped export-controller): gait + FOPID + FSMC + estimator as one
FMI 2.0 CS FMU, next to the plant FMU in a plain fmpy loop, reproduces our Gauss-Seidel run.

The loop (each run in its own child process; the plant FMI 2.0 CS, or the FMI 3.0 ME plant): at t_k read the plant's outputs, set them on the
controller, step the controller (its tau_k is for [t_k, t_k + h)), set tau_k and d_ext(t_k) on the
plant, step the plant. That is the Gauss-Seidel order of docs/architecture.md, so the expected
difference is zero; the bound is 1e-9 rad over 1.5 s (one impact at t = 1.0 s).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from fmpy import read_model_description

from fobiped_fmu.app.cli import main as cli_main
from fobiped_fmu.loop.controller import ControllerStack, model_identifier
from fobiped_fmu.errors import ScenarioError
from fobiped_fmu.scenario.file import load_scenario

STOP = 1.5
AGREE = 1e-9  # rad

LOOP = r"""
import json, shutil, sys
import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fobiped_fmu.scenario.file import load_scenario
from fobiped_fmu.loop.fmu_system import system_from_scenario

ctrl_path, fmu_dir, scenario, stop, out, form = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4]), sys.argv[5], sys.argv[6]
sc = load_scenario(scenario, {"time.stop": stop, "plant_form": form})
system = system_from_scenario(sc, fmu_dir)           # only for the plant's parameter values
plant_params, problems = system.expanded_parameters(system.component("plant"), system.info("plant"))
assert not problems, problems


def open_fmu(path, name):
    md = read_model_description(path)
    d = extract(path)
    f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    f.instantiate()
    return f, {v.name: (v.valueReference, v.type) for v in md.modelVariables}, d


def put(f, vr, name, x):
    r, typ = vr[name]
    {"Real": f.setReal, "Integer": f.setInteger, "Boolean": f.setBoolean}[typ]([r], [{"Real": float, "Integer": int, "Boolean": bool}[typ](x)])


if form == "me":  # fmpy's FMU3Model integrated by cosim.me.MeDriver (solve_ivp, events), FMU2Slave-like
    from fobiped_fmu.cosim.me import MeDriver
    path = str(system.component("plant").fmu)
    md = read_model_description(path)
    pdir = extract(path)
    plant = MeDriver(guid=md.guid, unzipDirectory=pdir, modelIdentifier=md.modelExchange.modelIdentifier, instanceName="plant")
    plant.instantiate()
    pvr = {v.name: (v.valueReference, {"Float64": "Real", "Int32": "Integer"}.get(v.type, v.type)) for v in md.modelVariables}
    plant.getInteger = lambda vrs: plant._fmu.getInt32(vrs)
    plant.doStep = lambda currentCommunicationPoint, communicationStepSize: plant.integrate(
        currentCommunicationPoint, currentCommunicationPoint + communicationStepSize)
else:
    plant, pvr, pdir = open_fmu(str(system.component("plant").fmu), "plant")
ctrl, cvr, cdir = open_fmu(ctrl_path, "controller")
for f in (plant, ctrl):
    f.setupExperiment(startTime=sc.start)
    f.enterInitializationMode()
for name, value in plant_params.items():
    put(plant, pvr, name, value)
for f in (plant, ctrl):
    f.exitInitializationMode()
n = sum(1 for k in pvr if k.startswith("q[") )
m = sum(1 for k in cvr if k.startswith("tau["))
real_in = [k for k, (r, t) in cvr.items() if t == "Real" and k.split("[")[0] in ("q", "p", "qdot", "last_impact_time")]
src = [pvr[k][0] for k in real_in]
dst = [cvr[k][0] for k in real_in]
tau_c = [cvr[f"tau[{i}]"][0] for i in range(1, m + 1)]
tau_p = [pvr[f"tau[{i}]"][0] for i in range(1, m + 1)]
d_ext = [pvr[f"d_ext[{j}]"][0] for j in range(1, n + 1)]
q = [pvr[f"q[{i}]"][0] for i in range(1, n + 1)]
h, N = sc.step, sc.n_steps
rows = []
for k in range(N + 1):
    t = sc.start + k * h
    rows.append(plant.getReal(q))
    if k == N:
        break
    ctrl.setReal(dst, plant.getReal(src))
    ctrl.setInteger([cvr["impact_count"][0]], plant.getInteger([pvr["impact_count"][0]]))
    ctrl.doStep(currentCommunicationPoint=t, communicationStepSize=h)
    plant.setReal(tau_p, ctrl.getReal(tau_c))
    plant.setReal(d_ext, [float(x) for x in sc.d_ext(t, n)])
    plant.doStep(currentCommunicationPoint=t, communicationStepSize=h)
impacts = plant.getInteger([pvr["impact_count"][0]])[0]
for f, d in ((plant, pdir), (ctrl, cdir)):
    f.terminate(); f.freeInstance(); shutil.rmtree(d, ignore_errors=True)
np.savez(out, q=np.array(rows), impacts=impacts)
"""

OURS = r"""
import sys, numpy as np, fobiped_fmu
r = fobiped_fmu.run(sys.argv[1], overrides={"time.stop": float(sys.argv[2]), "plant_form": sys.argv[5]},
                    algorithm="gauss-seidel", fmu_dir=sys.argv[3])
np.savez(sys.argv[4], q=np.column_stack([r.columns["plant.q[1]"], r.columns["plant.q[2]"]]))
"""


def _child(code, *args):
    proc = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def controller_fmu(tmp_path_factory):
    out = tmp_path_factory.mktemp("ctrl") / "TwoLinkController.fmu"
    assert cli_main(["export-controller", "two_link_fractional", str(out)]) == 0
    return out


def test_controller_fmu_ports(controller_fmu):
    md = read_model_description(str(controller_fmu))
    assert md.coSimulation.modelIdentifier == "TwoLinkController"
    v = {x.name: x for x in md.modelVariables}
    inputs = {n for n, x in v.items() if x.causality == "input"}
    assert inputs == {"q[1]", "q[2]", "p[1]", "p[2]", "impact_count", "last_impact_time"}
    outputs = {n.split("[")[0] for n, x in v.items() if x.causality == "output"}
    assert outputs == {"tau", "q_d", "qdot_r", "s", "d_hat", "V_s"}
    assert not [n for n, x in v.items() if x.causality == "parameter"]  # the scenario is bound inside
    deps = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    assert deps["tau[1]"] == inputs  # sampled with direct feedthrough (Gauss-Seidel orders it first)


@pytest.mark.slow
@pytest.mark.parametrize("form", ["cs", "me"])
def test_controller_plus_plant_in_fmpy_reproduce_gauss_seidel(controller_fmu, fmu_dir, tmp_path, form):
    """cs: TwoLinkWalker.fmu (FMI 2.0 CS); me: TwoLinkWalkerME.fmu (FMI 3.0 ME) integrated by
    cosim.me.MeDriver in the loop; each against our master's Gauss-Seidel run of the same plant."""
    _child(LOOP, controller_fmu, fmu_dir, "two_link_fractional", STOP, tmp_path / "loop.npz", form)
    _child(OURS, "two_link_fractional", STOP, fmu_dir, tmp_path / "ours.npz", form)
    loop, ours = np.load(tmp_path / "loop.npz"), np.load(tmp_path / "ours.npz")
    assert int(loop["impacts"]) == 1  # the impact at t = 1.0 s is inside the window
    assert loop["q"].shape == ours["q"].shape == (int(round(STOP / 1e-3)) + 1, 2)
    diff = float(np.max(np.abs(loop["q"] - ours["q"])))
    assert diff <= AGREE, diff


def test_stack_core_matches_the_reference_loop():
    """In-process, without FMI: the stack's torques are the reference loop's (same cores, same order)."""
    from fobiped_fmu.loop.reference import build_blocks, run_reference

    sc = load_scenario("two_link_fractional", {"time.stop": 0.3})
    ref = run_reference(sc)
    stack = ControllerStack(sc)
    plant = build_blocks(sc)["plant"]
    taus = []
    for k in range(sc.n_steps + 1):
        t = sc.start + k * sc.step
        y = plant.outputs
        out = stack.step(t, sc.step, {"q": y["q"], "p": y["p"], "qdot": y["qdot"], "impact_count": y["impact_count"],
                                      "last_impact_time": y["last_impact_time"]})
        taus.append(out["tau"].copy())
        if k < sc.n_steps:
            plant.step(t, sc.step, {"tau": out["tau"], "d_ext": sc.d_ext(t, plant.model.n)})
    taus = np.array(taus)
    assert np.array_equal(taus[:, 0], ref.columns["fsmc.tau[1]"]) and np.array_equal(taus[:, 1], ref.columns["fsmc.tau[2]"])


def test_export_errors(tmp_path):
    assert model_identifier("a/My-Controller.fmu") == "FobipedController" and model_identifier("X1.fmu") == "X1"
    with pytest.raises(ScenarioError, match="experiment"):
        ControllerStack(load_scenario("fopid_alpha_sweep"))
    assert cli_main(["export-controller", "two_link_fractional", str(tmp_path / "x.zip")]) == 2
    assert cli_main(["export-controller", "no_such_scenario", str(tmp_path / "x.fmu")]) == 2
