"""The whole controller of a scenario as one block: gait + FOPID + FSMC + estimator (no FMI).

    stack = ControllerStack(load_scenario("two_link_fractional"))
    out = stack.step(t, h, {"q": q, "p": p, "impact_count": ic, "last_impact_time": t_imp})
    out["tau"]                                   # the joint torques for [t, t + h)

``fobiped export-controller SCENARIO OUT.fmu`` wraps it as one FMI 2.0 co-simulation FMU
(:func:`export_controller`, with the scenario bound inside), to drop next to any plant: a robot
model in Modelica, Simulink or another FMU.

Semantics: one ``step(t_k, h, u_k)`` runs the blocks in the Gauss-Seidel order of
docs/architecture.md (and of fobiped_fmu.loop.reference):

    1. gait      (impact_count, last_impact_time[, q, qdot] at t_k) -> q_d, qdot_d
    2. fopid     (q_c, q_d, qdot_d at t_k)                          -> qdot_r
    3. fsmc      (q, p, qdot_r at t_k, d_hat_k)                     -> tau_k, s_k   (the output)
    4. estimator (s_k[, q, p, tau_k])                               -> d_hat_(k+1)  (held inside)

so the block is sampled with direct feedthrough (tau_k depends on the inputs at t_k), and a host
that steps it and then the plant over [t_k, t_k + h] with tau_k held runs exactly our
Gauss-Seidel co-simulation (tests/loop/test_controller.py: <= 1e-9 rad, measured bit-identical).
The cores are the project's own (built by fobiped_fmu.loop.reference.build_blocks from the scenario),
so no parameter is lost or re-typed: the FMU carries the scenario itself.
"""

from __future__ import annotations

import json
import keyword
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from fobiped_fmu.algorithm import Algorithm
from fobiped_fmu.blocks.core import Port
from fobiped_fmu.errors import ParameterError, ScenarioError
from fobiped_fmu.files import atomic_copy


class ControllerStack:
    """Gait, FOPID, FSMC and estimator of one closed-loop scenario as a single core."""

    def __init__(self, scenario):
        """``scenario``: a closed-loop Scenario (a name, path or dict is a TypeError: resolve it
        once with load_scenario; StackFactory does so inside the exported FMU)."""
        from fobiped_fmu.loop.table import CoreLoop, gait_inputs, loop_links
        from fobiped_fmu.loop.reference import build_blocks
        from fobiped_fmu.scenario.file import require_closed_loop

        sc = require_closed_loop(scenario, "controller")
        if sc.latency:
            raise ScenarioError(f"export-controller: scenario {sc.name!r} has cosim.latency = "
                                f"{sc.cosim['latency']!r}; the actuator delay sits between controller and plant "
                                "and is not part of the exported controller (use --set cosim.latency=0)")
        self.scenario = sc
        blocks = build_blocks(sc, Algorithm.GAUSS_SEIDEL)  # the FSMC's horizon of a Gauss-Seidel host
        self.gait, self.fopid, self.fsmc, self.estimator = (blocks[k] for k in ("gait", "fopid", "fsmc", "estimator"))
        model = blocks["plant"].model
        self.n, self.m = model.n, model.m
        # the controller part of the loop's connection table; the plant's outputs are the inputs
        ctrl = {k: blocks[k] for k in ("gait", "fopid", "fsmc", "estimator")}
        self._loop = CoreLoop(ctrl, loop_links(sc.robot, sc.estimator), algorithm=Algorithm.GAUSS_SEIDEL)
        self._plant = self._loop.sources["plant"]
        wants = set(gait_inputs(sc.robot)) | {p.name for p in self.gait.input_ports()}
        n, m = self.n, self.m
        ports = [Port("q", n, "Real", "rad", "plant generalised coordinates q(t_k)"),
                 Port("p", n, "Real", "kg.m2/s", "plant generalised momenta p(t_k)")]
        if "qdot" in wants:
            ports.append(Port("qdot", n, "Real", "rad/s", "plant generalised velocities qdot(t_k)"))
        ports.append(Port("impact_count", 0, "Integer", "", "number of impacts so far (plant output)"))
        if "last_impact_time" in wants:
            ports.append(Port("last_impact_time", 0, "Real", "s", "time of the last impact (plant output)"))
        self._inputs = ports
        self._outputs = [
            Port("tau", m, "Real", "N.m", "joint torques for [t_k, t_k + h)"),
            Port("q_d", m, "Real", "rad", "desired controlled coordinates (gait)"),
            Port("qdot_r", m, "Real", "rad/s", "reference velocity (FOPID)"),
            Port("s", m, "Real", "", "sliding variable (FSMC)"),
            Port("d_hat", m, "Real", "N.m", "disturbance estimate used at t_k (0 without estimator)"),
            Port("V_s", 0, "Real", "", "Lyapunov value of the FSMC"),
        ]
        self.feedthrough = {p.name: tuple(i.name for i in ports) for p in self._outputs}
        self.reset()

    # -- Core protocol ---------------------------------------------------------------------------
    def input_ports(self) -> list[Port]:
        return list(self._inputs)

    def output_ports(self) -> list[Port]:
        return list(self._outputs)

    def reset(self) -> None:
        for b in self._blocks():
            b.reset()
        z = np.zeros(self.m)
        self.outputs = {"tau": z.copy(), "q_d": z.copy(), "qdot_r": z.copy(), "s": z.copy(), "d_hat": z.copy(),
                        "V_s": 0.0}

    def _blocks(self):
        return [b for b in (self.gait, self.fopid, self.fsmc, self.estimator) if b is not None]

    def step(self, t: float, h: float, inputs: dict) -> dict:
        self._plant.outputs = inputs
        est = self.estimator
        d_hat = np.array(est.outputs["d_hat"], dtype=float) if est is not None else np.zeros(self.m)
        view = self._loop.step_sampled(t, h)    # gait -> fopid -> fsmc at t_k
        self._loop.step_integrating(t, h, view)  # the estimator: d_hat for t_(k+1)
        g, f, c = self.gait.outputs, self.fopid.outputs, self.fsmc.outputs
        self.outputs = {"tau": np.array(c["tau"], dtype=float), "q_d": np.array(g["q_d"], dtype=float),
                        "qdot_r": np.array(f["qdot_r"], dtype=float), "s": np.array(c["s"], dtype=float),
                        "d_hat": d_hat, "V_s": float(c.get("V_s", 0.0))}
        return self.outputs

    def get_state(self) -> dict:
        return {"blocks": [b.get_state() for b in self._blocks()],
                "outputs": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.outputs.items()}}

    def set_state(self, state: dict) -> None:
        blocks = self._blocks()
        if len(state.get("blocks", ())) != len(blocks):
            raise ParameterError(f"controller state has {len(state.get('blocks', ()))} blocks, expected {len(blocks)}")
        for b, s in zip(blocks, state["blocks"]):
            b.set_state(s)
        self.outputs = {k: (np.asarray(v, dtype=float) if isinstance(v, list) else v)
                        for k, v in state["outputs"].items()}


class StackFactory:
    """The FMU factory of an exported controller: the scenario (a dict) bound at export time."""

    def __init__(self, scenario: dict):
        self.scenario = scenario

    def build(self, overrides: dict[str, Any]):
        if overrides:
            raise ParameterError(f"the exported controller has no FMI parameters (got {sorted(overrides)}); "
                                 "export again with other scenario values")
        from fobiped_fmu.scenario.file import load_scenario
        return ControllerStack(load_scenario(self.scenario))   # the FMU's boundary: the bound dict, resolved once

    def parameters(self, core) -> list:
        return []

    def __repr__(self):
        return f"StackFactory({self.scenario.get('name')!r})"


SCRIPT = '''"""FMU {name}: the controller of scenario {scenario} (gait + FOPID + FSMC + estimator), exported by fobiped_fmu."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
import json

from fobiped_fmu.loop.controller import StackFactory
from fobiped_fmu.fmi import base

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class {name}(base.CoreSlave):
    """Controller of scenario {scenario}: gait, FOPID, FSMC and estimator in one block (Gauss-Seidel order)."""

    factory = StackFactory(json.loads({scenario_json!r}))
    # the inputs start at the plant's initial outputs of the scenario (fobiped_fmu.loop.starts)
    starts = json.loads({starts_json!r})
'''


def model_identifier(out: str | Path) -> str:
    """The FMU's model identifier: the file stem when it is a valid identifier, else FobipedController."""
    stem = Path(out).stem
    return stem if stem.isidentifier() and not keyword.iskeyword(stem) else "FobipedController"


#: the native stack's outputs: ControllerStack.step's, as "instance.port" (a child input: what it read at t_k)
NATIVE_OUTPUTS = {"tau": "fsmc.tau", "q_d": "gait.q_d", "qdot_r": "fopid.qdot_r", "s": "fsmc.s",
                  "d_hat": "fsmc.d_hat", "V_s": "fsmc.V_s"}


def export_controller(scenario, out_path: str | Path, overrides: dict | None = None,
                      variant: str | None = None, echo=None, native: bool = False) -> Path:
    """Build the controller of ``scenario`` as one FMI 2.0 CS FMU at ``out_path``; returns the path.

    The scenario (with ``variant`` and ``overrides`` applied) is embedded in the FMU script as JSON
    and rebuilt inside the FMU with the same cores as our master's FMUs, so every parameter is the
    scenario's. Its inputs start at the scenario plant's initial outputs
    (fobiped_fmu.loop.starts.controller_starts, the script's ``starts``), inside the FMU and in its
    description, so a host that sets nothing in Initialization Mode gets the scenario's first
    torque. The FMU is validated like the others (fobiped_fmu.fmi.build.validate).

    native: a native (C99) FMU with the same variables, its kernel the native kernels of the blocks
    composed in the loop table's order and wiring, the scenario's parameters bound as the FMU system
    sets them on the block FMUs (fobiped_fmu.native.controller); no Python in the host.
    """
    from fobiped_fmu.scenario.file import resolve_scenario
    from fobiped_fmu.fmi.build import BuildError, build_fmu, validate
    from fobiped_fmu.loop.fmu_system import check_fmu_robot
    from fobiped_fmu.loop.starts import controller_starts

    sc = resolve_scenario(scenario, overrides, variant)   # the boundary: resolved once
    check_fmu_robot(sc)
    ControllerStack(sc)  # the closed-loop check, and the cores build: errors surface here, before pythonfmu
    out = Path(out_path)
    if out.suffix != ".fmu":
        raise ScenarioError(f"export-controller: {os.fspath(out)!r} must end in .fmu")
    name = model_identifier(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="fobiped_ctrl_") as tmp:
        tmp = Path(tmp)
        (tmp / f"{name}.py").write_text(SCRIPT.format(name=name, scenario=sc.name,
                                                      scenario_json=json.dumps(sc.to_dict()),
                                                      starts_json=json.dumps(controller_starts(sc))))
        if native:
            from fobiped_fmu.loop.fmu_system import fmu_names, scenario_parameters
            from fobiped_fmu.loop.table import loop_links
            from fobiped_fmu.native.controller import build_native_controller
            names, params = fmu_names(sc), scenario_parameters(sc, Algorithm.GAUSS_SEIDEL)
            blocks = {k: (names[k], params[k]) for k in ("gait", "fopid", "fsmc", "estimator") if k in names}
            built = build_native_controller(tmp / f"{name}.py", name, tmp / "out", sc.robot, blocks,
                                            loop_links(sc.robot, sc.estimator), NATIVE_OUTPUTS)
        else:
            built = build_fmu(name, tmp / "out", tmp)
        problems = validate(built, "native" if native else "python")
        if problems:
            raise BuildError(f"exported controller {name}: " + "; ".join(problems))
        atomic_copy(built, out)   # the temporary folder may be on another file system
    if echo is not None:
        echo(f"wrote {out} (model identifier {name}, scenario {sc.name}{', native' if native else ''})")
    return out


__all__ = ["ControllerStack", "StackFactory", "export_controller", "model_identifier"]
