"""Build the native (C99) FMI 2.0 co-simulation FMUs: the same variables as the pythonfmu FMUs.

    build_native(model_identifier, dest_dir=None) -> Path          <dest>/<Model>.fmu
    build_all_native(dest=None, names=None, echo=None) -> list[NativeReport]
    buildable_models() -> list[str]                                models whose C kernel exists
    default_native_dir() -> Path                                   fmus/native/ (beside the pythonfmu FMUs)

An FMU is made of the kernel (``c/kernels/<kernel>.c`` + its ``fob-deps`` + ``common/fob_common.c``),
the one FMI 2.0 shell (``c/fmi2/fob_fmi2.c``) and a generated ``model.c``: the variable table
(value reference -> type, causality, variability, where it lives in the kernel's flat arrays, start
value), the kernel and robot symbols and the GUID. Everything comes from
:func:`fobiped_fmu.native.modeldesc.interface`, i.e. the pythonfmu FMU's own variable registration
(fmi.base), so both kinds declare the same variables; ``modelDescription.xml`` is that FMU's
description (pythonfmu's ``to_xml`` plus fmi.description's units and ModelStructure) with the
native CoSimulation element (needsExecutionTool = false, the capabilities, ``<SourceFiles>``) and
its own GUID (a UUID derived from the sources and the table, so the same sources give the same GUID).
The plants (kernels with a fob_me.h extension, modeldesc.me_interface) are FMI 2.0 Model Exchange
FMUs as well: a <ModelExchange> element beside <CoSimulation> (same modelIdentifier and binary),
numberOfEventIndicators, the state derivatives der(q[i]), der(p[i]) as local variables after every
CS variable (new value references) and ModelStructure/Derivatives (docs/model-exchange.md).

The FMU holds ``sources/`` (every C file and header it was compiled from, flat, listed in
``<SourceFiles>``: fmpy's ``build_platform_binary`` and other tools rebuild it),
``binaries/<platform>/<Model>.so`` (``cc -std=c99 -O2 -fPIC -shared -fvisibility=hidden``, no
Python anywhere) and ``documentation/build.txt`` (compiler, version, flags, command).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import platform
import re
import shutil
import sys
import tempfile
import time
import uuid
import zipfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable
from xml.etree.ElementTree import Element, SubElement, indent, tostring

from fobiped_fmu.fmi.table import FMU_NAMES
from fobiped_fmu.resources import default_fmu_dir
from fobiped_fmu.native import toolchain
from fobiped_fmu.native.modeldesc import Interface, interface, me_interface, starts_interface, variable_ranges
from fobiped_fmu.native.toolchain import C_DIR, MissingKernelError, NativeBuildError

SHELL = "fmi2/fob_fmi2.c"
SHELL_HEADERS = ("fmi2/fob_model.h", "fmi2/fmi2Functions.h", "fmi2/fmi2FunctionTypes.h", "fmi2/fmi2TypesPlatform.h")
FMU_FLAGS = toolchain.BASE_FLAGS + ("-fvisibility=hidden",) + toolchain.WARN_FLAGS
#: the CoSimulation capabilities of every native FMU
CS_OPTIONS = {
    "needsExecutionTool": "false",
    "canHandleVariableCommunicationStepSize": "true",
    "canInterpolateInputs": "false",
    "maxOutputDerivativeOrder": "0",
    "canRunAsynchronuously": "false",
    "canBeInstantiatedOnlyOncePerProcess": "false",
    "canNotUseMemoryManagementFunctions": "true",
    "canGetAndSetFMUstate": "true",
    "canSerializeFMUstate": "true",
    "providesDirectionalDerivative": "false",
}
#: the ModelExchange capabilities of the native FMUs that have one (the plants, fob_me.h);
#: fmi2CompletedIntegratorStep is needed: it asks for an event when a body point is under the ground
ME_OPTIONS = {
    "needsExecutionTool": "false",
    "completedIntegratorStepNotNeeded": "false",
    "canBeInstantiatedOnlyOncePerProcess": "false",
    "canNotUseMemoryManagementFunctions": "true",
    "canGetAndSetFMUstate": "true",
    "canSerializeFMUstate": "true",
    "providesDirectionalDerivative": "false",
}
#: DefaultExperiment tolerance of an FMU with Model Exchange (the pythonfmu3 ME plant declares 1e-6;
#: fmpy's CVode takes it as rtol, a co-simulation master may ignore it)
ME_TOLERANCE = "1e-06"
_T = {"Real": "FOB_T_REAL", "Integer": "FOB_T_INTEGER", "Boolean": "FOB_T_BOOLEAN", "String": "FOB_T_STRING"}
_C = {"input": "FOB_C_INPUT", "output": "FOB_C_OUTPUT", "parameter": "FOB_C_PARAMETER", "local": "FOB_C_LOCAL"}
_V = {"continuous": "FOB_V_CONTINUOUS", "discrete": "FOB_V_DISCRETE", "fixed": "FOB_V_FIXED", "tunable": "FOB_V_TUNABLE"}
_S = {"preal": "FOB_S_PREAL", "pint": "FOB_S_PINT", "pstr": "FOB_S_PSTR", "ureal": "FOB_S_UREAL",
      "uint": "FOB_S_UINT", "yreal": "FOB_S_YREAL", "yint": "FOB_S_YINT", "der": "FOB_S_DER"}


@dataclasses.dataclass
class NativeReport:
    name: str
    path: Path | None
    seconds: float = 0.0
    problems: list[str] = dataclasses.field(default_factory=list)
    skipped: str = ""   # why it was not built (no kernel yet)
    built: bool = True  # False when skipped as up to date (build_all_native(only_stale=True))


def default_native_dir() -> Path:
    """``fmus/native/`` beside the pythonfmu FMUs (same model identifiers)."""
    return default_fmu_dir() / "native"


def platform_dir() -> tuple[str, str]:
    """(binaries/ folder, library suffix) of this platform, as FMI 2.0 names them."""
    bits = "64" if sys.maxsize > 2 ** 32 else "32"
    if sys.platform.startswith("linux"):
        return f"linux{bits}", ".so"
    if sys.platform == "darwin":
        return f"darwin{bits}", ".dylib"
    if sys.platform.startswith("win"):
        return f"win{bits}", ".dll"
    raise NativeBuildError(f"native FMUs: unsupported platform {sys.platform}")


# -- the generated table -------------------------------------------------------------------------
def c_double(x: float) -> str:
    x = float(x)
    if math.isnan(x):
        return "NAN"
    if math.isinf(x):
        return "HUGE_VAL" if x > 0 else "(-HUGE_VAL)"
    r = repr(x)
    return r if any(ch in r for ch in ".en") else r + ".0"


def c_string(s: str) -> str:
    out = []
    for b in s.encode("utf-8"):
        ch = chr(b)
        if ch in '"\\?':
            out.append("\\" + ch)
        elif 32 <= b < 127:
            out.append(ch)
        else:
            out.append(f"\\{b:03o}")
    return '"' + "".join(out) + '"'


def robot_symbol(itf: Interface, sources: list[Path]) -> str | None:
    """``fob_robot_<robot>`` when the kernel is compiled with the robot's generated model."""
    rels = {p.relative_to(C_DIR).as_posix() for p in sources}
    return f"fob_robot_{itf.robot}" if f"generated/{itf.robot}.c" in rels else None


def range_c(rng) -> str:
    """The range fields of a fob_var row (fob_model.h): ranged, lo, hi, lo_open, hi_open, text, why."""
    if rng is None:
        return ", 0, 0.0, 0.0, 0, 0, NULL, NULL"
    return (f", 1, {c_double(rng.lo)}, {c_double(rng.hi)}, {int(bool(rng.lo_open))}, {int(bool(rng.hi_open))}, "
            f"{c_string(rng.text())}, {c_string(rng.why or '')}")


def model_c(itf: Interface, guid: str, robot_sym: str | None, init_step: float) -> str:
    """The FMU's model.c (see fob_model.h)."""
    rows = []
    ranges = variable_ranges(itf)
    for v in itf.variables:
        if v.kind == "Real":
            sr, si, ss = c_double(v.start), "0", "NULL"
        elif v.kind == "String":
            sr, si, ss = "0.0", "0", c_string(str(v.start))
        else:
            sr, si, ss = "0.0", str(int(v.start)), "NULL"
        rows.append(f"    {{{c_string(v.name)}, {_T[v.kind]}, {_C[v.causality]}, {_V[v.variability]}, "
                    f"{_S[v.store]}, {v.index}, {sr}, {si}, {ss}{range_c(ranges.get(v.name))}}}, /* vr {v.vr} */")
    me = me_interface(itf)   # Model Exchange: der(x) after the CS variables, the kernel's extension
    for v in (me.derivatives if me else ()):
        rows.append(f"    {{{c_string(v.name)}, {_T[v.kind]}, {_C[v.causality]}, {_V[v.variability]}, "
                    f"{_S[v.store]}, {v.index}, 0.0, 0, NULL{range_c(None)}}}, /* vr {v.vr} */")
    me_decl = f"extern const fob_me_kernel {me.kernel_symbol};\n" if me else ""
    me_init = f"&{me.kernel_symbol}, {len(me.states)}, {me.n_event_indicators}," if me else "NULL, 0, 0,"
    c = itf.counts
    fallen = next((v.index for v in itf.variables if v.name == "fallen" and v.store == "yint"), -1)
    robot_decl = f"extern const struct fob_robot {robot_sym};\n" if robot_sym else ""
    return f"""/* model.c of the native FMU {itf.model}: generated by fobiped_fmu.native.build from the
 * pythonfmu FMU's variable table (fobiped_fmu.native.modeldesc). Do not edit. */
#include <math.h>
#include <stddef.h>

#include "fob_model.h"

extern const fob_kernel fob_kernel_{itf.kernel};
{me_decl}{robot_decl}
static const fob_var VARS[{max(len(rows), 1)}] = {{
{chr(10).join(rows)}
}};

const fob_model fob_model_this = {{
    {c_string(itf.model)}, {c_string(guid)}, &fob_kernel_{itf.kernel}, {('&' + robot_sym) if robot_sym else 'NULL'},
    {len(rows)}, VARS,
    {c['preal']}, {c['pint']}, {c['pstr']}, {c['ureal']}, {c['uint']}, {c['yreal']}, {c['yint']},
    {fallen}, {c_double(init_step)},
    {me_init}
}};
"""


# -- the model description -----------------------------------------------------------------------
def model_description(itf: Interface, guid: str, source_files: list[str]) -> bytes:
    """The pythonfmu FMU's description (same variables, structure, experiment) as a native FMU."""
    root = itf.slave.to_xml()
    root.set("guid", guid)
    root.set("generationTool", "fobiped_fmu native (C99 kernel + FMI 2.0 shell)")
    root.set("generationDateAndTime", datetime.now(timezone.utc).isoformat(timespec="seconds"))
    cs = root.find("CoSimulation")
    for k in list(cs.attrib):
        del cs.attrib[k]
    cs.set("modelIdentifier", itf.model)
    for k, v in CS_OPTIONS.items():
        cs.set(k, v)
    for child in list(cs):
        cs.remove(child)
    files = SubElement(cs, "SourceFiles")
    for name in source_files:
        SubElement(files, "File", attrib={"name": name})
    me = me_interface(itf)
    if me is not None:
        _add_model_exchange(root, itf, me, source_files)
    indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="utf-8") + b"\n"


def _add_model_exchange(root: Element, itf: Interface, me, source_files: list[str]) -> None:
    """The <ModelExchange> element (before <CoSimulation>, same modelIdentifier and binary),
    numberOfEventIndicators, the der(x) variables after the CS ones, ModelStructure/Derivatives and
    their InitialUnknowns (FMI 2.0: derivatives with initial="calculated" are initial unknowns)."""
    root.set("numberOfEventIndicators", str(me.n_event_indicators))
    de = root.find("DefaultExperiment")
    if de is not None and de.get("tolerance") is None:
        de.set("tolerance", ME_TOLERANCE)   # the importer's solver tolerance, as the pythonfmu3 ME plant's
    me_el = Element("ModelExchange", attrib={"modelIdentifier": itf.model, **ME_OPTIONS})
    files = SubElement(me_el, "SourceFiles")
    for name in source_files:
        SubElement(files, "File", attrib={"name": name})
    root.insert(list(root).index(root.find("CoSimulation")), me_el)
    mv = root.find("ModelVariables")
    index = {sv.get("name"): i + 1 for i, sv in enumerate(mv.findall("ScalarVariable"))}
    n_cs = len(index)
    for k, (x, d) in enumerate(zip(me.states, me.derivatives)):
        sv = SubElement(mv, "ScalarVariable", attrib={
            "name": d.name, "valueReference": str(d.vr), "description": d.description, "causality": "local",
            "variability": "continuous", "initial": "calculated"})
        SubElement(sv, "Real", attrib={"derivative": str(index[x.name]), "unit": d.unit})
    der_index = [n_cs + k + 1 for k in range(len(me.derivatives))]
    ms = root.find("ModelStructure")
    if ms is None:
        ms = SubElement(root, "ModelStructure")
    der_el = Element("Derivatives")
    for i in der_index:
        SubElement(der_el, "Unknown", attrib={"index": str(i)})
    outputs = ms.find("Outputs")
    ms.insert(list(ms).index(outputs) + 1 if outputs is not None else 0, der_el)
    init = ms.find("InitialUnknowns")
    if init is None:
        init = SubElement(ms, "InitialUnknowns")
    for i in der_index:
        SubElement(init, "Unknown", attrib={"index": str(i)})


# -- building ------------------------------------------------------------------------------------
def fmu_sources(itf: Interface) -> tuple[list[Path], list[Path]]:
    """(C files, headers) of the FMU, paths under c/. MissingKernelError when the kernel or one of
    its dependencies is missing."""
    cfiles = toolchain.kernel_sources(itf.kernel, itf.robot) + [C_DIR / SHELL]
    hdrs = toolchain.headers() + [C_DIR / h for h in SHELL_HEADERS]
    names = [p.name for p in cfiles + hdrs] + ["model.c"]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise NativeBuildError(f"{itf.model}: source files {dup} share a name (sources/ is flat)")
    return cfiles, hdrs


def _guid(itf: Interface, files: list[Path], table: str) -> str:
    h = hashlib.sha256(table.encode())
    for p in files:
        h.update(p.name.encode() + b"\0" + p.read_bytes())
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"fobiped_fmu:native:{itf.model}:{h.hexdigest()}")) + "}"


def build_native(model_identifier: str, dest_dir: Path | str | None = None, starts: dict | None = None) -> Path:
    """Build the native FMU ``model_identifier`` into ``dest_dir`` (default fmus/native/); returns the
    .fmu path. NoCompilerError (one line) without a C compiler, MissingKernelError without a kernel,
    NativeBuildError with the compiler's output when compiling fails.

    starts: {input or parameter name: value} baked into the variable table (the FMU's internal
    values before anything is set) and the description (modeldesc.starts_interface;
    fobiped_fmu.fmi.starts writes FMU copies with a scenario's start values)."""
    cc = toolchain.find_compiler()
    itf = starts_interface(model_identifier, starts) if starts else interface(model_identifier)
    cfiles, hdrs = fmu_sources(itf)
    init_step = float(getattr(type(itf.slave), "INIT_STEP", 1e-3))
    rsym = robot_symbol(itf, cfiles)
    table = model_c(itf, "{GUID}", rsym, init_step)
    guid = _guid(itf, cfiles + hdrs, table)
    mc = model_c(itf, guid, rsym, init_step)
    plat, suffix = platform_dir()
    dest = Path(dest_dir) if dest_dir is not None else default_native_dir()
    dest.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"fobiped_native_{model_identifier}_") as tmp:
        tmp = Path(tmp)
        src = tmp / "sources"
        src.mkdir()
        for p in cfiles + hdrs:
            shutil.copyfile(p, src / p.name)
        (src / "model.c").write_text(mc, encoding="utf-8")
        c_names = [p.name for p in cfiles] + ["model.c"]
        lib = tmp / "binaries" / plat / f"{model_identifier}{suffix}"
        warnings = toolchain.compile_shared([src / n for n in c_names], lib, FMU_FLAGS, include_dirs=[src], cc=cc)
        cmd = toolchain.compile_command(cc, [Path("sources") / n for n in c_names],
                                        Path("binaries") / plat / lib.name, FMU_FLAGS, [Path("sources")])
        doc = tmp / "documentation"
        doc.mkdir()
        (doc / "build.txt").write_text(
            f"native FMU {model_identifier} (fobiped_fmu native: C99 kernel {itf.kernel} + FMI 2.0 shell)\n"
            f"compiler: {cc} ({toolchain.compiler_version(cc)})\n"
            f"flags: {' '.join(FMU_FLAGS)} {' '.join(toolchain.LIBS)}\n"
            f"command (from the FMU's root): {' '.join(cmd)}\n"
            f"platform: {plat} ({platform.machine()})\n"
            f"sources: {' '.join(c_names)}\n"
            f"headers: {' '.join(p.name for p in hdrs)}\n"
            f"compiler warnings: {warnings.strip() or 'none'}\n", encoding="utf-8")
        md = model_description(itf, guid, c_names)
        fd, part = tempfile.mkstemp(prefix=f".{model_identifier}.", suffix=".fmu.part", dir=dest)
        os.close(fd)
        try:
            with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
                zf.writestr("modelDescription.xml", md)
                for p in sorted(tmp.rglob("*")):
                    if p.is_file():
                        zf.write(p, p.relative_to(tmp).as_posix())
            target = dest / f"{model_identifier}.fmu"
            os.replace(part, target)
        finally:
            if os.path.exists(part):
                os.unlink(part)
    return target


# -- staleness -----------------------------------------------------------------------------------
_DATE_RE = re.compile(rb'\s+generationDateAndTime="[^"]*"')


def expected_guid(model_identifier: str) -> str:
    """The GUID :func:`build_native` gives ``model_identifier`` from the current C sources and
    variable table (MissingKernelError without a kernel)."""
    itf = interface(model_identifier)
    cfiles, hdrs = fmu_sources(itf)
    init_step = float(getattr(type(itf.slave), "INIT_STEP", 1e-3))
    return _guid(itf, cfiles + hdrs, model_c(itf, "{GUID}", robot_symbol(itf, cfiles), init_step))


def native_staleness(model_identifier: str, dest_dir: Path | str | None = None) -> str | None:
    """Why the native FMU ``model_identifier`` in ``dest_dir`` (default fmus/native/) must be
    (re)built, or None when it is up to date: missing or unreadable, no binary of this platform,
    built with other flags (documentation/build.txt), another GUID (a C source, header or the
    variable table changed) or another model description (its writer changed; the generation date
    aside). MissingKernelError when the model has no kernel."""
    guid = expected_guid(model_identifier)
    path = Path(dest_dir if dest_dir is not None else default_native_dir()) / f"{model_identifier}.fmu"
    if not path.is_file():
        return "missing"
    plat, suffix = platform_dir()
    try:
        with zipfile.ZipFile(path) as zf:
            md = zf.read("modelDescription.xml")
            names = set(zf.namelist())
            build_txt = zf.read("documentation/build.txt").decode("utf-8", "replace")
    except (OSError, KeyError, zipfile.BadZipFile) as exc:
        return f"unreadable ({type(exc).__name__}: {exc})"
    if f"binaries/{plat}/{model_identifier}{suffix}" not in names:
        return f"no binary for {plat}"
    flags = f"flags: {' '.join(FMU_FLAGS)} {' '.join(toolchain.LIBS)}"
    if flags not in build_txt.splitlines():
        return "built with other compiler flags"
    m = re.search(rb'guid="([^"]*)"', md)
    if m is None or m.group(1).decode() != guid:
        return "built from other sources (GUID differs)"
    itf = interface(model_identifier)
    c_names = [p.name for p in fmu_sources(itf)[0]] + ["model.c"]
    if _DATE_RE.sub(b"", md) != _DATE_RE.sub(b"", model_description(itf, guid, c_names)):
        return "another model description"
    return None


def stale_native(dest: Path | str | None = None, names: Iterable[str] | None = None) -> list[str]:
    """The model identifiers (of ``names``, default every one with a kernel) whose native FMU in
    ``dest`` (default fmus/native/) is missing or stale (:func:`native_staleness`)."""
    return [n for n in buildable_models(names) if native_staleness(n, dest) is not None]


def buildable_models(names: Iterable[str] | None = None) -> list[str]:
    """The model identifiers (of ``names``, default all) whose C kernel file exists."""
    out = []
    for n in (list(names) if names else list(FMU_NAMES)):
        if toolchain.kernel_file(interface(n).kernel).is_file():
            out.append(n)
    return out


def validate_native(path: Path | str) -> list[str]:
    """fmpy's validation of a native FMU (empty when fmpy is not installed)."""
    try:
        from fmpy.validation import validate_fmu
    except ImportError:
        return []
    return list(validate_fmu(str(path)))


def build_all_native(dest: Path | str | None = None, names: Iterable[str] | None = None, echo=None,
                     check: bool = True, only_stale: bool = False) -> list[NativeReport]:
    """Build every model identifier (or ``names``) whose kernel exists into ``dest`` (default
    fmus/native/); the others are skipped with a one-line reason. ``echo``: called with one line per
    FMU. check: fmpy's validation of each built FMU (problems in the report). only_stale: an FMU
    that is up to date (:func:`native_staleness` None) is kept (``built`` False, still validated
    with check). NoCompilerError (before anything is built) when there is no C compiler."""
    toolchain.find_compiler()
    dest = Path(dest) if dest is not None else default_native_dir()
    reports = []
    for name in (list(names) if names else list(FMU_NAMES)):
        t0 = time.perf_counter()
        try:
            if only_stale and native_staleness(name, dest) is None:
                path = dest / f"{name}.fmu"
                r = NativeReport(name, path, 0.0, built=False)
            else:
                path = build_native(name, dest)
                r = NativeReport(name, path, time.perf_counter() - t0)
            if check:
                r.problems = validate_native(path)
        except MissingKernelError as exc:
            r = NativeReport(name, None, 0.0, skipped=str(exc))
        except NativeBuildError as exc:
            r = NativeReport(name, None, time.perf_counter() - t0, problems=[str(exc)])
        reports.append(r)
        if echo is not None:
            if r.skipped:
                echo(f"{name:26s} native skipped: {r.skipped}")
            else:
                state = ("PROBLEMS: " + "; ".join(r.problems)) if r.problems else ("valid" if check else "not validated")
                done = f"built in {r.seconds:.2f} s" if r.built else "up to date"
                echo(f"{name:26s} native {done}; {state}")
    return reports


__all__ = ["build_native", "build_all_native", "buildable_models", "default_native_dir", "NativeReport",
           "model_c", "model_description", "validate_native", "FMU_FLAGS", "CS_OPTIONS", "ME_OPTIONS",
           "expected_guid", "native_staleness", "stale_native"]
