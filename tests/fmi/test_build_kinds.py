"""Both kinds of FMU, pythonfmu and native: the catalogue says which blocks have a C kernel, the
build makes what is missing or stale of either kind, says in one line when native FMUs cannot be
built, and validation covers both.

A native FMU is stale when its GUID (a hash of every C source, header and the generated variable
table) differs from the one the current sources give, when it was built with other flags, or when
its model description differs from what the writer gives now (fobiped_fmu.native.build.native_staleness).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from fobiped_fmu.blocks.catalogue import BLOCKS, IMPLEMENTATIONS, all_fmus
from fobiped_fmu.errors import BuildFailed
from fobiped_fmu.fmi.build import (default_kind, ensure_fmus, kind_dir, native_unavailable, validate)
from fobiped_fmu.native import build as nbuild
from fobiped_fmu.native import toolchain
from fobiped_fmu.native.modeldesc import snake_case

REPO = Path(__file__).resolve().parents[2]
SMALL = "Delay2"   # the quickest native FMU to build (~2 s)
needs_cc = pytest.mark.skipif(native_unavailable() is not None, reason=str(native_unavailable()))


def _kernel_of(spec) -> Path:
    return toolchain.kernel_file(snake_case(spec.core.partition(":")[2]))


def test_catalogue_implementations_agree_with_the_kernel_files():
    assert IMPLEMENTATIONS == ("python", "native")
    for spec in BLOCKS.values():
        assert "python" in spec.implementations, spec.kind
        assert ("native" in spec.implementations) == _kernel_of(spec).is_file(), spec.kind
    # every co-simulation FMU of a block with a kernel is a native model identifier, and only those
    native = {name for name, spec, _, iface in all_fmus("cs") if "native" in spec.implementations}
    assert set(nbuild.buildable_models()) == native
    assert len(native) == 17    # every co-simulation FMU of the catalogue has a native twin


@pytest.mark.slow
@needs_cc
def test_built_native_fmus_agree_with_the_catalogue():
    """ensure_fmus(kind="native") of every native name fills the default folder's native/ with
    exactly those model identifiers, each valid (fmpy + the CoSimulation flags) and up to date."""
    from fmpy import read_model_description

    names = sorted(nbuild.buildable_models())
    d = ensure_fmus(names, kind="native", echo=print)
    assert d == kind_dir(None, "native")
    built = {p.stem for p in d.glob("*.fmu")}
    assert set(names) <= built
    for name in names:
        md = read_model_description(str(d / f"{name}.fmu"))
        assert md.coSimulation.modelIdentifier == name
        assert validate(d / f"{name}.fmu", "native") == []
        assert nbuild.native_staleness(name, d) is None


def _rewrite(fmu: Path, member: str, edit) -> None:
    """Replace ``member`` of the zip ``fmu`` by ``edit(old bytes)``."""
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            dst.writestr(info.filename, edit(data) if info.filename == member else data)
    os.replace(tmp, fmu)


@pytest.fixture(scope="module")
def small_native(tmp_path_factory):
    """A folder with one freshly built native FMU (SMALL) in its native/ sub-folder."""
    if native_unavailable():
        pytest.skip(native_unavailable())
    base = tmp_path_factory.mktemp("kinds")
    d = ensure_fmus([SMALL], base, kind="native")
    assert d == base / "native" and (d / f"{SMALL}.fmu").is_file()
    return base


@needs_cc
def test_ensure_fmus_native_builds_only_what_is_stale(small_native, tmp_path):
    base = tmp_path
    shutil.copytree(small_native, base, dirs_exist_ok=True)
    fmu = base / "native" / f"{SMALL}.fmu"
    assert nbuild.native_staleness(SMALL, fmu.parent) is None
    m0 = fmu.stat().st_mtime_ns
    assert ensure_fmus([SMALL], base, kind="native") == base / "native"
    assert fmu.stat().st_mtime_ns == m0                    # up to date: not rebuilt
    _rewrite(fmu, "modelDescription.xml", lambda b: b.replace(b'guid="{', b'guid="{0', 1))
    assert nbuild.native_staleness(SMALL, fmu.parent) == "built from other sources (GUID differs)"
    ensure_fmus([SMALL], base, kind="native")
    assert nbuild.native_staleness(SMALL, fmu.parent) is None   # rebuilt
    assert fmu.stat().st_mtime_ns != m0
    ensure_fmus([SMALL], base, kind="native", force=True)       # force: rebuilt although fresh
    assert nbuild.native_staleness(SMALL, fmu.parent) is None


@needs_cc
def test_native_staleness_reasons(small_native, tmp_path):
    src = small_native / "native" / f"{SMALL}.fmu"
    d = tmp_path
    assert nbuild.native_staleness(SMALL, d) == "missing"
    cases = {
        "built with other compiler flags":
            ("documentation/build.txt", lambda b: b.replace(b"-O2", b"-O3", 1)),
        "another model description":
            ("modelDescription.xml", lambda b: b.replace(b'canGetAndSetFMUstate="true"',
                                                          b'canGetAndSetFMUstate="false"', 1)),
        f"no binary for {nbuild.platform_dir()[0]}":
            (None, None),
    }
    for reason, (member, edit) in cases.items():
        fmu = d / f"{SMALL}.fmu"
        shutil.copyfile(src, fmu)
        if member is not None:
            _rewrite(fmu, member, edit)
        else:   # drop the binary
            tmp = fmu.with_suffix(".tmp")
            with zipfile.ZipFile(fmu) as a, zipfile.ZipFile(tmp, "w") as b:
                for info in a.infolist():
                    if not info.filename.startswith("binaries/"):
                        b.writestr(info.filename, a.read(info.filename))
            os.replace(tmp, fmu)
        assert nbuild.native_staleness(SMALL, d) == reason
    fmu.write_bytes(b"not a zip")
    assert nbuild.native_staleness(SMALL, d).startswith("unreadable")


@needs_cc
def test_a_changed_c_source_makes_the_native_fmu_stale(small_native, tmp_path, monkeypatch):
    """The GUID covers the sources: one comment added to the kernel file of a copy of the C tree
    gives another GUID, so the built FMU is stale against that tree."""
    fmu_dir = small_native / "native"
    guid = nbuild.expected_guid(SMALL)
    c = tmp_path / "c"
    shutil.copytree(toolchain.C_DIR, c)
    kernel = c / "kernels" / "delay.c"
    kernel.write_text(kernel.read_text() + "\n/* changed */\n")
    for mod, attr, value in ((toolchain, "C_DIR", c), (toolchain, "INCLUDE_DIR", c / "include"), (nbuild, "C_DIR", c)):
        monkeypatch.setattr(mod, attr, value)
    assert nbuild.expected_guid(SMALL) != guid
    assert nbuild.native_staleness(SMALL, fmu_dir) == "built from other sources (GUID differs)"
    monkeypatch.undo()
    assert nbuild.native_staleness(SMALL, fmu_dir) is None


@needs_cc
def test_validate_native_checks_the_cosimulation_flags(small_native, tmp_path):
    fmu = tmp_path / f"{SMALL}.fmu"
    shutil.copyfile(small_native / "native" / f"{SMALL}.fmu", fmu)
    assert validate(fmu, "native") == []
    _rewrite(fmu, "modelDescription.xml", lambda b: b.replace(b'canNotUseMemoryManagementFunctions="true"',
                                                            b'canNotUseMemoryManagementFunctions="false"', 1))
    assert validate(fmu, "native") == ["CoSimulation canNotUseMemoryManagementFunctions is False, expected True"]
    assert validate(fmu, "python") == []   # the pythonfmu kind declares no such flag


def test_no_compiler_is_said_in_one_line(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "no-such-cc")
    monkeypatch.delenv("FOBIPED_FMUS", raising=False)
    why = native_unavailable()
    assert why == "no C compiler: $CC = 'no-such-cc' is not on PATH; native FMUs not built (the pythonfmu FMUs are)"
    assert default_kind() == "python"
    with pytest.raises(BuildFailed, match=r"^no C compiler: .*native FMUs not built"):
        ensure_fmus([SMALL], tmp_path, kind="native")
    proc = subprocess.run([sys.executable, str(REPO / "build_fmus.py"), "--dest", str(tmp_path), "--fmus", "native"],
                          capture_output=True, text=True, cwd=REPO, env=dict(os.environ, CC="no-such-cc"))
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [f"build_fmus.py: {why}"] and proc.stdout == ""
    assert not (tmp_path / "native").exists()


def test_native_default_only_with_a_compiler(monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.delenv("FOBIPED_FMUS", raising=False)
    assert default_kind() == ("native" if native_unavailable() is None else "python")
    monkeypatch.setenv("FOBIPED_FMUS", "python")     # the tests' conftest sets it so
    assert default_kind() == "python"
    monkeypatch.setenv("FOBIPED_FMUS", "c")
    with pytest.raises(Exception, match=r"\$FOBIPED_FMUS = 'c' is not one of"):
        default_kind()


def test_run_kind():
    from fobiped_fmu.errors import ParameterError
    from fobiped_fmu.fmi.build import run_kind

    assert run_kind("native") == "native" and run_kind("python") == "python"
    assert run_kind(None, "me") == "python"             # the FMI 3.0 ME plant is a pythonfmu3 FMU
    with pytest.raises(ParameterError, match='plant_form = "me" runs the FMI 3.0 Model Exchange plant'):
        run_kind("native", "me")
    with pytest.raises(ParameterError, match="fmus = 'c' is not one of"):
        run_kind("c")


def test_ensure_fmus_native_refuses_names_without_a_kernel(tmp_path):
    with pytest.raises(BuildFailed, match="no native FMU of TwoLinkWalkerME"):
        ensure_fmus(["TwoLinkWalkerME"], tmp_path, kind="native")
    with pytest.raises(Exception, match="FMU kind 'c' is not one of"):
        ensure_fmus([SMALL], tmp_path, kind="c")


@needs_cc
def test_build_fmus_py_builds_both_kinds(tmp_path):
    """build_fmus.py NAME: the pythonfmu FMU into DEST, the native one into DEST/native; a second
    run keeps the native one (up to date) and rebuilds the pythonfmu one (no --stale)."""
    cmd = [sys.executable, str(REPO / "build_fmus.py"), "--dest", str(tmp_path), SMALL]
    first = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=300)
    assert first.returncode == 0, first.stdout + first.stderr
    assert (tmp_path / f"{SMALL}.fmu").is_file() and (tmp_path / "native" / f"{SMALL}.fmu").is_file()
    assert validate(tmp_path / f"{SMALL}.fmu") == [] and validate(tmp_path / "native" / f"{SMALL}.fmu", "native") == []
    second = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=300)
    assert second.returncode == 0, second.stdout + second.stderr
    assert f"{SMALL:26s} native up to date; valid" in second.stdout
    assert "1 FMU(s) built, 1 up to date" in second.stdout.splitlines()[-1]
    # without a compiler: the pythonfmu kind still builds, one line says why the native one is not
    third = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=300,
                           env=dict(os.environ, CC="no-such-cc"))
    assert third.returncode == 0, third.stdout + third.stderr
    said = [ln for ln in third.stdout.splitlines() if "native" in ln]
    assert said == ["build_fmus.py: no C compiler: $CC = 'no-such-cc' is not on PATH; native FMUs not built "
                    "(the pythonfmu FMUs are)"], third.stdout


# ---------------------------------------------------------------- choosing the kind: API, CLI, SSP, sweep
@pytest.mark.slow
@needs_cc
def test_run_says_which_kind_ran(tmp_path, monkeypatch, capsys):
    """fobiped_fmu.run(fmus=...) and fobiped run --fmus: summary.json's ``fmus`` and the result
    line name the kind; without a choice (and no $FOBIPED_FMUS) native is the default here."""
    import json

    import fobiped_fmu
    from fobiped_fmu.app.cli import main

    assert fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 0.1}, fmus="native").summary["fmus"] == "native"
    monkeypatch.delenv("FOBIPED_FMUS", raising=False)
    assert fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 0.1}).summary["fmus"] == "native"
    assert fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 0.1}, reference=True).summary["fmus"] is None
    assert main(["run", "two_link_fractional", "--stop", "0.6", "--fmus", "native", "--out", str(tmp_path / "b"),
                 "--no-progress", "--no-animation"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("scenario two_link_fractional (two_link, estimator fractional), gauss-seidel, native FMUs, ")
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["fmus"] == "native"


def test_run_refuses_native_with_the_me_plant():
    import fobiped_fmu
    from fobiped_fmu.errors import ParameterError

    with pytest.raises(ParameterError, match="no native FMU"):
        fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 0.1, "plant_form": "me"}, fmus="native")


@needs_cc
def test_export_ssp_packages_the_native_fmus(tmp_path):
    from fobiped_fmu.interop.ssp import export_ssp

    out = export_ssp("two_link_fractional", tmp_path / "tl.ssp", fmus="native")
    with zipfile.ZipFile(out) as zf:
        fmus = [n for n in zf.namelist() if n.endswith(".fmu")]
        assert len(fmus) == 6           # plant, gait, fopid, fsmc, estimator, disturbance source
        for n in fmus:
            (tmp_path / "x.fmu").write_bytes(zf.read(n))
            with zipfile.ZipFile(tmp_path / "x.fmu") as f:
                assert b"fobiped_fmu native" in f.read("modelDescription.xml"), n


def test_sweep_passes_the_kind_to_every_run():
    from fobiped_fmu.app.study import Dispatch, expand, load_study

    runs = expand(load_study("two_link_robustness"))[:2]
    assert [Dispatch(fmus="native").task(r)["fmus"] for r in runs] == ["native", "native"]
    assert Dispatch(fmus="python").task(runs[0])["fmus"] == "python"
    assert Dispatch(fmus="native", reference=True).task(runs[0])["fmus"] is None
