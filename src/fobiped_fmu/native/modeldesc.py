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

The plants are also FMI 2.0 Model Exchange FMUs (c/include/fob_me.h, docs/model-exchange.md):
:func:`me_interface` gives their continuous states (the CS outputs ``q[i]``, ``p[i]``, x = (q, p))
and the variables Model Exchange needs besides the CS ones, the state derivatives ``der(q[i])``,
``der(p[i])`` (causality local, value references after every CS variable, store ``der``: computed by
the kernel when read), as the pythonfmu3 ME plant (fmi/fmi3/model.py) names them.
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


#: kernels with a Model Exchange extension (fob_me.h): the output ports that are the continuous
#: states (x in this order), the units of their derivatives, the number of event indicators
ME_KERNELS = {"hybrid_plant": (("q", "p"), {"q": "rad/s", "p": "N.m"}, 2)}


@dataclasses.dataclass(frozen=True)
class MeInterface:
    states: tuple        # Variable: the CS output variables that are x, in order
    derivatives: tuple   # Variable: der(x[k]), value references after the CS ones, store "der", index k
    n_event_indicators: int
    kernel_symbol: str   # fob_me_kernel_<kernel>


def me_interface(itf: Interface) -> MeInterface | None:
    """The Model Exchange part of the native FMU of ``itf`` (:func:`interface`), or None when its
    kernel has none."""
    if itf.kernel not in ME_KERNELS:
        return None
    ports, der_units, n_z = ME_KERNELS[itf.kernel]
    by_name = {v.name: v for v in itf.variables}
    out = {p.name: p for p in itf.outputs}
    states = tuple(by_name[name] for port in ports for name in out[port].element_names())
    vr0 = max(v.vr for v in itf.variables) + 1
    port_of = [port for port in ports for _ in out[port].element_names()]
    ders = tuple(Variable(name=f"der({x.name})", vr=vr0 + k, kind="Real", causality="local",
                          variability="continuous", initial="calculated", unit=der_units[port_of[k]],
                          description=f"time derivative of {x.name}", start=None, store="der", index=k)
                 for k, x in enumerate(states))
    return MeInterface(states=states, derivatives=ders, n_event_indicators=n_z,
                       kernel_symbol=f"fob_me_kernel_{itf.kernel}")


def variable_ranges(itf: Interface) -> dict:
    """``{variable name: Range}`` of the inputs and parameters of ``itf`` that have one (an input's
    ``Port.range``, a parameter's ``ParamSpec.range``, for every element; blocks.core.Range): the
    table the native setters and fmi2DoStep check (the same the pythonfmu FMU and the scenario
    layer read)."""
    out = {}
    for group in (itf.inputs, itf.specs):
        for item in group:
            rng = getattr(item, "range", None)
            if rng is not None:
                for name in item.element_names():
                    out[name] = rng
    return out


@lru_cache(maxsize=None)
def interface(model: str) -> Interface:
    """The native interface of ``model`` (see the module docstring)."""
    return _interface_of(model, load_slave_class(model))


def starts_interface(model: str, starts: dict) -> Interface:
    """The interface of ``model`` with other start values ({input or parameter name: value}, on
    top of the script's own ``starts``): the pythonfmu class with those starts (CoreSlave.starts),
    so the variable table, model.c and the description carry them (fobiped_fmu.fmi.starts)."""
    cls = load_slave_class(model)
    sub = type(model, (cls,), {"starts": {**cls.starts, **dict(starts)}, "__doc__": cls.__doc__,
                               "__module__": cls.__module__})
    return _interface_of(model, sub)


def _interface_of(model: str, cls) -> Interface:
    e = entry(model)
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


__all__ = ["Interface", "Variable", "interface", "starts_interface", "variable_ranges", "MeInterface", "me_interface", "ME_KERNELS", "load_slave_class", "snake_case", "entry", "STORES"]
