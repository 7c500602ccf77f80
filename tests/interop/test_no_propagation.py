"""A host that propagates nothing runs the same system as our master (issue 25, "What must be shown").

The host here is a plain fmpy loop, the simplest a user writes: instantiate each FMU of the package
(the copies it carries), set the parameters as the package binds them (nothing with
``--inline-parameters``), enter and exit Initialization Mode *setting no input*, then a Jacobi loop:
read every output, set every input from the connections, doStep every FMU. With the FMUs' input
start values at the loop's t0 values (fobiped_fmu.loop.starts) it equals ``fobiped run --algorithm
jacobi`` (our master, which propagates initial values; fobiped_fmu.run here) to <= 1e-12 rad, the
issue's bound: measured bit for bit (0.0) with the pythonfmu FMUs on two_link_fractional and
rabbit_fractional, 1.2 s / 0.8 s and 10 s; 5.0e-16 / 2.5e-13 rad over 10 s with the native ones. On copies
whose inputs start at the ports' own values (q = p = tau = 0, the FMUs before issue 25) the same
host differs by 6.2e-3 rad over 1 s (two-link; the issue's 3.3-6.2 mrad), RABBIT by 0.63 rad
(test_zero_starts_differ).

The exported controller beside the plant: the controller FMU (its inputs start at the scenario
plant's initial outputs) and the package's plant in the same plain loop equal our master's Jacobi
run of those FMUs, the latency-1 loop of docs/latency.md (a parallel host adds one sample through
the controller block). fmu-manipulation-toolbox's sequential container of an --inline-parameters
package (no parameter given to the toolbox) walks and equals our Gauss-Seidel run bit for bit.

10 s runs take about a minute each with the pythonfmu FMUs: they are ``slow``; the default tier
runs 1.2 s of the two-link walker (its first impact at t = 1.0002 s) and 0.8 s of RABBIT (0.68 s).
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

import fobiped_fmu
from fobiped_fmu.interop.ssp import NS, export_ssp

#: the issue's bound: the no-propagation host equals our master's Jacobi run (measured 0.0)
AGREE = 1e-12   # rad
SHORT = 1.2     # s, default tier: the two-link walker's first impact is at t = 1.0002 s
SHORT_RABBIT = 0.8   # s, RABBIT's first impact is at t = 0.68 s
LONG = 10.0     # s, slow tier


# ---- the plain host ---------------------------------------------------------------------------
class Plain:
    """One FMU instance through fmpy's FMU2Slave, variables by name (Real, Integer, Boolean)."""

    def __init__(self, fmu: Path, name: str, workdir: Path):
        self.md = read_model_description(str(fmu))
        self.var = {v.name: v for v in self.md.modelVariables}
        unzip = extract(str(fmu), str(workdir / name))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate()

    def set(self, name: str, value):
        v = self.var[name]
        if v.type == "Real":
            self.fmu.setReal([v.valueReference], [float(value)])
        elif v.type == "Integer":
            self.fmu.setInteger([v.valueReference], [int(value)])
        elif v.type == "Boolean":
            self.fmu.setBoolean([v.valueReference], [bool(value)])
        else:
            self.fmu.setString([v.valueReference], [str(value)])

    def get(self, name: str):
        v = self.var[name]
        return {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger, "Boolean": self.fmu.getBoolean,
                "String": self.fmu.getString}[v.type]([v.valueReference])[0]

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def _value(node):
    for typ in ("Real", "Integer", "Boolean", "String"):
        el = node.find(f"{{{NS['ssv']}}}{typ}")
        if el is not None:
            v = el.get("value")
            return float(v) if typ == "Real" else int(v) if typ == "Integer" else (v == "true") if typ == "Boolean" else v
    raise AssertionError(f"parameter {node.get('name')} has no value")


def read_package(ssp: Path, dest: Path):
    """(components [(name, fmu path, {parameter: value})], connections [(src, src var, dst, dst var)],
    DefaultExperiment (start, stop, step)) of a package, read from its .ssd as any host does."""
    with zipfile.ZipFile(ssp) as z:
        z.extractall(dest)
    root = ET.fromstring((dest / "SystemStructure.ssd").read_bytes())
    q = lambda p, t: f"{{{NS[p]}}}{t}"  # noqa: E731
    comps = []
    for el in root.iter(q("ssd", "Component")):
        params = {}
        for b in el.iter(q("ssd", "ParameterBinding")):
            src = b.get("source")
            pset = ET.fromstring((dest / src).read_bytes()) if src else b
            params.update({p.get("name"): _value(p) for p in pset.iter(q("ssv", "Parameter"))})
        comps.append((el.get("name"), dest / el.get("source"), params))
    cons = [(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
            for c in root.iter(q("ssd", "Connection"))]
    exp = root.find(q("ssd", "DefaultExperiment"))
    step = float(next(root.iter(q("osp", "FixedStepAlgorithm"))).get("baseStepSize"))
    return comps, cons, (float(exp.get("startTime")), float(exp.get("stopTime")), step)


def plain_jacobi(components, connections, t0: float, stop: float, h: float, workdir: Path,
                 bind: bool = True, record=("plant.q[1]", "plant.q[2]")) -> dict[str, np.ndarray]:
    """The plain loop of the module docstring; returns the recorded outputs after each step (row k:
    t_(k+1)). bind: set the bound parameters before Initialization Mode."""
    slaves = {name: Plain(fmu, name, workdir) for name, fmu, _ in components}
    try:
        for name, _fmu, params in components:
            s = slaves[name]
            s.fmu.setupExperiment(startTime=t0)
            if bind:
                for k, v in params.items():
                    s.set(k, v)
            s.fmu.enterInitializationMode()   # no input set, no output read in between
            s.fmu.exitInitializationMode()
        n = int(round((stop - t0) / h))
        rec = {r: np.empty(n) for r in record}
        for k in range(n):
            t = t0 + k * h
            values = [slaves[a].get(av) for a, av, _b, _bv in connections]
            for (_a, _av, b, bv), x in zip(connections, values):
                slaves[b].set(bv, x)
            for s in slaves.values():
                s.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)   # fmpy raises on an error
            for r in record:
                inst, var = r.split(".", 1)
                rec[r][k] = slaves[inst].get(var)
        return rec
    finally:
        for s in slaves.values():
            s.close()


def max_diff(rec: dict, res, cols) -> float:
    """max |plain - master| over the recorded columns (the master's row k + 1 is t_(k+1))."""
    return max(float(np.max(np.abs(rec[c] - res.columns[c][1:len(rec[c]) + 1]))) for c in cols)


CASES = [("two_link_fractional", ("plant.q[1]", "plant.q[2]")),
         ("rabbit_fractional", ("plant.q[1]", "plant.q[2]", "plant.q[3]", "plant.q[4]", "plant.q[5]"))]


class Cache:
    """Packages and master runs, made once per module (exports and runs dominate the time)."""

    def __init__(self, root: Path):
        self.root, self.packages, self.runs = root, {}, {}

    def package(self, scenario: str, stop: float, inline: bool, kind: str = "python"):
        key = (scenario, stop, inline, kind)
        if key not in self.packages:
            d = self.root / "_".join(map(str, key))
            ssp = export_ssp(scenario, d / f"{scenario}.ssp", overrides={"time.stop": stop}, fmus=kind,
                             inline_parameters=inline)
            self.packages[key] = (ssp, *read_package(ssp, d / "pkg"))
        return self.packages[key]

    def jacobi(self, scenario: str, stop: float, kind: str = "python"):
        """``fobiped run SCENARIO --algorithm jacobi --set time.stop=STOP --fmus KIND``."""
        key = (scenario, stop, kind)
        if key not in self.runs:
            self.runs[key] = fobiped_fmu.run(scenario, overrides={"time.stop": stop}, algorithm="jacobi",
                                             fmus=kind, animation=False)
        return self.runs[key]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return Cache(tmp_path_factory.mktemp("no_propagation"))


def _check(cache, tmp_path, scenario, cols, stop, inline, kind="python", bound=AGREE):
    _ssp, comps, cons, (t0, stop_, h) = cache.package(scenario, stop, inline, kind)
    rec = plain_jacobi(comps, cons, t0, stop_, h, tmp_path / "run", bind=not inline, record=cols)
    res = cache.jacobi(scenario, stop, kind)
    d = max_diff(rec, res, cols)
    assert d <= bound, f"{scenario} ({kind}): plain no-propagation loop vs fobiped run --algorithm jacobi: {d:.3e} rad"
    assert len(res.summary["impacts"]) >= 1   # the window holds an impact: the walk, not just its start
    return d


PLAIN = [(*CASES[0], True), (*CASES[0], False), (*CASES[1], True),
         pytest.param(*CASES[1], False, marks=pytest.mark.slow)]   # (the tier's time: 15 s)


@pytest.mark.parametrize("scenario,cols,inline", PLAIN,
                         ids=["two_link-inline", "two_link-bindings", "rabbit-inline", "rabbit-bindings"])
def test_plain_loop_equals_jacobi_run(cache, tmp_path, scenario, cols, inline):
    """pythonfmu FMUs, SHORT s, the package's parameters set as bound (bindings) or none set
    (--inline-parameters): measured 0.0 rad (bit for bit) in all four cases."""
    _check(cache, tmp_path, scenario, cols, SHORT if scenario == CASES[0][0] else SHORT_RABBIT, inline)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["python", "native"])
@pytest.mark.parametrize("scenario,cols", CASES, ids=[c[0] for c in CASES])
def test_plain_loop_equals_jacobi_run_10s(cache, tmp_path, scenario, cols, kind):
    """10 s (9 impacts two-link, 13 RABBIT), --inline-parameters. pythonfmu: 0.0 rad; native
    (C99): 5.0e-16 and 2.5e-13 rad, because the starts are the Python cores' t0 values and the C
    kernels' evaluations differ from them by an ulp (still inside the issue's 1e-12)."""
    _check(cache, tmp_path, scenario, cols, LONG, True, kind)


def port_starts(fmu: Path) -> dict:
    """{input name: the port's own start value} of a catalogue FMU (what every input started at
    before issue 25: 0, the stamps -1/0)."""
    from fobiped_fmu.blocks.catalogue import fmu_spec

    spec, robot, _ = fmu_spec(read_model_description(str(fmu)).coSimulation.modelIdentifier)
    if spec.factory is not None:   # the disturbance source: no inputs
        return {}
    return {n: p.start for p in spec.build(robot, {}).input_ports() for n in p.element_names()}


def test_zero_starts_differ(cache, tmp_path):
    """The same host on copies whose inputs start at the ports' own start values (q = p = 0, tau = 0:
    the FMUs before issue 25) is not our master's run: measured 6.2e-3 rad over 1 s on the two-link
    paper case (the issue's 3.3-6.2 mrad); RABBIT 0.63 rad. So the equality above is the starts' doing."""
    from fobiped_fmu.fmi.starts import with_starts

    scenario, cols = CASES[0]
    _ssp, comps, cons, (t0, stop, h) = cache.package(scenario, SHORT, True)
    zero = []
    for name, fmu, params in comps:
        starts = port_starts(fmu)
        zero.append((name, with_starts(fmu, tmp_path / "zero" / fmu.name, starts) if starts else fmu, params))
    rec = plain_jacobi(zero, cons, t0, stop, h, tmp_path / "run", bind=False, record=cols)
    d = max_diff(rec, cache.jacobi(scenario, SHORT), cols)
    assert d > 1e-3, f"zero starts: {d:.3e} rad (expected the issue's mrad difference)"


def test_exported_controller_beside_the_plant(cache, tmp_path):
    """fobiped export-controller's FMU (inputs starting at the scenario plant's initial outputs)
    beside the scenario's plant (and the disturbance source) in the plain loop equals our master's
    Jacobi run of the same three FMUs, which propagates initial values: the controller is one block
    with direct feedthrough, so a parallel host adds one sample of latency (docs/latency.md), the
    plant applying the torque the controller computed at t_(k-1). Measured bit for bit over 1 s."""
    from fobiped_fmu.cosim import Master
    from fobiped_fmu.cosim.system import Component, Connection, System
    from fobiped_fmu.loop.controller import export_controller

    scenario, cols = CASES[0]
    _ssp, comps, cons, (t0, stop, h) = cache.package(scenario, SHORT, True)
    ctrl = export_controller(scenario, tmp_path / "TwoLinkController.fmu", overrides={"time.stop": SHORT})
    cin = [v.name for v in read_model_description(str(ctrl)).modelVariables if v.causality == "input"]
    keep = [c for c in comps if c[0] in ("plant", "disturbance")] + [("controller", ctrl, {})]
    wires = [c for c in cons if c[0] == "disturbance"]
    wires += [("plant", n, "controller", n) for n in cin]
    wires += [("controller", f"tau[{i}]", "plant", f"tau[{i}]") for i in (1, 2)]
    rec = plain_jacobi(keep, wires, t0, stop, h, tmp_path / "run", bind=False, record=cols + ("controller.tau[1]",))
    system = System([Component(n, f, {}) for n, f, _ in keep],
                    [Connection(f"{a}.{av}", f"{b}.{bv}") for a, av, b, bv in wires], [])
    with Master(system, step=h, t0=t0, algorithm="jacobi") as master:
        res = master.run(stop, record=list(cols) + ["controller.tau[1]"], stop_on=[])
    d = max_diff(rec, res, cols)
    assert d <= AGREE, f"controller + plant, plain loop vs our master's Jacobi run: {d:.3e} rad"
    # the torque of the first step is the scenario's (fsmc.tau at t0 of the Gauss-Seidel loop),
    # not the (503.7, -511.7) N m of zero inputs
    from fobiped_fmu.loop.starts import scenario_starts
    from fobiped_fmu.scenario.file import load_scenario
    tau0 = scenario_starts(load_scenario(scenario), "gauss-seidel")["plant"]["tau[1]"]
    alone = Plain(ctrl, "alone", tmp_path / "alone")
    alone.fmu.setupExperiment(startTime=t0)
    alone.fmu.enterInitializationMode()
    alone.fmu.exitInitializationMode()
    first = alone.get("tau[1]")
    alone.close()
    assert first == tau0, (first, tau0)   # the same cores on the same inputs: bit for bit


# ---- fmu-manipulation-toolbox's container on an --inline-parameters package ---------------------
#: the container's step order: Gauss-Seidel's (docs/architecture.md), each integrating block after
#: every block that reads it (the plant's and the disturbance source's outputs are the values at t_k)
SEQUENTIAL = ("gait", "fopid", "fsmc", "estimator", "plant", "delay", "disturbance")

CONTAINER_RUN = r"""
import sys, numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
path, stop, h, out = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
md = read_model_description(path)
f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="container")
f.instantiate()
f.setupExperiment(startTime=0.0)
f.enterInitializationMode()
f.exitInitializationMode()
var = {v.name: v.valueReference for v in md.modelVariables}
names = sorted(n for n in var if n.startswith("q"))
rows = []
n = int(round(stop / h))
for k in range(n):
    f.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
    rows.append(f.getReal([var[x] for x in names]))
impacts = f.getInteger([var["impacts"]])[0]
f.terminate(); f.freeInstance()
np.savez(out, q=np.array(rows), names=np.array(names), impacts=impacts)
"""


def container_description(comps, cons, folder: Path, h: float, n: int) -> dict:
    """The toolbox's JSON container of a package's FMU copies (``folder``: where they are): sequential
    in :data:`SEQUENTIAL` order, the package's connections as links, no parameter (``start``) and
    no auto-wiring: an --inline-parameters package carries its values inside. Outputs q1..qn and
    impacts (the plant's)."""
    order = sorted(comps, key=lambda c: SEQUENTIAL.index(c[0]))
    file_of = {name: fmu.name for name, fmu, _ in comps}
    return {"name": "Container.fmu", "step_size": h, "sequential": True, "auto_link": False, "auto_input": False,
            "auto_output": False, "auto_parameter": False, "fmu": [file_of[c[0]] for c in order],
            "link": [[file_of[a], av, file_of[b], bv] for a, av, b, bv in cons],
            "output": [[file_of["plant"], f"q[{i}]", f"q{i}"] for i in range(1, n + 1)]
                      + [[file_of["plant"], "impact_count", "impacts"]]}


def test_fmucontainer_sequential_equals_gauss_seidel(cache, tmp_path):
    """fmucontainer (fmu-manipulation-toolbox, test extras) of an --inline-parameters package's FMU
    copies, no parameter given to the toolbox (its SSP import drops every binding), sequential:
    walks (the impact at t = 1.0 s) and equals our master's Gauss-Seidel run of the same package bit
    for bit (the package's FSMC horizon is the Jacobi one, 1: both runs have it)."""
    import json
    import shutil
    import subprocess
    import sys

    pytest.importorskip("fmu_manipulation_toolbox", reason="fmu-manipulation-toolbox not installed (test extras)")
    exe = shutil.which("fmucontainer")
    if exe is None:
        pytest.skip("no fmucontainer command")
    from fobiped_fmu.interop.engines import run_fobiped

    stop = SHORT
    scenario, cols = CASES[0]
    ssp, comps, cons, (t0, _stop, h) = cache.package(scenario, stop, True)
    folder = tmp_path / "fmus"
    shutil.copytree(comps[0][1].parent, folder)
    (folder / "container.json").write_text(json.dumps(container_description(comps, cons, folder, h, 2), indent=1))
    made = subprocess.run([exe, "-container", "container.json", "-fmu-directory", str(folder)], cwd=folder,
                          capture_output=True, text=True, timeout=300)
    assert made.returncode == 0 and (folder / "Container.fmu").is_file(), made.stdout[-2000:] + made.stderr[-2000:]
    run = subprocess.run([sys.executable, "-c", CONTAINER_RUN, str(folder / "Container.fmu"), str(stop), str(h),
                          str(tmp_path / "c.npz")], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    got = np.load(tmp_path / "c.npz")
    assert list(got["names"]) == ["q1", "q2"]
    assert int(got["impacts"]) == 1, "the container does not walk: no impact at t = 1.0 s"
    ours = run_fobiped(ssp, h, stop, list(cols), start=t0, algorithm="gauss-seidel")
    q = np.column_stack([ours.columns[c][1:] for c in cols])
    assert q.shape == got["q"].shape
    assert np.array_equal(got["q"], q), f"max |q_container - q_GS| = {float(np.max(np.abs(got['q'] - q))):.3e} rad"


def test_cli_inline_parameters(tmp_path):
    """``fobiped export-ssp --inline-parameters``: the copies' start values are the bound parameter
    values and the inputs' t0 values; the default package's copies carry the input starts only
    (their parameters keep the FMU's defaults), its bindings unchanged."""
    from fobiped_fmu.app.cli import main as cli_main
    from fobiped_fmu.fmi.starts import read_starts

    for flag in ([], ["--inline-parameters"]):
        out = tmp_path / f"p{len(flag)}.ssp"
        assert cli_main(["export-ssp", "two_link_fractional", str(out), "--fmus", "python",
                         "--set", "fopid.Kp=7.5", *flag]) == 0
        comps, _cons, _exp = read_package(out, tmp_path / f"pkg{len(flag)}")
        fopid = next(c for c in comps if c[0] == "fopid")
        starts = read_starts(fopid[1])
        assert fopid[2]["Kp"] == 7.5                       # the binding, both packages
        assert starts["Kp"] == (7.5 if flag else 40.0)      # inline, or the FMU's default
        assert (starts["Tf"] == 0.01) == bool(flag)          # the scenario's derivative filter (default 0)
        assert starts["q_d[1]"] == pytest.approx(0.2181661564992912)   # the gait's q_d at t0
        with zipfile.ZipFile(fopid[1]) as z:
            assert "resources/starts.json" in z.namelist()
