"""The pythonfmu scripts ``fmus/<Name>.py``, generated from the catalogue (fobiped_fmu.blocks.catalogue).

pythonfmu builds an FMU from a script holding one class named as the model identifier; every
script here is the same few lines around the catalogue's data (model identifier, description,
interface), so there is one template per interface and nothing to keep in step by hand:

    script_text(name) -> str        the script of FMU ``name``
    write_scripts(folder) -> [Path]  (re)write every script (``python3 scripts/write_fmu_scripts.py``)
    stale_scripts(folder) -> [name]  scripts that differ from the catalogue (tests/fmi/test_fmus.py)
"""

from __future__ import annotations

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
'''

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


def script_text(name: str) -> str:
    """The pythonfmu script of the FMU with model identifier ``name``."""
    _, robot, interface = fmu_spec(name)
    template = _CS if interface == "cs" else _ME
    return HEADER + template.format(name=name, description=fmu_description(name), robot=robot)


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


__all__ = ["script_text", "write_scripts", "stale_scripts", "HEADER"]
