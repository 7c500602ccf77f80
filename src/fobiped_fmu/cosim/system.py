"""A co-simulation system as data: components (FMUs), connections, external input signals.

    System(components=[Component("plant", "fmus/Plant.fmu", {"kappa": 0.1}), ...],
           connections=[Connection("plant.q[1]", "fopid.q[1]"), ...],
           inputs=[ExternalInput("plant.d_ext[1]", lambda t: 25.0 * math.cos(2.0 * t))])

Variable names are ``<instance>.<variable>``; the instance is everything before the first ".", so
instance names must not contain "." (FMI structured variable names may).

``System.validate()`` reads every FMU's modelDescription.xml (fmpy) and reports EVERY problem at once
in one :class:`~fobiped_fmu.errors.SystemError_`: unknown component or variable, wrong causality
(a connection into an output or from an input), an input with two sources, type mismatch, an
unconnected input without a start value, unknown or non-settable parameters, bad parameter types.
Unconnected inputs that have a start value and unit mismatches are returned as warnings.

``System.step_order()`` derives the Gauss-Seidel order (docs/architecture.md, "Discrete-time
semantics") from the connections and each FMU's ModelStructure/Outputs dependencies:

* a component is *sampled* (feedthrough) when one of its outputs depends directly on an input.
  An Outputs/Unknown without a ``dependencies`` attribute depends on every input (FMI 2.0 default);
  ``dependencies=""`` means none. pythonfmu 0.7.0 writes no attribute, so an FMU built with it is
  feedthrough unless its model description is post-processed.
* a feedthrough edge A -> B joins two sampled components when an output of A feeds an input of B
  that an output of B depends on. Sampled components come first, in topological order of these
  edges (ties: declaration order); a cycle is an algebraic loop and raises SystemError_ naming the
  components on it.
* the integrating components (no feedthrough) follow; one that reads another integrating
  component's output is placed before it (it needs the value at t_k), ties in declaration order.
"""

from __future__ import annotations

import difflib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from fobiped_fmu.errors import SystemError_

TYPES = ("Real", "Integer", "Boolean", "String")


def split_name(full: str) -> tuple[str, str]:
    """``"plant.q[1]"`` -> ``("plant", "q[1]")``; SystemError_ when there is no instance part."""
    if not isinstance(full, str) or "." not in full or full.startswith(".") or full.endswith("."):
        raise SystemError_(f"{full!r} is not of the form '<instance>.<variable>'")
    inst, var = full.split(".", 1)
    return inst, var


@dataclass
class Component:
    """One FMU instance.

    name: instance name (unique in the system, no ".").
    fmu: path of the .fmu file (relative paths are taken as given, from the working directory,
        unless System.from_dict got a base_dir).
    parameters: {variable name: value}; a list value for name ``p`` sets ``p[1]`` ... ``p[n]``.
    """

    name: str
    fmu: str | Path
    parameters: dict[str, Any] = field(default_factory=dict)


@dataclass
class Connection:
    """``source`` (an output, ``"plant.q[1]"``) feeds ``target`` (an input, ``"fopid.q[1]"``)."""

    source: str
    target: str

    def __str__(self) -> str:
        return f"{self.source} -> {self.target}"


@dataclass
class ExternalInput:
    """A signal fed to a component input at every communication point t.

    value: a constant (float, int, bool) or a callable ``f(t) -> value``.
    """

    target: str
    value: float | int | bool | Callable[[float], Any]

    @property
    def is_constant(self) -> bool:
        return not callable(self.value)


@dataclass(frozen=True)
class VarInfo:
    """What the master needs of one FMI variable."""

    name: str
    vr: int
    type: str
    causality: str
    variability: str
    unit: str
    start: Any


@dataclass
class FmuInfo:
    """The parsed model description of one FMU file, indexed for the master."""

    path: str
    model_description: Any
    variables: dict[str, VarInfo]
    # output name -> input names it depends on directly
    output_dependencies: dict[str, tuple[str, ...]]

    @property
    def inputs(self) -> list[VarInfo]:
        return [v for v in self.variables.values() if v.causality == "input"]

    @property
    def outputs(self) -> list[VarInfo]:
        return [v for v in self.variables.values() if v.causality == "output"]

    @property
    def feedthrough_inputs(self) -> set[str]:
        return {i for deps in self.output_dependencies.values() for i in deps}

    @property
    def has_feedthrough(self) -> bool:
        return bool(self.feedthrough_inputs)


def read_fmu_info(path: str | Path) -> FmuInfo:
    """Parse an FMU's modelDescription.xml (without fmpy's validation: the master reports problems)."""
    from fmpy import read_model_description

    md = read_model_description(str(path), validate=False)
    variables = {}
    for v in md.modelVariables:
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None and getattr(v.declaredType, "unit", None) else "")
        variables[v.name] = VarInfo(v.name, v.valueReference, v.type, v.causality or "local",
                                    v.variability or "continuous", unit or "", v.start)
    input_names = [v.name for v in md.modelVariables if v.causality == "input"]
    deps: dict[str, tuple[str, ...]] = {}
    for unknown in md.outputs:
        if unknown.dependencies is None:  # FMI 2.0: no attribute = depends on all inputs
            deps[unknown.variable.name] = tuple(input_names)
        else:
            deps[unknown.variable.name] = tuple(d.name for d in unknown.dependencies if d.causality == "input")
    return FmuInfo(str(path), md, variables, deps)


def suggest(name: str, candidates: Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(candidates), n=3, cutoff=0.6)
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


def _value_fits(type_: str, value: Any) -> bool:
    if type_ == "Real":
        return isinstance(value, (int, float)) and not isinstance(value, bool) or _is_np_number(value, "fi")
    if type_ == "Integer":
        return isinstance(value, int) and not isinstance(value, bool) or _is_np_number(value, "i")
    if type_ == "Boolean":
        return isinstance(value, bool) or _is_np_number(value, "b")
    return isinstance(value, str)


def _is_np_number(value: Any, kinds: str) -> bool:
    dtype = getattr(value, "dtype", None)
    return dtype is not None and getattr(value, "ndim", 1) == 0 and dtype.kind in kinds


@dataclass
class System:
    """Components, connections and external inputs; see the module docstring."""

    components: list[Component] = field(default_factory=list)
    connections: list[Connection] = field(default_factory=list)
    inputs: list[ExternalInput] = field(default_factory=list)
    _infos: dict[str, FmuInfo] = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dict(cls, data: dict, base_dir: str | Path | None = None) -> "System":
        """Build a system from plain data (e.g. a TOML/JSON file).

        ``{"components": [{"name": "plant", "fmu": "Plant.fmu", "parameters": {...}}, ...]``
        (or a mapping name -> {"fmu": ..., "parameters": ...}),
        ``"connections": [{"from": "plant.q[1]", "to": "fopid.q[1]"}, ...]`` (or ``"a -> b"``
        strings, or [from, to] pairs), ``"inputs": [{"to": "plant.d_ext[1]", "value": 0.0}, ...]``
        (value a number or a callable). Relative FMU paths are resolved against ``base_dir``.
        Malformed entries are all reported in one SystemError_.
        """
        problems: list[str] = []
        unknown = set(data) - {"components", "connections", "inputs"}
        if unknown:
            problems.append(f"unknown system keys {sorted(unknown)} (expected components, connections, inputs)")
        comps_data = data.get("components", [])
        if isinstance(comps_data, dict):
            comps_data = [{"name": k, **v} for k, v in comps_data.items()]
        components = []
        for i, c in enumerate(comps_data):
            if not isinstance(c, dict) or "name" not in c or "fmu" not in c:
                problems.append(f"components[{i}] = {c!r} needs 'name' and 'fmu'")
                continue
            extra = set(c) - {"name", "fmu", "parameters"}
            if extra:
                problems.append(f"component {c['name']!r}: unknown keys {sorted(extra)}")
            fmu = Path(c["fmu"])
            if base_dir is not None and not fmu.is_absolute():
                fmu = Path(base_dir) / fmu
            components.append(Component(str(c["name"]), fmu, dict(c.get("parameters", {}))))
        connections = []
        for i, c in enumerate(data.get("connections", [])):
            if isinstance(c, str) and "->" in c:
                src, dst = (s.strip() for s in c.split("->", 1))
            elif isinstance(c, dict) and {"from", "to"} <= set(c):
                src, dst = c["from"], c["to"]
            elif isinstance(c, (list, tuple)) and len(c) == 2:
                src, dst = c
            else:
                problems.append(f"connections[{i}] = {c!r} is not 'a -> b', {{from, to}} or [from, to]")
                continue
            connections.append(Connection(str(src), str(dst)))
        inputs = []
        for i, c in enumerate(data.get("inputs", [])):
            if not isinstance(c, dict) or "to" not in c or "value" not in c:
                problems.append(f"inputs[{i}] = {c!r} needs 'to' and 'value'")
                continue
            inputs.append(ExternalInput(str(c["to"]), c["value"]))
        if problems:
            raise SystemError_("invalid system description:\n  " + "\n  ".join(problems))
        return cls(components, connections, inputs)

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise SystemError_(f"unknown component {name!r}{suggest(name, [c.name for c in self.components])}")

    def info(self, name: str) -> FmuInfo:
        """The parsed model description of component ``name`` (read once per FMU path)."""
        comp = self.component(name)
        key = os.fspath(comp.fmu)
        if key not in self._infos:
            self._infos[key] = read_fmu_info(key)
        return self._infos[key]

    # ------------------------------------------------------------------ validation
    def expanded_parameters(self, comp: Component, info: FmuInfo) -> tuple[dict[str, Any], list[str]]:
        """Parameters with list values expanded to ``p[1]..p[n]``, and the problems found."""
        out: dict[str, Any] = {}
        problems: list[str] = []
        for name, value in comp.parameters.items():
            if isinstance(value, (list, tuple)) and name not in info.variables:
                elems = [f"{name}[{i}]" for i in range(1, len(value) + 1)]
                present = [e in info.variables for e in elems]
                if all(present) and f"{name}[{len(value) + 1}]" not in info.variables:
                    out.update(zip(elems, value))
                elif any(present) or f"{name}[1]" in info.variables:
                    n = sum(1 for k in info.variables if k.startswith(f"{name}["))
                    problems.append(f"parameter {comp.name}.{name}: {len(value)} values given, the FMU has {n} elements")
                else:
                    problems.append(f"unknown parameter {comp.name}.{name}{suggest(name, info.variables)}")
                continue
            out[name] = value
        return out, problems

    def validate(self) -> list[str]:
        """Check the whole system; raise one SystemError_ listing every problem, else return warnings."""
        problems: list[str] = []
        warnings: list[str] = []
        infos: dict[str, FmuInfo] = {}
        seen: set[str] = set()
        for comp in self.components:
            if not comp.name or "." in comp.name:
                problems.append(f"component name {comp.name!r} must be non-empty and contain no '.'")
            if comp.name in seen:
                problems.append(f"component name {comp.name!r} is used twice")
                continue
            seen.add(comp.name)
            path = Path(comp.fmu)
            if not path.is_file():
                problems.append(f"component {comp.name!r}: FMU file {os.fspath(comp.fmu)!r} does not exist")
                continue
            try:
                info = self.info(comp.name)
            except Exception as exc:  # unreadable zip / XML: report, keep checking the rest
                problems.append(f"component {comp.name!r}: cannot read {os.fspath(comp.fmu)!r}: {exc}")
                continue
            if info.model_description.coSimulation is None:
                problems.append(f"component {comp.name!r}: {os.fspath(comp.fmu)!r} is not a co-simulation FMU")
            infos[comp.name] = info
            params, pproblems = self.expanded_parameters(comp, info)
            problems.extend(pproblems)
            for pname, value in params.items():
                var = info.variables.get(pname)
                if var is None:
                    problems.append(f"unknown parameter {comp.name}.{pname}{suggest(pname, info.variables)}")
                elif var.causality != "parameter" or var.variability == "constant":
                    problems.append(f"{comp.name}.{pname} is not a settable parameter "
                                    f"(causality {var.causality}, variability {var.variability})")
                elif not _value_fits(var.type, value):
                    problems.append(f"parameter {comp.name}.{pname} = {value!r} does not fit type {var.type}")

        def resolve(full: str, role: str, want: str) -> VarInfo | None:
            try:
                inst, vname = split_name(full)
            except SystemError_ as exc:
                problems.append(f"{role}: {exc}")
                return None
            if inst not in seen:
                problems.append(f"{role}: unknown component {inst!r} in {full!r}"
                                f"{suggest(inst, seen)}")
                return None
            if inst not in infos:
                return None  # the FMU itself is already reported
            var = infos[inst].variables.get(vname)
            if var is None:
                problems.append(f"{role}: unknown variable {full!r}{suggest(vname, infos[inst].variables)}")
                return None
            if var.causality != want:
                problems.append(f"{role}: {full!r} has causality {var.causality!r}, expected {want!r}")
                return None
            return var

        sources: dict[str, list[str]] = {}
        for con in self.connections:
            role = f"connection {con}"
            src = resolve(con.source, role, "output")
            dst = resolve(con.target, role, "input")
            sources.setdefault(con.target, []).append(con.source)
            if src is not None and dst is not None:
                if src.type != dst.type:
                    problems.append(f"{role}: type mismatch {src.type} -> {dst.type}")
                elif src.unit and dst.unit and src.unit != dst.unit:
                    warnings.append(f"{role}: unit mismatch {src.unit!r} -> {dst.unit!r}")
        for ext in self.inputs:
            role = f"external input {ext.target}"
            dst = resolve(ext.target, role, "input")
            sources.setdefault(ext.target, []).append("<external input>")
            if dst is not None:
                if dst.type not in ("Real", "Integer", "Boolean"):
                    problems.append(f"{role}: {dst.type} inputs cannot be fed externally")
                elif ext.is_constant and not _value_fits(dst.type, ext.value):
                    problems.append(f"{role}: value {ext.value!r} does not fit type {dst.type}")
        for target, srcs in sources.items():
            if len(srcs) > 1:
                problems.append(f"input {target!r} has {len(srcs)} sources: {', '.join(srcs)}")
        for inst, info in infos.items():
            for var in info.inputs:
                full = f"{inst}.{var.name}"
                if full not in sources:
                    if var.start is None:
                        problems.append(f"input {full!r} is unconnected and has no start value")
                    else:
                        warnings.append(f"input {full!r} is unconnected (start value {var.start} used)")
        if problems:
            raise SystemError_(f"{len(problems)} problem(s) in the system:\n  " + "\n  ".join(problems))
        return warnings

    # ------------------------------------------------------------------ ordering
    def step_order(self) -> list[str]:
        """Gauss-Seidel order (sampled components, then integrating ones); see the module docstring.

        Raises SystemError_ naming the components of an algebraic loop.
        """
        names = [c.name for c in self.components]
        index = {n: i for i, n in enumerate(names)}
        infos = {n: self.info(n) for n in names}
        sampled = [n for n in names if infos[n].has_feedthrough]
        integrating = [n for n in names if not infos[n].has_feedthrough]
        hard: dict[str, set[str]] = {n: set() for n in sampled}  # A -> {B}: A before B
        back: dict[str, set[str]] = {n: set() for n in integrating}
        for con in self.connections:
            a, _ = split_name(con.source)
            b, bvar = split_name(con.target)
            if a == b and a in hard and bvar in infos[b].feedthrough_inputs:
                raise SystemError_(f"algebraic loop: {a} -> {a} ({con})")
            if a in hard and b in hard and bvar in infos[b].feedthrough_inputs and a != b:
                hard[a].add(b)
            if a in back and b in back and a != b:
                back[b].add(a)  # b reads a's output at t_k: step b before a
        order = _toposort(sampled, hard, index)
        if order is None:
            cycle = _find_cycle(sampled, hard, index)
            raise SystemError_("algebraic loop through direct feedthrough: " + " -> ".join(cycle + cycle[:1]))
        order2 = _toposort(integrating, back, index, break_cycles=True)
        return order + order2

    def sampled_components(self) -> list[str]:
        """Components with direct feedthrough (an output depends on an input)."""
        return [c.name for c in self.components if self.info(c.name).has_feedthrough]

    # ------------------------------------------------------------------ display
    def connection_table(self) -> str:
        """A printable table: from, to, type, unit (one row per connection and external input)."""
        rows = [("from", "to", "type", "unit")]
        for con in self.connections:
            typ, unit = "?", ""
            try:
                inst, var = split_name(con.source)
                v = self.info(inst).variables.get(var)
                inst2, var2 = split_name(con.target)
                w = self.info(inst2).variables.get(var2)
                if v is not None:
                    typ = v.type if w is None or w.type == v.type else f"{v.type} -> {w.type}"
                    unit = v.unit if w is None or w.unit == v.unit or not w.unit else f"{v.unit} -> {w.unit}"
            except SystemError_:
                pass
            rows.append((con.source, con.target, typ, unit))
        for ext in self.inputs:
            typ, unit = "?", ""
            try:
                inst, var = split_name(ext.target)
                w = self.info(inst).variables.get(var)
                if w is not None:
                    typ, unit = w.type, w.unit
            except SystemError_:
                pass
            label = "<external:f(t)>" if callable(ext.value) else f"<external={ext.value!r}>"
            rows.append((label, ext.target, typ, unit))
        widths = [max(len(r[i]) for r in rows) for i in range(4)]
        lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        return "\n".join(lines)


def _toposort(nodes: list[str], edges: dict[str, set[str]], index: dict[str, int],
              break_cycles: bool = False) -> list[str] | None:
    """Kahn's algorithm, ties by declaration order. None on a cycle unless break_cycles."""
    indeg = {n: 0 for n in nodes}
    for a in nodes:
        for b in edges[a]:
            indeg[b] += 1
    done: list[str] = []
    remaining = set(nodes)
    while remaining:
        ready = [n for n in remaining if indeg[n] == 0]
        if not ready:
            if not break_cycles:
                return None
            ready = list(remaining)
        n = min(ready, key=index.__getitem__)
        remaining.discard(n)
        done.append(n)
        for b in edges[n]:
            if b in remaining:
                indeg[b] -= 1
    return done


def _find_cycle(nodes: list[str], edges: dict[str, set[str]], index: dict[str, int]) -> list[str]:
    """One cycle of the graph (as a node list), found by depth-first search."""
    color = {n: 0 for n in nodes}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        color[n] = 1
        stack.append(n)
        for b in sorted(edges[n], key=index.__getitem__):
            if color[b] == 1:
                return stack[stack.index(b):]
            if color[b] == 0:
                found = visit(b)
                if found:
                    return found
        stack.pop()
        color[n] = 2
        return None

    for n in nodes:
        if color[n] == 0:
            found = visit(n)
            if found:
                return list(found)
    return []
