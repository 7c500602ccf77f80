"""SSP 1.0 export of a co-simulation system, so that other tools (libcosim, ecos, ...) run our FMUs.

    from fobiped_fmu.interop.ssp import export_ssp
    export_ssp("two_link_fractional", "two_link.ssp")          # fobiped export-ssp two_link_fractional two_link.ssp

The package (a zip file):

    SystemStructure.ssd          one ssd:Component per FMU instance, its connectors (every input and
                                 output of the FMU), its parameter values, every connection
    resources/<Model>.fmu        each FMU once (instances of one FMU share its file)
    resources/plant.ssv          the plant's parameter set (referenced by its binding's ``source``)

Parameter values: each component has exactly one ssd:ParameterBinding holding one ssv:ParameterSet
named :data:`PARAMETER_SET` ("initialValues"); inline (ssd:ParameterValues) for every component
except those named in ``ssv_files`` (default: the plant), whose set is the .ssv file. One binding per
component because libcosim applies only a component's first parameter set by default, and ecos
applies a named set (``init(parameter_set="initialValues")``, see fobiped_fmu.interop.engines). Values:
Real as Python's shortest round-trip repr (exact), Integer, Boolean ``true``/``false``, String.

The system is *closed*: no connector on the system boundary (libcosim and ecos reject them). The
disturbances that our master feeds as ExternalInput functions (``plant.d_ext[j]``) become one more
component, ``disturbance`` (FMU ``Disturbance2`` / ``Disturbance5``, core
:class:`fobiped_fmu.blocks.disturbance.DisturbanceSource`, the same ``Disturbance.value`` code), connected
``disturbance.d[j] -> plant.d_ext[j]``; it adds no delay (its output at t_k is d(t_k), see
fobiped_fmu.blocks.disturbance). :func:`closed_system` returns that system for our own master, so the engines'
runs and ours are of the very same components.

``DefaultExperiment`` carries start and stop time, and the step as libcosim's annotation
(``osp:FixedStepAlgorithm baseStepSize numWorkerThreads="1"``), which libcosim applies when it is
given no step of its own. One worker thread because every pythonfmu FMU needs the one Python GIL
anyway: measured on the two-link system, 713 us per step with it against 1018 us with libcosim's
default thread pool (1000 steps each).

The ME-plant variant (scenario ``plant_form = "me"``, ``fobiped export-ssp S OUT.ssp --set
plant_form=me``) packs the robot's FMI 3.0 Model Exchange plant (TwoLinkWalkerME, RabbitME) as the
``plant`` component, for hosts that integrate ME FMUs themselves; :func:`system_from_ssp` reads it
back as an MeSystem so our master runs it. libcosim and ecos load FMI 2.0 co-simulation FMUs only.

The .ssd validates against the SSP 1.0 XML schema (tests/interop/fixtures/ssp/, the Modelica Association's
SystemStructureDescription.xsd and the files it imports; :func:`validate_ssp`).
"""

from __future__ import annotations

import io
import math
import os
import re
import tempfile
import zipfile
from dataclasses import replace
from pathlib import Path
from typing import Any, Iterable
from xml.etree import ElementTree as ET

from fobiped_fmu.algorithm import Algorithm, as_algorithm
from fobiped_fmu.cosim.system import Component, Connection, System, read_fmu_info, split_name
from fobiped_fmu.errors import ScenarioError, SystemError_
from fobiped_fmu.files import atomic_path

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
PARAMETER_SET = "initialValues"
DISTURBANCE_INSTANCE = "disturbance"
_D_EXT = re.compile(r"^(?P<inst>[^.]+)\.d_ext\[(?P<j>\d+)\]$")

for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


# ---------------------------------------------------------------------------------------- systems
def closed_system(scenario, fmu_dir: str | Path | None = None, algorithm: str | Algorithm = Algorithm.JACOBI,
                  fmus: str | None = None) -> System:
    """The system of a closed-loop Scenario (loop.fmu_system.system_from_scenario; a name, path or
    dict is a TypeError: resolve it with load_scenario) with its disturbance inputs replaced by the
    ``disturbance`` source component: no external input left. Builds missing/stale FMUs.

    algorithm: the stepping the package is meant for; it sets the FSMC's default prediction horizon
    (Scenario.fsmc_horizon). Default "jacobi": every engine we know of (libcosim, ecos, containers)
    steps the blocks in parallel. fmus: the kind of FMU (fobiped_fmu.fmi.build.run_kind: native |
    python, default native where a C compiler is found)."""
    from fobiped_fmu.fmi.build import run_kind
    from fobiped_fmu.loop.fmu_system import check_scenario
    from fobiped_fmu.scenario.file import require_scenario

    sc = require_scenario(scenario, "closed_system")
    alg = as_algorithm(algorithm, ScenarioError)
    check_scenario(sc)
    return _closed(sc, fmu_dir, alg, run_kind(fmus, sc.plant_form))


def _closed(sc, fmu_dir: str | Path | None, algorithm: Algorithm, kind: str = "python") -> System:
    """closed_system of a Scenario its entry point checked (closed_system, export_ssp), on the
    FMUs of ``kind``."""
    from fobiped_fmu.fmi.build import ensure_fmus
    from fobiped_fmu.fmi.table import fmu_for
    from fobiped_fmu.fmi.disturbance import disturbance_parameters
    from fobiped_fmu.loop.fmu_system import JointDisturbance, fmu_names, robot_layout, wire_system

    source = fmu_for("disturbance", sc.robot)
    d = ensure_fmus([*fmu_names(sc).values(), source], fmu_dir, kind=kind)
    system = wire_system(sc, d, algorithm)
    n = robot_layout(sc.robot).n
    cons = list(system.connections)
    for ext in system.inputs:
        m = _D_EXT.match(ext.target)
        ok = m is not None and (isinstance(ext.value, JointDisturbance) or ext.value == 0.0)
        if not ok:
            raise SystemError_(f"external input {ext.target} ({ext.value!r}) has no source FMU to replace it")
        cons.append(Connection(f"{DISTURBANCE_INSTANCE}.d[{m['j']}]", ext.target))
    comp = Component(DISTURBANCE_INSTANCE, Path(d) / f"{source}.fmu",
                     disturbance_parameters(sc.disturbances, n, t0=sc.start, grid_step=sc.step))
    return _same_kind(system, [*system.components, comp], cons)


def _same_kind(system: System, components, connections, inputs=()) -> System:
    """A System of the class of ``system``: an MeSystem (plant_form = "me") keeps its Model
    Exchange components, which our master integrates (fobiped_fmu.cosim.me)."""
    from fobiped_fmu.cosim.me import MeSystem

    if isinstance(system, MeSystem):
        return MeSystem(components, connections, inputs, me=system.me, driver_options=system.driver_options)
    return System(list(components), list(connections), list(inputs))


def swap_component(system: System, instance: str, fmu: str | Path,
                   parameters: dict[str, Any] | None = None) -> tuple[System, list[str]]:
    """A copy of ``system`` whose component ``instance`` runs ``fmu`` instead (same connections).

    parameters: the new component's parameters; default: the old ones the new FMU also has.
    Returns (system, names of the old parameters dropped). The result is validated (an unknown
    port of a connection raises SystemError_ listing every problem)."""
    old = system.component(instance)
    dropped: list[str] = []
    if parameters is None:
        variables = read_fmu_info(fmu).variables
        parameters = {}
        for k, v in old.parameters.items():
            if k in variables or f"{k}[1]" in variables:
                parameters[k] = v
            else:
                dropped.append(k)
    comps = [replace(c, fmu=Path(fmu), parameters=dict(parameters)) if c.name == instance else c
             for c in system.components]
    new = _same_kind(system, comps, system.connections, system.inputs)
    new.validate()
    return new, dropped


# ---------------------------------------------------------------------------------------- writing
def _fmt(typ: str, value: Any) -> str:
    if typ == "Real":
        v = float(value)
        if not math.isfinite(v):
            raise SystemError_(f"parameter value {value!r} is not finite: SSP hosts cannot parse it")
        return repr(v)
    if typ == "Integer":
        return str(int(value))
    if typ == "Boolean":
        return "true" if bool(value) else "false"
    return str(value)


def _parameter_set(system: System, comp: Component) -> ET.Element:
    info = system.info(comp.name)
    params, problems = system.expanded_parameters(comp, info)
    if problems:
        raise SystemError_(f"component {comp.name!r}: " + "; ".join(problems))
    pset = ET.Element(_q("ssv", "ParameterSet"), {"version": "1.0", "name": PARAMETER_SET})
    plist = ET.SubElement(pset, _q("ssv", "Parameters"))
    for name, value in params.items():
        var = info.variables[name]
        p = ET.SubElement(plist, _q("ssv", "Parameter"), {"name": name})
        ET.SubElement(p, _q("ssv", var.type), {"value": _fmt(var.type, value)})
    return pset


def _ssd(system: System, name: str, sources: dict[str, str], ssv_files: dict[str, str],
         start: float, stop: float | None, step: float | None, description: str,
         worker_threads: int = 1) -> ET.Element:
    root = ET.Element(_q("ssd", "SystemStructureDescription"),
                      {"version": "1.0", "name": name, "generationTool": _generation_tool()})
    sysel = ET.SubElement(root, _q("ssd", "System"), {"name": name, **({"description": description} if description else {})})
    elements = ET.SubElement(sysel, _q("ssd", "Elements"))
    for comp in system.components:
        info = system.info(comp.name)
        el = ET.SubElement(elements, _q("ssd", "Component"),
                           {"name": comp.name, "type": "application/x-fmu-sharedlibrary", "source": sources[comp.name]})
        conns = ET.SubElement(el, _q("ssd", "Connectors"))
        for var in info.inputs + info.outputs:
            c = ET.SubElement(conns, _q("ssd", "Connector"), {"name": var.name, "kind": var.causality})
            ET.SubElement(c, _q("ssc", var.type))
        if comp.parameters:
            bindings = ET.SubElement(el, _q("ssd", "ParameterBindings"))
            if comp.name in ssv_files:
                ET.SubElement(bindings, _q("ssd", "ParameterBinding"),
                              {"type": "application/x-ssp-parameter-set", "source": ssv_files[comp.name]})
            else:
                b = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
                ET.SubElement(b, _q("ssd", "ParameterValues")).append(_parameter_set(system, comp))
    connections = ET.SubElement(sysel, _q("ssd", "Connections"))
    for con in system.connections:
        a, av = split_name(con.source)
        b, bv = split_name(con.target)
        ET.SubElement(connections, _q("ssd", "Connection"),
                      {"startElement": a, "startConnector": av, "endElement": b, "endConnector": bv})
    exp = {"startTime": repr(float(start))}
    if stop is not None:
        exp["stopTime"] = repr(float(stop))
    dexp = ET.SubElement(root, _q("ssd", "DefaultExperiment"), exp)
    if step is not None:
        ann = ET.SubElement(ET.SubElement(dexp, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                            {"type": "com.opensimulationplatform"})
        alg = ET.SubElement(ann, _q("osp", "Algorithm"))
        ET.SubElement(alg, _q("osp", "FixedStepAlgorithm"),
                      {"baseStepSize": repr(float(step)), "numWorkerThreads": str(int(worker_threads))})
    return root


def _generation_tool() -> str:
    from fobiped_fmu import __version__
    return f"fobiped_fmu {__version__}"


def _xml_bytes(root: ET.Element) -> bytes:
    ET.indent(root, space="  ")
    buf = io.BytesIO()
    ET.ElementTree(root).write(buf, encoding="UTF-8", xml_declaration=True)
    return buf.getvalue()


def export_system_ssp(system: System, out_path: str | Path, name: str = "system", start: float = 0.0,
                      stop: float | None = None, step: float | None = None, description: str = "",
                      ssv_files: Iterable[str] = ("plant",), starts: dict[str, dict] | None = None) -> Path:
    """Write ``system`` (closed: no external inputs) as an SSP 1.0 package; returns the path.

    ssv_files: instances whose parameter set goes to ``resources/<instance>.ssv`` (referenced by
    the binding's ``source``); the others are inline. Validates the system first (every problem in
    one SystemError_).
    starts: {instance: {input or parameter name: value}}: the package carries, for each such
    component, a copy of its FMU with those start values inside it and in its description
    (fobiped_fmu.fmi.starts.with_starts; module docstring, "Start values")."""
    if system.inputs:
        raise SystemError_("the system has external inputs (" + ", ".join(e.target for e in system.inputs)
                           + "): SSP hosts reject connectors on the system boundary; use closed_system()")
    system.validate()
    out = Path(out_path)
    if out.is_dir():
        raise SystemError_(f"SSP target {out_path}: is a folder; give a file name (e.g. {out / 'system.ssp'})")
    unknown = sorted(set(starts or {}) - {c.name for c in system.components})
    if unknown:
        raise SystemError_(f"start values for unknown component(s) {unknown}")
    with tempfile.TemporaryDirectory(prefix="fobiped_ssp_") as copies:
        return _write_package(system, out, name, start, stop, step, description, ssv_files, starts or {},
                              Path(copies))


def _write_package(system: System, out: Path, name: str, start, stop, step, description, ssv_files,
                   starts: dict[str, dict], copies: Path) -> Path:
    from fobiped_fmu.fmi.starts import with_starts

    sources: dict[str, str] = {}
    files: dict[str, Path] = {}  # archive name -> FMU file
    made: dict[tuple, str] = {}  # (FMU file, start values) -> archive name of its copy
    for comp in system.components:
        ident = system.info(comp.name).model_description.coSimulation.modelIdentifier
        values = dict(starts.get(comp.name) or {})
        if values:
            key = (os.path.abspath(comp.fmu), repr(sorted(values.items())))
            arc = made.get(key)
            if arc is None:
                arc = f"resources/{ident}.fmu"
                if arc in files:   # another instance of this FMU with other start values
                    arc = f"resources/{ident}_{comp.name}.fmu"
                files[arc] = with_starts(comp.fmu, copies / Path(arc).name, values)
                made[key] = arc
        else:
            arc = f"resources/{ident}.fmu"
            prev = files.get(arc)
            if prev is not None and os.path.abspath(prev) != os.path.abspath(comp.fmu):
                raise SystemError_(f"two different FMU files with model identifier {ident!r}: {prev}, {comp.fmu}")
            files[arc] = Path(comp.fmu)
        sources[comp.name] = arc
    ssv = {c.name: f"resources/{c.name}.ssv" for c in system.components if c.name in set(ssv_files) and c.parameters}
    root = _ssd(system, name, sources, ssv, start, stop, step, description)
    with atomic_path(out) as tmp, zipfile.ZipFile(tmp, "w") as z:   # never a partial .ssp
        z.writestr("SystemStructure.ssd", _xml_bytes(root), compress_type=zipfile.ZIP_DEFLATED)
        for inst, arc in ssv.items():
            z.writestr(arc, _xml_bytes(_parameter_set(system, system.component(inst))),
                       compress_type=zipfile.ZIP_DEFLATED)
        for arc, path in files.items():
            z.write(path, arc, compress_type=zipfile.ZIP_STORED)  # an FMU is a zip already
    return out


def export_ssp(scenario, out_path: str | Path, fmu_dir: str | Path | None = None,
               swap: dict[str, str | Path] | None = None, parameters: dict[str, dict] | None = None,
               overrides: dict | None = None, fmus: str | None = None, inline_parameters: bool = False) -> Path:
    """SSP package of a closed-loop scenario (name, path, dict or Scenario); see the module docstring.

    The package's FMU copies carry the scenario's input start values (:func:`package_starts`);
    inline_parameters: they carry each component's bound parameter values as their start values
    too (``fobiped export-ssp --inline-parameters``), for hosts that drop ParameterBindings.

    fmus: the kind of FMU packaged, native (C99, from fmu_dir/native) or python (pythonfmu); default
        $FOBIPED_FMUS, else native where a C compiler is found (fobiped_fmu.fmi.build.run_kind).
    fmu_dir: where the FMUs are (built there when missing or stale; default fobiped_fmu.app.api's).
    swap: {instance: FMU path or model identifier in fmu_dir} components to replace
        (:func:`swap_component`: parameters the new FMU lacks are dropped), e.g. {"fopid": "Pid2"}.
    parameters: {instance: {name: value}} set on top of the scenario's (after the swaps),
        e.g. {"fopid": {"Kd": 0.2}}.
    overrides: dotted scenario overrides ({"time.stop": 3.0}), as ``fobiped run --set``.
    """
    from fobiped_fmu.fmi.build import ensure_fmus, run_kind
    from fobiped_fmu.loop.fmu_system import check_scenario
    from fobiped_fmu.scenario.file import SECTIONS, resolve_scenario

    from fobiped_fmu.loop.fmu_system import fmu_names

    sc = resolve_scenario(scenario, overrides)   # the boundary: resolved and checked once
    check_scenario(sc)
    instances = {*fmu_names(sc), DISTURBANCE_INSTANCE}   # the package's components, before any FMU is built
    unknown = sorted(set(parameters or {}) - instances)
    if unknown:
        raise SystemError_(f"parameters for unknown component(s) {unknown} (the components: {sorted(instances)})")
    kind = run_kind(fmus, sc.plant_form)
    # parameters of blocks that stay the scenario's are validated as `fobiped run --set` does
    section = {"estimator": "estimator_params"}
    checked = {f"{section.get(i, i)}.{k}": v for i, kv in (parameters or {}).items()
               if i not in (swap or {}) and section.get(i, i) in SECTIONS for k, v in kv.items()}
    if checked:
        sc.apply_overrides(checked)
    system = _closed(sc, fmu_dir, Algorithm.JACOBI, kind)
    for inst, fmu in (swap or {}).items():
        path = Path(fmu)
        if path.suffix != ".fmu":
            path = ensure_fmus([str(fmu)], fmu_dir, kind=kind) / f"{fmu}.fmu"
        old = system.component(inst) if inst in {c.name for c in system.components} else None
        system, _ = swap_component(system, inst, path)
        if old is not None:
            _check_swapped_parameters(system.component(inst), old, path, (parameters or {}).get(inst, {}))
    if parameters:
        from fobiped_fmu.fmi.params import encode_parameters  # method = "full" -> its Integer code

        comps = []
        for c in system.components:
            comps.append(replace(c, parameters={**c.parameters, **encode_parameters(parameters.get(c.name, {}))}))
        system = _same_kind(system, comps, system.connections)
    starts = package_starts(system, sc, swapped=tuple(swap or ()), inline_parameters=inline_parameters)
    return export_system_ssp(system, out_path, name=sc.name, start=sc.start, stop=sc.stop, step=sc.step,
                             description=_one_line(sc.description), starts=starts)


def package_starts(system: System, sc, swapped: Iterable[str] = (), inline_parameters: bool = False) -> dict[str, dict]:
    """{instance: {name: start value}} of the FMU copies a package of ``system`` (the closed system
    of Scenario ``sc``) carries: every input at its value at t0 after our master's initial-value
    propagation (fobiped_fmu.loop.starts.scenario_starts, Jacobi: the package's algorithm), except
    inputs fed by a ``swapped`` component (its outputs at t0 are not the scenario block's: they keep
    the FMU's own start values); with ``inline_parameters`` also every bound parameter value.
    The Model Exchange plant (plant_form = "me") gets none (SystemError_ with inline_parameters:
    an FMI 3.0 ME copy is not written)."""
    from fobiped_fmu.loop.starts import scenario_starts

    loop = scenario_starts(sc, Algorithm.JACOBI)
    swapped = set(swapped)
    by_swapped = {con.target for con in system.connections if split_name(con.source)[0] in swapped}
    out: dict[str, dict] = {}
    for comp in system.components:
        info = system.info(comp.name)
        md = info.model_description
        if md.coSimulation is None or str(md.fmiVersion) != "2.0":
            if inline_parameters and comp.parameters:
                raise SystemError_(f"--inline-parameters: component {comp.name!r} is an FMI {md.fmiVersion} Model "
                                   "Exchange FMU, whose copies with start values are not written; export the "
                                   "co-simulation plant (plant_form = \"cs\")")
            continue
        values = {k: v for k, v in loop.get(comp.name, {}).items()
                  if k in info.variables and f"{comp.name}.{k}" not in by_swapped}
        if inline_parameters:
            params, problems = system.expanded_parameters(comp, info)
            if problems:
                raise SystemError_(f"component {comp.name!r}: " + "; ".join(problems))
            values.update(params)
        if values:
            out[comp.name] = values
    return out


def _check_swapped_parameters(new: Component, old: Component, fmu: Path, given: dict) -> None:
    """Refuse a swap that would copy the old block's parameter values onto the new FMU where they
    differ from the new FMU's own defaults (tuned for another block: the FOPID's Kd = 5 makes Pid2
    walk into a fall), unless the value is given explicitly (``--param INSTANCE.NAME=VALUE``)."""
    variables = read_fmu_info(fmu).variables
    problems = []
    for k, v in new.parameters.items():
        var = variables.get(k)
        if k in given or var is None or getattr(var, "start", None) is None or isinstance(v, (list, tuple)):
            continue
        start = var.start
        try:
            same = float(v) == float(start) if var.type in ("Real", "Integer") else str(v).lower() == str(start).lower()
        except (TypeError, ValueError):
            same = False
        if not same:
            problems.append(f"{k} = {v!r} (default of {fmu.stem}: {start})")
    if problems:
        raise SystemError_(f"--swap {new.name}={fmu.stem}: the values of {Path(old.fmu).stem} would be copied onto "
                           f"{fmu.stem} but differ from its defaults: {', '.join(problems)}; give each with "
                           f"--param {new.name}.NAME=VALUE")


def _one_line(text: str) -> str:
    return " ".join((text or "").split())


# ---------------------------------------------------------------------------------------- checking
def read_ssd(ssp_path: str | Path) -> bytes:
    """The SystemStructure.ssd of a package (zip) or folder."""
    p = Path(ssp_path)
    if p.is_dir():
        return (p / "SystemStructure.ssd").read_bytes()
    with zipfile.ZipFile(p) as z:
        return z.read("SystemStructure.ssd")


def validate_ssp(ssp_path: str | Path, schema_dir: str | Path) -> list[str]:
    """Validate a package's .ssd, and every .ssv file in it, against the SSP 1.0 XSD files in
    ``schema_dir`` (needs the ``xmlschema`` package). Returns the problems found ([] = valid).

    The .ssd schema leaves the content of ssd:ParameterValues open (``xs:any``, lax); the inline
    ssv:ParameterSet elements are validated as well, with the ParameterValues schema."""
    import xmlschema

    d = Path(schema_dir)
    ssv_schema = xmlschema.XMLSchema10(str(d / "SystemStructureParameterValues.xsd"))
    ssd_schema = xmlschema.XMLSchema10(str(d / "SystemStructureDescription.xsd"))
    problems: list[str] = []

    def check(schema, data: bytes, what: str):
        for err in schema.iter_errors(io.BytesIO(data)):
            problems.append(f"{what}: {err.reason} at {err.path}")

    ssd = read_ssd(ssp_path)
    check(ssd_schema, ssd, "SystemStructure.ssd")
    root = ET.fromstring(ssd)
    for i, pset in enumerate(root.iter(_q("ssv", "ParameterSet"))):
        check(ssv_schema, ET.tostring(pset), f"inline ParameterSet #{i + 1}")
    p = Path(ssp_path)
    if not p.is_dir():
        with zipfile.ZipFile(p) as z:
            for n in z.namelist():
                if n.endswith(".ssv"):
                    check(ssv_schema, z.read(n), n)
    return problems


# ---------------------------------------------------------------------------------------- reading
def _parse_value(node: ET.Element) -> Any:
    for typ in ("Real", "Integer", "Boolean", "String"):
        el = node.find(_q("ssv", typ))
        if el is not None:
            v = el.get("value")
            if typ == "Real":
                return float(v)
            if typ == "Integer":
                return int(v)
            if typ == "Boolean":
                return v in ("true", "1")
            return v
    raise SystemError_(f"parameter {node.get('name')!r}: no ssv:Real/Integer/Boolean/String value")


def _read_set(pset: ET.Element) -> dict[str, Any]:
    return {p.get("name"): _parse_value(p) for p in pset.iter(_q("ssv", "Parameter"))}


def system_from_ssp(ssp_path: str | Path, unpack_dir: str | Path) -> System:
    """Read a package written by :func:`export_system_ssp` back into a System (FMUs unpacked into
    ``unpack_dir``): components with their first parameter set (inline or .ssv file), connections.
    Lets our master run the very package the other engines run."""
    p = Path(ssp_path)
    dest = Path(unpack_dir)
    if p.is_dir():
        dest = p
    else:
        with zipfile.ZipFile(p) as z:
            z.extractall(dest)
    root = ET.fromstring((dest / "SystemStructure.ssd").read_bytes())
    system = root.find(_q("ssd", "System"))
    comps = []
    for el in system.find(_q("ssd", "Elements")).findall(_q("ssd", "Component")):
        params: dict[str, Any] = {}
        binding = el.find(f"{_q('ssd', 'ParameterBindings')}/{_q('ssd', 'ParameterBinding')}")
        if binding is not None:
            if binding.get("source"):
                params = _read_set(ET.fromstring((dest / binding.get("source")).read_bytes()))
            else:
                params = _read_set(binding.find(_q("ssd", "ParameterValues")))
        comps.append(Component(el.get("name"), dest / el.get("source"), params))
    cons = [Connection(f"{c.get('startElement')}.{c.get('startConnector')}", f"{c.get('endElement')}.{c.get('endConnector')}")
            for c in system.find(_q("ssd", "Connections")).findall(_q("ssd", "Connection"))]
    me = tuple(c.name for c in comps if _is_model_exchange_only(c.fmu))
    if me:  # the ME-plant variant: our master integrates those components (fobiped_fmu.cosim.me)
        from fobiped_fmu.cosim.me import MeSystem
        return MeSystem(comps, cons, [], me=me)
    return System(comps, cons, [])


def _is_model_exchange_only(fmu: Path) -> bool:
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    return md.coSimulation is None and md.modelExchange is not None


__all__ = ["export_ssp", "package_starts", "system_from_ssp", "export_system_ssp", "closed_system", "swap_component", "validate_ssp", "read_ssd",
           "PARAMETER_SET", "DISTURBANCE_INSTANCE"]
