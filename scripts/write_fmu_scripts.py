"""Regenerate the pythonfmu scripts fmus/<Name>.py from the block catalogue (fobiped_fmu.blocks.catalogue),
with the inputs' start values of each robot's default loop (fobiped_fmu.loop.starts.default_starts,
written to src/fobiped_fmu/fmi/default_starts.json first: the fmi layer reads it, it cannot compute it).

    python3 scripts/write_fmu_scripts.py          # then python3 build_fmus.py
"""

from pathlib import Path

from fobiped_fmu.fmi.scripts import write_default_starts, write_scripts
from fobiped_fmu.loop.starts import default_starts

if __name__ == "__main__":
    root = Path(__file__).resolve().parents[1]
    print(write_default_starts(default_starts()).relative_to(root))
    out = root / "fmus"
    for path in write_scripts(out):
        print(path.relative_to(out.parent))
