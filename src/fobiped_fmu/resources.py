"""Where the package's data lives: scenarios, studies, FMU scripts, and the default FMU folder.

    scenarios_dir() -> Path      $FOBIPED_SCENARIOS, else the shipped scenarios
    studies_dir() -> Path        $FOBIPED_STUDIES, else the shipped studies
    fmu_scripts_dir() -> Path    the pythonfmu scripts fmus/<Name>.py the FMUs are built from
    default_fmu_dir() -> Path    $FOBIPED_FMU_DIR, else fmus/ of a source checkout, else a user cache
    in_checkout() -> bool        whether the package runs from a source checkout (src/ layout)

The repository keeps ``scenarios/``, ``fmus/`` and ``studies/`` at its top level; setup.py ships
them in the wheel as the data subpackages ``fobiped_fmu._data.<folder>``, found here with
importlib.resources. In a source checkout (an editable install, or ``src`` on ``sys.path``) the
data subpackage is not a folder of ``src/fobiped_fmu/_data`` and the checkout's own top-level
folder is used. Nothing else in the package locates data files.

The FMUs are built next to their scripts in a checkout (``fmus/*.fmu``, as before); an installed
package (site-packages, perhaps read-only) builds them into the user cache folder
(platformdirs' user_cache_dir, i.e. ``$XDG_CACHE_HOME/fobiped_fmu/fmus`` or ``~/.cache/...`` on
Linux), or wherever ``--dest`` / ``fmu_dir`` / ``$FOBIPED_FMU_DIR`` says.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent          # .../fobiped_fmu
_CHECKOUT = PACKAGE_DIR.parents[1]                     # the repository, when PACKAGE_DIR is src/fobiped_fmu


def in_checkout() -> bool:
    """True when this package is ``src/fobiped_fmu`` of a source checkout (with ``fmus/`` beside src/)."""
    return PACKAGE_DIR.parent.name == "src" and (_CHECKOUT / "fmus").is_dir()


def data_dir(folder: str) -> Path:
    """The shipped data folder ``folder`` ("scenarios", "fmus", "studies"): the package data of
    ``fobiped_fmu._data`` in an installed wheel, else the checkout's top-level folder. The path may
    not exist (e.g. no studies shipped)."""
    shipped = Path(str(files("fobiped_fmu._data") / folder))
    if shipped.is_dir() or not in_checkout():
        return shipped
    return _CHECKOUT / folder


def scenarios_dir() -> Path:
    """$FOBIPED_SCENARIOS, else the shipped scenarios folder."""
    env = os.environ.get("FOBIPED_SCENARIOS")
    return Path(env) if env else data_dir("scenarios")


def studies_dir() -> Path:
    """$FOBIPED_STUDIES, else the shipped studies folder."""
    env = os.environ.get("FOBIPED_STUDIES")
    return Path(env) if env else data_dir("studies")


def fmu_scripts_dir() -> Path:
    """The folder of the pythonfmu scripts ``<Name>.py`` (FMI 2.0 and FMI 3.0 alike)."""
    return data_dir("fmus")


def user_cache_dir() -> Path:
    """The per-user cache folder for FMUs built by an installed package."""
    try:
        from platformdirs import user_cache_dir as _ucd
        return Path(_ucd("fobiped_fmu")) / "fmus"
    except ImportError:  # platformdirs is a dependency; this is the same XDG rule
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        return Path(base) / "fobiped_fmu" / "fmus"


def default_fmu_dir() -> Path:
    """$FOBIPED_FMU_DIR, else ``fmus/`` of a source checkout, else :func:`user_cache_dir`."""
    env = os.environ.get("FOBIPED_FMU_DIR")
    if env:
        return Path(env)
    return _CHECKOUT / "fmus" if in_checkout() else user_cache_dir()


__all__ = ["scenarios_dir", "studies_dir", "fmu_scripts_dir", "default_fmu_dir", "user_cache_dir",
           "data_dir", "in_checkout", "is_path", "named_file"]


def is_path(text: str) -> bool:
    """Whether ``text`` names a TOML file by its path (it ends in ``.toml`` or holds a path separator)
    rather than by a name in the shipped folder: ``two_link_fractional`` is a name, whatever the
    working folder holds; ``./two_link_fractional`` and ``mine.toml`` are paths."""
    return text.endswith(".toml") or os.sep in text or bool(os.altsep and os.altsep in text)


def named_file(text: str, folder: Path, available, what: str, error: type) -> Path:
    """The TOML file ``text`` names: a name (see :func:`is_path`) is ``<folder>/<text>.toml`` and
    nothing else (a same-named file or folder in the working folder is not looked at, so a results
    folder named like its scenario never shadows it); a path is that file, else (a bare ``x.toml``)
    ``<folder>/x.toml``. ``error`` names the folder and what ``available()`` lists there when
    neither exists (scenarios and studies alike)."""
    path = Path(text)
    if is_path(text):
        if path.exists() or path.is_symlink():
            return path
        cand = folder / text
        if os.sep not in text and not (os.altsep and os.altsep in text) and cand.exists():
            return cand
        raise error(f"no {what} {text!r}: no such file, and not in {folder} "
                    f"(available: {', '.join(available()) or 'none'})")
    cand = folder / f"{text}.toml"
    if not cand.exists():
        here = f"; for the {'folder' if path.is_dir() else 'file'} {text!r} here write ./{text}" \
            if path.exists() else ""
        raise error(f"no {what} {text!r} in {folder} (available: {', '.join(available()) or 'none'}){here}")
    return cand
