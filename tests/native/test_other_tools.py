"""The native FMUs by other tools' rules: fmpy's validation, fmu-manipulation-toolbox's checker
(``fmutool -input X.fmu -check``: the FMI 2.0 XSD and the semantic rules of FMI 2.0.5 §2.2.7/§2.2.8)
and a rebuild of the binary from the FMU's own ``sources/`` with fmpy's CMake helper
(``fmpy.build.build_platform_binary``), whose outputs must equal the shipped binary's.

The rebuild uses fmpy's CMakeLists (Release: ``-O3 -DNDEBUG -fPIC``, the compiler's default C
dialect, no ``-lm``) instead of our ``-std=c99 -O2``. GNU C dialects allow FMA contraction
(``-ffp-contract=fast``), ISO C99 does not; on x86-64 without ``-march`` there is no FMA instruction
to contract into, so the outputs are expected bit-identical there and are compared with
``np.array_equal``. On a platform whose baseline has FMA (aarch64, ppc64le) the rounding of a*b+c
would differ: the comparison then uses a stated tolerance (see ``_FMA_BASELINE``).
"""

import math
import platform
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fobiped_fmu.fmi.table import FMU_NAMES
from fobiped_fmu.native.build import buildable_models, platform_dir

from .conftest import built_fmu

MODELS = buildable_models(FMU_NAMES)
#: machines whose baseline ISA has fused multiply-add (GCC contracts a*b+c there in GNU C modes)
_FMA_BASELINE = platform.machine().lower() in ("aarch64", "arm64", "ppc64le", "s390x")


def _fmutool_check(fmu: Path) -> subprocess.CompletedProcess:
    """fmu-manipulation-toolbox's command line, ``fmutool -input X.fmu -check`` (exit 0 and no
    ERROR line when the FMU passes every checker)."""
    code = "import sys; from fmu_manipulation_toolbox.cli.fmutool import fmutool; sys.exit(fmutool())"
    return subprocess.run([sys.executable, "-c", code, "-input", str(fmu), "-check"],
                          capture_output=True, text=True, timeout=300, cwd=fmu.parent)


@pytest.mark.parametrize("model", MODELS)
def test_fmpy_validate_and_fmutool_check(native_reports, model):
    fmu = built_fmu(native_reports, model)
    from fmpy.validation import validate_fmu
    problems = validate_fmu(str(fmu))
    assert problems == [], problems
    pytest.importorskip("fmu_manipulation_toolbox",
                        reason="fmu-manipulation-toolbox not installed (pip install -e '.[test]')")
    proc = _fmutool_check(fmu)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    errors = [ln for ln in out.splitlines() if ln.startswith(("ERROR", "FATAL", "CRITICAL"))]
    assert errors == [], out[-4000:]
    assert "compliant with FMI-2.0" in out, out[-4000:]
    assert "No semantic error against the FMI-2 standard" in out, out[-4000:]


def test_fmutool_check_fails_on_a_broken_description(native_reports, tmp_path):
    """The checker is live: the same FMU with its first output declared an input (so <Outputs>
    lists a variable that is not an output, FMI-2 §2.2.8) fails ``-check``."""
    pytest.importorskip("fmu_manipulation_toolbox", reason="fmu-manipulation-toolbox not installed")
    fmu = built_fmu(native_reports, "Delay2")
    broken = tmp_path / "Delay2.fmu"
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(broken, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                i = text.index('causality="output"')
                text = text[:i] + 'causality="input"' + text[i + len('causality="output"'):]
                data = text.encode()
            zout.writestr(item, data)
    proc = _fmutool_check(broken)
    assert proc.returncode != 0, proc.stdout + proc.stderr


# -- rebuild from sources/ -----------------------------------------------------------------------
def _cmake_available() -> str:
    """'' when cmake runs, else the reason."""
    exe = shutil.which("cmake")
    if exe is None:
        return "cmake not on PATH (pip install cmake)"
    try:
        subprocess.run([exe, "--version"], capture_output=True, timeout=60, check=True)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"cmake does not run: {exc}"
    return ""


#: the passive walker of tests/native/test_plant_native.py (0.05 rad slope): an impact every ~0.7 s.
#: Passive: the torques are 0 explicitly (the FMU declares the default loop's t0 torque as their
#: start, issue 25), and _simulate wiggles them around 0
WALK = {"slope": 0.05, "q0[1]": 0.2, "q0[2]": -0.3, "qdot0[1]": -1.0, "qdot0[2]": 0.0,
        "tau[1]": 0.0, "tau[2]": 0.0}


def _simulate(path, md, steps, h, start_values, amplitude):
    from fmpy import simulate_fmu
    ins = [v for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
    signals = None
    if ins:
        t = np.arange(steps + 1) * h
        dtype = [("time", np.float64)] + [(v.name, np.float64) for v in ins]
        signals = np.zeros(len(t), dtype=dtype)
        signals["time"] = t
        for j, v in enumerate(ins):
            # a wiggle around the start value (the caller's, else the declared one), large enough
            # to exercise the kernel's arithmetic
            center = float(start_values.get(v.name, v.start or 0.0))
            signals[v.name] = center + amplitude * np.sin(7.3 * t + j)
    outs = [v.name for v in md.modelVariables if v.causality == "output"]
    res = simulate_fmu(str(path), fmi_type="CoSimulation", start_time=0.0, stop_time=steps * h,
                       step_size=h, output_interval=h, input=signals, output=outs,
                       start_values=start_values, apply_default_start_values=False)
    return res, outs


@pytest.mark.parametrize("model", ["TwoLinkWalker", "Fopid2"])
def test_rebuild_from_sources_same_outputs(native_reports, tmp_path, model):
    """Unpack the native FMU, delete its binary, rebuild it from sources/ with fmpy's
    build_platform_binary (CMake) and simulate both (fmpy simulate_fmu, 500 steps of 1 ms, the Real
    inputs driven by a sine; the walker on its passive gait, 1000 steps through its first impact):
    every output sample identical (np.array_equal; see the module docstring for the FMA case).
    Fopid2 covers the fractional kernel, TwoLinkWalker the generated dynamics, RK4, guard location
    and impact map."""
    reason = _cmake_available()
    if reason:
        pytest.skip(reason)
    from fmpy import read_model_description
    from fmpy.build import build_platform_binary
    fmu = built_fmu(native_reports, model)
    md = read_model_description(str(fmu))
    unz = (tmp_path / "rebuilt").resolve()
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(unz)
    plat, suffix = platform_dir()
    lib = unz / "binaries" / plat / f"{model}{suffix}"
    original = lib.read_bytes()
    lib.unlink()
    build = (tmp_path / "cmake-build").resolve()
    build.mkdir()
    build_platform_binary(unz, build_dir=build)
    assert lib.is_file(), f"build_platform_binary did not install {lib}"
    assert lib.read_bytes() != original   # really a new binary (other flags, other paths)
    h = 1e-3
    steps, start, amp = (1000, WALK, 0.01) if model == "TwoLinkWalker" else (500, {}, 0.05)
    ref, outs = _simulate(fmu, md, steps, h, start, amp)
    new, _ = _simulate(unz, md, steps, h, start, amp)
    assert len(ref) == len(new) == steps + 1
    assert np.array_equal(ref["time"], new["time"])
    moved = [n for n in outs if not np.all(ref[n] == ref[n][0])]
    assert moved, "no output moved: the comparison would be vacuous"
    for n in outs:
        a, b = np.asarray(ref[n], dtype=float), np.asarray(new[n], dtype=float)
        if _FMA_BASELINE:
            # contraction changes one rounding per a*b+c (1 ulp each), amplified by the impact
            # map and 1000 RK4 steps; not measured here (x86-64): 1e-9 of the output's scale
            scale = max(1.0, float(np.max(np.abs(a))))
            assert np.max(np.abs(a - b)) <= 1e-9 * scale, n
        else:
            assert np.array_equal(a, b), (model, n, float(np.max(np.abs(a - b))))
    if model == "TwoLinkWalker":
        assert ref["impact_count"][-1] >= 1 and not ref["fallen"][-1], "no impact in the window"
