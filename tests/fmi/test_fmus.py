"""The FMI layer: every FMU through fmpy against its core, plus the base on a throwaway core.

The FMUs are built once per session (conftest.fmu_dir). Each check runs the FMU through fmpy's
FMU2Slave and the core directly on the same inputs and compares the outputs exactly (same code,
same floats).
"""

from __future__ import annotations

import ctypes
import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

from fobiped_fmu.blocks.core import evaluate
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.logging import addLoggerProxy

_KEPT_CALLBACKS: list = []   # see Fmu.__init__

from fobiped_fmu.blocks.core import to_jsonable
from fobiped_fmu.fmi.build import FMU_OPTIONS, build_fmu, stale_fmus, validate
from fobiped_fmu.fmi.params import encode_parameter
from fobiped_fmu.fmi.table import FMU_NAMES, FMUS, fmu_for

REPO = Path(__file__).resolve().parents[2]
DISCARD, ERROR, FATAL = 2, 3, 4
TWO_PERM, RABBIT_PERM = (1, 0), (1, 0, 3, 2)


# ---- reference cores, built here independently of the FMU scripts --------------------------------
def make_core(name: str, **params):
    from fobiped_fmu.blocks.plant import HybridPlant
    from fobiped_fmu.blocks.robots import get_robot

    robot = {e.name: e.robot for e in FMUS}[name]
    if name in ("TwoLinkWalker", "Rabbit"):
        robot_fields = {"a", "b", "m", "m_H", "g", "slope", "mu"} if robot == "two_link" else set()
        rp = {k: v for k, v in params.items() if k in robot_fields}
        return HybridPlant(get_robot(robot, **rp), **{k: v for k, v in params.items() if k not in rp})
    if name == "TwoLinkGait":
        from fobiped_fmu.blocks.gait.two_link import TwoLinkGait
        return TwoLinkGait(**params)
    if name == "RabbitGait":
        from fobiped_fmu.blocks.gait.rabbit import RabbitGait
        return RabbitGait(**params)
    perm = TWO_PERM if robot == "two_link" else RABBIT_PERM
    if name.startswith("Fopid"):
        from fobiped_fmu.blocks.control.fopid import Fopid
        return Fopid(channels=len(perm), channel_perm=perm, **params)
    if name.startswith("Fsmc"):
        from fobiped_fmu.blocks.control.fsmc import Fsmc
        return Fsmc(robot=robot, **params)
    if name.startswith("FractionalEstimator"):
        from fobiped_fmu.blocks.estimators.fractional import FractionalEstimator
        return FractionalEstimator(channels=len(perm), channel_perm=perm, **params)
    if name.startswith("Disturbance"):
        from fobiped_fmu.blocks.disturbance import DisturbanceSource
        return DisturbanceSource(joints=2 if robot == "two_link" else 5, **params)
    if name.startswith("Pid"):
        from fobiped_fmu.blocks.control.pid import Pid
        return Pid(channels=len(perm), channel_perm=perm, **params)
    if name.startswith("Delay"):
        from fobiped_fmu.blocks.delay import Delay
        return Delay(channels=len(perm), **params)
    from fobiped_fmu.blocks.estimators.adaptive import AdaptiveEstimator
    return AdaptiveEstimator(robot=robot, **params)


# a non-default parameter per FMU: set through FMI before initialisation, it must take effect
CHANGED = {
    "TwoLinkWalker": {"kappa": 0.1, "a": 0.6}, "Rabbit": {"kappa": -0.1},
    "TwoLinkGait": {"step_time": 0.8}, "RabbitGait": {"s_margin": 0.2},
    "Fopid2": {"alpha": 0.6, "Kp": 30.0}, "Fopid4": {"alpha": 0.6, "memory_policy": "keep"},  # Integer code 0
    "FsmcTwoLink": {"sigma": 0.8, "use_estimate": False}, "FsmcRabbit": {"Ks3": 12.0},
    "FractionalEstimator2": {"rho": 0.2}, "FractionalEstimator4": {"rho": 0.2},
    "AdaptiveEstimatorTwoLink": {"Ke1": 10.0}, "AdaptiveEstimatorRabbit": {"Ke2": 5.0},
    # a non-zero term, else two instances' outputs could not differ: 3 cos(2 t) on joint 2 from t = 0
    "Disturbance2": {"amplitude": ((0.0,) * 4, (3.0, 0.0, 0.0, 0.0)), "omega": ((0.0,) * 4, (2.0, 0.0, 0.0, 0.0)),
                     "kind": ((0,) * 4, (1, 0, 0, 0)), "t_end": ((0.0,) * 4, (100.0, 0.0, 0.0, 0.0))},
    "Disturbance5": {"amplitude": ((1.5, 0.0, 0.0, 0.0),) + ((0.0,) * 4,) * 4,
                     "kind": ((0, 0, 0, 0),) * 5, "t_end": ((100.0, 0.0, 0.0, 0.0),) + ((0.0,) * 4,) * 4},
    "Pid2": {"Kp": 30.0, "Kd": 0.5},
    "Delay2": {"samples": 3}, "Delay4": {"samples": 2},
}


def signal(port, t: float, seed: int):
    """Deterministic, smooth test input for a port at time t (impacts every 25 ms)."""
    if port.name == "impact_count":
        return int(math.floor(t / 0.025 + 1e-9))
    if port.name == "last_impact_time":
        return 0.025 * math.floor(t / 0.025 + 1e-9)
    amp = {"N.m": 2.0, "rad": 0.2, "rad/s": 0.5, "kg.m2/s": 0.5}.get(port.unit, 0.3)
    vals = [port.start + amp * math.sin((1.3 + 0.7 * i + 0.1 * seed) * 7.0 * t + i + seed)
            for i in range(max(port.size, 1))]
    if port.kind == "Integer":
        vals = [int(v) for v in vals]
    return np.array(vals) if port.size else vals[0]


def uneven_grid(n: int, h: float = 1e-3):
    """Communication points with uneven steps (variable communication step size)."""
    factors = [1.0, 2.5, 0.7, 1.3, 0.4, 3.0]
    t, grid = 0.0, []
    for k in range(n):
        dt = h * factors[k % len(factors)]
        grid.append((t, dt))
        t = t + dt
    return grid


# ---- an fmpy host with a log capture --------------------------------------------------------------
class Host:
    """One FMU instance through fmpy's FMU2Slave, variables addressed by name."""

    def __init__(self, path: Path, instance: str = "inst", unzipdir: str | None = None):
        self.md = read_model_description(str(path))
        self.dir = unzipdir or extract(str(path))
        self.var = {v.name: v for v in self.md.modelVariables}
        self.logs: list[tuple[int, str, str]] = []

        def logger(env, inst, status, cat, msg):
            self.logs.append((status, (cat or b"").decode(), (msg or b"").decode()))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(cb))
        # fmpy's logger proxy keeps one process-wide pointer to the last logger registered: keep
        # this one alive for the process, or a later FMU's message calls freed memory
        _KEPT_CALLBACKS.append((cb, logger))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance)
        self.fmu.instantiate(callbacks=cb, loggingOn=True)

    def set(self, name: str, value):
        v = self.var[name]
        ref = [v.valueReference]
        {"Real": lambda: self.fmu.setReal(ref, [float(value)]),
         "Integer": lambda: self.fmu.setInteger(ref, [int(value)]),
         "Boolean": lambda: self.fmu.setBoolean(ref, [bool(value)]),
         "String": lambda: self.fmu.setString(ref, [str(value)])}[v.type]()

    def set_param(self, name: str, value):
        arr = np.asarray(value)
        if arr.ndim == 0:
            self.set(name, value)
        elif arr.ndim == 2:
            for (i, j), x in np.ndenumerate(arr):
                self.set(f"{name}[{i + 1},{j + 1}]", x)
        else:
            for i, x in enumerate(arr.ravel().tolist()):
                self.set(f"{name}[{i + 1}]", x)

    def get(self, name: str):
        v = self.var[name]
        ref = [v.valueReference]
        value = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
                "Boolean": self.fmu.getBoolean, "String": self.fmu.getString}[v.type](ref)[0]
        return bool(value) if v.type == "Boolean" else value

    def init(self, params=None, t0: float = 0.0):
        self.fmu.setupExperiment(startTime=t0)
        self.fmu.enterInitializationMode()
        for k, v in (params or {}).items():
            self.set_param(k, encode_parameter(k, v))  # method, memory_policy: Integer codes
        self.fmu.exitInitializationMode()

    def set_inputs(self, ports, values: dict):
        for port in ports:
            names = port.element_names()
            vals = np.atleast_1d(values[port.name]).tolist()
            for n, x in zip(names, vals):
                self.set(n, x)

    def outputs(self, ports) -> dict:
        return {p.name: [self.get(n) for n in p.element_names()] for p in ports}

    def step(self, t, h):
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def as_lists(out: dict, ports) -> dict:
    res = {}
    for p in ports:
        v = out[p.name]
        cast = {"Real": float, "Integer": int, "Boolean": bool}[p.kind]
        res[p.name] = [cast(x) for x in np.atleast_1d(v).tolist()]
    return res


class _Unzipped(dict):
    def __init__(self, fmu_dir):
        super().__init__()
        self.fmu_dir = fmu_dir

    def __missing__(self, name):
        self[name] = extract(str(self.fmu_dir / f"{name}.fmu"))
        return self[name]


@pytest.fixture(scope="session")
def unzipped(fmu_dir):
    """Each FMU extracted once per session (on first use)."""
    return _Unzipped(fmu_dir)


# ---- the FMUs of the table ----------------------------------------------------------------------------
EXPECTED = {  # (inputs, outputs that must exist, parameters that must exist) from the brief
    "plant": ({"tau", "d_ext"}, {"q", "qdot", "p", "H", "guard", "impact_count", "last_impact_time",
                                   "stance_leg", "hip_x", "hip_y", "fallen"}, {"kappa", "q0", "qdot0"}),
    "two_link_gait": ({"impact_count", "last_impact_time"}, {"q_d", "qdot_d"}, set()),
    "rabbit_gait": ({"impact_count", "last_impact_time", "q", "qdot"}, {"q_d", "qdot_d"}, set()),
    "fopid": ({"q", "q_d", "qdot_d", "impact_count"}, {"qdot_r"}, {"alpha", "Kp", "Kd", "Ki", "method"}),
    "fsmc": ({"q", "p", "qdot_r", "d_hat", "impact_count"}, {"tau", "s", "e_v", "V_s"},
             {"sigma", "zeta", "mu", "beta", "Ks1", "Ks2", "Ks3", "Ks4", "use_estimate", "memory_policy"}),
    "fractional_estimator": ({"s", "impact_count"}, {"d_hat"}, {"rho", "sigma", "mu", "Ks3", "Ks4"}),
    "adaptive_estimator": ({"q", "p", "tau", "s", "impact_count"}, {"d_hat"}, {"Ke1", "Ke2"}),
    "disturbance": (set(), {"d"}, {"amplitude", "omega", "kind", "t_start", "t_end", "t0", "grid_step"}),
    "pid": ({"q", "q_d", "qdot_d", "impact_count"}, {"qdot_r", "e_x"}, {"Kp", "Kd", "Ki"}),
    "delay": ({"u"}, {"y"}, {"samples"}),
}
ROBOT_PARAMS = {"two_link": {"a", "b", "m", "m_H", "g", "slope"},
                "rabbit": {"L_torso", "m_torso", "I_rotor", "c_tibia"}}


@pytest.mark.parametrize("name", FMU_NAMES)
def test_model_description(fmu_dir, name):
    path = fmu_dir / f"{name}.fmu"
    assert validate(path) == []
    md = read_model_description(str(path))
    for option, value in FMU_OPTIONS.items():
        assert getattr(md.coSimulation, option) == value
    assert md.coSimulation.modelIdentifier == name
    entry = {e.name: e for e in FMUS}[name]
    core = make_core(name)
    base = lambda n: n.split("[")[0]
    ins = {base(v.name) for v in md.modelVariables if v.causality == "input"}
    outs = {base(v.name) for v in md.modelVariables if v.causality == "output"}
    pars = {base(v.name) for v in md.modelVariables if v.causality == "parameter"}
    exp_in, exp_out, exp_par = EXPECTED[entry.block]
    if entry.block == "plant":
        exp_par = exp_par | ROBOT_PARAMS[entry.robot]
    assert ins == {p.name for p in core.input_ports()} and exp_in <= ins
    assert outs == {p.name for p in core.output_ports()} and exp_out <= outs
    assert exp_par <= pars, exp_par - pars
    # structured names, index from 1, and the size of each port
    for p in core.input_ports() + core.output_ports():
        assert [n for n in p.element_names() if n in {v.name for v in md.modelVariables}] == p.element_names()
    # outputs: initial calculated, no start value (every block computes them in Initialization
    # Mode), all listed in InitialUnknowns with dependencies = feedthrough inputs + the parameters
    # (an integrating block's: the parameters only); Integer/Boolean discrete; Outputs
    # dependencies = feedthrough inputs
    index = {v.name: v for v in md.modelVariables}
    in_ports = {p.name: p for p in core.input_ports()}
    params = sorted(v.name for v in md.modelVariables if v.causality == "parameter")
    assert [u.variable.name for u in md.initialUnknowns] == [u.variable.name for u in md.outputs]
    for unknown, init in zip(md.outputs, md.initialUnknowns):
        v = unknown.variable
        assert v.initial == "calculated" and v.start is None, v.name
        if v.type in ("Integer", "Boolean"):
            assert v.variability == "discrete"
        port = base(v.name)
        expect = sorted(n for i in core.feedthrough.get(port, ()) for n in in_ports[i].element_names())
        assert sorted(d.name for d in unknown.dependencies) == expect
        assert sorted(d.name for d in init.dependencies) == sorted(expect + params)
    # no parameter a host must parse as anything but a number: no String, no Boolean parameter
    # (bools are Integer 0/1 with min/max, docs/other-tools.md)
    assert not [v.name for v in md.modelVariables if v.causality == "parameter" and v.type in ("String", "Boolean")]
    # units come from the ports
    assert all(index[n].unit == p.unit for p in core.output_ports() if p.unit for n in p.element_names())


def _run_pair(hosts_and_cores, grid, seed0=0):
    """Step FMU instances and their reference cores together; assert identical outputs each step."""
    for k, (t, h) in enumerate(grid):
        for j, (host, core) in enumerate(hosts_and_cores):
            ins = {p.name: signal(p, t, seed0 + j) for p in core.input_ports()}
            host.set_inputs(core.input_ports(), ins)
            host.step(t, h)
            ref = as_lists(core.step(t, h, ins), core.output_ports())
            got = host.outputs(core.output_ports())
            assert got == ref, (type(core).__name__, k, t, {n: (got[n], ref[n]) for n in ref if got[n] != ref[n]})


def test_every_fmu_twice_in_one_process_equals_its_core(fmu_dir, unzipped):
    """Two instances of every FMU of fmi.table (34 in one process), interleaved, uneven steps, each one equal
    to its own core on its own inputs; the second instance gets a non-default parameter set."""
    pairs = []
    for name in FMU_NAMES:
        for i, params in enumerate(({}, CHANGED[name])):
            host = Host(fmu_dir / f"{name}.fmu", f"{name}_{i}", unzipped[name])
            host.init(params)
            core = make_core(name, **params)
            # after initialisation: a sampled block's step-0 evaluation from its (start-valued)
            # inputs, an integrating block's initial outputs; the inputs start at the declared
            # start values (the default loop's t0 values, fmi/default_starts.json)
            declared = {n: host.var[n].start for p in core.input_ports() for n in p.element_names()}
            kinds = {"Real": float, "Integer": int, "Boolean": lambda x: str(x).lower() in ("true", "1")}
            start = {p.name: (np.array([kinds[p.kind](declared[n]) for n in p.element_names()]) if p.size
                              else kinds[p.kind](declared[p.name])) for p in core.input_ports()}
            init = evaluate(core, 0.0, 1e-3, start) if any(core.feedthrough.values()) else core.outputs
            assert host.outputs(core.output_ports()) == as_lists(init, core.output_ports())
            pairs.append((host, core))
    _run_pair(pairs, uneven_grid(30))
    # the two instances of each FMU really differ (separate state, parameters in effect)
    for a, b in zip(pairs[0::2], pairs[1::2]):
        ports = a[1].output_ports()
        assert a[0].outputs(ports) != b[0].outputs(ports), type(a[1]).__name__
    for host, _ in pairs:
        assert [m for m in host.logs if m[0] >= ERROR] == []
        host.close()


@pytest.mark.parametrize("name", FMU_NAMES)
def test_fmu_state_roundtrip_bit_exact(fmu_dir, unzipped, name):
    host = Host(fmu_dir / f"{name}.fmu", "a", unzipped[name])
    host.init(CHANGED[name])
    core = make_core(name, **CHANGED[name])
    grid = uneven_grid(40)
    _run_pair([(host, core)], grid[:20])
    state = host.fmu.getFMUstate()
    blob = host.fmu.serializeFMUstate(state)

    def run_rest():
        out = []
        for t, h in grid[20:]:
            host.set_inputs(core.input_ports(), {p.name: signal(p, t, 0) for p in core.input_ports()})
            host.step(t, h)
            out.append(host.outputs(core.output_ports()))
        return out

    first = run_rest()
    host.fmu.setFMUstate(state)
    assert run_rest() == first
    # the serialised state restores into a fresh instance of the same FMU
    other = Host(fmu_dir / f"{name}.fmu", "b", unzipped[name])
    other.init(CHANGED[name])
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    host, keep = other, host
    assert run_rest() == first
    # the saved bytes carry the core's memory, not only the FMI variables
    saved = json.loads(bytes(blob).decode())
    assert saved["core"] == json.loads(json.dumps(to_jsonable(core.get_state())))
    keep.fmu.freeFMUstate(state)
    keep.close()
    other.close()


def _errors(host):
    return [m for s, _, m in host.logs if s == ERROR]


def test_nonfinite_input_is_rejected_and_recoverable(fmu_dir, unzipped):
    name = "Fopid2"
    host = Host(fmu_dir / f"{name}.fmu", "a", unzipped[name])
    host.init()
    core = make_core(name)
    _run_pair([(host, core)], uneven_grid(5))
    host.set("q_d[2]", float("nan"))
    with pytest.raises(FMICallException) as exc:
        host.step(0.01, 1e-3)
    assert exc.value.status == DISCARD
    assert any("non-finite input: q_d[2] = nan" in m for m in _errors(host)), host.logs
    # the instance is untouched: correct the input and carry on, still equal to the core
    _run_pair([(host, core)], [(0.01, 1e-3), (0.011, 1e-3)])
    host.set("q[1]", float("inf"))
    with pytest.raises(FMICallException):
        host.step(0.012, 1e-3)
    assert any("q[1] = inf" in m for m in _errors(host))
    host.close()


@pytest.mark.parametrize("name, param, value, text, at", [
    # outside the parameter's range (docs/ranges.md): refused by the setter, the value not taken
    ("Fopid2", "alpha", 1.5, "parameter alpha = 1.5 is outside [0.01, 1]", "set"),
    ("FractionalEstimator2", "rho", 0.0, "parameter rho = 0.0 is outside [1e-06, 1000]", "set"),
    ("TwoLinkWalker", "a", -0.5, "parameter a = -0.5 is outside (0, 100]", "set"),
    ("Fopid2", "method", 7, "parameter method = 7 is outside [0, 1] (0 = soe, 1 = full)", "set"),  # an Integer code
    # inside every element's range, refused by the core as a whole (a gain not positive definite)
    ("Fopid4", "Kp", -1.0, "Kp", "exit"),
    ("FsmcTwoLink", "Ks2", -5.0, "Ks2", "exit"),
    ("AdaptiveEstimatorRabbit", "Ke1", -1.0, "Ke1", "exit"),
])
def test_invalid_parameter_fails_initialisation_and_host_survives(fmu_dir, unzipped, name, param, value, text, at):
    host = Host(fmu_dir / f"{name}.fmu", "bad", unzipped[name])
    host.fmu.setupExperiment(startTime=0.0)
    host.fmu.enterInitializationMode()
    if at == "set":
        start = host.get(param)
        with pytest.raises(FMICallException) as exc:
            host.set(param, value)
        assert exc.value.status == FATAL  # pythonfmu 0.7.0 maps any Python exception to fmi2Fatal
        assert any(text in m for m in _errors(host)), host.logs
        assert host.get(param) == start   # not taken: initialisation then succeeds
        host.fmu.exitInitializationMode()
        host.step(0.0, 1e-3)
        host.close()
        return
    host.set(param, value)
    with pytest.raises(FMICallException) as exc:
        host.fmu.exitInitializationMode()
    assert exc.value.status == FATAL  # pythonfmu 0.7.0 maps any Python exception to fmi2Fatal
    assert any(text in m and "ParameterError" in m for m in _errors(host)), host.logs
    # a step on the uninitialised instance is refused (Discard), not a crash
    with pytest.raises(FMICallException) as exc:
        host.step(0.0, 1e-3)
    assert exc.value.status == DISCARD
    host.close()
    good = Host(fmu_dir / f"{name}.fmu", "good", unzipped[name])  # the process carries on
    good.init()
    good.step(0.0, 1e-3)
    good.close()


def test_fixed_parameter_cannot_change_after_init_tunable_can(fmu_dir, unzipped):
    name = "Fopid2"
    host = Host(fmu_dir / f"{name}.fmu", "a", unzipped[name])
    host.init()
    assert host.var["alpha"].variability == "fixed" and host.var["Kp"].variability == "tunable"
    core = make_core(name)
    grid = uneven_grid(20)
    _run_pair([(host, core)], grid[:10])
    # tunable: the core is rebuilt with the new gain and keeps its memory
    host.set("Kp", 20.0)
    state = core.get_state()
    core = make_core(name, Kp=20.0)
    core.set_state(state)
    _run_pair([(host, core)], grid[10:])
    with pytest.raises(FMICallException):
        host.set("alpha", 0.5)
    assert any("alpha = 0.5 cannot be changed after initialisation" in m for m in _errors(host))
    host.close()


def test_fallen_robot_sets_fallen_and_logs_why(fmu_dir, unzipped):
    host = Host(fmu_dir / "TwoLinkWalker.fmu", "w", unzipped["TwoLinkWalker"])
    host.init()
    t, h = 0.0, 0.01
    for k in range(300):
        t = k * h
        host.step(t, h)  # tau = 0: the unactuated walker falls
        if host.get("fallen"):
            break
    assert host.get("fallen") is True
    warnings = [m for s, _, m in host.logs if s == 1]
    assert len(warnings) == 1 and "fallen" in warnings[0], host.logs
    q = [host.get("q[1]"), host.get("q[2]")]
    host.step(t + h, h)  # the plant holds its last valid state, finite
    assert [host.get("q[1]"), host.get("q[2]")] == q and all(map(math.isfinite, q))
    host.close()


def test_fmu_runs_from_its_bundle_without_sympy(fmu_dir, tmp_path):
    """In a fresh Python where sympy cannot be imported, the FMUs holding a robot model run and
    import fobiped_fmu from their own resources (not from this checkout)."""
    code = textwrap.dedent(f"""
        import sys, importlib.abc
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == "sympy" or name.startswith("sympy."):
                    raise ImportError("sympy blocked for this test")
        sys.meta_path.insert(0, Block())
        sys.path = [p for p in sys.path if not p.rstrip("/").endswith("src")]
        from fmpy import simulate_fmu
        for name in ("Rabbit", "FsmcRabbit", "AdaptiveEstimatorRabbit", "RabbitGait", "Fopid4"):
            res = simulate_fmu(r"{fmu_dir}/" + name + ".fmu", stop_time=0.01, output_interval=1e-3)
            assert len(res) >= 10, name
        import fobiped_fmu
        assert "sympy" not in sys.modules
        print(fobiped_fmu.__file__)
    """)
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "PYTHONNOUSERSITE": "1"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                          env=env, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    where = Path(proc.stdout.strip().splitlines()[-1])
    assert REPO not in where.parents, where  # the bundled copy, from the FMU's resources


def test_table_matches_scripts():
    """The scripts fmus/*.py are exactly the catalogue's FMUs, each as generated from it (regenerate:
    python3 scripts/write_fmu_scripts.py), and the table answers by block kind or loop instance."""
    from fobiped_fmu.fmi.fmi3 import ME_FMUS
    from fobiped_fmu.fmi.scripts import script_text, stale_scripts

    scripts = {p.stem for p in (REPO / "fmus").glob("*.py")}
    assert scripts == set(FMU_NAMES) | set(ME_FMUS)
    assert stale_scripts(REPO / "fmus") == []
    assert 'factory = factory_for("Fopid4")' in script_text("Fopid4")
    assert fmu_for("fopid", "rabbit") == "Fopid4" and fmu_for("plant", "two_link") == "TwoLinkWalker"
    assert fmu_for("gait", "rabbit") == "RabbitGait" and fmu_for("plant", "rabbit", "me") == "RabbitME"
    assert fmu_for("estimator", "two_link", estimator="adaptive") == "AdaptiveEstimatorTwoLink"
    with pytest.raises(KeyError):
        fmu_for("fopid", "hexapod")


# ---- the base on a throwaway core (no robot, no fractional operator) -------------------------------
TOY = '''
"""Toy FMU for the base's tests."""
from dataclasses import dataclass, field, replace
import numpy as np
from fobiped_fmu.blocks.core import Port, check_step, check_vector, require_positive
from fobiped_fmu.errors import ParameterError
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory


@dataclass(frozen=True)
class ToyParams:
    """Toy parameters.

    gain: feedthrough gain (1/s).
    y0: initial state (rad).
    """
    n: int = 2
    gain: float = 2.0
    y0: tuple = field(default=(0.5, -0.25), metadata={"unit": "rad"})
    K: tuple = ((1.0, 0.0), (0.0, 2.0))
    mode: str = "add"
    enabled: bool = True
    count: int = 3


class Toy:
    def __init__(self, params=None, **ov):
        self.params = replace(params or ToyParams(), **ov)
        require_positive("gain", self.params.gain)
        if self.params.mode not in ("add", "sub"):
            raise ParameterError(f"mode = {self.params.mode!r} is not add or sub")
        self.feedthrough = {"z": ("u",), "y": (), "k2": ("k",), "flag": ()}
        self.reset()

    def input_ports(self):
        n = self.params.n
        return [Port("u", n, "Real", "N", "input"), Port("k", 0, "Integer", "", "count")]

    def output_ports(self):
        n = self.params.n
        return [Port("y", n, "Real", "rad", "state"), Port("z", n, "Real", "N", "gain*u"),
                Port("k2", 0, "Integer"), Port("flag", 0, "Boolean")]

    def reset(self):
        self.y = np.array(self.params.y0, float)
        self.outputs = {"y": self.y.copy(), "z": np.zeros(self.params.n), "k2": 0, "flag": False}

    def step(self, t, h, inputs):
        check_step(t, h)
        u = check_vector("u", inputs["u"], self.params.n)
        z = self.params.gain * (np.asarray(self.params.K) @ u) * (1.0 if self.params.enabled else 0.0)
        sign = 1.0 if self.params.mode == "add" else -1.0
        self.y = self.y + h * sign * u * np.sin(t + 1.0) * self.params.count
        self.outputs = {"y": self.y.copy(), "z": z, "k2": 2 * int(inputs["k"]), "flag": bool(self.y[0] > 0.6)}
        return self.outputs

    def get_state(self):
        return {"y": self.y.tolist(), "flag": self.outputs["flag"], "z": self.outputs["z"].tolist(),
                "k2": self.outputs["k2"]}

    def set_state(self, s):
        self.y = np.array(s["y"], float)
        self.outputs = {"y": self.y.copy(), "z": np.array(s["z"]), "k2": s["k2"], "flag": s["flag"]}


class ToyBlock(base.CoreSlave):
    """Toy block for testing the base."""

    factory = CoreFactory(Toy, tunable=("gain",), n=2)
'''


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    d = tmp_path_factory.mktemp("toy")
    (d / "ToyBlock.py").write_text(TOY)
    code = f"from fobiped_fmu.fmi.build import build_fmu; print(build_fmu('ToyBlock', r'{d}', __import__('pathlib').Path(r'{d}')))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    ns: dict = {}
    exec(compile(TOY.replace("from fobiped_fmu.fmi.base import CoreSlave", "CoreSlave = object")
                 .replace("class ToyBlock(base.CoreSlave):", "class _Unused:"), "toy", "exec"), ns)
    return d / "ToyBlock.fmu", ns["Toy"]


def test_toy_variables_and_parameters(toy):
    path, Toy = toy
    assert validate(path) == []
    md = read_model_description(str(path))
    v = {x.name: x for x in md.modelVariables}
    assert [n for n in v if n.startswith(("u", "y[", "z"))] == ["u[1]", "u[2]", "y[1]", "y[2]", "z[1]", "z[2]"]
    assert (v["gain"].type, v["gain"].variability, v["gain"].unit, v["gain"].description) == \
        ("Real", "tunable", "1/s", "feedthrough gain (1/s).")
    assert (float(v["y0[2]"].start), v["y0[2]"].unit) == (-0.25, "rad")
    assert [n for n in v if n.startswith("K[")] == ["K[1,1]", "K[1,2]", "K[2,1]", "K[2,2]"]
    # a bool field is an Integer 0/1 parameter (hosts that parse every start as a number); a free
    # string field stays String (no FMU of the catalogue has one: tests/interop/test_fmi_hosts.py)
    assert (v["mode"].type, v["mode"].start, v["enabled"].type, v["count"].type) == ("String", "add", "Integer", "Integer")
    assert (v["enabled"].start, v["enabled"].min, v["enabled"].max) in (("0", "0", "1"), ("1", "0", "1"))
    assert "n" not in v  # a fixed dimension is structure, not a parameter
    assert (v["k2"].type, v["k2"].variability, v["flag"].variability) == ("Integer", "discrete", "discrete")
    deps = {u.variable.name: [d.name for d in u.dependencies] for u in md.outputs}
    assert deps == {"y[1]": [], "y[2]": [], "z[1]": ["u[1]", "u[2]"], "z[2]": ["u[1]", "u[2]"],
                    "k2": ["k"], "flag": []}


def test_toy_parameters_take_effect_and_state_roundtrip(toy):
    path, Toy = toy
    params = {"mode": "sub", "enabled": True, "count": 5, "y0": (0.1, 0.2), "K": ((0.0, 1.0), (1.0, 0.0))}
    host = Host(path, "toy")
    host.init(params)
    core = Toy(**params)
    ports = core.output_ports()
    assert host.outputs(ports) == as_lists(core.outputs, ports)
    grid = uneven_grid(12)
    _run_pair([(host, core)], grid[:6])
    s = host.fmu.getFMUstate()
    rest = []
    for t, h in grid[6:]:
        host.step(t, h)
        rest.append(host.outputs(ports))
    host.fmu.setFMUstate(s)
    again = []
    for t, h in grid[6:]:
        host.step(t, h)
        again.append(host.outputs(ports))
    assert again == rest and rest[0] != rest[-1]
    host.close()


def test_build_stamp_and_staleness(toy, tmp_path):
    path, _ = toy
    scripts = tmp_path / "scripts"
    scripts.mkdir()
    (scripts / "TwoLinkGait.py").write_text((REPO / "fmus" / "TwoLinkGait.py").read_text())
    out = build_fmu("TwoLinkGait", tmp_path, scripts)
    assert out == tmp_path / "TwoLinkGait.fmu" and validate(out) == []
    assert stale_fmus(tmp_path, ["TwoLinkGait"], scripts) == []
    assert stale_fmus(tmp_path, ["RabbitGait"], scripts) == ["RabbitGait"]  # missing
    (scripts / "TwoLinkGait.py").write_text((REPO / "fmus" / "TwoLinkGait.py").read_text() + "\n# edited\n")
    assert stale_fmus(tmp_path, ["TwoLinkGait"], scripts) == ["TwoLinkGait"]


def test_build_cli_fails_loudly_on_an_unknown_name(tmp_path):
    proc = subprocess.run([sys.executable, str(REPO / "build_fmus.py"), "--dest", str(tmp_path), "NoSuchFmu"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "NoSuchFmu" in proc.stderr


def test_catalogue_fmus_are_the_documented_ones():
    """Every model identifier of the catalogue (CS and ME) is named in the README, and every FMU
    name the README lists in its FMU paragraph is in the catalogue."""
    import re

    from fobiped_fmu.blocks.catalogue import all_fmus

    readme = (REPO / "README.md").read_text(encoding="utf-8")
    names = {n for n, *_ in all_fmus()}
    missing = sorted(n for n in names if f"`{n}`" not in readme)
    assert not missing, f"catalogue FMUs the README does not name: {missing}"
    para = readme[readme.index("The FMUs (model identifiers are public interface)"):]
    para = para[:para.index("\n\n")]
    listed = set(re.findall(r"`([A-Z][A-Za-z0-9]+)`", para))
    assert listed <= names, f"README names FMUs the catalogue does not have: {sorted(listed - names)}"
