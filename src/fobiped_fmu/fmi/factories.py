"""How an FMU builds its core: the catalogue's block for the FMU's robot, and its FMI parameters.

    factory_for("Fopid2")                          # what every generated FMU script calls
    CoreFactory(Fopid, channels=2)                 # any core with fixed construction arguments
    PlantFactory("two_link")                       # HybridPlant(get_robot("two_link", ...), ...)

A factory answers two questions for :class:`fobiped_fmu.fmi.base.CoreSlave`:

* ``build(overrides)`` -> a new core with the given parameter values (``{field: value}``, only the
  ones that differ from the defaults); invalid values raise the core's ParameterError.
* ``parameters(core)`` -> the :class:`ParamSpec` list exposed as FMI parameters: the fields of the
  core's parameter dataclass (for a plant: the robot's physical parameters, then the plant's own),
  minus the fixed construction arguments (dimensions are structure, not parameters).

Fixed arguments are data (a robot name, a dimension), never copies of code per FMU.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Iterable

from fobiped_fmu.blocks.core import ranges_of
from fobiped_fmu.errors import ParameterError
from fobiped_fmu.fmi.params import ParamSpec, field_docs, param_spec


def _specs(params: Any, skip: Iterable[str], tunable: Iterable[str],
           rename: dict[str, str] | None = None) -> list[ParamSpec]:
    if not dataclasses.is_dataclass(params):
        raise TypeError(f"core parameters {params!r} are not a dataclass")
    skip, tunable = set(skip), set(tunable)
    docs = field_docs(type(params))
    ranges = ranges_of(params)
    out = []
    for f in dataclasses.fields(params):
        if f.name in skip or f.name.startswith("_"):
            continue
        doc, unit = docs.get(f.name, ("", ""))
        spec = param_spec(f, getattr(params, f.name), unit=unit, description=doc,
                          tunable=f.name in tunable, range=ranges.get(f.name))
        if spec is not None:
            if rename and f.name in rename:
                spec = dataclasses.replace(spec, name=rename[f.name], field=f.name)
            out.append(spec)
    return out


class CoreFactory:
    """A core class plus its fixed construction arguments (dimensions, nominal robot model)."""

    def __init__(self, core: type, *, tunable: Iterable[str] = (), **fixed):
        self.core = core
        self.fixed = dict(fixed)
        self.tunable = tuple(tunable)

    def build(self, overrides: dict[str, Any]):
        clash = sorted(set(overrides) & set(self.fixed))
        if clash:
            raise ParameterError(f"{self.core.__name__}: {clash} are fixed by the FMU, not parameters")
        return self.core(**self.fixed, **overrides)

    def parameters(self, core) -> list[ParamSpec]:
        return _specs(core.params, self.fixed, self.tunable)

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.fixed.items())
        return f"CoreFactory({self.core.__name__}{', ' if args else ''}{args})"


class BlockFactory(CoreFactory):
    """The catalogue's block ``spec`` for ``robot``: built by :meth:`BlockSpec.build` (the one
    construction rule the reference loop uses too), FMI parameters from the core's dataclass."""

    def __init__(self, spec, robot: str):
        super().__init__(spec.core_class(), tunable=spec.tunable, **spec.fixed(robot))
        self.spec, self.robot = spec, robot

    def build(self, overrides: dict[str, Any]):
        clash = sorted(set(overrides) & set(self.fixed))
        if clash:
            raise ParameterError(f"{self.core.__name__}: {clash} are fixed by the FMU, not parameters")
        return self.spec.build(self.robot, overrides)

    def __repr__(self):
        return f"BlockFactory({self.spec.kind!r}, {self.robot!r})"


def factory_for(name: str):
    """The factory of the co-simulation FMU with model identifier ``name`` (catalogue data: its
    block kind and robot; a block with a factory of its own, e.g. the disturbance source, names it)."""
    from fobiped_fmu.blocks.catalogue import fmu_spec, load_ref

    spec, robot, _ = fmu_spec(name)
    if spec.binding == "plant":
        return PlantFactory(robot, tunable=spec.tunable)
    if spec.factory:
        return load_ref(spec.factory)(**spec.fixed(robot))
    return BlockFactory(spec, robot)


class PlantFactory:
    """HybridPlant of the named robot: FMI parameters = robot parameters + plant parameters.

    Plant fields whose name is also an output get a ``0`` suffix in FMI (``stance_leg`` -> the
    parameter ``stance_leg0``, the initial stance leg), like ``q0`` and ``qdot0``.
    """

    def __init__(self, robot: str, *, tunable: Iterable[str] = (), **fixed):
        self.robot = robot
        self.fixed = dict(fixed)
        self.tunable = tuple(tunable)

    def build(self, overrides: dict[str, Any]):
        from fobiped_fmu.blocks.catalogue import BLOCKS

        return BLOCKS["plant"].build(self.robot, {**self.fixed, **overrides})

    def parameters(self, core) -> list[ParamSpec]:
        from fobiped_fmu.blocks.catalogue import robot_entry

        robot = _specs(core.model.params, (), self.tunable)
        plant = _specs(core.params, self.fixed, self.tunable, dict(robot_entry(self.robot).plant_rename))
        n = core.model.n
        starts = type(core.params).START_RANGES  # PlantParams: the ranges of q0, qdot0
        for name, what, unit in (("q0", "initial generalised coordinates", "rad"),
                                 ("qdot0", "initial generalised velocities", "rad/s")):
            plant.append(ParamSpec(name, "Real", (n,), tuple(float(v) for v in getattr(core, name)),
                                   unit, f"{what} (robot coordinates)", name in self.tunable,
                                   range=starts[name]))
        clash = sorted({s.name for s in robot} & {s.name for s in plant})
        if clash:
            raise ParameterError(f"plant {self.robot}: parameter names {clash} are both robot and plant fields")
        return robot + plant

    def __repr__(self):
        return f"PlantFactory({self.robot!r})"
