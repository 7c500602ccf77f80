#!/usr/bin/env python3
"""Build every FMU of fobiped_fmu (or the named ones), both kinds, into fmus/ (or --dest) and validate each.

    python build_fmus.py [--dest DIR] [--stale] [--force] [--fmus all|python|native] [NAME ...]

pythonfmu kind: each FMU is a pythonfmu script fmus/<NAME>.py bundling src/fobiped_fmu in its
resources, built into DIR (every one rebuilt unless --stale). Native kind (C99 kernels,
fobiped_fmu.native.build): the co-simulation FMUs with a C kernel, built into DIR/native/ where a C
compiler is found (``$CC``, else cc/gcc/clang) and only when missing or stale (--force rebuilds
them); without a compiler one line says so and the pythonfmu kind still builds (exit status 0;
with --fmus native: 1). After building, fmpy's validation runs on each FMU; any problem makes the
command exit with status 1, naming the FMU and the problem. Prints the build time per FMU.
"""

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent / "src"))  # run from a checkout without install

from fobiped_fmu.fmi.build import (BuildError, build_fmus, build_native_fmus, kind_dir,  # noqa: E402
                                   native_unavailable)
from fobiped_fmu.fmi.table import FMU_NAMES  # noqa: E402
from fobiped_fmu.fmi.fmi3 import ME_FMU_NAMES  # noqa: E402  (FMI 3.0 Model Exchange plants, pythonfmu3)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", metavar="NAME",
                    help=f"FMUs to build (default all: {', '.join(FMU_NAMES + ME_FMU_NAMES)})")
    ap.add_argument("--dest", default=None, help="destination directory (default fmus/; native FMUs in DEST/native/)")
    ap.add_argument("--stale", action="store_true", help="only rebuild pythonfmu FMUs that are missing or out of date")
    ap.add_argument("--force", action="store_true", help="rebuild the native FMUs even when up to date")
    ap.add_argument("--fmus", dest="kind", choices=("all", "python", "native"), default="all",
                    help="which kind to build (default all: native too where a C compiler is found)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    built = fresh = 0
    folder = kind_dir(args.dest, "python")
    if args.kind in ("all", "python"):
        try:
            cs_names = [n for n in args.names if n not in ME_FMU_NAMES]
            me_names = [n for n in args.names if n in ME_FMU_NAMES]
            reports = []
            if cs_names or not args.names:
                reports += build_fmus(args.dest, cs_names or None, only_stale=args.stale, echo=print)
            if me_names or not args.names:
                from fobiped_fmu.fmi.fmi3.build import build_me_fmus
                reports += build_me_fmus(args.dest, me_names or None, only_stale=args.stale, echo=print)
        except BuildError as exc:
            print(f"build_fmus.py: {exc}", file=sys.stderr)
            return 1
        built += sum(r.built for r in reports)
        fresh += sum(not r.built for r in reports)
        folder = reports[0].path.parent if reports else folder
    kinds = "pythonfmu"
    if args.kind in ("all", "native"):
        why = native_unavailable()
        if why:
            print(f"build_fmus.py: {why}", file=sys.stderr if args.kind == "native" else sys.stdout)
            if args.kind == "native":
                return 1
        else:
            try:
                reports = build_native_fmus(args.dest, args.names, only_stale=not args.force, echo=print)
            except BuildError as exc:
                print(f"build_fmus.py: {exc}", file=sys.stderr)
                return 1
            built += sum(r.built for r in reports)
            fresh += sum(not r.built for r in reports)
            native = kind_dir(folder if args.kind == "all" else args.dest, "native")
            kinds = "native" if args.kind == "native" else f"pythonfmu; native in {native}"
            folder = native if args.kind == "native" else folder
    print(f"{built} FMU(s) built, {fresh} up to date, all valid ({kinds}; "
          f"{time.perf_counter() - t0:.1f} s total) in {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
