"""The ``fobiped`` command line: a thin layer over :mod:`fobiped_fmu.app.api`.

    fobiped build [--dest DIR] [--force] [--fmus all|python|native]
                                                  build the FMUs (co-simulation and Model Exchange;
                                                  native ones into DIR/native where a C compiler
                                                  is found) that are missing or stale
    fobiped run SCENARIO [--out DIR] [--algorithm jacobi|gauss-seidel|event-sync] [--reference]
                [--variant NAME] [--set KEY=VALUE ...] [--stop T] [--no-progress] [--no-animation]
                [--fmus native|python]
    fobiped validate [--dir DIR] [--fmus all|python|native]
                                                  fmpy validation of every FMU (exit 1 on a problem)
    fobiped list                                  scenarios with a one-line description
    fobiped report [--out FILE] [--quick] [--reference]   Markdown comparison with the paper
    fobiped export-controller SCENARIO OUT.fmu [--set K=V] [--variant NAME] [--native]
                                                  gait + FOPID + FSMC + estimator as one FMU (fobiped_fmu.loop.controller)
    fobiped demo                                  fractional relaxation demo (fobiped_fmu.app.demo)
    fobiped export-ssp SCENARIO OUT.ssp [--fmu-dir DIR] [--set K=V] [--swap fopid=Pid2] [--param fopid.Kd=0.2]
                [--fmus native|python] [--inline-parameters]
                                                  SSP 1.0 package of the closed system (fobiped_fmu.interop.ssp)
    fobiped sweep STUDY [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume | --force] [--keep-runs]
                [--fmus native|python]
                                                  a parameter study on Dask (fobiped_fmu.app.study, docs/sweep.md)

Errors in what the user gave (a missing scenario, an unknown key, a value of the wrong type or out
of range) end with exit status 2 and one line on stderr, no traceback. ``--set`` values are TOML
values (``plant.kappa=-0.1``, ``fopid.Kp=30``, ``fsmc.use_estimate=false``); a value that is not
valid TOML is taken as a string (``estimator=adaptive``).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import tomllib
from pathlib import Path

from fobiped_fmu.errors import FobipedError, ParameterError, ScenarioError, SystemError_, UsageError
from fobiped_fmu.files import atomic_write_text

USER_ERRORS = (ScenarioError, ParameterError, SystemError_)
FMU_KINDS = ("python", "native")   # = fobiped_fmu.fmi.build.FMU_KINDS (not imported: no fmpy at parse time)
FMUS_HELP = ("which FMUs: native (C99, in FMU_DIR/native) or python (pythonfmu); default $FOBIPED_FMUS, "
             "else native where a C compiler is found")
FMU_DIR_HELP = "FMU folder (default $FOBIPED_FMU_DIR, else fmus/ of a source checkout, else the user cache)"


def parse_set(items) -> dict:
    """``["plant.kappa=-0.1", "estimator=adaptive"]`` -> {"plant.kappa": -0.1, "estimator": "adaptive"}."""
    out = {}
    for item in items or ():
        if "=" not in item:
            raise UsageError(f"--set {item!r}: expected KEY=VALUE (e.g. plant.kappa=-0.1)")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key:
            raise UsageError(f"--set {item!r}: empty key")
        from fobiped_fmu.scenario.file import check_toml_text
        check_toml_text(f"--set {key}", text.strip(), UsageError)   # nesting and digits bounded first
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        out[key] = value
    return out


def _first_line(text: str, width: int = 110) -> str:
    line = " ".join(text.split())
    return line if len(line) <= width else line[: width - 3] + "..."


def _fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.4g}" if math.isfinite(x) else str(x)
    return str(x)


def _chan(d) -> str:
    if not d:
        return "-"
    return ", ".join(f"{k}: {_fmt(v)}" for k, v in d.items())


def _check_target(flag: str, path, folder: bool) -> Path:
    """UsageError (one line naming the flag) unless ``path`` can be written as a folder
    (``folder``) or a file: checked before any work."""
    p = Path(path)
    if folder and p.exists() and not p.is_dir():
        raise UsageError(f"{flag} {path}: exists and is not a folder")
    if not folder and p.is_dir():
        raise UsageError(f"{flag} {path}: is a folder; give a file name")
    anc = p if folder and p.exists() else p.absolute().parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise UsageError(f"{flag} {path}: {anc} is not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: {anc} is not writable")
    return p


# ------------------------------------------------------------------------------------ commands
def cmd_build(args) -> int:
    from fobiped_fmu.fmi.build import BuildError, build_fmus, build_native_fmus, kind_dir, native_unavailable
    from fobiped_fmu.fmi.fmi3.build import build_me_fmus
    from fobiped_fmu.app.api import default_fmu_dir

    dest = _check_target("--dest", args.dest, folder=True) if args.dest else default_fmu_dir()
    try:
        dest.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{'--dest ' if args.dest else 'FMU folder '}{dest}: cannot be created: "
                         f"{exc.strerror or exc}") from None
    reports, native = [], ""
    try:
        if args.fmus in ("all", "python"):  # the FMI 2.0 co-simulation FMUs, then the FMI 3.0 ME plants
            reports += build_fmus(dest, only_stale=not args.force, echo=print)
            reports += build_me_fmus(dest, only_stale=not args.force, echo=print)
        if args.fmus in ("all", "native"):  # the C99 FMUs into DEST/native, where a compiler is found
            why = native_unavailable()
            if why and args.fmus == "native":
                print(f"fobiped build: {why}", file=sys.stderr)
                return 1
            if why:
                print(f"native: {why}")
            else:
                reports += build_native_fmus(dest, only_stale=not args.force, echo=print)
                native = f" (native in {kind_dir(dest, 'native')})"
    except BuildError as exc:
        print(f"fobiped build: {exc}", file=sys.stderr)
        return 1
    built = sum(r.built for r in reports)
    print(f"{built} FMU(s) built, {len(reports) - built} up to date, all valid, in {dest}{native}")
    return 0


def cmd_run(args) -> int:
    from fobiped_fmu.app.api import run, resolve_scenario

    if args.out:
        _check_target("--out", args.out, folder=True)  # before any work
    if args.fmu_dir:
        _check_target("--fmu-dir", args.fmu_dir, folder=True)
    overrides = parse_set(args.set)
    if args.stop is not None:
        overrides["time.stop"] = args.stop
    sc = resolve_scenario(args.scenario, overrides, args.variant)   # a window past the stop: no metric
    out = Path(args.out) if args.out else Path("results") / sc.name.replace(":", "_")
    res = run(sc, algorithm=args.algorithm, reference=args.reference, out_dir=out,
              progress=not args.no_progress, fmu_dir=args.fmu_dir, animation=not args.no_animation,
              fmus=args.fmus)
    s = res.summary
    kind = f", {s['fmus']} FMUs" if s.get("fmus") else ""
    print(f"scenario {sc.name} ({sc.robot}, estimator {sc.estimator}), {s['algorithm']}{kind}, "
          f"{s['steps']} steps of {sc.step:g} s in {s['wall_time_s']:.2f} s")
    print(f"results: {out / 'results.csv'}")
    print(f"summary: {out / 'summary.json'}")
    pngs = [f for f in s.get("files", []) if f.endswith(".png")]
    print(f"plots:   {out}/ ({', '.join(pngs)})")
    if "walk.gif" in s.get("files", []):
        print(f"walk:    {out / 'walk.gif'} ({(out / 'walk.gif').stat().st_size / 1e6:.2f} MB)")
    if s.get("fall"):  # a fall ends the run: named before any metric (results.metrics.fall_text)
        print(f"the robot {s['fall']}")
    if s.get("no_metric"):  # a smoke run shorter than the window, a fall before it: ran, no metric
        print(f"no metric: {s['no_metric']}")
        print(f"impacts: {s['n_impacts']}; fallen: {'yes' if s['fallen'] else 'no'}")
        return 0
    clipped = f" (clipped to the run; scenario window {s['window_requested']})" if s.get("window_requested") else ""
    print(f"RMSE [rad] over {s['window']}{clipped}: {_chan(s['rmse'])}")
    print(f"estimator error RMS [N m] (vs P d, the disturbance in the sliding dynamics): "
          f"{_chan(s.get('estimator_error_rms'))}")
    print(f"peak |tau| [N m]: {_chan(s.get('peak_tau'))}")
    if s.get("chattering"):
        print(f"chattering [N m per sample]: {_chan(s['chattering']['rms_dtau'])}")
    print(f"impacts: {s['n_impacts']}; fallen: {'yes' if s['fallen'] else 'no'}"
          + (f" (stopped at t = {s['stop_time']:g} s)" if s.get("stop_time") is not None else ""))
    bad = [k for k, v in (s.get("rmse") or {}).items() if v is None or not math.isfinite(v)]
    if bad:  # NaN metrics never end with status 0
        why = "no sample in the metrics window" if s.get("window_empty") else "non-finite signals"
        print(f"fobiped run: failed: RMSE of joint(s) {', '.join(bad)} is not a number ({why}); "
              f"results kept in {out}", file=sys.stderr)
        return 1
    return 0


def cmd_validate(args) -> int:
    from fobiped_fmu.app.api import default_fmu_dir
    from fobiped_fmu.fmi.build import kind_dir, native_unavailable, stale_fmus, validate
    from fobiped_fmu.fmi.table import FMU_NAMES
    from fobiped_fmu.fmi.fmi3 import ME_FMU_NAMES
    from fobiped_fmu.fmi.fmi3.build import stale_me_fmus, validate_me

    d = Path(args.dir) if args.dir else default_fmu_dir()
    if args.dir and not d.is_dir():   # a folder the user named that is not there: a usage error, not a failure
        raise UsageError(f"--dir {args.dir}: {'is not a folder' if d.exists() else 'no such folder'}")
    bad = total = 0
    rebuild = " (stale: built from other sources; `fobiped build` rebuilds it)"
    if args.fmus in ("all", "python"):
        stale = (set(stale_fmus(d)) | set(stale_me_fmus(d))) if d.is_dir() else set(FMU_NAMES + ME_FMU_NAMES)
        names = FMU_NAMES + ME_FMU_NAMES
        total += len(names)
        for name in names:
            path = d / f"{name}.fmu"
            if not path.is_file():
                print(f"{name:26s} MISSING ({path}); run `fobiped build`")
                bad += 1
                continue
            problems = validate_me(path) if name in ME_FMU_NAMES else validate(path)
            note = rebuild if name in stale else ""
            if problems:
                bad += 1
                print(f"{name:26s} PROBLEMS: " + "; ".join(problems))
            else:
                print(f"{name:26s} valid{note}")
    if args.fmus in ("all", "native"):  # fmpy validation and the CoSimulation flags (fmi.build.validate)
        from fobiped_fmu.native.build import buildable_models, native_staleness

        nd = kind_dir(d, "native")
        why = native_unavailable()
        names = buildable_models()
        if not any(nd.glob("*.fmu")):   # none built here: one line; a failure only with --fmus native
            print(f"native: {why}" if why else f"native: none built in {nd} (`fobiped build` builds them)")
            if args.fmus == "native":
                return 1
            names = []
        total += len(names)
        for name in names:
            path = nd / f"{name}.fmu"
            if not path.is_file():
                print(f"{name:26s} native MISSING ({path}); run `fobiped build`")
                bad += 1
                continue
            problems = validate(path, "native")
            why = native_staleness(name, nd)
            note = f" (stale: {why}; `fobiped build` rebuilds it)" if why else ""
            if problems:
                bad += 1
                print(f"{name:26s} native PROBLEMS: " + "; ".join(problems))
            else:
                print(f"{name:26s} native valid{note}")
    print(f"{total - bad} of {total} FMUs valid in {d}")
    return 1 if bad else 0


def cmd_list(args) -> int:
    from fobiped_fmu.scenario.file import list_scenarios, load_scenario, scenarios_dir

    names = list_scenarios()
    if not names:
        print(f"no scenarios in {scenarios_dir()}")
        return 0
    width = max(len(n) for n in names)
    for name in names:
        try:
            sc = load_scenario(name)
            for v in sc.variants:   # a variant is validated when applied: the listing applies each
                sc.variant(v.name)
            desc = _first_line(sc.description) or "(no description)"
            extra = f" [variants: {', '.join(v.name for v in sc.variants)}]" if sc.variants else ""
        except FobipedError as exc:   # every problem of the file, on the one line of its name
            desc, extra = "INVALID: " + "; ".join(getattr(exc, "problems", None) or [str(exc)]), ""
        print(f"{name:{width}s}  {desc}{extra}")
    return 0


def cmd_report(args) -> int:
    from fobiped_fmu.app.report import build_report

    if args.out:
        _check_target("--out", args.out, folder=False)  # before the runs
    if args.fmu_dir:
        _check_target("--fmu-dir", args.fmu_dir, folder=True)
    text = build_report(quick=args.quick, reference=args.reference, fmu_dir=args.fmu_dir, algorithm=args.algorithm,
                        echo=lambda line: print(line, file=sys.stderr))
    if args.out:
        atomic_write_text(args.out, text)  # the previous report or the new one, never a partial one
        print(f"report written to {args.out}")
    else:
        print(text, end="")
    return 0


def cmd_export_ssp(args) -> int:
    from fobiped_fmu.interop.ssp import export_ssp

    _check_target("export-ssp OUT", args.out, folder=False)  # before any work
    if args.fmu_dir:
        _check_target("--fmu-dir", args.fmu_dir, folder=True)
    from fobiped_fmu.fmi.table import FMU_NAMES
    from fobiped_fmu.fmi.fmi3 import ME_FMU_NAMES

    swap = {}
    for item in args.swap:
        if "=" not in item:
            raise UsageError(f"--swap {item!r}: expected INSTANCE=FMU (e.g. fopid=Pid2)")
        inst, fmu = (x.strip() for x in item.split("=", 1))
        if fmu not in FMU_NAMES + ME_FMU_NAMES:   # before any build
            raise UsageError(f"--swap {item!r}: unknown FMU {fmu!r}; known: {', '.join(FMU_NAMES + ME_FMU_NAMES)}")
        swap[inst] = fmu
    params: dict = {}
    for key, value in parse_set(args.param).items():
        if "." not in key:
            raise UsageError(f"--param {key!r}: expected INSTANCE.NAME=VALUE (e.g. fopid.Kd=0.2)")
        inst, name = key.split(".", 1)
        params.setdefault(inst, {})[name] = value
    out = export_ssp(args.scenario, args.out, fmu_dir=args.fmu_dir, swap=swap, parameters=params,
                     overrides=parse_set(args.set), fmus=args.fmus, inline_parameters=args.inline_parameters)
    print(f"wrote {out}")
    return 0


def cmd_export_controller(args) -> int:
    from fobiped_fmu.loop.controller import export_controller

    _check_target("export-controller OUT", args.out, folder=False)  # before any work
    export_controller(args.scenario, args.out, overrides=parse_set(args.set), variant=args.variant, echo=print,
                      native=args.native)
    return 0


def cmd_sweep(args) -> int:
    from fobiped_fmu.app.study import sweep

    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: need at least 1")
    if args.out:
        _check_target("--out", args.out, folder=True)  # before any work
    if args.fmu_dir:
        _check_target("--fmu-dir", args.fmu_dir, folder=True)
    table = sweep(args.study, out_dir=args.out, workers=args.workers, scheduler=args.scheduler,
                  resume=args.resume, force=args.force, keep_runs=args.keep_runs, fmu_dir=args.fmu_dir, fmus=args.fmus,
                  echo=lambda line: print(line, flush=True))
    c = table.counts()
    print("runs: " + ", ".join(f"{k} {v}" for k, v in c.items() if v))
    print(f"table:   {table.csv}")
    if table.summary:
        print(f"summary: {table.summary}")
    if table.plots:
        print(f"plots:   {', '.join(p.name for p in table.plots)}")
    return 0


def cmd_demo(args) -> int:
    from fobiped_fmu.app import demo

    demo.main()
    return 0


# ------------------------------------------------------------------------------------ parser
def build_parser() -> argparse.ArgumentParser:
    from fobiped_fmu.algorithm import ALGORITHMS   # the names; the master (fmpy) is not imported

    ap = argparse.ArgumentParser(prog="fobiped", description="Fractional-order robust control of walking "
                                 "robots as FMI co-simulation (scenarios -> FMUs -> fmpy master -> results).")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("build", help="build the FMUs that are missing or stale")
    p.add_argument("--dest", help="destination folder" + FMU_DIR_HELP[len("FMU folder"):])
    p.add_argument("--force", action="store_true", help="rebuild every FMU")
    p.add_argument("--fmus", choices=("all",) + FMU_KINDS, default="all",
                   help="which kind: pythonfmu, native (C99, into DEST/native; needs a C compiler, cc or $CC), "
                        "or all (default: native too where a compiler is found)")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("run", help="run a scenario, write results.csv, summary.json and plots")
    p.add_argument("scenario", help="scenario name (see `fobiped list`), NAME:VARIANT, or a .toml path")
    p.add_argument("--out", help="results folder (default results/<scenario>)")
    p.add_argument("--algorithm", choices=ALGORITHMS, help="master algorithm (default: the scenario's)")
    p.add_argument("--reference", action="store_true", help="run the monolithic reference loop, no FMUs")
    p.add_argument("--variant", help="one of the scenario's [[variants]]")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. plant.kappa=-0.1 (repeatable)")
    p.add_argument("--stop", type=float, help="stop time (s), same as --set time.stop=T")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-animation", action="store_true", help="no walk.gif (the animated walk)")
    p.add_argument("--fmu-dir", help=FMU_DIR_HELP)
    p.add_argument("--fmus", choices=FMU_KINDS, help=FMUS_HELP)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("validate", help="fmpy validation of every FMU")
    p.add_argument("--dir", help=FMU_DIR_HELP)
    p.add_argument("--fmus", choices=("all",) + FMU_KINDS, default="all",
                   help="which kind (default all: the native ones in DIR/native too)")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("list", help="list the scenarios")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("report", help="Markdown comparison tables with the paper, from fresh runs")
    p.add_argument("--out", help="write the report to FILE (default: stdout)")
    p.add_argument("--algorithm", choices=ALGORITHMS, default=None,
                   help="master algorithm for every case (default: each scenario's)")
    p.add_argument("--quick", action="store_true", help="short runs (stop at the report's QUICK_STOP)")
    p.add_argument("--reference", action="store_true", help="use the reference loop instead of the FMUs")
    p.add_argument("--fmu-dir", help=FMU_DIR_HELP)
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("export-ssp", help="write the scenario's closed system as an SSP 1.0 package (.ssp)")
    p.add_argument("scenario", help="scenario name, NAME:VARIANT, or a .toml path")
    p.add_argument("out", help="the .ssp file to write")
    p.add_argument("--fmu-dir", help=FMU_DIR_HELP)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override (repeatable)")
    p.add_argument("--swap", action="append", default=[], metavar="INSTANCE=FMU",
                   help="run INSTANCE on another FMU, e.g. fopid=Pid2 (repeatable)")
    p.add_argument("--param", action="append", default=[], metavar="INSTANCE.NAME=VALUE",
                   help="set a component parameter, e.g. fopid.Kd=0.2 (repeatable)")
    p.add_argument("--fmus", choices=FMU_KINDS, help=FMUS_HELP)
    p.add_argument("--inline-parameters", action="store_true",
                   help="each component's FMU copy also carries its bound parameter values as start values "
                        "(for hosts that drop ParameterBindings); the default package is standard SSP")
    p.set_defaults(func=cmd_export_ssp)

    p = sub.add_parser("export-controller", help="the scenario's controller (gait, FOPID, FSMC, estimator) "
                       "as one FMI 2.0 co-simulation FMU")
    p.add_argument("scenario", help="scenario name, NAME:VARIANT, or a .toml path")
    p.add_argument("out", help="the .fmu file to write (its stem is the model identifier when valid)")
    p.add_argument("--variant", help="one of the scenario's [[variants]]")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override (repeatable)")
    p.add_argument("--native", action="store_true", help="a native (C99) FMU: the blocks' C kernels composed "
                   "in one, no Python in the host (needs a C compiler)")
    p.set_defaults(func=cmd_export_controller)

    p = sub.add_parser("sweep", help="run a parameter study (studies/*.toml) on Dask, write sweep.csv, plots")
    p.add_argument("study", help="study name (studies/ or $FOBIPED_STUDIES) or a .toml path")
    p.add_argument("--out", help="results folder (default results/sweep/<study>)")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: the machine's cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://host:8786")
    again = p.add_mutually_exclusive_group()   # an existing DIR/sweep.csv is never discarded: one of them
    again.add_argument("--resume", action="store_true", help="keep the finished rows of DIR/sweep.csv")
    again.add_argument("--force", action="store_true", help="start afresh; an existing DIR/sweep.csv is kept "
                       "as DIR/sweep.<its time>.csv")
    p.add_argument("--keep-runs", action="store_true", help="keep each run's results folder in DIR/runs/")
    p.add_argument("--fmu-dir", help="FMU folder (default fmus/ or $FOBIPED_FMU_DIR)")
    p.add_argument("--fmus", choices=FMU_KINDS, help=FMUS_HELP)
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("demo", help="fractional relaxation demo (writes results/demo/relaxation.png)")
    p.set_defaults(func=cmd_demo)
    return ap


def main(argv=None) -> int:
    """Run the command line; returns the exit status (the console entry point exits with it).

    As the console entry point (``argv`` None) the output streams are flushed before returning.
    """
    rc = _main(argv)
    if argv is None:
        sys.stdout.flush()
        sys.stderr.flush()
    return rc


def _stdout_closed() -> bool:
    """Whether stdout is a pipe whose reader has gone (poll reports an error on it)."""
    try:
        import select
        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(ev & select.POLLERR for _, ev in poll.poll(0))
    except (AttributeError, OSError, ValueError):   # no poll here, or no stdout file: assume it was stdout
        return True


def _main(argv=None) -> int:
    if argv is None:  # the console entry point: SIGTERM unwinds like Ctrl-C (temporary folders removed)
        from fobiped_fmu.cosim.interrupts import raise_on_sigterm

        raise_on_sigterm()
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"fobiped {args.command}: {exc}", file=sys.stderr)
        return 2
    except USER_ERRORS as exc:
        msg = " ".join(str(exc).split())
        print(f"fobiped {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"fobiped {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:   # stdout closed by its reader (`fobiped list | head -1`): not a failure
        if not _stdout_closed():
            raise
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # the final flush goes nowhere
        return 128 + int(signal.SIGPIPE)
    except FobipedError as exc:  # a failure while running (build, FMU step): one line, status 1
        msg = " ".join(str(exc).split())
        print(f"fobiped {args.command}: failed: {type(exc).__name__}: {msg}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:  # one line; interrupts.RunInterrupted knows the time reached
        from fobiped_fmu.cosim.interrupts import last_signal

        t = getattr(exc, "t", None)
        what = "terminated" if last_signal[0] == signal.SIGTERM else "interrupted"
        print(f"fobiped {args.command}: {what}" + (f" at t = {t:.6g} s" if t is not None else ""),
              file=sys.stderr)
        return 128 + int(last_signal[0])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
