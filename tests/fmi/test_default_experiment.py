"""Every FMU declares a DefaultExperiment, so a host with no settings steps it at 1 ms.

Each FMU runs through ``fmpy.simulate_fmu(path)`` with no other argument, each in its own child
process: fmpy extracts an FMU to a temporary folder and deletes it afterwards, while the FMU's
bundled fobiped_fmu stays imported from there, so a second FMU in the same process would import
from a deleted folder (this is fmpy's one-call-per-FMU usage, not a limitation of our master).
The child exits normally (the binaries' exit-time double release is compensated:
fobiped_fmu.fmi.compat, bug 5).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from fmpy import read_model_description

from fobiped_fmu.fmi.params import DEFAULT_EXPERIMENT
from fobiped_fmu.fmi.table import FMU_NAMES
from fobiped_fmu.fmi.fmi3 import ME_FMU_NAMES

CODE = """
import json, sys, numpy as np, fmpy
r = fmpy.simulate_fmu(sys.argv[1])
t = np.asarray(r["time"])
print(json.dumps({"n": len(t), "t0": t[0], "t1": t[-1], "dmin": float(np.diff(t).min()),
                  "dmax": float(np.diff(t).max()), "finite": bool(all(np.isfinite(r[n]).all()
                  for n in r.dtype.names))}), flush=True)
"""


def _simulate(path):
    proc = subprocess.run([sys.executable, "-c", CODE, str(path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{path.name}: {proc.stderr[-2000:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("name", FMU_NAMES + ME_FMU_NAMES)
def test_declares_default_experiment(fmu_dir, name):
    exp = read_model_description(str(fmu_dir / f"{name}.fmu")).defaultExperiment
    assert exp is not None, name
    assert float(exp.startTime) == DEFAULT_EXPERIMENT["start_time"] == 0.0
    assert float(exp.stepSize) == DEFAULT_EXPERIMENT["step_size"] == 1e-3
    # fmpy keeps at most 1000 output intervals: a longer default stop would coarsen its step
    assert float(exp.stopTime) == DEFAULT_EXPERIMENT["stop_time"]
    assert (float(exp.stopTime) - float(exp.startTime)) / float(exp.stepSize) <= 1000 + 1e-9


@pytest.mark.parametrize("name", FMU_NAMES)
def test_cs_fmu_runs_with_fmpy_defaults_at_1ms(fmu_dir, name):
    r = _simulate(fmu_dir / f"{name}.fmu")
    assert r["t0"] == 0.0 and r["t1"] == pytest.approx(1.0, abs=1e-12)
    assert r["n"] == 1001
    # every communication step 1 ms (to rounding of the accumulated time)
    assert r["dmin"] == pytest.approx(1e-3, abs=1e-12) and r["dmax"] == pytest.approx(1e-3, abs=1e-12)
    assert r["finite"]


@pytest.mark.parametrize("name", ME_FMU_NAMES)
def test_me_plant_runs_with_fmpy_defaults(fmu_dir, name):
    """Model Exchange: fmpy's CVode, output at 1 ms; unactuated, the walker falls and the FMU ends
    the run (terminateSimulation) before 1 s, so only the grid and the run are checked."""
    r = _simulate(fmu_dir / f"{name}.fmu")
    assert r["t0"] == 0.0 and 0.1 < r["t1"] <= 1.0 + 1e-12
    assert r["dmax"] <= 1e-3 + 1e-12
    assert r["finite"]
