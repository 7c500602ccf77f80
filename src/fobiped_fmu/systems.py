"""Scenario -> co-simulation system: the project's FMUs wired as the closed loop of docs/architecture.md.

    from fobiped_fmu.scenario import load_scenario
    from fobiped_fmu.systems import system_from_scenario
    sc = load_scenario("two_link_fractional")
    system = system_from_scenario(sc, "fmus")          # cosim.System
    print(system.connection_table())

Instances (in this order, which is also the column order of the recorded Result and of the
reference loop): ``plant``, ``gait``, ``fopid``, ``fsmc``, ``estimator`` (left out when the
scenario's estimator is "none": ``fsmc.d_hat`` then stays at its start value 0 and
``fsmc.use_estimate`` is set false, so tau = tau_eq exactly as in the reference loop).

The FMU of each instance comes from the FMU table (``fobiped_fmu.fmi.table.fmu_for(block, robot)``);
what differs between robots is data: the plant outputs the gait reads (:data:`GAIT_INPUTS`) and
the controlled coordinates / dimensions (from the robot description). Connections:

    plant.q[c_i]               -> fopid.q[i]          (c_i: the i-th controlled coordinate)
    plant.impact_count         -> gait, fopid, fsmc, estimator   (every block with memory)
    plant.last_impact_time     -> gait
    plant.q, plant.qdot        -> gait                (RABBIT: phase-based gait)
    plant.q, plant.p           -> fsmc, adaptive estimator
    gait.q_d, gait.qdot_d      -> fopid
    gait.segment, t_sample     -> fopid.segment_d, fopid.t_d   (stamps, docs/equations.md §8)
    fopid.qdot_r, segment      -> fsmc.qdot_r, fsmc.segment_r
    fsmc.tau                   -> plant (or delay.u -> delay.y -> plant with cosim.latency)
    fsmc.tau (or delay.y)      -> adaptive estimator (the torque the plant applies)
    fsmc.s                     -> estimator
    estimator.d_hat, segment   -> fsmc.d_hat, fsmc.segment_e

Disturbances: one :class:`~fobiped_fmu.cosim.ExternalInput` per plant coordinate on
``plant.d_ext[j]``; a coordinate without a disturbance gets the constant 0.0, the others a callable
that sums :meth:`fobiped_fmu.scenario.Disturbance.value` in file order from 0.0 - the same function
and the same floating-point operations as :meth:`Scenario.d_ext`, which the reference loop uses.

Parameters are the scenario's sections, with the same completions as the reference loop
(``reference.build_blocks``): the plant's ``t0`` is the scenario start, the two-link gait's slope
defaults to the robot's, the fractional estimator's sigma/mu/Ks3/Ks4/method default to the FSMC's.
Robot parameter overrides ([plant] a, m, ...) change the plant FMU; the controller FMUs build their
nominal model from the robot defaults (their FMUs expose no robot parameters), so an override that
differs from the default is refused with a ScenarioError (the co-simulation would silently differ
from the reference loop, whose controllers use the overridden nominal model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

from .cosim.system import Component, Connection, ExternalInput, System
from .errors import ScenarioError
from .fmi.params import encode_parameters
from .fmi.table import fmu_for
from .scenario import Scenario, load_scenario
from .signals import joint_disturbance

INSTANCES = ("plant", "gait", "fopid", "fsmc", "estimator", "delay")

#: plant outputs each robot's gait reads (same names on both sides)
GAIT_INPUTS = {
    "two_link": ("impact_count", "last_impact_time"),
    "rabbit": ("impact_count", "last_impact_time", "q", "qdot"),
}

#: FMU table block of each estimator kind
ESTIMATOR_BLOCKS = {"fractional": "fractional_estimator", "adaptive": "adaptive_estimator"}

#: plant signals each estimator kind reads besides s and impact_count (vector name -> plant output)
ESTIMATOR_PLANT_INPUTS = {"fractional": (), "adaptive": ("q", "p")}

#: [plant] keys renamed in the plant FMU (fields that are also outputs carry a 0 suffix)
PLANT_RENAME = {"stance_leg": "stance_leg0"}


@dataclass(frozen=True)
class RobotLayout:
    """Dimensions of a robot as the wiring needs them (from the robot description, no model built)."""

    name: str
    n: int                      # plant coordinates
    m: int                      # controlled channels
    controlled: tuple[int, ...]  # 0-based plant coordinates of the channels


def robot_layout(robot: str) -> RobotLayout:
    from .robots import DESCRIPTIONS

    desc = DESCRIPTIONS[robot][0]
    ctrl = tuple(int(c) for c in desc.controlled)
    return RobotLayout(robot, len(desc.coords), len(ctrl), ctrl)


def fmu_names(scenario: Scenario) -> dict[str, str]:
    """Instance -> FMU model identifier for a closed-loop scenario (the plant: the robot's Model
    Exchange FMU when ``plant_form = "me"``)."""
    sc = scenario
    names = {"plant": fmu_for("plant", sc.robot), "gait": fmu_for("gait", sc.robot),
             "fopid": fmu_for("fopid", sc.robot), "fsmc": fmu_for("fsmc", sc.robot)}
    if sc.plant_form == "me":
        from .fmi3 import me_fmu_for
        names["plant"] = me_fmu_for(sc.robot)
    if sc.estimator != "none":
        names["estimator"] = fmu_for(ESTIMATOR_BLOCKS[sc.estimator], sc.robot)
    if sc.cosim.get("latency", 0):
        names["delay"] = fmu_for("delay", sc.robot)
    return names


def _vec(src: str, dst: str, size: int) -> list[Connection]:
    return [Connection(f"{src}[{i}]", f"{dst}[{i}]") for i in range(1, size + 1)]


def _non_default_robot_params(sc: Scenario) -> dict:
    from .robots import DESCRIPTIONS

    cls = DESCRIPTIONS[sc.robot][1]
    defaults = {f.name: f.default for f in fields(cls)}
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


def scenario_parameters(sc: Scenario, algorithm: str | None = None) -> dict[str, dict]:
    """Instance -> FMU parameters ({name: value}; lists expand to name[1..n]) from the scenario;
    ``algorithm`` (default: the scenario's) sets the FSMC's default prediction horizon."""
    from .robots import get_robot

    plant = {PLANT_RENAME.get(k, k): (list(v) if isinstance(v, (list, tuple)) else v)
             for k, v in sc.plant.items()}
    plant["t0"] = sc.start
    gait = {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in sc.gait.items()}
    if sc.robot == "two_link":
        gait.setdefault("slope", float(get_robot(sc.robot, **sc.robot_params()).slope))
    fsmc = sc.fsmc_parameters(algorithm)
    params = {"plant": plant, "gait": gait, "fopid": dict(sc.fopid), "fsmc": fsmc}
    if sc.cosim.get("latency", 0):
        params["delay"] = {"samples": int(sc.cosim["latency"])}
    if sc.estimator == "none":
        fsmc["use_estimate"] = False
    else:
        params["estimator"] = dict(sc.estimator_defaults())
    return params


def check_scenario(sc: Scenario, algorithm: str | None = None) -> None:
    """ScenarioError when ``sc`` cannot be co-simulated with the project's FMUs (see module docstring)."""
    if sc.experiment != "closed_loop":
        raise ScenarioError(f"scenario {sc.name!r} is a {sc.experiment!r} experiment, not a closed loop")
    if algorithm is not None:
        from .scenario import ALGORITHMS
        if algorithm not in ALGORITHMS:
            raise ScenarioError(f"algorithm = {algorithm!r} is not one of {ALGORITHMS}")
    bad = _non_default_robot_params(sc)
    if bad:
        raise ScenarioError(
            "plant: robot parameter override(s) " + ", ".join(f"{k} = {v!r}" for k, v in bad.items())
            + " cannot be co-simulated: the controller FMUs build their nominal model from the robot "
              "defaults (they expose no robot parameters); use kappa for model error, or the reference loop")


def system_from_scenario(scenario, fmu_dir: str | Path, algorithm: str | None = None) -> System:
    """The co-simulation system of a closed-loop scenario (Scenario, name, path or dict).

    fmu_dir: folder holding ``<ModelIdentifier>.fmu`` (see ``fobiped build``).
    algorithm: only checked here (``jacobi`` | ``gauss-seidel`` | ``event-sync``); the system is the
        same for every algorithm, the Master applies it.
    """
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    check_scenario(sc, algorithm)
    lay = robot_layout(sc.robot)
    n, m = lay.n, lay.m
    fmu_dir = Path(fmu_dir)
    names = fmu_names(sc)
    params = scenario_parameters(sc, algorithm)
    components = [Component(inst, fmu_dir / f"{names[inst]}.fmu", encode_parameters(params[inst]))
                  for inst in INSTANCES if inst in names]  # method, memory_policy: Integer codes
    if sc.plant_form == "me":  # hook: the FMI 3.0 Model Exchange plant, integrated by cosim.me
        components[0] = me_plant_component(sc, fmu_dir, params["plant"])

    con: list[Connection] = []
    # gait: plant signals
    for sig in GAIT_INPUTS[sc.robot]:
        if sig in ("q", "qdot"):
            con += _vec(f"plant.{sig}", f"gait.{sig}", n)
        else:
            con.append(Connection(f"plant.{sig}", f"gait.{sig}"))
    # fopid: controlled coordinates, desired trajectory
    con += [Connection(f"plant.q[{c + 1}]", f"fopid.q[{i + 1}]") for i, c in enumerate(lay.controlled)]
    con += _vec("gait.q_d", "fopid.q_d", m) + _vec("gait.qdot_d", "fopid.qdot_d", m)
    con.append(Connection("plant.impact_count", "fopid.impact_count"))
    con += [Connection("gait.segment", "fopid.segment_d"), Connection("gait.t_sample", "fopid.t_d")]
    # fsmc
    con += _vec("plant.q", "fsmc.q", n) + _vec("plant.p", "fsmc.p", n) + _vec("fopid.qdot_r", "fsmc.qdot_r", m)
    con.append(Connection("plant.impact_count", "fsmc.impact_count"))
    con.append(Connection("fopid.segment", "fsmc.segment_r"))
    # estimator
    if "estimator" in names:
        con += _vec("fsmc.s", "estimator.s", m)
        for sig in ESTIMATOR_PLANT_INPUTS[sc.estimator]:
            con += _vec(f"plant.{sig}", f"estimator.{sig}", n)
        if sc.estimator == "adaptive":   # the torque the plant applies (after the actuator delay)
            con += _vec("delay.y" if "delay" in names else "fsmc.tau", "estimator.tau", m)
        con.append(Connection("plant.impact_count", "estimator.impact_count"))
        con += _vec("estimator.d_hat", "fsmc.d_hat", m)
        con.append(Connection("estimator.segment", "fsmc.segment_e"))
    # plant (through the actuator latency, cosim.latency samples, when there is one)
    if "delay" in names:
        con += _vec("fsmc.tau", "delay.u", m) + _vec("delay.y", "plant.tau", m)
    else:
        con += _vec("fsmc.tau", "plant.tau", m)
    if sc.plant_form == "me":
        from .cosim.me import MeSystem
        return MeSystem(components, con, disturbance_inputs(sc, n), me=("plant",))
    return System(components, con, disturbance_inputs(sc, n))


def me_plant_component(sc: Scenario, fmu_dir: str | Path, plant_params: dict) -> Component:
    """The ``plant`` component as the robot's Model Exchange FMU (fobiped_fmu.fmi3.ME_FMUS).

    Same parameters as the co-simulation plant except ``substep`` (RK4 substep of the CS plant;
    the ME plant is integrated by cosim.me's solver), which is dropped.
    """
    from .fmi3 import me_fmu_for

    params = {k: v for k, v in plant_params.items() if k != "substep"}
    return Component("plant", Path(fmu_dir) / f"{me_fmu_for(sc.robot)}.fmu", params)


__all__ = ["system_from_scenario", "me_plant_component", "check_scenario", "scenario_parameters", "fmu_names", "disturbance_inputs",
           "robot_layout", "RobotLayout", "JointDisturbance", "GAIT_INPUTS", "INSTANCES"]
