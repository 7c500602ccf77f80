"""The co-simulation FMUs' model description: what fmi.base adds to pythonfmu's XML (no pythonfmu).

    add_structure(root, variables, units, inputs, outputs, feedthrough, sampled, label) -> root

* UnitDefinitions for every unit a variable names, and the variables' units;
* ``min``/``max`` of every Real or Integer input and parameter with a closed finite bound in its
  range (blocks.core.Range; docs/ranges.md); its start value must lie inside;
* ``min``/``max`` of the Integer parameters that are codes (a Boolean field as 0/1, an enumeration);
* Real start values written round-trip exact (``repr``; pythonfmu writes %.16g);
* ModelStructure/Outputs ``dependencies`` from the core's ``feedthrough`` (output port -> input
  ports it reads directly), which a Gauss-Seidel master orders the blocks by;
* InitialUnknowns: every output (``initial="calculated"``, no start value). In Initialization
  Mode a sampled block computes its outputs from its feedthrough inputs and its parameters, an
  integrating block from its parameters only (docs/architecture.md "Initialisation"); the
  dependencies say exactly that (FMI 2.0: the knowns of Initialization Mode are the inputs and
  the variables with ``initial="exact"``, i.e. the parameters).
"""

from __future__ import annotations

import math
from xml.etree.ElementTree import Element, SubElement

from fobiped_fmu.errors import ParameterError


def add_structure(root, variables, units, inputs, outputs, feedthrough: dict, sampled: bool, label: str):
    """Complete pythonfmu's ``root`` (an ElementTree of modelDescription.xml) in place; returns it.
    variables: the slave's variables in value-reference order (pythonfmu's, with ``getter`` and an
    optional ``_fobiped_unit``); inputs/outputs: the core's Port lists."""
    if units:
        node = Element("UnitDefinitions")
        for u in sorted(units):
            SubElement(node, "Unit", attrib={"name": u})
        root.insert(list(root).index(root.find("CoSimulation")) + 1, node)
    for node, var in zip(root.find("ModelVariables"), variables):
        real = node.find("Real")
        if real is not None and real.get("start") is not None:
            real.set("start", repr(float(var.getter())))  # round-trip exact (pythonfmu: %.16g)
        unit = getattr(var, "_fobiped_unit", None)
        if unit:
            real.set("unit", unit)
        _add_bounds(node, var, label)
        codes = getattr(var, "_fobiped_codes", None)   # a Boolean (0/1) or an enumeration as an Integer
        if codes is not None:
            node.find("Integer").set("min", str(codes[0]))
            node.find("Integer").set("max", str(codes[1]))
    index = {v.name: i + 1 for i, v in enumerate(variables)}
    in_ports = {p.name: p for p in inputs}
    out_nodes = root.find("ModelStructure/Outputs")
    if out_nodes is not None:
        out_vars = [v for v in variables if v.causality.name == "output"]   # pythonfmu's Fmi2Causality
        port_of = {n: p.name for p in outputs for n in p.element_names()}
        for node, var in zip(out_nodes, out_vars):
            deps = []
            for in_name in feedthrough.get(port_of[var.name], ()):
                if in_name not in in_ports:
                    raise ParameterError(f"{label}: feedthrough of {port_of[var.name]!r} names unknown input {in_name!r}")
                deps.extend(index[n] for n in in_ports[in_name].element_names())
            deps = sorted(set(deps))
            node.set("dependencies", " ".join(map(str, deps)))
            node.set("dependenciesKind", " ".join(["dependent"] * len(deps)))
        # every output is computed in Initialization Mode: from its feedthrough inputs (sampled
        # blocks) and the parameters (every block)
        params = [index[v.name] for v in variables if v.causality.name == "parameter"]
        initial = SubElement(root.find("ModelStructure"), "InitialUnknowns")
        for node in out_nodes:
            deps = sorted(set(int(d) for d in node.get("dependencies", "").split()) | set(params))
            SubElement(initial, "Unknown", attrib={"index": node.get("index"),
                                                   "dependencies": " ".join(map(str, deps)),
                                                   "dependenciesKind": " ".join(["dependent"] * len(deps))})
    return root


def bounds(rng, integer: bool = False) -> dict[str, str]:
    """FMI ``min``/``max`` attributes of a :class:`blocks.core.Range`: each closed finite bound (FMI
    bounds are inclusive: an open end, such as the 0 of ``(0, 10]``, is left out)."""
    out = {}
    for key, x, is_open in (("min", rng.lo, rng.lo_open), ("max", rng.hi, rng.hi_open)):
        if not is_open and math.isfinite(x) and not (key == "max" and rng.inf):
            out[key] = str(int(x)) if integer else repr(float(x))
    return out


def _add_bounds(node, var, label: str) -> None:
    """min/max of a Real or Integer input/parameter from its range (``_fobiped_range``); its start
    value must lie inside them (ParameterError naming it otherwise)."""
    rng = getattr(var, "_fobiped_range", None)
    elem = node.find("Real")
    if elem is None:
        elem = node.find("Integer")
    if rng is None or elem is None:
        return
    attrs = bounds(rng, integer=elem.tag == "Integer")
    start = elem.get("start")
    if start is not None and not rng.contains(float(start) if elem.tag == "Real" else int(start)):
        raise ParameterError(f"{label}: the start value {var.name} = {start} is outside {rng.text()}"
                             + (f" ({rng.why})" if rng.why else ""))
    for key, text in attrs.items():
        elem.set(key, text)


__all__ = ["add_structure", "bounds"]
