"""The C side of the native FMUs: where the sources are, which ones a kernel needs, the compiler.

    C_DIR                         src/fobiped_fmu/native/c (include/, common/, kernels/, generated/, fmi2/)
    kernel_file(kernel) -> Path   c/kernels/<kernel>.c
    kernel_sources(kernel, robot) -> list[Path]
                                  common/fob_common.c, the kernel file and its ``fob-deps`` (recursive,
                                  ``{robot}`` replaced), in a fixed order, each once
    find_compiler() -> str        $CC, else cc / gcc / clang on PATH; NoCompilerError (one line) if none
    compile_shared(sources, out, flags, include_dirs)  one ``cc`` call, atomic rename into place

The first line of a kernel file names its dependencies (paths relative to c/):
``/* fob-deps: kernels/fractional.c generated/{robot}.c */`` (``/* fob-deps: */`` for none).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Iterable

from fobiped_fmu.errors import FobipedError

C_DIR = Path(__file__).resolve().parent / "c"
INCLUDE_DIR = C_DIR / "include"
COMMON = "common/fob_common.c"
#: flags of every native compile: ISO C99 (no FMA contraction: -std=c99 implies -ffp-contract=off
#: in GCC, so a*b+c rounds twice as in Python), position independent, optimised
BASE_FLAGS = ("-std=c99", "-O2", "-fPIC", "-shared")
WARN_FLAGS = ("-Wall", "-Wextra")
LIBS = ("-lm",)

_DEPS_RE = re.compile(r"^\s*/\*\s*fob-deps:(.*?)\*/")


class NativeBuildError(FobipedError, RuntimeError):
    """A native kernel or FMU could not be compiled (the message carries the compiler's output)."""


class NoCompilerError(NativeBuildError):
    """No C compiler was found ($CC, cc, gcc, clang)."""


class MissingKernelError(NativeBuildError):
    """The C kernel file of a block does not exist (yet)."""


def kernel_file(kernel: str) -> Path:
    return C_DIR / "kernels" / f"{kernel}.c"


def read_deps(path: Path, robot: str) -> list[str]:
    """The ``fob-deps`` list of a C file's first line (relative to c/), ``{robot}`` replaced.
    A file without the line has no dependencies (helpers such as fractional.c may omit it)."""
    with open(path, encoding="utf-8") as f:
        first = f.readline()
    m = _DEPS_RE.match(first)
    if not m:
        return []
    return [d.replace("{robot}", robot) for d in m.group(1).split()]


def kernel_sources(kernel: str, robot: str) -> list[Path]:
    """Every C file a kernel is compiled from: fob_common.c, the kernel, its dependencies (and
    theirs), each once, in first-seen order. MissingKernelError naming a missing file."""
    main = kernel_file(kernel)
    if not main.is_file():
        raise MissingKernelError(f"no C kernel for {kernel!r} (kernels/{kernel}.c does not exist yet)")
    order: list[str] = []
    todo = [COMMON, f"kernels/{kernel}.c"]
    while todo:
        rel = todo.pop(0)
        if rel in order:
            continue
        path = C_DIR / rel
        if not path.is_file():
            raise MissingKernelError(f"{kernel}: dependency {rel} does not exist")
        order.append(rel)
        todo.extend(read_deps(path, robot))
    return [C_DIR / rel for rel in order]


def headers() -> list[Path]:
    """Every header of c/include (part of every cache key and of every FMU's sources/)."""
    return sorted(INCLUDE_DIR.glob("*.h"))


def find_compiler() -> str:
    """The C compiler: $CC (may hold arguments, first word checked), else cc, gcc, clang."""
    env = os.environ.get("CC", "").strip()
    if env:
        exe = env.split()[0]
        if shutil.which(exe) is None:
            raise NoCompilerError(f"no C compiler: $CC = {env!r} is not on PATH")
        return env
    for cand in ("cc", "gcc", "clang"):
        if shutil.which(cand):
            return cand
    raise NoCompilerError("no C compiler found (set $CC or install cc/gcc/clang); native FMUs not built")


def compiler_version(cc: str) -> str:
    """First line of ``cc --version`` (recorded in a native FMU's documentation/build.txt)."""
    try:
        out = subprocess.run(cc.split() + ["--version"], capture_output=True, text=True, timeout=30)
        return (out.stdout.strip().splitlines() or ["unknown"])[0]
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def compile_command(cc: str, sources: Iterable[Path], out: Path, flags: Iterable[str],
                    include_dirs: Iterable[Path]) -> list[str]:
    return (cc.split() + list(flags) + [f"-I{d}" for d in include_dirs] + [str(s) for s in sources]
            + ["-o", str(out)] + list(LIBS))


def compile_shared(sources: Iterable[Path], out: Path, flags: Iterable[str] = BASE_FLAGS + WARN_FLAGS,
                   include_dirs: Iterable[Path] = (INCLUDE_DIR,), cc: str | None = None) -> str:
    """Compile ``sources`` into the shared library ``out`` (written beside, renamed into place);
    returns the compiler's warnings (stderr). NativeBuildError with the compiler's output."""
    cc = cc or find_compiler()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        cmd = compile_command(cc, sources, Path(tmp), flags, include_dirs)
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise NativeBuildError(f"compile failed ({' '.join(cmd)}):\n{proc.stderr.strip()}")
        os.replace(tmp, out)
        return proc.stderr
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


__all__ = ["C_DIR", "INCLUDE_DIR", "BASE_FLAGS", "WARN_FLAGS", "NativeBuildError", "NoCompilerError",
           "MissingKernelError", "kernel_file", "kernel_sources", "read_deps", "headers", "find_compiler",
           "compiler_version", "compile_shared", "compile_command"]
