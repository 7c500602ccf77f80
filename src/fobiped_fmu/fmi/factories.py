"""How an FMU script names its core: the core class, its fixed dimensions / robot, its parameters.

    CoreFactory(Fopid, n=2)                        # gait, controllers, estimators
    CoreFactory(Fsmc, model=Robot("two_link"))     # a core holding the nominal robot model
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

from fobiped_fmu.errors import ParameterError
from fobiped_fmu.fmi.params import ParamSpec, field_docs, param_spec


@dataclasses.dataclass(frozen=True)
class Robot:
    """A fixed constructor argument standing for the nominal robot model ``get_robot(name)``."""

    name: str

    def resolve(self):
        from fobiped_fmu.blocks.robots import get_robot

        return get_robot(self.name)


def _resolve(fixed: dict) -> dict:
    return {k: (v.resolve() if isinstance(v, Robot) else v) for k, v in fixed.items()}


def _specs(params: Any, skip: Iterable[str], tunable: Iterable[str],
           rename: dict[str, str] | None = None) -> list[ParamSpec]:
    if not dataclasses.is_dataclass(params):
        raise TypeError(f"core parameters {params!r} are not a dataclass")
    skip, tunable = set(skip), set(tunable)
    docs = field_docs(type(params))
    out = []
    for f in dataclasses.fields(params):
        if f.name in skip or f.name.startswith("_"):
            continue
        doc, unit = docs.get(f.name, ("", ""))
        spec = param_spec(f, getattr(params, f.name), unit=unit, description=doc,
                          tunable=f.name in tunable)
        if spec is not None:
            if rename and f.name in rename:
                spec = dataclasses.replace(spec, name=rename[f.name], field=f.name)
            out.append(spec)
    return out


def channels_of(robot: str) -> dict:
    """Fixed dimensions of a block acting on ``robot``'s controlled channels, from its description:
    ``{"channels": m, "channel_perm": relabelling at an impact}`` (no model is built)."""
    from fobiped_fmu.blocks.robots import DESCRIPTIONS

    desc = DESCRIPTIONS[robot][0]
    return {"channels": len(desc.controlled), "channel_perm": tuple(int(i) for i in desc.channel_perm)}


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
        return self.core(**_resolve(self.fixed), **overrides)

    def parameters(self, core) -> list[ParamSpec]:
        return _specs(core.params, self.fixed, self.tunable)

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.fixed.items())
        return f"CoreFactory({self.core.__name__}{', ' if args else ''}{args})"


class PlantFactory:
    """HybridPlant of the named robot: FMI parameters = robot parameters + plant parameters.

    Plant fields whose name is also an output get a ``0`` suffix in FMI (``stance_leg`` -> the
    parameter ``stance_leg0``, the initial stance leg), like ``q0`` and ``qdot0``.
    """

    RENAME = {"stance_leg": "stance_leg0"}

    def __init__(self, robot: str, *, tunable: Iterable[str] = (), **fixed):
        self.robot = robot
        self.fixed = dict(fixed)
        self.tunable = tuple(tunable)

    def _robot_fields(self) -> set[str]:
        from fobiped_fmu.blocks.robots import DESCRIPTIONS

        return {f.name for f in dataclasses.fields(DESCRIPTIONS[self.robot][1])}

    def build(self, overrides: dict[str, Any]):
        from fobiped_fmu.blocks.plant import HybridPlant
        from fobiped_fmu.blocks.robots import get_robot

        robot_fields = self._robot_fields()
        robot_kw = {k: v for k, v in overrides.items() if k in robot_fields}
        plant_kw = {k: v for k, v in overrides.items() if k not in robot_fields}
        return HybridPlant(get_robot(self.robot, **robot_kw), **self.fixed, **plant_kw)

    def parameters(self, core) -> list[ParamSpec]:
        robot = _specs(core.model.params, (), self.tunable)
        plant = _specs(core.params, self.fixed, self.tunable, self.RENAME)
        n = core.model.n
        for name, what, unit in (("q0", "initial generalised coordinates", "rad"),
                                 ("qdot0", "initial generalised velocities", "rad/s")):
            plant.append(ParamSpec(name, "Real", (n,), tuple(float(v) for v in getattr(core, name)),
                                   unit, f"{what} (robot coordinates)", name in self.tunable))
        clash = sorted({s.name for s in robot} & {s.name for s in plant})
        if clash:
            raise ParameterError(f"plant {self.robot}: parameter names {clash} are both robot and plant fields")
        return robot + plant

    def __repr__(self):
        return f"PlantFactory({self.robot!r})"
