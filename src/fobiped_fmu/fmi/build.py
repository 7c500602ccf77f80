"""Build the FMUs (pythonfmu) from the scripts in fmus/, bundle the package, validate with fmpy.

    build_fmus(dest=None, names=None, only_stale=False) -> list[BuildReport]
    stale_fmus(dest=None, names=None) -> list[str]        # missing or built from other sources
    ensure_fmus(names, fmu_dir=None, kind="python") -> Path   # build what is missing or stale
    validate(path, kind="python") -> list[str]            # fmpy validation + capability flags
    native_unavailable() -> str | None                    # why native FMUs cannot be built here
    default_kind() -> "native" | "python"                 # $FOBIPED_FMUS, else native where a C compiler is found
    run_kind(fmus, plant_form) -> "native" | "python"     # the kind a run uses

Two kinds of FMU share the model identifiers (FMU_KINDS): ``python`` (pythonfmu, in ``fmu_dir``)
and ``native`` (C99 kernels, fobiped_fmu.native.build, in ``fmu_dir/native``; needs a C compiler,
``cc`` or ``$CC``). :func:`kind_dir` gives the folder of a kind.

Each FMU carries src/fobiped_fmu in its resources (pythonfmu project files; resources/ goes to the
front of sys.path when the FMU loads), so it runs in any host Python with numpy and scipy. The
build stamp ``resources/fobiped_build.json`` holds a SHA-256 of the script, the bundled package and
the pythonfmu version; an FMU is stale when its stamp differs from the current sources.

After building, every FMU is checked with ``fmpy.validation.validate_fmu``, for the declared
capabilities and for a binary of this platform; any problem raises :class:`BuildError` naming the
FMU and the problem.

The builder must be the installed pythonfmu (it copies its binaries into the FMU). Every FMU
carries a copy of its pythonfmu (pythonfmu's builder adds it; pythonfmu3's likewise) without the
binaries, and an FMU instantiated in this process puts that copy at the front of ``sys.path``;
a later build in the same process would import the copy and write an FMU without binaries (which
fmpy's validate_fmu does not notice). :func:`build_in_clean_process` therefore builds in a fresh
interpreter whenever this process would import the builder from such a copy.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

from fobiped_fmu.errors import BuildError, FobipedError
from fobiped_fmu.files import publish, staging_folder
from fobiped_fmu.resources import PACKAGE_DIR, default_fmu_dir, fmu_scripts_dir
from fobiped_fmu.fmi.table import FMU_NAMES

SCRIPTS_DIR = fmu_scripts_dir()  # the FMU scripts (fmus/ of a checkout, package data when installed)
STAMP = "fobiped_build.json"
#: capabilities every FMU declares (and the tests hold)
FMU_OPTIONS = {
    "canHandleVariableCommunicationStepSize": True,
    "canGetAndSetFMUstate": True,
    "canSerializeFMUstate": True,
    "canBeInstantiatedOnlyOncePerProcess": False,
}


#: the kinds of FMU: pythonfmu scripts (the readable reference) and the C99 kernels
FMU_KINDS = ("python", "native")
#: the sub-folder of an FMU folder holding the native FMUs (same model identifiers)
NATIVE_SUBDIR = "native"


@dataclass
class BuildReport:
    name: str
    path: Path
    seconds: float  # build time (s), validation excluded
    problems: list[str] = field(default_factory=list)
    built: bool = True  # False when skipped as up to date


def _bundled_files() -> list[Path]:
    return sorted(p for p in PACKAGE_DIR.rglob("*")
                  if p.is_file() and "__pycache__" not in p.parts and p.suffix not in (".pyc", ".pyo"))


def hash_sources(versions: str, name: str, scripts_dir: Path | None) -> str:
    """SHA-256 over ``versions`` (the builder's), the FMU script and every bundled package file."""
    script = Path(scripts_dir or SCRIPTS_DIR) / f"{name}.py"
    h = hashlib.sha256()
    h.update(versions.encode())
    h.update(script.read_bytes())
    for p in _bundled_files():
        h.update(p.relative_to(PACKAGE_DIR).as_posix().encode() + b"\0")
        h.update(p.read_bytes())
    return h.hexdigest()


def source_hash(name: str, scripts_dir: Path | None = None) -> str:
    """SHA-256 over the FMU script, every bundled package file and the pythonfmu version."""
    import pythonfmu

    return hash_sources(f"pythonfmu {pythonfmu.__version__}\n", name, scripts_dir)


def _stamp_of(fmu: Path) -> dict | None:
    try:
        with zipfile.ZipFile(fmu) as zf:
            return json.loads(zf.read(f"resources/{STAMP}"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def known_names(names: Iterable[str] | None, known: tuple[str, ...], what: str = "FMU") -> list[str]:
    """``names`` as a list (all of ``known`` when empty); BuildError naming any unknown one."""
    names = list(names) if names else list(known)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise BuildError(f"unknown {what} name(s) {unknown}; known: {list(known)}")
    return names


def _names(names: Iterable[str] | None) -> list[str]:
    return known_names(names, FMU_NAMES)


def stale_fmus(dest: Path | str | None = None, names: Iterable[str] | None = None,
               scripts_dir: Path | None = None) -> list[str]:
    """Names whose .fmu in ``dest`` is missing or was built from different sources."""
    return is_stale(_names(names), dest, scripts_dir, source_hash)


def is_stale(names: list[str], dest: Path | str | None, scripts_dir: Path | None, source_hash) -> list[str]:
    """The ``names`` whose .fmu in ``dest`` has no stamp or one that differs from ``source_hash``."""
    dest = Path(dest or default_fmu_dir())
    out = []
    for name in names:
        stamp = _stamp_of(dest / f"{name}.fmu")
        if stamp is None or stamp.get("source_hash") != source_hash(name, scripts_dir):
            out.append(name)
    return out


def binary_problems(path: Path | str) -> list[str]:
    """``["no binary for <platform>"]`` when the FMU has no shared library for this platform."""
    import fmpy

    return [] if fmpy.platform in fmpy.supported_platforms(str(path)) else [f"no binary for {fmpy.platform}"]


def validate(path: Path | str, kind: str = "python") -> list[str]:
    """fmpy's validation, a binary for this platform and the declared CoSimulation capabilities
    (python: FMU_OPTIONS; native: every flag of fobiped_fmu.native.build.CS_OPTIONS); returns the
    problems found."""
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    check_kind(kind)
    return list(validate_fmu(str(path))) or binary_problems(path) or capability_problems(path, kind)


def capability_problems(path: Path | str, kind: str = "python") -> list[str]:
    """The CoSimulation flags of the FMU at ``path`` that differ from what ``kind`` declares."""
    from fmpy import read_model_description

    cs = read_model_description(str(path)).coSimulation
    if cs is None:
        return ["no CoSimulation interface"]
    problems = []
    for option, value in _cs_flags(check_kind(kind)).items():
        got = getattr(cs, option)
        if (int(got) if isinstance(value, int) and not isinstance(value, bool) else bool(got)) != value:
            problems.append(f"CoSimulation {option} is {got!r}, expected {value!r}")
    return problems


def _cs_flags(kind: str) -> dict:
    """The CoSimulation flags an FMU of ``kind`` declares (values as fmpy reads them)."""
    if kind == "python":
        return FMU_OPTIONS
    from fobiped_fmu.native.build import CS_OPTIONS

    return {k: (v == "true") if v in ("true", "false") else int(v) for k, v in CS_OPTIONS.items()}


def check_kind(kind: str) -> str:
    """``kind`` when it is one of FMU_KINDS, else BuildError naming them."""
    if kind not in FMU_KINDS:
        raise BuildError(f"FMU kind {kind!r} is not one of {FMU_KINDS}")
    return kind


def kind_dir(fmu_dir: str | Path | None, kind: str) -> Path:
    """The folder holding the FMUs of ``kind``: ``fmu_dir`` (default resources.default_fmu_dir())
    for python, its ``native/`` sub-folder for native."""
    base = Path(fmu_dir) if fmu_dir is not None else default_fmu_dir()
    return base / NATIVE_SUBDIR if check_kind(kind) == "native" else base


def native_unavailable() -> str | None:
    """None when native FMUs can be built here: a C compiler is found (``$CC``, else cc/gcc/clang)
    and the package holds the C sources (fobiped_fmu/native/c/kernels); else the one line saying
    why native FMUs are not built (the pythonfmu kind still is)."""
    from fobiped_fmu.native.toolchain import C_DIR, NoCompilerError, find_compiler

    try:
        find_compiler()
    except NoCompilerError as exc:
        why = str(exc).split("; native FMUs not built")[0]
        return f"{why}; native FMUs not built (the pythonfmu FMUs are)"
    if not any((C_DIR / "kernels").glob("*.c")):
        return "no C sources of the native kernels in this installation; native FMUs not built (the pythonfmu FMUs are)"
    return None


def default_kind() -> str:
    """The kind a run uses when none is given: ``$FOBIPED_FMUS`` (python | native) when set, else
    ``native`` where native FMUs can be built (:func:`native_unavailable` None), else ``python``."""
    env = os.environ.get("FOBIPED_FMUS", "").strip()
    if env:
        if env not in FMU_KINDS:
            raise BuildError(f"$FOBIPED_FMUS = {env!r} is not one of {FMU_KINDS}")
        return env
    return "python" if native_unavailable() else "native"


def run_kind(fmus: str | None, plant_form: str = "cs") -> str:
    """The kind of FMU a co-simulation runs: ``fmus`` (python | native; None: :func:`default_kind`).
    A scenario with ``plant_form = "me"`` runs the FMI 3.0 Model Exchange plant, a pythonfmu3 FMU
    with no native twin: python by default, a ParameterError when native is asked for."""
    from fobiped_fmu.errors import ParameterError

    if fmus is not None and fmus not in FMU_KINDS:
        raise ParameterError(f"fmus = {fmus!r} is not one of {FMU_KINDS}")
    if plant_form == "me":
        if fmus == "native":
            raise ParameterError('plant_form = "me" runs the FMI 3.0 Model Exchange plant (pythonfmu3), which has '
                                 'no native FMU: use fmus = "python" (--fmus python)')
        return "python"
    return fmus if fmus is not None else default_kind()


def _builder_has_binaries(package: str) -> bool:
    """Whether the ``package`` (pythonfmu, pythonfmu3) this process imports has its
    ``resources/binaries`` (False: an FMU's bundled copy, see the module docstring)."""
    mod = sys.modules.get(package)
    origin = getattr(mod, "__file__", None) if mod is not None else None
    if origin is None:
        spec = importlib.util.find_spec(package)
        origin = spec.origin if spec is not None else None
    if origin is None:
        raise BuildError(f"build failed: {package} is not installed")
    return (Path(origin).parent / "resources" / "binaries").is_dir()


def require_builder_binaries(package: str) -> None:
    """BuildError unless this process imports the installed ``package`` (with its binaries)."""
    if not _builder_has_binaries(package):
        raise BuildError(f"build failed: {package} is imported from a copy without binaries "
                         "(bundled in an FMU loaded by this process)")


def build_in_clean_process(package: str, build_here, name: str, dest: Path | str | None = None,
                           scripts_dir: Path | None = None) -> Path:
    """``build_here(name, dest, scripts_dir)`` (a module-level function whose builder comes from
    ``package``) in this process, or in a fresh interpreter when this process would import
    ``package`` from an FMU's bundled copy (module docstring). The fresh interpreter imports
    fobiped_fmu from the same folder as this one. Returns the .fmu path."""
    scripts_dir = Path(scripts_dir or SCRIPTS_DIR)
    dest = Path(dest or default_fmu_dir())
    script = scripts_dir / f"{name}.py"
    if not script.is_file():
        raise BuildError(f"{name}: no FMU script {script.name} in {scripts_dir}")
    if _builder_has_binaries(package):
        return build_here(name, dest, scripts_dir)
    code = ("import sys\nfrom importlib import import_module\nfrom fobiped_fmu.errors import FobipedError\n"
            "try:\n"
            "    print(getattr(import_module(sys.argv[1]), sys.argv[2])(*sys.argv[3:]))\n"
            "except FobipedError as exc:\n"
            "    print(exc, file=sys.stderr); sys.exit(1)\n")
    path = [str(PACKAGE_DIR.parent)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])
    proc = subprocess.run([sys.executable, "-c", code, build_here.__module__, build_here.__name__, name,
                           str(dest), str(scripts_dir)], capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=os.pathsep.join(path)))
    if proc.returncode != 0:
        msg = proc.stderr.strip().splitlines() or ["(no message)"]
        raise BuildError(msg[0] if len(msg) == 1 else "build failed: " + " | ".join(msg[-6:]))
    return Path(proc.stdout.strip().splitlines()[-1])


def build_fmu(name: str, dest: Path | str | None = None, scripts_dir: Path | None = None) -> Path:
    """Build one FMU from ``scripts_dir/<name>.py`` into ``dest``; returns the .fmu path."""
    return build_in_clean_process("pythonfmu", _build_fmu_here, name, dest, scripts_dir)


def _build_fmu_here(name: str, dest: Path | str, scripts_dir: Path | str) -> Path:
    """build_fmu in this process (see build_in_clean_process)."""
    require_builder_binaries("pythonfmu")
    from pythonfmu.builder import FmuBuilder

    return build_with(FmuBuilder, name, dest, scripts_dir, source_hash, FMU_OPTIONS)


def build_with(builder, name: str, dest: Path | str, scripts_dir: Path | str, source_hash,
                options: dict) -> Path:
    """``builder.build_FMU`` (pythonfmu's or pythonfmu3's) on ``scripts_dir/<name>.py`` with the
    package and the build stamp as project files.

    Built into a staging folder beside the target and renamed into place (fobiped_fmu.files): a
    run that opens the .fmu meanwhile reads the old or the new file, never a partial one;
    concurrent builds into one folder both succeed (the last rename wins)."""
    scripts_dir, dest = Path(scripts_dir), Path(dest)
    with tempfile.TemporaryDirectory(prefix="fobiped_stamp_") as tmp, staging_folder(dest / f"{name}.fmu") as part:
        stamp = Path(tmp) / STAMP
        stamp.write_text(json.dumps({"name": name, "source_hash": source_hash(name, scripts_dir)}))
        try:
            built = Path(builder.build_FMU(scripts_dir / f"{name}.py", dest=part,
                                           project_files=[PACKAGE_DIR, stamp], **options))
        except Exception as exc:
            raise BuildError(f"build failed: {type(exc).__name__}: {exc}") from exc
        return publish(built, dest / built.name)


def build_fmus(dest: Path | str | None = None, names: Iterable[str] | None = None, *,
               only_stale: bool = False, scripts_dir: Path | None = None,
               check: bool = True, echo=None) -> list[BuildReport]:
    """Build (all or the named) FMUs into ``dest`` (default resources.default_fmu_dir()) and validate each.

    only_stale: skip FMUs whose stamp matches the current sources (``fobiped build``).
    check: raise BuildError listing every FMU with a problem (after building them all).
    echo: optional callable receiving one progress line per FMU.
    """
    return build_and_validate(_names(names), dest, stale_fmus, build_fmu, validate, only_stale=only_stale,
                              scripts_dir=scripts_dir, check=check, echo=echo)


def build_and_validate(names: list[str], dest: Path | str | None, stale, build_one, validate_one, *,
                       only_stale: bool = False, scripts_dir: Path | None = None, check: bool = True,
                       echo=None) -> list[BuildReport]:
    """The loop of build_fmus (and fobiped_fmu.fmi.fmi3.build.build_me_fmus): build the ``names``
    (only the ``stale(dest, names, scripts_dir)`` ones with only_stale) with
    ``build_one(name, dest, scripts_dir)``, check every FMU with ``validate_one(path)``."""
    dest = Path(dest or default_fmu_dir())
    todo = set(stale(dest, names, scripts_dir)) if only_stale else set(names)
    reports = []
    for name in names:
        path = dest / f"{name}.fmu"
        if name not in todo:
            reports.append(BuildReport(name, path, 0.0, validate_one(path), built=False))
        else:
            t0 = time.perf_counter()
            try:
                path = build_one(name, dest, scripts_dir)
                seconds = time.perf_counter() - t0
                problems = validate_one(path)
            except BuildError as exc:
                seconds, problems = time.perf_counter() - t0, [str(exc)]
            reports.append(BuildReport(name, path, seconds, problems))
        if echo is not None:
            r = reports[-1]
            state = f"built in {r.seconds:.2f} s" if r.built else "up to date"
            echo(f"{r.name:26s} {state}; " + ("valid" if not r.problems else "PROBLEMS: " + "; ".join(r.problems)))
    bad = [r for r in reports if r.problems]
    if check and bad:
        raise BuildError("invalid FMU(s):\n" + "\n".join(f"  {r.name}: {p}" for r in bad for p in r.problems))
    return reports


def ensure_fmus(names, fmu_dir: str | Path | None = None, force: bool = False, echo=None,
                kind: str = "python") -> Path:
    """The one build entry point, CS and ME, pythonfmu and native alike: build the named FMUs of
    ``kind`` when missing or stale (all of them when force); BuildFailed naming them when the
    build fails. Returns the folder holding them (:func:`kind_dir`: fmu_dir, or fmu_dir/native).

    python: names of the FMI 2.0 co-simulation FMUs (fobiped_fmu.fmi.FMU_NAMES) and of the FMI 3.0
    Model Exchange plants (fobiped_fmu.fmi.fmi3.ME_FMUS) may be mixed. The build runs in a
    subprocess (pythonfmu's builder imports the FMU scripts by module name, which the host process
    that later instantiates the FMUs must not have done).
    native: co-simulation names with a C kernel (fobiped_fmu.native.build.buildable_models); stale
    means native.build.native_staleness (GUID of the sources and variable table, flags, model
    description); built in this process (the variable tables are read from the FMU scripts under
    private module names). BuildFailed (one line) without a C compiler.
    """
    if check_kind(kind) == "native":
        return _ensure_native(list(dict.fromkeys(names)), fmu_dir, force, echo)
    from fobiped_fmu.fmi.fmi3 import ME_FMUS
    from fobiped_fmu.fmi.fmi3.build import stale_me_fmus

    dest = Path(fmu_dir) if fmu_dir is not None else default_fmu_dir()
    names = list(dict.fromkeys(names))
    if force:
        todo = names
    else:
        cs, me = [n for n in names if n not in ME_FMUS], [n for n in names if n in ME_FMUS]
        stale = set(stale_fmus(dest, cs) if cs else ()) | set(stale_me_fmus(dest, me) if me else ())
        todo = [n for n in names if n in stale]
    if not todo:
        return dest
    dest.mkdir(parents=True, exist_ok=True)
    code = ("import sys; from fobiped_fmu.fmi.build import build_fmus, BuildError\n"
            "from fobiped_fmu.fmi.fmi3 import ME_FMUS; from fobiped_fmu.fmi.fmi3.build import build_me_fmus\n"
            "cs = [n for n in sys.argv[2:] if n not in ME_FMUS]; me = [n for n in sys.argv[2:] if n in ME_FMUS]\n"
            "try:\n"
            "    if cs:\n"
            "        build_fmus(sys.argv[1], cs, echo=print)\n"
            "    if me:\n"
            "        build_me_fmus(sys.argv[1], me, echo=print)\n"
            "except BuildError as exc:\n"
            "    print(exc, file=sys.stderr); sys.exit(1)\n")
    if echo is not None:
        echo(f"building {len(todo)} FMU(s) into {dest}: {', '.join(todo)}")
    proc = subprocess.run([sys.executable, "-c", code, str(dest), *todo], capture_output=True, text=True)
    if echo is not None and proc.stdout:
        for line in proc.stdout.splitlines():
            echo(line)
    if proc.returncode != 0:
        msg = (proc.stderr.strip().splitlines() or ["(no message)"])
        from fobiped_fmu.errors import BuildFailed
        raise BuildFailed(f"building {', '.join(todo)} failed: " + " | ".join(msg[-6:]))
    return dest


def build_native_fmus(dest: Path | str | None = None, names: Iterable[str] | None = None, *,
                      only_stale: bool = True, check: bool = True, echo=None) -> list[BuildReport]:
    """Build the native FMUs (of ``names``, default every co-simulation FMU with a C kernel; names
    without one are left out) into ``kind_dir(dest, "native")`` and validate each
    (:func:`validate` with kind native: fmpy, binary, CoSimulation flags). only_stale: keep the
    ones that are up to date (native.build.native_staleness). check: BuildError listing every FMU
    with a problem. The caller checks for a compiler (:func:`native_unavailable`); without one the
    native builder's NoCompilerError (a BuildError's sibling, one line) is raised."""
    from fobiped_fmu.native.build import build_all_native, buildable_models

    folder = kind_dir(dest, "native")
    cs = [n for n in names if n in FMU_NAMES] if names else list(FMU_NAMES)
    todo = buildable_models(cs) if cs else []
    reports = []
    for r in build_all_native(folder, todo, only_stale=only_stale, check=False):
        path = r.path if r.path is not None else folder / f"{r.name}.fmu"
        problems = list(r.problems) or ([r.skipped] if r.skipped else []) or validate(path, "native")
        reports.append(BuildReport(r.name, path, r.seconds, problems, built=r.built))
        if echo is not None:
            state = f"built in {r.seconds:.2f} s" if r.built else "up to date"
            echo(f"{r.name:26s} native {state}; " + ("valid" if not problems else "PROBLEMS: " + "; ".join(problems)))
    bad = [r for r in reports if r.problems]
    if check and bad:
        raise BuildError("invalid native FMU(s):\n" + "\n".join(f"  {r.name}: {p}" for r in bad for p in r.problems))
    return reports


def _ensure_native(names: list[str], fmu_dir: str | Path | None, force: bool, echo) -> Path:
    """ensure_fmus(kind="native"): into ``kind_dir(fmu_dir, "native")``, returned."""
    from fobiped_fmu.errors import BuildFailed
    from fobiped_fmu.native.build import buildable_models, native_staleness
    from fobiped_fmu.native.toolchain import NativeBuildError

    cs = [n for n in names if n in FMU_NAMES]
    no_kernel = sorted(set(names) - set(buildable_models(cs) if cs else ()))
    if no_kernel:
        raise BuildFailed(f"no native FMU of {', '.join(no_kernel)} (no C kernel, or not a co-simulation "
                          "FMU of fobiped_fmu.fmi.table); run them with the pythonfmu FMUs (fmus=\"python\")")
    why = native_unavailable()
    if why:
        raise BuildFailed(why)
    dest = kind_dir(fmu_dir, "native")
    todo = names if force else [n for n in names if native_staleness(n, dest) is not None]
    if not todo:
        return dest
    if echo is not None:
        echo(f"building {len(todo)} native FMU(s) into {dest}: {', '.join(todo)}")
    try:
        build_native_fmus(fmu_dir, todo, only_stale=False, echo=echo)
    except (BuildError, NativeBuildError) as exc:
        raise BuildFailed(f"building native {', '.join(todo)} failed: {' | '.join(str(exc).split(chr(10)))}"[:2000]) from exc
    return dest
