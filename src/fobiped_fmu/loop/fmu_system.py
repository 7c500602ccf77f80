"""Scenario -> co-simulation system: the project's FMUs wired as the closed loop of docs/architecture.md.

    from fobiped_fmu.scenario.file import load_scenario
    from fobiped_fmu.loop.fmu_system import system_from_scenario
    sc = load_scenario("two_link_fractional")
    system = system_from_scenario(sc, "fmus")          # cosim.System
    print(system.connection_table())

Instances (in this order, which is also the column order of the recorded Result and of the
reference loop): ``plant``, ``gait``, ``fopid``, ``fsmc``, ``estimator`` (left out when the
scenario's estimator is "none": ``fsmc.d_hat`` then stays at its start value 0 and
``fsmc.use_estimate`` is set false, so tau = tau_eq exactly as in the reference loop).

The FMU of each instance comes from the catalogue (``fobiped_fmu.blocks.catalogue.block_for(instance, robot, estimator).fmu(robot)``);
the connections are the loop's connection table (:func:`fobiped_fmu.loop.table.loop_links`, the same
table the reference loop runs in process), expanded element by element (``plant.q[3] ->
fopid.q[2]``); what differs between robots is data there (the plant outputs the gait reads, the
controlled coordinates, the dimensions).

Disturbances: one :class:`~fobiped_fmu.cosim.ExternalInput` per plant coordinate on
``plant.d_ext[j]``; a coordinate without a disturbance gets the constant 0.0, the others a callable
that sums :meth:`fobiped_fmu.scenario.file.Disturbance.value` in file order from 0.0 - the same function
and the same floating-point operations as :meth:`Scenario.d_ext`, which the reference loop uses.

Parameters are ``loop.block_parameters`` (the scenario's sections with the completions the
reference loop uses too), with the plant's FMU names.
Robot parameter overrides ([plant] a, m, ...) change the plant FMU; the controller FMUs build their
nominal model from the robot defaults (their FMUs expose no robot parameters), so an override that
differs from the default is refused with a ScenarioError (the co-simulation would silently differ
from the reference loop, whose controllers use the overridden nominal model).
"""

from __future__ import annotations

from pathlib import Path

from fobiped_fmu.algorithm import Algorithm, as_algorithm
from fobiped_fmu.cosim.system import Component, Connection, ExternalInput, System
from fobiped_fmu.errors import ScenarioError
from fobiped_fmu.fmi.params import encode_parameters
from fobiped_fmu.blocks.catalogue import block_for, robot_entry
from fobiped_fmu.loop.table import INSTANCES, RobotLayout, block_parameters, loop_instances, loop_links, robot_layout
from fobiped_fmu.scenario.file import Scenario, require_closed_loop, require_scenario
from fobiped_fmu.blocks.disturbance import joint_disturbance

def fmu_names(scenario: Scenario) -> dict[str, str]:
    """Instance -> FMU model identifier for a closed-loop scenario (the plant: the robot's Model
    Exchange FMU when ``plant_form = "me"``)."""
    sc = scenario
    names = {inst: block_for(inst, sc.robot, sc.estimator).fmu(sc.robot)
             for inst in loop_instances(sc.estimator, sc.latency)}
    if sc.plant_form == "me":
        names["plant"] = block_for("plant", sc.robot).fmu(sc.robot, "me")
    return names


def _non_default_robot_params(sc: Scenario) -> dict:
    defaults = robot_entry(sc.robot).default_params()
    return {k: v for k, v in sc.robot_params().items() if float(v) != float(defaults[k])}


class JointDisturbance:
    """d_ext[joint](t): the sum of the scenario's disturbances on one plant coordinate.

    Evaluated by signals.joint_disturbance, the sum Scenario.d_ext (the reference loop) and the
    disturbance source use too, hence bit-identical values.
    """

    __slots__ = ("joint", "disturbances")

    def __init__(self, joint: int, disturbances):
        self.joint = joint
        self.disturbances = tuple(disturbances)

    def __call__(self, t: float) -> float:
        return joint_disturbance(self.disturbances, t)

    def __repr__(self) -> str:
        return f"JointDisturbance(joint={self.joint}, {len(self.disturbances)} term(s))"


def disturbance_inputs(sc: Scenario, n: int) -> list[ExternalInput]:
    out = []
    for j in range(1, n + 1):
        terms = [d for d in sc.disturbances if d.joint == j]
        out.append(ExternalInput(f"plant.d_ext[{j}]", JointDisturbance(j, terms) if terms else 0.0))
    return out


def scenario_parameters(sc: Scenario, algorithm: Algorithm | None = None) -> dict[str, dict]:
    """Instance -> FMU parameters ({name: value}; lists expand to name[1..n]): the shared
    ``loop.block_parameters`` with the plant's FMU names (RobotEntry.plant_rename); ``algorithm``
    (default: the scenario's) sets the FSMC's default prediction horizon."""
    params = block_parameters(sc, algorithm)
    rename = robot_entry(sc.robot).plant_rename
    params["plant"] = {rename.get(k, k): v for k, v in params["plant"].items()}
    return params


def check_scenario(sc: Scenario) -> None:
    """ScenarioError when the Scenario ``sc`` cannot be co-simulated with the project's FMUs: not a
    closed loop (scenario.require_closed_loop), or robot parameters the controller FMUs do not
    have (see the module docstring). Called once per FMU path, by its entry point."""
    require_closed_loop(sc, "co-simulation")
    check_fmu_robot(sc)


def check_fmu_robot(sc: Scenario) -> None:
    """ScenarioError when [plant] overrides a robot parameter: the controller FMUs build their
    nominal model from the robot defaults."""
    bad = _non_default_robot_params(sc)
    if bad:
        raise ScenarioError(
            "plant: robot parameter override(s) " + ", ".join(f"{k} = {v!r}" for k, v in bad.items())
            + " cannot be co-simulated: the controller FMUs build their nominal model from the robot "
              "defaults (they expose no robot parameters); use kappa for model error, or the reference loop")


def system_from_scenario(scenario: Scenario, fmu_dir: str | Path, algorithm: str | Algorithm | None = None) -> System:
    """The co-simulation system of a closed-loop Scenario (load_scenario / resolve_scenario resolve
    a name, path or dict; anything else is a TypeError): check_scenario, then :func:`wire_system`.

    fmu_dir: folder holding ``<ModelIdentifier>.fmu`` (see ``fobiped build``).
    algorithm: ``jacobi`` | ``gauss-seidel`` | ``event-sync`` (validated here; default the
        scenario's): the system is the same for every algorithm (the Master applies it) except the
        FSMC's default prediction horizon (Scenario.fsmc_horizon).
    """
    sc = require_scenario(scenario, "system_from_scenario")
    alg = as_algorithm(algorithm, ScenarioError) if algorithm is not None else None
    check_scenario(sc)
    return wire_system(sc, fmu_dir, alg)


def wire_system(sc: Scenario, fmu_dir: str | Path, algorithm: Algorithm | None = None) -> System:
    """The FMU system of a Scenario its entry point checked (check_scenario: fobiped_fmu.run,
    system_from_scenario, the SSP export) and an Algorithm (None: the scenario's)."""
    n = robot_layout(sc.robot).n
    fmu_dir = Path(fmu_dir)
    names = fmu_names(sc)
    params = scenario_parameters(sc, algorithm)
    components = [Component(inst, fmu_dir / f"{names[inst]}.fmu", encode_parameters(params[inst]))
                  for inst in INSTANCES if inst in names]  # method, memory_policy: Integer codes
    if sc.plant_form == "me":  # hook: the FMI 3.0 Model Exchange plant, integrated by cosim.me
        components[0] = me_plant_component(sc, fmu_dir, params["plant"])

    links = loop_links(sc.robot, sc.estimator, sc.latency)
    con = [Connection(a, b) for ln in links for a, b in ln.elements()]
    if sc.plant_form == "me":
        from fobiped_fmu.cosim.me import MeSystem
        return MeSystem(components, con, disturbance_inputs(sc, n), me=("plant",))
    return System(components, con, disturbance_inputs(sc, n))


def me_plant_component(sc: Scenario, fmu_dir: str | Path, plant_params: dict) -> Component:
    """The ``plant`` component as the robot's Model Exchange FMU (fobiped_fmu.fmi.fmi3.ME_FMUS).

    Same parameters as the co-simulation plant except ``substep`` (RK4 substep of the CS plant;
    the ME plant is integrated by cosim.me's solver), which is dropped.
    """
    params = {k: v for k, v in plant_params.items() if k != "substep"}
    return Component("plant", Path(fmu_dir) / f"{block_for('plant', sc.robot).fmu(sc.robot, 'me')}.fmu", params)


__all__ = ["system_from_scenario", "wire_system", "me_plant_component", "check_scenario", "check_fmu_robot", "scenario_parameters", "fmu_names", "disturbance_inputs",
           "robot_layout", "RobotLayout", "JointDisturbance", "INSTANCES"]
