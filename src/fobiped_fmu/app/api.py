"""Python API: scenario -> FMUs -> co-simulation (or the reference loop) -> results folder.

    import fobiped_fmu
    res = fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 3.0}, out_dir="results/tl")
    res.summary["rmse"]          # {"1": ..., "2": ...} (rad)

``run(scenario, overrides=None, algorithm=None, reference=False, out_dir=None, progress=False,
fmu_dir=None, variant=None, animation=True, fmus=None) -> Result``:

* scenario: a name in scenarios/, a path to a TOML file, a dict or a Scenario; ``variant`` applies
  one of its [[variants]] (also ``"name:variant"``), then ``overrides`` (dotted keys,
  ``{"plant.kappa": -0.1}``).
* builds the FMUs it needs into ``fmu_dir`` (default: resources.default_fmu_dir(): fmus/ of a checkout,
  else a user cache folder) when they
  are missing or stale (fobiped_fmu.fmi.build, and fobiped_fmu.fmi.fmi3.build for the Model Exchange
  plant of ``plant_form = "me"``; in a subprocess: the test/host process must not import the FMU
  scripts), then runs the fmpy master with ``algorithm`` (default the scenario's
  [cosim] algorithm); ``reference=True`` runs the monolithic loop instead (no FMUs).
* ``fmus``: the kind of FMU, ``"native"`` (the C99 FMUs, in ``fmu_dir/native``) or ``"python"``
  (pythonfmu, in ``fmu_dir``); default ``$FOBIPED_FMUS``, else native where a C compiler is found
  (fobiped_fmu.fmi.build.run_kind; ``plant_form = "me"`` runs the pythonfmu3 plant: python).
* ``result.summary`` = metrics.summarize (rmse, impacts, fallen, estimator_error_rms, ...) plus
  ``wall_time_s`` (stepping loop), ``algorithm``, ``fmus`` (the kind that ran; None with
  reference), ``steps``, ``scenario`` (name) and, from the master, ``event_times`` (event-sync) /
  ``stopped_on``.
* with ``out_dir``: results.csv (``time``, then ``<instance>.<variable>``: the reference loop
  writes the same names for the same quantities, in the same order), summary.json and the PNG
  plots of :func:`fobiped_fmu.results.plots.plot_all` and the animated walk ``walk.gif`` (unless
  ``animation=False``; file names in ``summary["files"]``). The folder is
  checked and locked before the run and written atomically (:class:`OutputDir`): an interrupted
  or failed run leaves the previous folder as it was; a second run into a locked folder is refused.
* Ctrl-C during the co-simulation raises :class:`fobiped_fmu.cosim.interrupts.RunInterrupted` (a
  ``KeyboardInterrupt`` with the time reached ``t``) between steps; the FMUs are freed and the
  process carries on.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from fobiped_fmu.cosim import interrupts
from fobiped_fmu.results.result import Result
from fobiped_fmu.errors import BuildFailed, FobipedError, ParameterError, ScenarioError
from fobiped_fmu.files import new_staging_folder, publish
from fobiped_fmu.resources import default_fmu_dir  # $FOBIPED_FMU_DIR, fmus/ of a checkout, else a user cache
from fobiped_fmu.fmi.build import ensure_fmus  # noqa: F401  (the API's build entry point)
from fobiped_fmu.algorithm import Algorithm, as_algorithm
from fobiped_fmu.scenario.file import Scenario, list_scenarios, require_closed_loop, resolve_scenario


def run(scenario, overrides: dict | None = None, algorithm: str | None = None, reference: bool = False,
        out_dir: str | Path | None = None, progress: bool = False, fmu_dir: str | Path | None = None,
        variant: str | None = None, animation: bool = True, fmus: str | None = None) -> Result:
    """Run a closed-loop scenario; see the module docstring. The boundary: the scenario is
    resolved, checked and the algorithm validated here, once; what follows takes them as they are."""
    sc = resolve_scenario(scenario, overrides, variant)
    kind = None
    if reference:
        require_closed_loop(sc)
        alg = as_algorithm(algorithm, ScenarioError) if algorithm is not None else Algorithm.GAUSS_SEIDEL
    else:
        from fobiped_fmu.fmi.build import run_kind
        from fobiped_fmu.loop.fmu_system import check_scenario

        alg = as_algorithm(algorithm or sc.cosim["algorithm"], ScenarioError)
        check_scenario(sc)  # the closed loop and the FMUs' robot, before any build
        kind = run_kind(fmus, sc.plant_form)
    guard = OutputDir(out_dir) if out_dir is not None else None  # checked and locked before any work
    try:
        return _run(sc, alg, reference, guard, progress, fmu_dir, animation, kind)
    finally:
        if guard is not None:
            guard.close()


def _run(sc: Scenario, algorithm: Algorithm, reference: bool, guard: OutputDir | None, progress: bool, fmu_dir,
         animation: bool = True, kind: str | None = "python") -> Result:
    """The run of a Scenario and Algorithm that :func:`run` resolved and checked, on the FMUs of
    ``kind`` (python | native; None with reference)."""
    from fobiped_fmu.results.metrics import summarize

    if reference:
        from fobiped_fmu.loop.reference import run_reference_loop
        # the parallel stepping emulated under Jacobi; Gauss-Seidel (the reference semantics) else
        ref_alg = Algorithm.JACOBI if algorithm == Algorithm.JACOBI else Algorithm.GAUSS_SEIDEL
        res = run_reference_loop(sc, ref_alg, progress=progress, summarize=False)
        alg = "reference" if ref_alg == Algorithm.GAUSS_SEIDEL else "reference-jacobi"
        extra: dict = dict(res.summary)   # a fall: stopped_on, stop_time, fall_reason
    else:
        from fobiped_fmu.cosim import Master
        from fobiped_fmu.loop.fmu_system import fmu_names, wire_system

        names = fmu_names(sc)  # with plant_form = "me" the plant is the robot's Model Exchange FMU
        d = ensure_fmus(names.values(), fmu_dir, kind=kind)   # native: the folder's native/
        system = wire_system(sc, d, algorithm)
        # Ctrl-C: deferred while FMU code runs, raised as interrupts.RunInterrupted between steps
        with interrupts.deferred_sigint(), Master(system, step=sc.step, t0=sc.start, algorithm=algorithm) as master:
            res = master.run(sc.stop, record_every=int(sc.cosim.get("record_every", 1)), progress=progress)
            why = fall_reason(master.log) if "fallen" in str(res.summary.get("stopped_on", "")) else None
            if why:
                res.summary["fall_reason"] = why
        extra = dict(res.summary)
        alg = algorithm.value   # the summary's and the Result's plain name ("jacobi")
    res.scenario = sc
    res.algorithm = alg
    summary = summarize(res, sc)
    summary.update(extra)
    summary.update({"scenario": sc.name, "robot": sc.robot, "estimator": sc.estimator, "algorithm": alg,
                    "fmus": None if reference else kind,
                    "steps": int(res.steps), "wall_time_s": float(res.wall_time_s),
                    "step": sc.step, "stop": sc.stop})
    res.summary = summary
    if guard is not None:
        write_outputs(res, sc, guard.target, guard, animation=animation)
    return res


def fall_reason(log) -> str | None:
    """The reason the plant FMU gave for its fall, from a master's log ((instance, status, category,
    message) tuples: "...the robot has fallen by t = 0.001: hip height ... below fall_height ...")."""
    import re

    for inst, _, _, msg in reversed(list(log)):
        m = re.search(r"has fallen(?: by t = [^:]*)?: (.*)$", str(msg))
        if inst == "plant" and m:
            return " ".join(m.group(1).split())
    return None


#: the files a run writes besides its PNG plots (a folder holding only these may be replaced)
RESULT_FILES = ("results.csv", "summary.json", "walk.gif")


class OutputDir:
    """The results folder of one run, checked and locked *before* the run, written atomically.

    ``OutputDir(path)`` raises ParameterError (one line naming the folder) when the path is an
    existing file, its parent cannot be created or is not writable, or another run holds the
    folder's lock (``.<name>.lock`` beside it, an exclusive ``flock`` held until :meth:`close`).
    :meth:`stage` gives a fresh temporary folder beside the target; :meth:`commit` renames it into
    place (the previous folder is renamed aside first, then removed): a reader sees the complete
    previous folder or the complete new one, never a mix. :meth:`close` removes what was staged
    and not committed (an interrupted or failed run) and releases the lock.
    """

    def __init__(self, path: str | Path):
        self.target = Path(path).absolute()
        t = self.target
        if t.exists() and not t.is_dir():
            raise ParameterError(f"results folder {path}: exists and is not a folder")
        try:
            t.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ParameterError(f"results folder {path}: cannot create {t.parent}: {exc.strerror or exc}") from None
        if not os.access(t.parent, os.W_OK | os.X_OK) or (t.exists() and not os.access(t, os.W_OK | os.X_OK)):
            raise ParameterError(f"results folder {path}: not writable")
        if t.is_dir():  # it is replaced as a whole: only an empty folder or a previous run's results
            others = [p.name for p in t.iterdir()
                      if not (p.is_file() and (p.name in RESULT_FILES or p.suffix == ".png"))]
            if others or (any(t.iterdir()) and not (t / "summary.json").is_file()):
                raise ParameterError(f"results folder {path}: holds other files than a previous run's results "
                                     f"({', '.join(sorted(others)[:3]) or 'no summary.json'}); it would be replaced "
                                     "as a whole: choose a new or empty folder")
        self._staged: list[Path] = []
        self._lock = None
        try:
            import fcntl
        except ImportError:  # pragma: no cover  (no flock: no lock)
            return
        lock = self._lock_path = t.parent / f".{t.name}.lock"
        while True:  # the lock file is removed by its holder: lock it, then check it is still the file
            try:
                fh = open(lock, "a")
            except OSError as exc:
                raise ParameterError(f"results folder {path}: cannot create the lock {lock.name}: "
                                     f"{exc.strerror or exc}") from None
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                fh.close()
                raise ParameterError(f"results folder {path}: another run is writing into it "
                                     f"(lock {lock}); wait for it or choose another folder") from None
            try:
                if os.stat(lock).st_ino == os.fstat(fh.fileno()).st_ino:
                    break
            except FileNotFoundError:
                pass
            fh.close()
        self._lock = fh

    def stage(self) -> Path:
        d = new_staging_folder(self.target)
        self._staged.append(d)
        return d

    def commit(self, staged: Path) -> None:
        with interrupts.deferred_sigint():  # the two renames are not split by Ctrl-C
            publish(staged, self.target)
            self._staged.remove(staged)

    def close(self) -> None:
        import shutil

        for d in self._staged:
            shutil.rmtree(d, ignore_errors=True)
        self._staged.clear()
        if self._lock is not None:
            try:
                os.unlink(self._lock_path)  # while holding it (see __init__)
            except OSError:
                pass
            self._lock.close()  # releases the flock
            self._lock = None

    def __enter__(self) -> "OutputDir":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _jsonable(x: Any) -> Any:
    """Numbers, lists, dicts for json.dump; non-finite floats become None (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return x
    try:
        import numpy as np
        if isinstance(x, np.generic):
            x = x.item()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, int):
        return x
    return str(x)


def write_outputs(res: Result, sc: Scenario, out_dir: str | Path, guard: OutputDir | None = None,
                  animation: bool = True) -> dict[str, Path]:
    """results.csv, summary.json, the PNG plots and (animation) walk.gif into out_dir, atomically (:class:`OutputDir`:
    written into a folder beside it, then renamed into place); returns {kind: path}."""
    if guard is None:
        with OutputDir(out_dir) as g:
            return write_outputs(res, sc, out_dir, g, animation)
    staged = guard.stage()
    files = _write_into(res, sc, staged, animation)
    guard.commit(staged)
    return {k: guard.target / p.relative_to(staged) for k, p in files.items()}


def _write_into(res: Result, sc: Scenario, out: Path, animation: bool = True) -> dict[str, Path]:
    from fobiped_fmu.results import plots

    files: dict[str, Path] = {"csv": res.to_csv(out / "results.csv")}
    model = sc.robot_model()
    pngs = plots.plot_all(res, out, controlled=[int(c) for c in model.controlled], selection=model.S,
                          windows=sc.disturbance_windows(), impacts=res.summary.get("impacts", ()),
                          robot=model, title=sc.name, animation=animation)
    res.summary["files"] = ["results.csv", "summary.json"] + [p.name for p in pngs]
    path = out / "summary.json"
    with path.open("w") as fh:
        json.dump(_jsonable(res.summary), fh, indent=2, allow_nan=False)
        fh.write("\n")
    files["summary"] = path
    for p in pngs:
        files[p.stem] = p
    return files


__all__ = ["run", "ensure_fmus", "default_fmu_dir", "resolve_scenario", "write_outputs", "list_scenarios",
           "BuildFailed", "OutputDir"]
