"""FMU copies with other start values, both kinds, inside the FMU as well as in its description.

    with_starts(fmu, out, {"q[1]": 0.218, "Kp": 4.0})     # -> out (validated)
    read_starts(fmu) -> {name: start}                     # the description's start values

A host that sets nothing during Initialization Mode runs an FMU on its *internal* values, so a copy
whose model description alone says other start values would lie. Hence:

* pythonfmu kind: the copy carries ``resources/starts.json`` ({variable name: value}), which
  :class:`fobiped_fmu.fmi.base.CoreSlave` reads at instantiation and registers as the variables'
  values (``CoreSlave.starts`` updated with it); its modelDescription.xml says the same values
  (Real round-trip exact, Integer, Boolean ``true``/``false``).
* native kind: the FMU is rebuilt with the values baked into its variable table
  (:func:`fobiped_fmu.native.build.build_native` ``starts=``; the description comes from the same
  table). Needs the C compiler the native kind needs anyway.

Only inputs and parameters take a start value here (an output is computed in Initialization Mode);
a name the FMU does not have, or an output, is refused naming it. The copy is validated
(fmi.build.validate: fmpy's validation, the binary, the capabilities) before it replaces ``out``.
"""

from __future__ import annotations

import json
import math
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from fobiped_fmu.errors import ParameterError
from fobiped_fmu.fmi.base import STARTS_FILE
from fobiped_fmu.files import atomic_copy

_TYPES = ("Real", "Integer", "Boolean", "String")


def fmu_kind(fmu: str | Path) -> str:
    """"native" for a fobiped native FMU (its generationTool), else "python" (pythonfmu)."""
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    return "native" if (root.get("generationTool") or "").startswith("fobiped_fmu native") else "python"


def _variables(root: ET.Element) -> dict[str, tuple[ET.Element, ET.Element]]:
    out = {}
    for sv in root.find("ModelVariables").findall("ScalarVariable"):
        typ = next((c for c in sv if c.tag in _TYPES), None)
        out[sv.get("name")] = (sv, typ)
    return out


def _typed(typ: str, name: str, value):
    """``value`` as the Python value of FMI type ``typ`` (ParameterError naming a bad one)."""
    try:
        if typ == "Real":
            v = float(value)
            if not math.isfinite(v):
                raise ValueError("not finite")
            return v
        if typ == "Integer":
            if isinstance(value, float) and not value.is_integer():
                raise ValueError("not integral")
            return int(value)
        if typ == "Boolean":
            if isinstance(value, str):
                if value.lower() not in ("true", "false", "0", "1"):
                    raise ValueError("not a Boolean")
                return value.lower() in ("true", "1")
            return bool(value)
        return str(value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"start value {name} = {value!r} is not a {typ} ({exc})") from None


def _text(typ: str, value) -> str:
    if typ == "Real":
        return repr(float(value))
    if typ == "Integer":
        return str(int(value))
    if typ == "Boolean":
        return "true" if value else "false"
    return str(value)


def checked_starts(root: ET.Element, starts: dict, label: str) -> dict:
    """``starts`` typed by the variables of the description ``root``; ParameterError naming every
    unknown name and every output."""
    variables = _variables(root)
    bad = []
    out = {}
    for name, value in starts.items():
        if name not in variables:
            bad.append(f"{name} (no such variable)")
            continue
        sv, typ = variables[name]
        if sv.get("causality") not in ("input", "parameter"):
            bad.append(f"{name} (causality {sv.get('causality')}: only inputs and parameters take a start value)")
            continue
        out[name] = _typed(typ.tag, name, value)
    if bad:
        raise ParameterError(f"{label}: start values refused: " + "; ".join(bad))
    return out


def read_starts(fmu: str | Path) -> dict:
    """{variable name: start value} of every variable of the FMU's description that declares one."""
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    out = {}
    for name, (sv, typ) in _variables(root).items():
        if typ is not None and typ.get("start") is not None:
            s = typ.get("start")
            out[name] = (float(s) if typ.tag == "Real" else int(s) if typ.tag == "Integer"
                         else s == "true" if typ.tag == "Boolean" else s)
    return out


def with_starts(fmu: str | Path, out: str | Path, starts: dict, kind: str | None = None) -> Path:
    """Write a copy of ``fmu`` at ``out`` whose inputs/parameters named in ``starts`` start at those
    values, inside the FMU and in its description (module docstring); returns ``out``. ``kind``:
    "python" | "native" (default: read from the FMU). BuildError when the copy does not validate."""
    from fobiped_fmu.fmi.build import BuildError, validate

    fmu, out = Path(fmu), Path(out)
    kind = kind or fmu_kind(fmu)
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    model = root.find("CoSimulation").get("modelIdentifier")
    typed = checked_starts(root, starts, f"{model} ({fmu.name})")
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"fobiped_starts_{model}_") as tmp:
        if kind == "native":
            from fobiped_fmu.native.build import build_native
            built = build_native(model, tmp, starts=typed)
        else:
            built = Path(tmp) / f"{model}.fmu"
            _python_copy(fmu, built, root, typed)
        problems = validate(built, kind)
        if problems:
            raise BuildError(f"{model} with start values: " + "; ".join(problems))
        atomic_copy(built, out)
    return out


def _python_copy(fmu: Path, dest: Path, root: ET.Element, starts: dict) -> None:
    variables = _variables(root)
    for name, value in starts.items():
        _sv, typ = variables[name]
        typ.set("start", _text(typ.tag, value))
    ET.indent(root, space="  ")
    md = b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"
    arc = f"resources/{STARTS_FILE}"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as z:
        merged = dict(starts)
        if arc in src.namelist():   # a copy of a copy: the new values on top of the old ones
            merged = {**json.loads(src.read(arc)), **starts}
        for info in src.infolist():
            if info.filename in ("modelDescription.xml", arc):
                continue
            z.writestr(info, src.read(info.filename))
        z.writestr("modelDescription.xml", md)
        z.writestr(arc, json.dumps(merged, indent=1, sort_keys=True) + "\n")


__all__ = ["with_starts", "read_starts", "checked_starts", "fmu_kind"]
