"""Shared fixtures: the FMUs are built once per test session into a temporary directory."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# the tests written for the pythonfmu FMUs keep running them where native FMUs are the default (a C
# compiler is found); the native ones say so (fmus="native", tests/native, tests/loop/test_native_loop.py)
os.environ.setdefault("FOBIPED_FMUS", "python")


def pytest_collection_modifyitems(config, items):
    """Every test that uses the built FMUs carries the ``fmus`` marker (``-m "not fmus"``: the cores only)."""
    for item in items:
        if "fmu_dir" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.fmus)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """All pythonfmu FMUs of fobiped_fmu.fmi.table, built by ``build_fmus.py --dest DIR --fmus python``
    (the CLI itself; the native FMUs are tests/native's and tests/loop/test_native_loop.py's).

    Built in a subprocess so that the test process imports none of the FMU script modules (a
    pythonfmu FMU imports its script by module name at instantiation)."""
    dest = tmp_path_factory.mktemp("fmus")
    proc = subprocess.run([sys.executable, str(REPO / "build_fmus.py"), "--dest", str(dest), "--fmus", "python"],
                          capture_output=True, text=True, cwd=REPO, timeout=300)
    if proc.returncode != 0:
        pytest.fail(f"build_fmus.py failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return dest
