#!/usr/bin/env python3
"""Build every FMU of fobiped_fmu (or the named ones) into fmus/ (or --dest) and validate each.

    python build_fmus.py [--dest DIR] [--stale] [NAME ...]

Each FMU is a pythonfmu script fmus/<NAME>.py bundling src/fobiped_fmu in its resources. After
building, fmpy's validation runs on each FMU; any problem makes the command exit with status 1,
naming the FMU and the problem. Prints the build time per FMU.
"""

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent / "src"))  # run from a checkout without install

from fobiped_fmu.fmi.build import BuildError, build_fmus  # noqa: E402
from fobiped_fmu.fmi.table import FMU_NAMES  # noqa: E402
from fobiped_fmu.fmi.fmi3 import ME_FMU_NAMES  # noqa: E402  (FMI 3.0 Model Exchange plants, pythonfmu3)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", metavar="NAME",
                    help=f"FMUs to build (default all: {', '.join(FMU_NAMES + ME_FMU_NAMES)})")
    ap.add_argument("--dest", default=None, help="destination directory (default fmus/)")
    ap.add_argument("--stale", action="store_true", help="only rebuild FMUs that are missing or out of date")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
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
    built = [r for r in reports if r.built]
    print(f"{len(built)} FMU(s) built, {len(reports) - len(built)} up to date, all valid "
          f"({time.perf_counter() - t0:.1f} s total) in {reports[0].path.parent if reports else args.dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
