"""Build the FMI 3.0 Model Exchange plants (pythonfmu3) from fmus/<name>.py and validate them.

    build_me_fmus(dest=None, names=None, only_stale=False, echo=None) -> list[BuildReport]
    build_me_fmu(name, dest=None) -> Path          validate_me(path) -> list[str]
    stale_me_fmus(dest=None, names=None) -> list[str]

Like fobiped_fmu.fmi.build (same BuildReport, BuildError, stamp file): each FMU bundles
src/fobiped_fmu in its resources, plus pythonfmu3 (the builder adds it), so it runs in a host
Python with numpy and scipy only. It holds no copy of pythonfmu 0.7.0: the wrapper's parameter
tables come from fobiped_fmu.fmi.params, which does not import it. The stamp hashes the script,
the bundled package and the pythonfmu3 version.

Validation: fmpy's validate_fmu, a binary for this platform, and the model description must
declare Model Exchange with FMU-state handling, 2n continuous states and the two event indicators.
In-process builds follow fobiped_fmu.fmi.build.build_in_clean_process (here for pythonfmu3).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

from fobiped_fmu.fmi.build import (BuildReport, build_with, hash_sources, known_names, is_stale, binary_problems,
                         build_and_validate, build_in_clean_process, require_builder_binaries)
from fobiped_fmu.fmi.fmi3 import ME_FMU_NAMES

#: options every Model Exchange plant declares (and validate_me checks)
ME_OPTIONS = {
    "canGetAndSetFMUState": True,
    "canSerializeFMUState": True,
    "canBeInstantiatedOnlyOncePerProcess": False,
    "needsCompletedIntegratorStep": False,
}
N_EVENT_INDICATORS = 2


def _names(names: Iterable[str] | None) -> list[str]:
    return known_names(names, ME_FMU_NAMES, "Model Exchange FMU")


def source_hash(name: str, scripts_dir: Path | None = None) -> str:
    import pythonfmu3

    return hash_sources(f"pythonfmu3 {pythonfmu3.__version__}\n", name, scripts_dir)


def stale_me_fmus(dest: Path | str | None = None, names: Iterable[str] | None = None,
                  scripts_dir: Path | None = None) -> list[str]:
    return is_stale(_names(names), dest, scripts_dir, source_hash)


def validate_me(path: Path | str) -> list[str]:
    """fmpy's validation plus the Model Exchange capabilities; returns the problems found."""
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    problems = list(validate_fmu(str(path))) or binary_problems(path)
    if problems:
        return problems
    md = read_model_description(str(path))
    me = md.modelExchange
    if not md.fmiVersion.startswith("3.") or me is None:
        return [f"not an FMI 3.0 Model Exchange FMU (fmiVersion {md.fmiVersion})"]
    for option, value in ME_OPTIONS.items():
        attr = option.replace("FMUState", "FMUstate")  # fmpy's spelling
        if bool(getattr(me, attr)) != value:
            problems.append(f"ModelExchange {option} is {getattr(me, attr)!r}, expected {value!r}")
    n = sum(1 for v in md.modelVariables if v.causality == "input" and v.name.startswith("d_ext["))
    if md.numberOfContinuousStates != 2 * n:
        problems.append(f"{md.numberOfContinuousStates} continuous states, expected {2 * n}")
    if md.numberOfEventIndicators != N_EVENT_INDICATORS:
        problems.append(f"{md.numberOfEventIndicators} event indicators, expected {N_EVENT_INDICATORS}")
    return problems


def build_me_fmu(name: str, dest: Path | str | None = None, scripts_dir: Path | None = None) -> Path:
    """Build one Model Exchange FMU from ``scripts_dir/<name>.py`` into ``dest``; returns the path."""
    _names([name])
    return build_in_clean_process("pythonfmu3", _build_me_fmu_here, name, dest, scripts_dir)


def _build_me_fmu_here(name: str, dest: Path | str, scripts_dir: Path | str) -> Path:
    """build_me_fmu in this process (see fobiped_fmu.fmi.build.build_in_clean_process)."""
    require_builder_binaries("pythonfmu3")
    from pythonfmu3.builder import FmuBuilder

    return build_with(FmuBuilder, name, dest, scripts_dir, source_hash, ME_OPTIONS)


def build_me_fmus(dest: Path | str | None = None, names: Iterable[str] | None = None, *,
                  only_stale: bool = False, scripts_dir: Path | None = None,
                  check: bool = True, echo=None) -> list[BuildReport]:
    """Build (all or the named) Model Exchange plants into ``dest`` (default resources.default_fmu_dir()),
    validate each.

    Same options and report as fobiped_fmu.fmi.build.build_fmus.
    """
    return build_and_validate(_names(names), dest, stale_me_fmus, build_me_fmu, validate_me,
                              only_stale=only_stale, scripts_dir=scripts_dir, check=check, echo=echo)
