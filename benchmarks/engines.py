#!/usr/bin/env python3
"""Per-step cost of each engine on the two-link paper system (two_link_fractional), in one run.

    python benchmarks/engines.py [--stop 3.0] [--fmu-dir DIR] [--fmus python,native] [--native-dir DIR]
                                 [--scenario two_link_fractional]

Exports the scenario's closed system as an .ssp (fobiped_fmu.interop.ssp) and runs it, each engine in its
own child process (fobiped_fmu.interop.engines.run_isolated), at 1 ms for --stop seconds (the walker falls
at 1.586 s under Jacobi; after that the plant holds its state but every FMU is still stepped, so
the cost per step stays representative). Stepping time only (no loading); every run records
plant.q[1], plant.q[2] at every step, except the row marked "no recording" (libcosim without its
time-series observer). Prints a Markdown table: engine, algorithm, us per step, x our Jacobi.
With ``--fmus python,native`` every engine runs the SSP twice, one after the other: as exported
(pythonfmu FMUs) and with its FMUs replaced by the native FMUs of the same model identifiers
(:func:`native_ssp`; the SSD is unchanged: both kinds declare the same variables).
"""

import argparse
import statistics
import sys
import tempfile
import zipfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from fobiped_fmu.interop.engines import run_isolated  # noqa: E402
from fobiped_fmu.interop.ssp import export_ssp  # noqa: E402


def native_ssp(ssp: Path, native_dir: Path, out: Path) -> Path:
    """A copy of the SSP ``ssp`` whose FMUs are the native FMUs of the same model identifiers
    (``native_dir/<name>.fmu``: the same variables, value references and start values, so the SSD
    and its parameter bindings stay as they are)."""
    with zipfile.ZipFile(ssp) as zin, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            name = Path(item.filename).name
            if item.filename.endswith(".fmu"):
                native = native_dir / name
                if not native.is_file():
                    raise SystemExit(f"{native} is missing: build the native FMUs first")
                zout.write(native, item.filename)
            else:
                zout.writestr(item, zin.read(item))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=3.0)
    ap.add_argument("--fmu-dir", default=None)
    ap.add_argument("--fmus", default="python",
                    help="FMU kinds, comma-separated: python, native (the same SSP with the native FMUs of "
                         "--native-dir, default fmus/native); the kinds alternate per engine")
    ap.add_argument("--native-dir", default=str(Path(__file__).resolve().parents[1] / "fmus" / "native"))
    ap.add_argument("--scenario", default="two_link_fractional")
    ap.add_argument("--repeat", type=int, default=1, help="runs per engine and kind (median; default 1)")
    args = ap.parse_args(argv)
    rec = ["plant.q[1]", "plant.q[2]"]
    kinds = args.fmus.split(",")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        try:   # export_ssp(fmus=) where it exists (its default kind may be native): the pythonfmu kind
            ssp = export_ssp(args.scenario, Path(tmp) / "system.ssp", fmu_dir=args.fmu_dir, fmus="python")
        except TypeError:
            ssp = export_ssp(args.scenario, Path(tmp) / "system.ssp", fmu_dir=args.fmu_dir)
        ssps = {"python": ssp}
        if "native" in kinds:
            ssps["native"] = native_ssp(ssp, Path(args.native_dir), Path(tmp) / "system_native.ssp")
        for kind, path in ssps.items():   # which FMUs each SSP holds (a native FMU has no pythonfmu resources)
            with zipfile.ZipFile(path) as z:
                fmus = [n for n in z.namelist() if n.endswith(".fmu")]
                with zipfile.ZipFile(z.open(fmus[0])) as f:
                    py = any("pythonfmu" in n or n.endswith(".py") for n in f.namelist())
            if py != (kind == "python"):
                raise SystemExit(f"the {kind} SSP holds {'pythonfmu' if py else 'native'} FMUs")
        for engine, record, label in (("fobiped-jacobi", rec, "fobiped (fmpy master), Jacobi"),
                                      ("fobiped-gauss-seidel", rec, "fobiped (fmpy master), Gauss-Seidel"),
                                      ("libcosim", rec, "libcosim 0.0.6 (libcosimpy), fixed-step Jacobi, 1 worker thread"),
                                      ("libcosim", [], "libcosim, no recording"),
                                      ("ecos", rec, "ecos 0.7.2 (ecospy), Jacobi, Python step loop")):
            for kind in kinds:
                us, load = [], []
                for _ in range(args.repeat):
                    res = run_isolated(engine, ssps[kind], 1e-3, args.stop, record)
                    us.append(res.per_step_us)
                    load.append(res.info.get("load_s", float("nan")))
                rows.append((label, kind, statistics.median(us), statistics.median(load), min(us), max(us)))
                print(f"  {label} [{kind}]: {us} us/step", file=sys.stderr, flush=True)
    base = {k: next(r[2] for r in rows if r[1] == k) for k in kinds}
    print(f"{args.scenario} (its FMUs and a Disturbance FMU), h = 1 ms, {int(round(args.stop / 1e-3))} steps, "
          f"median of {args.repeat} (min-max)\n")
    print("| engine | FMUs | us per step (min-max) | x real time | x fobiped Jacobi (same FMUs) | load + init (s) |")
    print("|---|---|---:|---:|---:|---:|")
    for label, kind, us, load, lo, hi in rows:
        print(f"| {label} | {kind} | {us:.1f} ({lo:.0f}-{hi:.0f}) | {1e3 / us:.1f} | {us / base[kind]:.2f} | {load:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
