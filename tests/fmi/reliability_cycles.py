"""N instantiate/initialise/step/free cycles of one FMU in this process; prints the resident set
growth (kB) after a warm-up of 20 cycles, and ``survived``.

    python reliability_cycles.py FMU N
"""

import gc
import resource
import shutil
import sys
import tempfile
import time

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


def rss_kb() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def main(path: str, n: int) -> None:
    tmp = tempfile.mkdtemp()
    unzipped = extract(path, tmp)
    md = read_model_description(path)

    def cycle(i):
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName=f"c{i}")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        for k in range(3):
            fmu.doStep(k * 1e-3, 1e-3)
        fmu.terminate()
        fmu.freeInstance()

    for i in range(20):
        cycle(i)
    gc.collect()
    r0, t0 = rss_kb(), time.perf_counter()
    for i in range(n):
        cycle(i)
    gc.collect()
    r1 = rss_kb()
    print(f"cycles {n} seconds {time.perf_counter() - t0:.1f} rss_growth_kb {r1 - r0} per_cycle_kb {(r1 - r0) / n:.2f}")
    print("survived")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
