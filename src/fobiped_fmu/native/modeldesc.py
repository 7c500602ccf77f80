"""One interface, defined once: a native FMU's variables are the pythonfmu FMU's.

    load_slave_class(model) -> the CoreSlave subclass of fmus/<model>.py (imported once)
    interface(model) -> Interface     (cached per model identifier)

The variable list is not re-derived: :func:`interface` instantiates the pythonfmu FMU's own
``CoreSlave`` subclass in this process (no FMU binary involved; the class only registers its
variables from the core's Port tables and the factory's ParamSpec list, fmi.base._register_all)
and reads its variables, value references, ports, parameters and its ``to_xml()`` description. The
native side only adds where each variable lives in the kernel's flat arrays (fob_kernel.h):

    input  Real -> ureal[i]     Integer/Boolean -> uint[i]      (port order, elements in order)
    output Real -> yreal[i]     Integer/Boolean -> yint[i]
    parameter Real -> preal[i]  Integer/Boolean -> pint[i]      String -> pstr[i]   (ParamSpec order)
"""

from __future__ import annotations

import dataclasses
import importlib.util
import re
import sys
from functools import lru_cache
from typing import Any

from fobiped_fmu.errors import ParameterError
from fobiped_fmu.fmi.table import FMUS
from fobiped_fmu.resources import fmu_scripts_dir

_STORE_OF = {("input", "Real"): "ureal", ("input", "Integer"): "uint", ("input", "Boolean"): "uint",
             ("output", "Real"): "yreal", ("output", "Integer"): "yint", ("output", "Boolean"): "yint",
             ("parameter", "Real"): "preal", ("parameter", "Integer"): "pint",
             ("parameter", "Boolean"): "pint", ("parameter", "String"): "pstr"}
STORES = ("preal", "pint", "pstr", "ureal", "uint", "yreal", "yint")


def snake_case(name: str) -> str:
    """HybridPlant -> hybrid_plant, TwoLinkGait -> two_link_gait, Fopid -> fopid."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


@dataclasses.dataclass(frozen=True)
class Variable:
    name: str
    vr: int
    kind: str            # Real | Integer | Boolean | String
    causality: str       # input | output | parameter
    variability: str     # continuous | discrete | fixed | tunable
    initial: str | None  # exact | calculated | None
    unit: str
    description: str
    start: Any           # Python value of the variable's kind
    store: str           # one of STORES
    index: int           # index in that store


@dataclasses.dataclass
class Interface:
    model: str
    block: str
    robot: str
    kernel: str          # snake case of the core class: c/kernels/<kernel>.c, fob_kernel_<kernel>
    core_class: type
    factory: Any
    specs: list          # ParamSpec list (FMI order)
    inputs: list         # Port list
    outputs: list
    feedthrough: dict
    sampled: bool
    variables: list      # Variable, by value reference
    description: str     # the FMU's one-line description
    slave: Any = dataclasses.field(repr=False, default=None)  # the CoreSlave (for to_xml)

    def count(self, store: str) -> int:
        return sum(1 for v in self.variables if v.store == store)

    @property
    def counts(self) -> dict[str, int]:
        return {s: self.count(s) for s in STORES}


def entry(model: str):
    for e in FMUS:
        if e.name == model:
            return e
    raise ParameterError(f"unknown model identifier {model!r}; known: {[e.name for e in FMUS]}")


@lru_cache(maxsize=None)
def load_slave_class(model: str):
    """The CoreSlave subclass ``model`` of fmus/<model>.py, imported under a private module name
    (the script's ensure_fresh_package() and pin_script_globals() are harmless here)."""
    entry(model)
    path = fmu_scripts_dir() / f"{model}.py"
    if not path.is_file():
        raise ParameterError(f"{model}: no FMU script {path.name}")
    mod_name = f"_fobiped_native_script_{model}"
    spec = importlib.util.spec_from_file_location(mod_name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = mod
    spec.loader.exec_module(mod)
    return getattr(mod, model)


def _enum_name(x) -> str | None:
    return None if x is None else getattr(x, "name", str(x))


@lru_cache(maxsize=None)
def interface(model: str) -> Interface:
    """The native interface of ``model`` (see the module docstring)."""
    e = entry(model)
    cls = load_slave_class(model)
    slave = cls(instance_name=f"{model}-native-interface")
    core = slave._core
    counters = {s: 0 for s in STORES}
    variables = []
    for vr, var in slave.vars.items():
        kind = type(var).__name__
        causality = var.causality.name
        store = _STORE_OF[(causality, kind)]
        variables.append(Variable(
            name=var.name, vr=vr, kind=kind, causality=causality, variability=var.variability.name,
            initial=_enum_name(var.initial), unit=getattr(var, "_fobiped_unit", "") or "",
            description=var.description or "", start=var.getter(), store=store, index=counters[store]))
        counters[store] += 1
    return Interface(model=model, block=e.block, robot=e.robot, kernel=snake_case(type(core).__name__),
                     core_class=type(core), factory=cls.factory, specs=list(slave._params),
                     inputs=list(slave._inputs), outputs=list(slave._outputs),
                     feedthrough=dict(getattr(core, "feedthrough", {}) or {}), sampled=bool(slave._sampled),
                     variables=variables, description=slave.description, slave=slave)


__all__ = ["Interface", "Variable", "interface", "load_slave_class", "snake_case", "entry", "STORES"]
