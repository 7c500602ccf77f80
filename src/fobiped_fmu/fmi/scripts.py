"""The pythonfmu scripts ``fmus/<Name>.py``, generated from the catalogue (fobiped_fmu.blocks.catalogue).

pythonfmu builds an FMU from a script holding one class named as the model identifier; every
script here is the same few lines around the catalogue's data (model identifier, description,
interface), so there is one template per interface and nothing to keep in step by hand:

    script_text(name) -> str        the script of FMU ``name``
    write_scripts(folder) -> [Path]  (re)write every script (``python3 scripts/write_fmu_scripts.py``)
    stale_scripts(folder) -> [name]  scripts that differ from the catalogue (tests/fmi/test_fmus.py)

Start values: a co-simulation FMU's inputs start at the values its sources have at t0 in the
robot's default loop (the blocks built with their defaults), so a host that propagates nothing
starts where our master does. The fmi layer cannot compute them (the loop is above it):
``scripts/write_fmu_scripts.py`` computes them (fobiped_fmu.loop.starts.default_starts) into the
data file :data:`DEFAULT_STARTS` (``fmi/default_starts.json``, committed; tests/loop/test_starts.py
checks it is current), and each script carries its FMU's entry as ``starts`` (CoreSlave.starts).
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

from fobiped_fmu.blocks.catalogue import all_fmus, fmu_description, fmu_spec

_CS = '''"""FMU {name}: {description}"""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class {name}(base.CoreSlave):
    """{description}"""

    factory = factory_for("{name}")
{starts}'''

_ME = '''"""FMU {name}: {description}"""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from pythonfmu3 import Fmi3SlaveBase, ModelExchange

from fobiped_fmu.fmi.fmi3.model import PlantModelExchange


class {name}(PlantModelExchange, Fmi3SlaveBase, ModelExchange):
    """{description}"""

    robot = "{robot}"
'''

HEADER = "# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit\n"


#: the default loop's t0 values of every FMU's inputs, {model identifier: {name: value}} (generated)
DEFAULT_STARTS = Path(__file__).with_name("default_starts.json")


@lru_cache(maxsize=1)
def default_starts() -> dict[str, dict]:
    """The contents of :data:`DEFAULT_STARTS` ({} when the file is missing)."""
    if not DEFAULT_STARTS.is_file():
        return {}
    return json.loads(DEFAULT_STARTS.read_text(encoding="utf-8"))


def write_default_starts(starts: dict[str, dict]) -> Path:
    """Write :data:`DEFAULT_STARTS` (sorted, one value a line); returns its path."""
    text = json.dumps(starts, indent=1, sort_keys=True) + "\n"
    if not DEFAULT_STARTS.is_file() or DEFAULT_STARTS.read_text(encoding="utf-8") != text:
        DEFAULT_STARTS.write_text(text, encoding="utf-8")
    default_starts.cache_clear()
    return DEFAULT_STARTS


def _starts_block(name: str) -> str:
    starts = default_starts().get(name)
    if not starts:
        return ""
    rows = "".join(f"        {k!r}: {v!r},\n" for k, v in starts.items())
    return ("    # the default loop's values at t0 (fmi/default_starts.json, scripts/write_fmu_scripts.py)\n"
            f"    starts = {{\n{rows}    }}\n")


def script_text(name: str) -> str:
    """The pythonfmu script of the FMU with model identifier ``name``."""
    _, robot, interface = fmu_spec(name)
    template = _CS if interface == "cs" else _ME
    return HEADER + template.format(name=name, description=fmu_description(name), robot=robot,
                                    starts=_starts_block(name) if interface == "cs" else "")


def write_scripts(folder: str | Path) -> list[Path]:
    """Write ``<folder>/<Name>.py`` for every FMU of the catalogue; returns the paths written."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, *_ in all_fmus():
        path = folder / f"{name}.py"
        text = script_text(name)
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")
        out.append(path)
    return out


def stale_scripts(folder: str | Path) -> list[str]:
    """Model identifiers whose script in ``folder`` is missing or differs from :func:`script_text`."""
    folder = Path(folder)
    return [name for name, *_ in all_fmus()
            if not (folder / f"{name}.py").exists()
            or (folder / f"{name}.py").read_text(encoding="utf-8") != script_text(name)]


__all__ = ["script_text", "write_scripts", "stale_scripts", "HEADER", "DEFAULT_STARTS", "default_starts",
           "write_default_starts"]
