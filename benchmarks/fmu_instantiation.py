#!/usr/bin/env python3
"""Instantiation time of each FMU in a fresh Python process (requirement: <= 1 s per FMU).

    python benchmarks/fmu_instantiation.py [--dir fmus] [NAME ...]

For each FMU a new interpreter extracts it, then times fmi2Instantiate + setupExperiment +
enterInitializationMode + exitInitializationMode (the first instance pays for importing numpy,
scipy and the bundled package) and a second instance in the same process; both are then
terminated and freed. Build first with
``python build_fmus.py``.
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
from fobiped_fmu.fmi.table import FMU_NAMES  # noqa: E402

CHILD = r"""
import json, sys, time
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

path = sys.argv[1]
md = read_model_description(path)
d = extract(path)
times, slaves = [], []
for i in range(2):
    t0 = time.perf_counter()
    # keep every FMU2Slave alive until its instance is freed: the instance calls back into the
    # logger structure the slave object owns (dropping it early corrupts the heap)
    f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=f"i{i}")
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    times.append(time.perf_counter() - t0)
    slaves.append(f)
for f in slaves:
    f.terminate()
    f.freeInstance()
print(json.dumps(times))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*")
    ap.add_argument("--dir", default=str(REPO / "fmus"))
    args = ap.parse_args()
    worst = 0.0
    print(f"{'FMU':26s} {'first (s)':>10s} {'second (s)':>11s}")
    for name in args.names or FMU_NAMES:
        path = Path(args.dir) / f"{name}.fmu"
        proc = subprocess.run([sys.executable, "-c", CHILD, str(path)], capture_output=True, text=True,
                              cwd="/", timeout=120)
        if proc.returncode != 0:
            print(f"{name:26s} FAILED: {proc.stderr.strip().splitlines()[-1:]}")
            worst = float("inf")
            continue
        first, second = json.loads(proc.stdout.strip().splitlines()[-1])
        worst = max(worst, first)
        print(f"{name:26s} {first:10.3f} {second:11.3f}")
    print(f"worst first instantiation: {worst:.3f} s (limit 1 s)")
    return 0 if worst <= 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
