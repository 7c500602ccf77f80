"""benchmarks/_baseline.py: the temporary worktree of --baseline REV exists during the block and
is removed after it, also when the block raises; children import the tree they were started for."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import _baseline  # noqa: E402


def _worktrees() -> str:
    return subprocess.run(["git", "worktree", "list", "--porcelain"], cwd=ROOT, capture_output=True,
                          text=True, check=True).stdout


def test_baseline_tree_is_removed_even_on_error():
    with pytest.raises(RuntimeError, match="inside"):
        with _baseline.baseline_tree("HEAD") as tree:
            path = tree.root
            assert (path / "src" / "fobiped_fmu" / "__init__.py").is_file()
            assert str(path) in _worktrees()
            # a child of that tree imports fobiped_fmu from it (PYTHONPATH), and says so
            code = "import fobiped_fmu, sys; sys.path.insert(0, sys.argv[1]); import _baseline; " \
                   "_baseline.check_child_tree(); print(fobiped_fmu.__file__)"
            out = subprocess.run([sys.executable, "-c", code, str(ROOT / "benchmarks")], cwd=path,
                                 env=_baseline.child_env(tree), capture_output=True, text=True)
            assert out.returncode == 0, out.stderr
            assert Path(out.stdout.strip()).resolve().is_relative_to(path.resolve())
            raise RuntimeError("inside")
    assert not path.exists()
    assert str(path) not in _worktrees()


def test_unknown_revision_is_named():
    with pytest.raises(SystemExit, match="no-such-rev"):
        with _baseline.baseline_tree("no-such-rev-123"):
            pass
