"""Shared machinery of the benchmarks' ``--baseline REV`` comparison.

A benchmark given ``--baseline REV`` measures two source trees in one run: the git revision REV,
checked out into a temporary git worktree (:func:`baseline_tree`, removed at the end, also on an
error or Ctrl-C), and the working tree this script belongs to. Every measurement runs in a child
process (:func:`run_child`): the benchmark script itself, with ``PYTHONPATH=<tree>/src`` so that
``fobiped_fmu`` is imported from that tree (the child checks it), printing one JSON line. The
measurement code is the working tree's script, so both trees are measured the same way; it calls
only the API that exists in both (a child that needs more must look the API up, see cosim.py).
The two trees alternate per repetition (A B, B A, A B, ...), so that load from other processes on
a shared machine hits both alike; a speed-up is taken per repetition (REV / working tree) and the
median and spread over the repetitions are printed.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent  # the working tree
CHILD_FLAG = "--child"


@dataclass(frozen=True)
class Tree:
    """A source tree to measure: ``label`` in the tables, ``root`` its checkout."""

    label: str
    root: Path

    @property
    def src(self) -> Path:
        return self.root / "src"

    @property
    def fmu_dir(self) -> Path:
        return self.root / "fmus"


def _git(*args: str, cwd: Path = ROOT) -> str:
    r = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"git {' '.join(args)} failed: {r.stderr.strip() or r.stdout.strip()}")
    return r.stdout.strip()


@contextlib.contextmanager
def baseline_tree(rev: str):
    """Check REV out (detached) into a temporary git worktree; yield its Tree; remove it after.

    The worktree is removed on every exit (normal, exception, Ctrl-C, SIGTERM: SIGTERM is turned
    into SystemExit for the duration so that this ``finally`` runs).
    """
    commit = _git("rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}")
    tmp = Path(tempfile.mkdtemp(prefix="fobiped_baseline_"))
    path = tmp / f"rev-{commit[:10]}"
    old_term = signal.getsignal(signal.SIGTERM)

    def on_term(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_term)
    added = False
    try:
        _git("worktree", "add", "--detach", str(path), commit)
        added = True
        yield Tree(f"{rev}", path)
    finally:
        if added:
            subprocess.run(["git", "worktree", "remove", "--force", str(path)], cwd=ROOT,
                           capture_output=True, text=True)
        shutil.rmtree(tmp, ignore_errors=True)
        subprocess.run(["git", "worktree", "prune"], cwd=ROOT, capture_output=True, text=True)
        signal.signal(signal.SIGTERM, old_term)


def working_tree() -> Tree:
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    head = _git("rev-parse", "--short", "HEAD")
    return Tree(f"work ({head}{'+' if dirty else ''})", ROOT)


def child_env(tree: Tree) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree.src)
    env["FOBIPED_BENCH_TREE"] = str(tree.src)
    return env


def check_child_tree() -> None:
    """In a child: fail unless fobiped_fmu was imported from the tree it was started for."""
    want = os.environ.get("FOBIPED_BENCH_TREE")
    if not want:
        return
    import fobiped_fmu

    got = Path(fobiped_fmu.__file__).resolve().parent.parent
    if got != Path(want).resolve():
        raise SystemExit(f"benchmark child: fobiped_fmu imported from {got}, expected {want}")


def build_fmus(tree: Tree, names: list[str]) -> None:
    """Build the named FMUs of a tree with that tree's build_fmus.py into its fmus/ (stale only)."""
    print(f"[baseline] {tree.label}: build_fmus.py --stale {' '.join(names)}", file=sys.stderr, flush=True)
    r = subprocess.run([sys.executable, "build_fmus.py", "--stale", *names], cwd=tree.root,
                       env=child_env(tree), capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{tree.label}: build_fmus.py failed:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")


def run_child(tree: Tree, script: Path, args: list[str]) -> dict:
    """Run ``script --child ARGS`` with the tree's sources; its last stdout line is JSON."""
    r = subprocess.run([sys.executable, str(script), CHILD_FLAG, *args], cwd=tree.root,
                       env=child_env(tree), capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{tree.label}: benchmark child {' '.join(args)} failed (exit {r.returncode}):\n"
                         f"{r.stderr[-3000:]}")
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    if not lines:
        raise SystemExit(f"{tree.label}: benchmark child {' '.join(args)} printed nothing")
    return json.loads(lines[-1])


def interleaved(trees: tuple[Tree, Tree], repeat: int, measurements: list, measure) -> dict:
    """For each repetition and measurement: measure(tree, m) for both trees, order alternating.

    Returns {(tree label, m): [result per repetition]}.
    """
    out: dict = {}
    total = repeat * len(measurements) * 2
    done = 0
    for r in range(repeat):
        pair = trees if r % 2 == 0 else trees[::-1]
        for m in measurements:
            for tree in pair:
                done += 1
                print(f"[baseline] {done}/{total} rep {r + 1} {tree.label} {m}", file=sys.stderr, flush=True)
                out.setdefault((tree.label, m), []).append(measure(tree, m, r))
    return out


def median_spread(values: list[float], fmt: str = "{:.3f}") -> tuple[float, str]:
    med = statistics.median(values)
    spread = f"{fmt.format(min(values))}-{fmt.format(max(values))}" if len(values) > 1 else ""
    return med, spread


def speedups(base: list[float], work: list[float]) -> list[float]:
    """Per repetition: baseline time / working-tree time (> 1: the working tree is faster)."""
    return [b / w if w > 0 else float("inf") for b, w in zip(base, work)]
