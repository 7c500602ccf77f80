"""Regenerate the pythonfmu scripts fmus/<Name>.py from the block catalogue (fobiped_fmu.blocks.catalogue).

    python3 scripts/write_fmu_scripts.py          # then python3 build_fmus.py
"""

from pathlib import Path

from fobiped_fmu.fmi.scripts import write_scripts

if __name__ == "__main__":
    out = Path(__file__).resolve().parents[1] / "fmus"
    for path in write_scripts(out):
        print(path.relative_to(out.parent))
