"""The co-simulation FMUs' model description: what fmi.base adds to pythonfmu's XML (no pythonfmu).

    add_structure(root, variables, units, inputs, outputs, feedthrough, sampled, label) -> root

* UnitDefinitions for every unit a variable names, and the variables' units;
* Real start values written round-trip exact (``repr``; pythonfmu writes %.16g);
* ModelStructure/Outputs ``dependencies`` from the core's ``feedthrough`` (output port -> input
  ports it reads directly), which a Gauss-Seidel master orders the blocks by;
* InitialUnknowns for a sampled block (its outputs are computed from the inputs in
  Initialization Mode, docs/architecture.md "Initialisation").
"""

from __future__ import annotations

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
        if sampled:  # outputs computed from the inputs in Initialization Mode
            initial = SubElement(root.find("ModelStructure"), "InitialUnknowns")
            for node in out_nodes:
                SubElement(initial, "Unknown", attrib=dict(node.attrib))
    return root


__all__ = ["add_structure"]
