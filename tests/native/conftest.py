"""Fixtures of the native tests: the native FMUs (built once per session) and the pythonfmu ones
they are checked against (only the models that have a native kernel, built in a subprocess so that
this process imports none of the FMU scripts by their module names)."""

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def native_models():
    """Model identifiers whose C kernel exists (the others are being written)."""
    from fobiped_fmu.native.build import buildable_models
    return buildable_models()


@pytest.fixture(scope="session")
def native_dir(tmp_path_factory):
    from fobiped_fmu.native.build import build_all_native
    dest = tmp_path_factory.mktemp("native_fmus")
    build_all_native(dest, echo=print)
    return dest


@pytest.fixture(scope="session")
def python_fmu_dir(tmp_path_factory):
    """The pythonfmu FMUs of the models with a native kernel, by ``build_fmus.py --dest``."""
    dest = tmp_path_factory.mktemp("python_fmus")
    names = native_models()
    proc = subprocess.run([sys.executable, str(REPO / "build_fmus.py"), "--dest", str(dest), *names],
                          capture_output=True, text=True, cwd=REPO, timeout=600)
    if proc.returncode != 0:
        pytest.fail(f"build_fmus.py failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return dest
