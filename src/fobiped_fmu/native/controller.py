"""The exported controller as a native FMU (``fobiped export-controller SCENARIO OUT.fmu --native``).

    build_native_controller(script, model, dest_dir, robot, blocks, links, outputs) -> Path

One FMU whose variables are exactly the pythonfmu controller FMU's, and whose one kernel composes
the native kernels of the scenario's blocks (c/kernels/controller_stack.c, a table-driven composite:
no globals, a struct holding the children's instances):

* the variables: the pythonfmu controller's FMU script (``script``, written by
  fobiped_fmu.loop.controller.export_controller with the scenario bound inside) is loaded and its
  ``CoreSlave`` instantiated in this process, as fobiped_fmu.native.modeldesc does for the block
  FMUs; its variables (names, value references, causality, variability, start values) make the
  model.c table and its ``to_xml()`` the model description (so both kinds declare the same
  variables; no FMI parameters: the scenario is bound inside).
* the children: ``blocks`` = {instance: (model identifier of its block FMU, its FMU parameters)}
  in the loop's step order (the sampled blocks first); each child is the kernel of that block FMU
  (modeldesc.interface) with the parameters flattened from that FMU's ParamSpec list
  (harness.flatten_parameters), i.e. what the FMU system sets on the block FMUs.
* the wiring: ``links`` (the loop's connection table, fobiped_fmu.loop.table.Link) expanded to
  scalars (``plant.q[3] -> fopid.q[2]``); a source ``plant.X`` is the composite's input ``X``; a
  link into an instance that is not a child (``plant.tau``) is not the controller's. ``outputs`` =
  {composite output port: "instance.port"}: a child output, or a child input (what that child read
  at t_k, e.g. ``fsmc.d_hat``). All of it is written as C data (``controller_table.c``) at export
  time, as model.c is; no per-robot C by hand.

The FMU is packaged like the block FMUs (fobiped_fmu.native.build): ``sources/`` (every C file and
header, listed in ``<SourceFiles>``), ``binaries/<platform>/<Model>.so``, ``documentation/build.txt``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import platform
import shutil
import sys
import tempfile
import uuid
import zipfile
from pathlib import Path

from fobiped_fmu.errors import ParameterError
from fobiped_fmu.native import toolchain
from fobiped_fmu.native.build import (FMU_FLAGS, SHELL, SHELL_HEADERS, c_double, c_string, model_c,
                                      model_description, platform_dir)
from fobiped_fmu.native.harness import flatten_parameters
from fobiped_fmu.native.modeldesc import STORES, Interface, Variable, interface
from fobiped_fmu.native.toolchain import C_DIR, NativeBuildError

KERNEL = "controller_stack"
STACK_C = "kernels/controller_stack.c"
STACK_H = "kernels/controller_stack.h"
TABLE_C = "controller_table.c"

_STORE = {("input", "Real"): "ureal", ("input", "Integer"): "uint", ("input", "Boolean"): "uint",
          ("output", "Real"): "yreal", ("output", "Integer"): "yint", ("output", "Boolean"): "yint",
          ("parameter", "Real"): "preal", ("parameter", "Integer"): "pint",
          ("parameter", "Boolean"): "pint", ("parameter", "String"): "pstr"}


# -- the composite's interface: the pythonfmu controller's own variables ---------------------------
def controller_interface(script: Path, model: str, robot: str) -> Interface:
    """The Interface of the pythonfmu controller FMU script ``script`` (class ``model``)."""
    mod_name = f"_fobiped_native_controller_{model}_{hashlib.sha256(str(script).encode()).hexdigest()[:12]}"
    spec = importlib.util.spec_from_file_location(mod_name, script)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = mod
    try:
        spec.loader.exec_module(mod)
        slave = getattr(mod, model)(instance_name=f"{model}-native-interface")
    finally:
        sys.modules.pop(mod_name, None)
    core = slave._core
    counters = {s: 0 for s in STORES}
    variables = []
    for vr, var in slave.vars.items():
        kind, causality = type(var).__name__, var.causality.name
        store = _STORE[(causality, kind)]
        initial = None if var.initial is None else getattr(var.initial, "name", str(var.initial))
        variables.append(Variable(name=var.name, vr=vr, kind=kind, causality=causality,
                                  variability=var.variability.name, initial=initial,
                                  unit=getattr(var, "_fobiped_unit", "") or "", description=var.description or "",
                                  start=var.getter(), store=store, index=counters[store]))
        counters[store] += 1
    if counters["preal"] or counters["pint"] or counters["pstr"]:
        raise NativeBuildError(f"{model}: the controller FMU declares parameters; the native stack binds "
                               "the scenario inside and takes none")
    return Interface(model=model, block="controller", robot=robot, kernel=KERNEL, core_class=type(core),
                     factory=type(slave).factory, specs=list(slave._params), inputs=list(slave._inputs),
                     outputs=list(slave._outputs), feedthrough=dict(getattr(core, "feedthrough", {}) or {}),
                     sampled=bool(slave._sampled), variables=variables, description=slave.description,
                     slave=slave)


# -- the table ----------------------------------------------------------------------------------
class _Child:
    def __init__(self, index: int, instance: str, fmu: str, params: dict, robot: str):
        self.index, self.instance, self.fmu = index, instance, fmu
        self.itf = itf = interface(fmu)
        if itf.robot != robot:
            raise NativeBuildError(f"{instance}: FMU {fmu} is for robot {itf.robot!r}, the controller's is {robot!r}")
        self.preal, self.pint, self.pstr = flatten_parameters(itf, params)
        self.vars = {v.name: v for v in itf.variables}
        self.counts = itf.counts
        self.ureal_start = [float(v.start) for v in itf.variables if v.store == "ureal"]
        self.uint_start = [int(v.start) for v in itf.variables if v.store == "uint"]


def _split(full: str) -> tuple[str, str]:
    inst, name = full.split(".", 1)
    return inst, name


def stack_table(itf: Interface, blocks: dict, links, outputs: dict[str, str]) -> tuple[list[_Child], list, list]:
    """(children, input wires, output wires) of the composite; a wire is
    (dst_child, dst_int, dst_index, src_kind, src_child, src_index) as in controller_stack.h."""
    robot = itf.robot
    children = [_Child(i, inst, fmu, dict(params), robot) for i, (inst, (fmu, params)) in enumerate(blocks.items())]
    by_inst = {c.instance: c for c in children}
    seen_integrating = False
    for c in children:
        if c.itf.sampled and seen_integrating:
            raise NativeBuildError(f"{c.instance}: a sampled block after an integrating one (blocks must be "
                                   "given in the loop's step order)")
        seen_integrating |= not c.itf.sampled
    mine = {v.name: v for v in itf.variables}

    def source(full: str):
        inst, name = _split(full)
        if inst == "plant":
            v = mine.get(name)
            if v is None or v.causality != "input":
                raise NativeBuildError(f"{full}: the controller has no input {name!r} for it")
            return ("FOB_W_UREAL" if v.store == "ureal" else "FOB_W_UINT", -1, v.index, v.store == "uint")
        c = by_inst.get(inst)
        if c is None:
            raise NativeBuildError(f"{full}: {inst!r} is neither the plant nor a block of the controller")
        v = c.vars.get(name)
        if v is None:
            raise NativeBuildError(f"{full}: {c.fmu} has no variable {name!r}")
        if v.causality == "output":
            return ("FOB_W_YREAL" if v.store == "yreal" else "FOB_W_YINT", c.index, v.index, v.store == "yint")
        if v.causality == "input" and v.store == "ureal":
            return ("FOB_W_CUREAL", c.index, v.index, False)
        raise NativeBuildError(f"{full}: not an output nor a Real input of {c.fmu}")

    wires = []
    for ln in links:
        for src, dst in ln.elements():
            dinst, dname = _split(dst)
            c = by_inst.get(dinst)
            if c is None:
                continue   # into the plant (or the delay): not the controller's
            v = c.vars.get(dname)
            if v is None or v.causality != "input":
                raise NativeBuildError(f"{src} -> {dst}: {c.fmu} has no input {dname!r}")
            kind, sc, si, sint = source(src)
            if sint != (v.store == "uint"):
                raise NativeBuildError(f"{src} -> {dst}: {v.kind} fed from a value of the other store")
            wires.append((c.index, int(v.store == "uint"), v.index, kind, sc, si))
    wires.sort(key=lambda w: w[0])   # grouped by child, link order kept within (stable)
    outs = []
    for port in itf.outputs:
        if port.name not in outputs:
            raise NativeBuildError(f"{itf.model}: output {port.name!r} has no source")
        for j, name in enumerate(port.element_names()):
            v = mine[name]
            src = outputs[port.name] + (f"[{j + 1}]" if port.size else "")
            kind, sc, si, sint = source(src)
            if sint != (v.store == "yint"):
                raise NativeBuildError(f"{name} <- {src}: the stores differ")
            outs.append((-1, int(v.store == "yint"), v.index, kind, sc, si))
    return children, wires, outs


def _c_array(decl: str, name: str, values: list, fmt) -> str:
    """``static <decl> NAME[n] = {...};`` (one zero element when empty: C99 has no empty arrays)."""
    body = ", ".join(fmt(v) for v in values) if values else ("NULL" if "char" in decl else "0")
    return f"static {decl} {name}[{max(len(values), 1)}] = {{{body}}};\n"


def table_c(itf: Interface, children: list[_Child], wires: list, outs: list) -> str:
    """The generated C of the stack: the children's kernels, bound parameters, input starts, the
    wires, the fob_stack_spec and the fob_kernel ``fob_kernel_controller_stack``."""
    kernels = sorted({c.itf.kernel for c in children})
    parts = [f"/* {TABLE_C} of the native controller FMU {itf.model}: generated by fobiped_fmu.native.controller\n"
             " * from the loop's connection table and the scenario's block parameters. Do not edit. */\n"
             "#include <math.h>\n#include <stddef.h>\n\n#include \"controller_stack.h\"\n\n"]
    parts += [f"extern const fob_kernel fob_kernel_{k};\n" for k in kernels]
    parts.append(f"extern const struct fob_robot fob_robot_{itf.robot};\n\n")
    for c in children:
        p = f"C{c.index}_"
        parts.append(f"/* child {c.index}: {c.instance} = the kernel of {c.fmu} */\n")
        parts.append(_c_array("const double", p + "PREAL", c.preal, c_double))
        parts.append(_c_array("const int", p + "PINT", c.pint, str))
        parts.append(_c_array("const char *const", p + "PSTR", c.pstr, c_string))
        parts.append(_c_array("const double", p + "USTART", c.ureal_start, c_double))
        parts.append(_c_array("const int", p + "ISTART", c.uint_start, str))
    rows = []
    for c in children:
        n = c.counts
        rows.append(f"    {{{c_string(c.instance)}, &fob_kernel_{c.itf.kernel}, &fob_robot_{itf.robot}, "
                    f"{n['preal']}, {n['pint']}, {n['pstr']}, {n['ureal']}, {n['uint']}, {n['yreal']}, {n['yint']}, "
                    f"C{c.index}_PREAL, C{c.index}_PINT, C{c.index}_PSTR, C{c.index}_USTART, C{c.index}_ISTART}},")
    parts.append(f"\nstatic const fob_stack_child CHILDREN[{max(len(rows), 1)}] = {{\n" + "\n".join(rows) + "\n};\n")

    def wire_rows(ws):
        return "\n".join(f"    {{{a}, {b}, {c}, {d}, {e}, {f}}}," for a, b, c, d, e, f in ws) or "    {0, 0, 0, 0, 0, 0},"
    parts.append(f"\nstatic const fob_stack_wire WIRES[{max(len(wires), 1)}] = {{\n{wire_rows(wires)}\n}};\n")
    parts.append(f"\nstatic const fob_stack_wire OUTS[{max(len(outs), 1)}] = {{\n{wire_rows(outs)}\n}};\n")
    n = itf.counts
    parts.append(f"""
static const fob_stack_spec SPEC = {{
    {c_string(itf.model)}, {len(children)}, CHILDREN, {len(wires)}, WIRES, {len(outs)}, OUTS,
    {n['ureal']}, {n['uint']}, {n['yreal']}, {n['yint']},
}};

static int stack_create(void **self, const fob_dims *dims, const double *preal, const int *pint,
                        const char *const *pstr, fob_msg *msg)
{{
    (void)preal;
    (void)pint;
    (void)pstr;
    return fob_stack_create(&SPEC, self, dims, msg);
}}

const fob_kernel fob_kernel_{KERNEL} = {{
    "controller", 1,
    stack_create, fob_stack_destroy, fob_stack_tune, fob_stack_reset, fob_stack_step, fob_stack_outputs,
    fob_stack_state_size, fob_stack_save, fob_stack_restore,
}};
""")
    return "".join(parts)


def stack_sources(children: list[_Child], robot: str) -> tuple[list[Path], list[Path]]:
    """(C files, headers) under c/: every child kernel with its fob-deps (each file once), the
    composite kernel, the shell; the headers of c/include, the shell's and the composite's."""
    cfiles: list[Path] = []
    for c in children:
        for p in toolchain.kernel_sources(c.itf.kernel, robot):
            if p not in cfiles:
                cfiles.append(p)
    cfiles += [C_DIR / STACK_C, C_DIR / SHELL]
    hdrs = toolchain.headers() + [C_DIR / h for h in SHELL_HEADERS] + [C_DIR / STACK_H]
    names = [p.name for p in cfiles + hdrs] + ["model.c", TABLE_C]
    dup = sorted({x for x in names if names.count(x) > 1})
    if dup:
        raise NativeBuildError(f"controller: source files {dup} share a name (sources/ is flat)")
    return cfiles, hdrs


def _guid(model: str, files: list[Path], generated: str) -> str:
    h = hashlib.sha256(generated.encode())
    for p in files:
        h.update(p.name.encode() + b"\0" + p.read_bytes())
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"fobiped_fmu:native-controller:{model}:{h.hexdigest()}")) + "}"


def build_native_controller(script: Path | str, model: str, dest_dir: Path | str, robot: str, blocks: dict,
                            links, outputs: dict[str, str]) -> Path:
    """Build the native controller FMU ``<dest_dir>/<model>.fmu`` (module docstring); returns its path.
    NoCompilerError without a C compiler, NativeBuildError when the table or the compile fails."""
    cc = toolchain.find_compiler()
    itf = controller_interface(Path(script), model, robot)
    try:
        children, wires, outs = stack_table(itf, blocks, links, outputs)
    except ParameterError as exc:
        raise NativeBuildError(f"{model}: {exc}") from exc
    cfiles, hdrs = stack_sources(children, robot)
    table = table_c(itf, children, wires, outs)
    init_step = float(getattr(type(itf.slave), "INIT_STEP", 1e-3))
    rsym = f"fob_robot_{robot}"
    guid = _guid(model, cfiles + hdrs, table + model_c(itf, "{GUID}", rsym, init_step))
    mc = model_c(itf, guid, rsym, init_step)
    plat, suffix = platform_dir()
    dest = Path(dest_dir)
    dest.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"fobiped_native_{model}_") as tmp:
        tmp = Path(tmp)
        src = tmp / "sources"
        src.mkdir()
        for p in cfiles + hdrs:
            shutil.copyfile(p, src / p.name)
        (src / "model.c").write_text(mc, encoding="utf-8")
        (src / TABLE_C).write_text(table, encoding="utf-8")
        c_names = [p.name for p in cfiles] + [TABLE_C, "model.c"]
        lib = tmp / "binaries" / plat / f"{model}{suffix}"
        warnings = toolchain.compile_shared([src / x for x in c_names], lib, FMU_FLAGS, include_dirs=[src], cc=cc)
        cmd = toolchain.compile_command(cc, [Path("sources") / x for x in c_names],
                                        Path("binaries") / plat / lib.name, FMU_FLAGS, [Path("sources")])
        doc = tmp / "documentation"
        doc.mkdir()
        (doc / "build.txt").write_text(
            f"native controller FMU {model} (fobiped_fmu native: the kernels "
            f"{', '.join(f'{c.instance} = {c.itf.kernel} ({c.fmu})' for c in children)} composed by "
            f"{KERNEL} + FMI 2.0 shell)\n"
            f"compiler: {cc} ({toolchain.compiler_version(cc)})\n"
            f"flags: {' '.join(FMU_FLAGS)} {' '.join(toolchain.LIBS)}\n"
            f"command (from the FMU's root): {' '.join(cmd)}\n"
            f"platform: {plat} ({platform.machine()})\n"
            f"sources: {' '.join(c_names)}\n"
            f"headers: {' '.join(p.name for p in hdrs)}\n"
            f"compiler warnings: {warnings.strip() or 'none'}\n", encoding="utf-8")
        md = model_description(itf, guid, c_names)
        md = md.replace(b'generationTool="fobiped_fmu native (C99 kernel + FMI 2.0 shell)"',
                        b'generationTool="fobiped_fmu native (C99 controller stack + FMI 2.0 shell)"')
        fd, part = tempfile.mkstemp(prefix=f".{model}.", suffix=".fmu.part", dir=dest)
        os.close(fd)
        try:
            with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
                zf.writestr("modelDescription.xml", md)
                for p in sorted(tmp.rglob("*")):
                    if p.is_file():
                        zf.write(p, p.relative_to(tmp).as_posix())
            target = dest / f"{model}.fmu"
            os.replace(part, target)
        finally:
            if os.path.exists(part):
                os.unlink(part)
    return target


__all__ = ["build_native_controller", "controller_interface", "stack_table", "table_c", "stack_sources",
           "KERNEL"]
