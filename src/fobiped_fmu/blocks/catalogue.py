"""The catalogue: every robot and every block kind of fobiped_fmu, described once.

"How is block K built for robot R?" has one answer, :meth:`BlockSpec.build`; the reference loop,
the FMU factories (fobiped_fmu.fmi.factories), scenario validation, the loop table, the metrics
and the FMU build all read this module. It is data plus that one construction rule, and imports
the numpy cores only when a core is asked for (an FMU process imports one block, not all).

    ROBOTS["two_link"] -> RobotEntry     the robot's name, title, description, parameter class,
                                         gait kind, and the plant/robot parameter split
    BLOCKS["fopid"]    -> BlockSpec      core class, robot binding, tunable parameters, the loop
                                         instance it fills, its scenario section, its FMUs per
                                         robot and interface, its implementations
    ESTIMATOR_KINDS                      scenario ``estimator`` values -> block kinds
    block_for(instance, robot, estimator) -> BlockSpec   the block a loop instance runs
    fmu_spec(model_identifier) -> (BlockSpec, robot, interface)

A robot binding says what a block is fixed to at construction (structure, never FMI parameters):

    "plant"     HybridPlant(get_robot(R, **robot parameters), **plant parameters)
    "channels"  core(channels=m, channel_perm=relabelling at an impact, **parameters)
    "width"     core(channels=m, **parameters)                      (a signal m wide)
    "joints"    core(joints=n, **parameters)                        (one value per coordinate)
    "robot"     core(robot=R, **parameters) [model= the nominal model when the caller has it]
    "gait"      core(**parameters) [model= the nominal model when the caller has it]

Adding a robot: a description in blocks/robots/descriptions.py, its generated dynamics
(scripts/derive_robots.py), an entry in :data:`ROBOTS` and its model identifiers in :data:`BLOCKS`
(then ``python3 scripts/write_fmu_scripts.py``). Adding a block kind: its core, a
:class:`BlockSpec` here, its links in fobiped_fmu.loop.table if it takes part in the loop.
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass, field
from typing import Any, Mapping

from fobiped_fmu.errors import ParameterError

#: FMI interfaces an FMU of the catalogue has: FMI 2.0 co-simulation, FMI 3.0 Model Exchange
INTERFACES = ("cs", "me")

#: implementations a block can have: the numpy core (pythonfmu FMUs) and the C99 kernel
IMPLEMENTATIONS = ("python", "native")


def load_ref(ref: str):
    """``"package.module:Name"`` -> the object (imported on demand)."""
    mod, _, name = ref.partition(":")
    return getattr(importlib.import_module(mod), name)


@dataclass(frozen=True)
class RobotEntry:
    """One robot: its name (scenario ``robot``), title, description and parameters, gait kind."""

    name: str
    title: str        # how the FMU descriptions name it ("the two-link walker", "RABBIT")
    gait: str         # the block kind of its gait (a key of BLOCKS)
    #: plant fields whose FMI name differs (fields that are also outputs carry a 0 suffix)
    plant_rename: Mapping[str, str] = field(default_factory=lambda: {"stance_leg": "stance_leg0"})

    def _described(self):
        from fobiped_fmu.blocks.robots.descriptions import DESCRIPTIONS
        return DESCRIPTIONS[self.name]

    @property
    def description(self):
        """The robot's RobotDescription (data; no model is built)."""
        return self._described()[0]

    @property
    def params_class(self) -> type:
        """The dataclass of its physical parameters (TwoLinkParams, RabbitParams)."""
        return self._described()[1]

    @property
    def param_fields(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self.params_class))

    @property
    def n(self) -> int:
        """Generalised coordinates."""
        return len(self.description.coords)

    @property
    def m(self) -> int:
        """Controlled (actuated) channels."""
        return len(self.description.controlled)

    @property
    def controlled(self) -> tuple[int, ...]:
        """0-based plant coordinates of the channels."""
        return tuple(int(c) for c in self.description.controlled)

    @property
    def channel_perm(self) -> tuple[int, ...]:
        """The relabelling of the channels at an impact."""
        return tuple(int(i) for i in self.description.channel_perm)

    def split(self, params: Mapping[str, Any]) -> tuple[dict, dict]:
        """A ``[plant]`` table (or a plant FMU's parameters) split into (robot parameters, plant
        options): the one place the split is written."""
        robot = set(self.param_fields)
        return ({k: v for k, v in params.items() if k in robot},
                {k: v for k, v in params.items() if k not in robot})

    def default_params(self) -> dict[str, float]:
        return {f.name: f.default for f in dataclasses.fields(self.params_class)}

    def model(self, **robot_params):
        """The RobotModel with these physical parameters."""
        from fobiped_fmu.blocks.robots import get_robot
        return get_robot(self.name, **robot_params)


ROBOTS: dict[str, RobotEntry] = {
    "two_link": RobotEntry("two_link", "the two-link walker", gait="two_link_gait"),
    "rabbit": RobotEntry("rabbit", "RABBIT", gait="rabbit_gait"),
}


def robot_entry(name: str) -> RobotEntry:
    """The catalogue entry of robot ``name`` (ParameterError naming the known robots)."""
    try:
        return ROBOTS[name]
    except (KeyError, TypeError):
        raise ParameterError(f"robot = {name!r} is not one of {tuple(ROBOTS)}") from None


@dataclass(frozen=True)
class Fmu:
    """One FMU of a block for one robot: its model identifier (public interface) and description."""

    name: str
    description: str


@dataclass(frozen=True)
class BlockSpec:
    """One block kind: what it is, how it binds to a robot, and which FMUs carry it."""

    kind: str
    core: str                     # "module:Class" of the numpy core (its parameter dataclass: ``params``)
    binding: str                  # plant | channels | width | joints | robot | gait (module docstring)
    role: str | None              # the loop instance it fills (plant, gait, fopid, fsmc, estimator, delay)
    section: str | None           # the scenario section holding its parameters
    fmus: Mapping[str, Fmu]       # robot -> its FMI 2.0 co-simulation FMU
    me_fmus: Mapping[str, Fmu] = field(default_factory=dict)   # robot -> FMI 3.0 Model Exchange FMU
    tunable: tuple[str, ...] = ()  # parameters a host may change between steps
    gains: tuple[str, ...] = ()    # gain parameters (one positive number each in a scenario)
    sampled: bool = False          # direct feedthrough (sampled) or integrating block
    #: plant outputs it reads in the loop (fobiped_fmu.loop.table), besides impact_count
    plant_inputs: tuple[str, ...] = ()
    reads_torque: bool = False     # reads the torque the plant applies (fsmc.tau or delay.y)
    #: parameters that default to an attribute of the nominal robot model: (parameter, attribute)
    robot_defaults: tuple[tuple[str, str], ...] = ()
    #: parameters that default to the same key of another scenario section: (section, keys)
    section_defaults: tuple[tuple[str, tuple[str, ...]], ...] = ()
    #: every block kind has both (a C kernel native/c/kernels/<snake case of the core class>.c,
    #: built into fmus/native/ under the same model identifiers); one without a kernel: ("python",)
    implementations: tuple[str, ...] = IMPLEMENTATIONS
    factory: str | None = None     # "module:function" building the FMU factory, when not the generic one
    params: str | None = None      # the parameter dataclass's name when it is not "<Core>Params"

    def core_class(self) -> type:
        return load_ref(self.core)

    def params_class(self) -> type:
        """The core's frozen parameter dataclass (``params``, default ``<Core>Params`` beside the core)."""
        mod, _, name = self.core.partition(":")
        return load_ref(f"{mod}:{self.params or name + 'Params'}")

    def fixed(self, robot: str) -> dict[str, Any]:
        """The construction arguments ``robot`` fixes (structure, not parameters)."""
        r = robot_entry(robot)
        if self.binding == "channels":
            return {"channels": r.m, "channel_perm": r.channel_perm}
        if self.binding == "width":
            return {"channels": r.m}
        if self.binding == "joints":
            return {"joints": r.n}
        if self.binding == "robot":
            return {"robot": robot}
        if self.binding in ("gait", "plant"):
            return {}
        raise ParameterError(f"block {self.kind!r}: unknown binding {self.binding!r}")

    def derived(self, robot: str) -> tuple[str, ...]:
        """Parameter fields a scenario section must not set: the ones the robot fixes, and the
        nominal model's ``robot_params`` (from [plant])."""
        fields = self.params_class().__dataclass_fields__
        return tuple(self.fixed(robot)) + (("robot_params",) if "robot_params" in fields else ())

    def build(self, robot: str, params: Mapping[str, Any] | None = None, model=None,
              robot_params: Mapping[str, float] | None = None):
        """The core of this block for ``robot`` with ``params`` (its parameter overrides): the one
        construction rule of every block, FMU or in process.

        model: the nominal RobotModel when the caller has built it (controllers and gaits; the
        plant's own model is built from the robot parameters in ``params``). robot_params: the
        physical parameters of that nominal model (a scenario's; the FMUs use the defaults), given
        to the blocks that carry them as a parameter (``robot_params``)."""
        params = dict(params or {})
        core = self.core_class()
        if self.binding == "plant":
            r = robot_entry(robot)
            robot_kw, plant_kw = r.split(params)
            return core(r.model(**robot_kw), **plant_kw)
        fixed = self.fixed(robot)
        clash = sorted(set(params) & set(fixed))
        if clash:
            raise ParameterError(f"{core.__name__}: {clash} are fixed by the robot, not parameters")
        if robot_params is not None and self.binding in ("robot", "gait"):
            if self.binding == "robot" or "robot_params" in self.params_class().__dataclass_fields__:
                params.setdefault("robot_params", robot_params)
        if model is not None and self.binding in ("robot", "gait"):
            return core(**fixed, **params, model=model)
        return core(**fixed, **params)

    def fmu(self, robot: str, interface: str = "cs") -> str:
        """Model identifier of this block's FMU for ``robot`` and ``interface``."""
        table = self.fmus if interface == "cs" else self.me_fmus
        if robot not in table:
            raise KeyError(f"no {interface.upper()} FMU of block {self.kind!r} for robot {robot!r} "
                           f"(robots: {sorted(table)})")
        return table[robot].name


def _fmus(**by_robot: tuple[str, str]) -> dict[str, Fmu]:
    return {robot: Fmu(name, doc) for robot, (name, doc) in by_robot.items()}


_GAINS = ("Kp", "Kd", "Ki")

BLOCKS: dict[str, BlockSpec] = {spec.kind: spec for spec in (
    BlockSpec("plant", "fobiped_fmu.blocks.plant:HybridPlant", "plant", "plant", "plant",
              _fmus(two_link=("TwoLinkWalker", "Two-link walker (compass gait) plant, HybridPlant of robots.two_link "
                                               "(docs/equations.md §1, 1a)."),
                    rabbit=("Rabbit", "RABBIT plant, HybridPlant of robots.rabbit (docs/equations.md §1, 1b).")),
              me_fmus=_fmus(two_link=("TwoLinkWalkerME", "Two-link walker (compass gait) plant, HybridPlant of "
                                                         "robots.two_link, FMI 3.0 Model Exchange (docs/equations.md §1, 1a)."),
                            rabbit=("RabbitME", "RABBIT plant, HybridPlant of robots.rabbit, FMI 3.0 Model Exchange "
                                                "(docs/equations.md §1, 1b).")),
              params="PlantParams"),
    BlockSpec("two_link_gait", "fobiped_fmu.blocks.gait.two_link:TwoLinkGait", "gait", "gait", "gait",
              _fmus(two_link=("TwoLinkGait", "Time-indexed gait planner of the two-link walker (docs/equations.md §6).")),
              sampled=True, plant_inputs=("last_impact_time",), robot_defaults=(("slope", "slope"),)),
    BlockSpec("rabbit_gait", "fobiped_fmu.blocks.gait.rabbit:RabbitGait", "gait", "gait", "gait",
              _fmus(rabbit=("RabbitGait", "RABBIT gait planner: virtual constraints on the phase variable "
                                          "(docs/rabbit_gait.md).")),
              sampled=True, plant_inputs=("last_impact_time", "q", "qdot")),
    BlockSpec("fopid", "fobiped_fmu.blocks.control.fopid:Fopid", "channels", "fopid", "fopid",
              _fmus(two_link=("Fopid2", "FOPID outer loop (docs/equations.md §2) on the two-link walker's 2 joints."),
                    rabbit=("Fopid4", "FOPID outer loop (docs/equations.md §2) on RABBIT's 4 actuated joints.")),
              tunable=_GAINS, gains=_GAINS, sampled=True),
    BlockSpec("pid", "fobiped_fmu.blocks.control.pid:Pid", "channels", "fopid", "fopid",
              _fmus(two_link=("Pid2", "Integer-order PID outer loop (drop-in for Fopid2) on the two-link walker's "
                                      "2 joints.")),
              tunable=_GAINS, gains=_GAINS, sampled=True),
    BlockSpec("fsmc", "fobiped_fmu.blocks.control.fsmc:Fsmc", "robot", "fsmc", "fsmc",
              _fmus(two_link=("FsmcTwoLink", "Fractional sliding-mode inner loop (docs/equations.md §3) with the "
                                             "nominal two-link model."),
                    rabbit=("FsmcRabbit", "Fractional sliding-mode inner loop (docs/equations.md §3) with the "
                                          "nominal RABBIT model.")),
              tunable=("Ks1", "Ks2", "Ks3", "Ks4", "use_estimate"), gains=("Ks1", "Ks2", "Ks3", "Ks4"), sampled=True,
              plant_inputs=("q", "p")),
    BlockSpec("fractional_estimator", "fobiped_fmu.blocks.estimators.fractional:FractionalEstimator", "channels",
              "estimator", "estimator_params",
              _fmus(two_link=("FractionalEstimator2", "Fractional-calculus disturbance estimator (docs/equations.md "
                                                      "§4), 2 channels (two-link)."),
                    rabbit=("FractionalEstimator4", "Fractional-calculus disturbance estimator (docs/equations.md "
                                                    "§4), 4 channels (RABBIT).")),
              section_defaults=(("fsmc", ("sigma", "mu", "Ks3", "Ks4", "method")),)),
    BlockSpec("adaptive_estimator", "fobiped_fmu.blocks.estimators.adaptive:AdaptiveEstimator", "robot",
              "estimator", "estimator_params",
              _fmus(two_link=("AdaptiveEstimatorTwoLink", "Adaptive disturbance estimator (docs/equations.md §4) "
                                                          "with the nominal two-link model."),
                    rabbit=("AdaptiveEstimatorRabbit", "Adaptive disturbance estimator (docs/equations.md §4) with "
                                                       "the nominal RABBIT model.")),
              gains=("Ke1", "Ke2"), plant_inputs=("q", "p"), reads_torque=True),
    BlockSpec("delay", "fobiped_fmu.blocks.delay:Delay", "width", "delay", None,
              _fmus(two_link=("Delay2", "Delay of L samples (actuator latency, fobiped_fmu.blocks.delay) on the "
                                        "two_link robot's 2 torque channels."),
                    rabbit=("Delay4", "Delay of L samples (actuator latency, fobiped_fmu.blocks.delay) on the "
                                      "rabbit robot's 4 torque channels."))),
    BlockSpec("disturbance", "fobiped_fmu.blocks.disturbance:DisturbanceSource", "joints", None, "disturbance",
              _fmus(two_link=("Disturbance2", "External disturbance d_ext(t) (piecewise sinusoids, "
                                              "fobiped_fmu.blocks.disturbance) on the two-link walker's 2 coordinates."),
                    rabbit=("Disturbance5", "External disturbance d_ext(t) (piecewise sinusoids, "
                                            "fobiped_fmu.blocks.disturbance) on RABBIT's 5 coordinates.")),
              factory="fobiped_fmu.fmi.disturbance:fmu_factory", params="DisturbanceParams"),
)}

#: scenario ``estimator`` values -> the block kind of that estimator ("none": no block)
ESTIMATOR_KINDS: dict[str, str | None] = {"none": None, "fractional": "fractional_estimator",
                                          "adaptive": "adaptive_estimator"}


def block(kind: str) -> BlockSpec:
    """The spec of block ``kind`` (KeyError naming the known kinds)."""
    try:
        return BLOCKS[kind]
    except KeyError:
        raise KeyError(f"no block kind {kind!r} (known: {sorted(BLOCKS)})") from None


def block_for(instance: str, robot: str, estimator: str = "none") -> BlockSpec:
    """The block a loop instance runs for ``robot`` (the gait: the robot's; the estimator: the
    scenario's estimator kind; the others: the block of that name)."""
    if instance == "gait":
        return BLOCKS[robot_entry(robot).gait]
    if instance == "estimator":
        kind = ESTIMATOR_KINDS.get(estimator)
        if kind is None:
            raise KeyError(f"estimator = {estimator!r} runs no estimator block")
        return BLOCKS[kind]
    return block(instance)


def all_fmus(interface: str | None = None):
    """``(model identifier, spec, robot, interface)`` of every FMU, in catalogue order (CS first)."""
    out = []
    for iface in (INTERFACES if interface is None else (interface,)):
        for spec in BLOCKS.values():
            for robot, f in (spec.fmus if iface == "cs" else spec.me_fmus).items():
                out.append((f.name, spec, robot, iface))
    return out


def fmu_spec(name: str) -> tuple[BlockSpec, str, str]:
    """(spec, robot, interface) of the FMU with model identifier ``name``."""
    for fname, spec, robot, iface in all_fmus():
        if fname == name:
            return spec, robot, iface
    raise KeyError(f"no FMU {name!r} in the catalogue")


def fmu_description(name: str) -> str:
    spec, robot, iface = fmu_spec(name)
    return (spec.fmus if iface == "cs" else spec.me_fmus)[robot].description


__all__ = ["ROBOTS", "BLOCKS", "ESTIMATOR_KINDS", "INTERFACES", "IMPLEMENTATIONS", "RobotEntry", "BlockSpec", "Fmu",
           "robot_entry", "block", "block_for", "load_ref", "all_fmus", "fmu_spec", "fmu_description"]
