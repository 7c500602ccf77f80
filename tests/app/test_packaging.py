"""Packaging: the data a run needs is package data (fobiped_fmu.resources), and an installed wheel works.

The slow test builds the sdist, builds the wheel from that sdist (so the sdist is complete), installs
the wheel into a fresh venv (no source tree on its path; pip reuses its cache of downloaded wheels)
and runs ``fobiped list``, ``build --dest``, ``run two_link_fractional --stop 1`` and ``export-ssp``
from a temporary folder outside the source tree.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

from fobiped_fmu import resources
from fobiped_fmu.fmi.table import FMU_NAMES
from fobiped_fmu.fmi.fmi3 import ME_FMU_NAMES
from fobiped_fmu.scenario.file import list_scenarios, scenarios_dir

REPO = Path(__file__).resolve().parents[2]


def test_checkout_lookup_points_at_the_top_level_folders(monkeypatch):
    monkeypatch.delenv("FOBIPED_SCENARIOS", raising=False)
    monkeypatch.delenv("FOBIPED_FMU_DIR", raising=False)
    assert resources.in_checkout()
    assert scenarios_dir() == REPO / "scenarios"
    assert resources.fmu_scripts_dir() == REPO / "fmus"
    assert resources.default_fmu_dir() == REPO / "fmus"
    assert "two_link_fractional" in list_scenarios()
    for name in FMU_NAMES + ME_FMU_NAMES:  # every FMU has its script where the builder looks
        assert (resources.fmu_scripts_dir() / f"{name}.py").is_file(), name


def test_environment_overrides(monkeypatch, tmp_path):
    monkeypatch.setenv("FOBIPED_SCENARIOS", str(tmp_path / "sc"))
    monkeypatch.setenv("FOBIPED_STUDIES", str(tmp_path / "st"))
    monkeypatch.setenv("FOBIPED_FMU_DIR", str(tmp_path / "fm"))
    assert resources.scenarios_dir() == tmp_path / "sc"
    assert resources.studies_dir() == tmp_path / "st"
    assert resources.default_fmu_dir() == tmp_path / "fm"


def test_user_cache_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    if sys.platform.startswith("linux"):
        assert resources.user_cache_dir() == tmp_path / "fobiped_fmu" / "fmus"


def _run(cmd, **kw):
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, **kw)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))} -> {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.mark.slow
def test_wheel_in_a_fresh_venv(tmp_path):
    # sdist (with the tests), then the wheel built from it in pip's isolated build
    dist = tmp_path / "dist"
    _run([sys.executable, "-c", f"from setuptools import build_meta as b; b.build_sdist({str(dist)!r})"],
         cwd=REPO)
    (sdist,) = dist.glob("*.tar.gz")
    with tarfile.open(sdist) as tf:
        members = {m.split("/", 1)[1] for m in tf.getnames() if "/" in m}
    for must in ("tests/conftest.py", "tests/app/test_packaging.py", "tests/interop/fixtures/ssp/SystemStructureDescription.xsd",
                 "scenarios/two_link_fractional.toml", "fmus/TwoLinkWalker.py", "setup.py"):
        assert must in members, must
    _run([sys.executable, "-m", "pip", "wheel", str(sdist), "--no-deps", "-q", "-w", str(dist)])
    (wheel,) = dist.glob("*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
    shipped = {n.rsplit("/", 1)[1][:-5] for n in names if n.startswith("fobiped_fmu/_data/scenarios/")}
    assert shipped == set(list_scenarios()), shipped
    for name in FMU_NAMES + ME_FMU_NAMES:
        assert f"fobiped_fmu/_data/fmus/{name}.py" in names, name
    assert not any(n.endswith(".fmu") for n in names)

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)])
    py = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("FOBIPED_", "PYTHON", "VIRTUAL_ENV"))}
    # the install too runs without PYTHONPATH: a source tree on it would make pip think the package is
    # already installed (its egg-info is there) and skip the wheel
    _run([str(py), "-m", "pip", "install", "-q", str(wheel)], env=env)
    work = tmp_path / "work"
    work.mkdir()
    env.update(XDG_CACHE_HOME=str(tmp_path / "cache"), MPLBACKEND="Agg", HOME=str(tmp_path))
    fobiped = [str(venv / "bin" / "fobiped")]
    where = _run([str(py), "-c", "import fobiped_fmu; print(fobiped_fmu.__file__)"], cwd=work, env=env).stdout
    assert str(venv) in where and str(REPO) not in where, where

    out = _run(fobiped + ["list"], cwd=work, env=env).stdout
    assert "two_link_fractional" in out and "no scenarios" not in out
    _run(fobiped + ["build", "--dest", str(tmp_path / "fmus")], cwd=work, env=env)
    assert {p.stem for p in (tmp_path / "fmus").glob("*.fmu")} == set(FMU_NAMES + ME_FMU_NAMES)
    # no --fmu-dir: an installed package builds into the user cache, never into site-packages
    out = _run(fobiped + ["run", "two_link_fractional", "--stop", "1", "--no-progress", "--out", "res"],
               cwd=work, env=env).stdout
    assert "fallen: no" in out, out
    assert (work / "res" / "summary.json").is_file()
    # the wheel carries the C sources: with a compiler the run builds and runs the native FMUs
    cache = tmp_path / "cache" / "fobiped_fmu" / "fmus"
    if "native FMUs" in out:
        assert (cache / "native" / "TwoLinkWalker.fmu").is_file(), out
    else:
        assert (cache / "TwoLinkWalker.fmu").is_file(), out
    site = Path(where.strip()).parent
    assert not list(site.rglob("*.fmu")), list(site.rglob("*.fmu"))
    _run(fobiped + ["export-ssp", "two_link_fractional", "tl.ssp"], cwd=work, env=env)
    with zipfile.ZipFile(work / "tl.ssp") as zf:
        assert "SystemStructure.ssd" in zf.namelist()
