"""Regenerate the plain-numpy robot modules in src/fobiped_fmu/blocks/robots/_generated from the descriptions.

    python3 scripts/derive_robots.py           # write the modules
    python3 scripts/derive_robots.py --check   # exit 1 if a committed module differs
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fobiped_fmu.design.derive import generate
from fobiped_fmu.blocks.robots.descriptions import DESCRIPTIONS

OUT = Path(__file__).resolve().parents[1] / "src" / "fobiped_fmu" / "blocks" / "robots" / "_generated"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare instead of writing")
    args = ap.parse_args(argv)
    status = 0
    for name, (desc, _) in DESCRIPTIONS.items():
        src = generate(desc)
        path = OUT / f"{name}.py"
        if args.check:
            same = path.exists() and path.read_text() == src
            print(f"{path.name}: {'up to date' if same else 'DIFFERS'}")
            status |= 0 if same else 1
        else:
            path.write_text(src)
            print(f"wrote {path.name} ({len(src.splitlines())} lines)")
    return status


if __name__ == "__main__":
    sys.exit(main())
