"""Regenerate the robot models from the descriptions: the plain-Python modules in
src/fobiped_fmu/blocks/robots/_generated and their C99 twins in src/fobiped_fmu/native/c/generated.

    python3 scripts/derive_robots.py                 # write the modules (.py and .c)
    python3 scripts/derive_robots.py --check         # exit 1 if a committed file differs
    python3 scripts/derive_robots.py --out-dir DIR   # write both kinds into DIR instead (tests)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fobiped_fmu.design.derive import generate_sources
from fobiped_fmu.blocks.robots.descriptions import DESCRIPTIONS

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "src" / "fobiped_fmu" / "blocks" / "robots" / "_generated"
OUT_C = ROOT / "src" / "fobiped_fmu" / "native" / "c" / "generated"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare instead of writing")
    ap.add_argument("--out-dir", type=Path, default=None, help="write every file into this directory")
    args = ap.parse_args(argv)
    status = 0
    for name, (desc, cls) in DESCRIPTIONS.items():
        py, c = generate_sources(desc, cls)
        for src, path in ((py, OUT / f"{name}.py"), (c, OUT_C / f"{name}.c")):
            if args.out_dir is not None:
                path = args.out_dir / path.name
            if args.check:
                same = path.exists() and path.read_text() == src
                print(f"{path.name}: {'up to date' if same else 'DIFFERS'}")
                status |= 0 if same else 1
            else:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(src)
                print(f"wrote {path.name} ({len(src.splitlines())} lines)")
    return status


if __name__ == "__main__":
    sys.exit(main())
