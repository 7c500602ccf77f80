#!/usr/bin/env python3
"""The controller as one FMU, two ways: our export-controller against an fmu-manipulation-toolbox
container of the four controller FMUs; each next to TwoLinkWalker.fmu in the plain fmpy loop of
tests/loop/test_controller.py, compared with our Gauss-Seidel run.

    python benchmarks/controller_container.py --fmucontainer PATH/TO/fmucontainer [--stop 1.5]

The toolbox is not a dependency of the project (install it in a separate venv:
``pip install fmu-manipulation-toolbox==2.0`` and pass its ``fmucontainer``). The container is
described in the toolbox's JSON format, not from our SSP: ``sequential`` (the FMUs step in the
listed order gait, fopid, fsmc, estimator, each with the outputs just computed; the estimator ->
fsmc link goes backwards and so carries last step's d_hat, as in our master), no auto-wiring, the
plant signals as container inputs, ``tau`` as the output, and every parameter of the scenario as an
explicit ``start`` value (the SSP import drops parameter bindings). Prints max |q - q_GS| and the
wall time of each loop (a child process each: load, 1.5 s of steps, unload).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))  # the fmpy loop of tests/loop/test_controller.py

CTRL = ("gait", "fopid", "fsmc", "estimator")


def container_json(scenario: str, fmu_dir: Path, stop: float) -> dict:
    """The toolbox's container description of the scenario's controller FMUs (see module docstring)."""
    from fobiped_fmu.scenario.file import load_scenario
    from fobiped_fmu.loop.fmu_system import system_from_scenario

    sc = load_scenario(scenario, {"time.stop": stop})
    system = system_from_scenario(sc, fmu_dir)
    files = {c.name: c.fmu.name for c in system.components}
    start = []
    for c in system.components:
        if c.name in CTRL:
            params, problems = system.expanded_parameters(c, system.info(c.name))
            assert not problems, problems
            for k, v in params.items():
                text = str(v).lower() if isinstance(v, bool) else repr(v) if isinstance(v, float) else str(v)
                start.append([files[c.name], k, text])
    inputs, links = [], []
    for con in system.connections:
        a, av = con.source.split(".", 1)
        b, bv = con.target.split(".", 1)
        if a == "plant" and b in CTRL:
            inputs.append([av, files[b], bv])
        elif a in CTRL and b in CTRL:
            links.append([files[a], av, files[b], bv])
    m = sum(1 for con in system.connections if con.target.startswith("plant.tau["))
    return {"name": "ContainerController.fmu", "step_size": sc.step, "sequential": True, "auto_link": False,
            "auto_input": False, "auto_output": False, "auto_parameter": False,
            "fmu": [files[n] for n in CTRL if n in files], "input": inputs,
            "output": [[files["fsmc"], f"tau[{i}]", f"tau[{i}]"] for i in range(1, m + 1)],
            "link": links, "start": start}


def main(argv=None) -> int:
    from test_controller import LOOP, OURS, _child

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmucontainer", required=True, help="the toolbox's fmucontainer command")
    ap.add_argument("--scenario", default="two_link_fractional")
    ap.add_argument("--stop", type=float, default=1.5)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="fobiped_container_") as tmp:
        d = Path(tmp)
        subprocess.run([sys.executable, str(HERE.parent / "build_fmus.py"), "--dest", str(d)], check=True,
                       capture_output=True)
        (d / "container.json").write_text(json.dumps(container_json(args.scenario, d, args.stop), indent=1))
        t0 = time.perf_counter()
        subprocess.run([args.fmucontainer, "-container", "container.json", "-fmu-directory", str(d)], cwd=d,
                       check=True, capture_output=True)
        t_container = time.perf_counter() - t0
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "fobiped_fmu", "export-controller", args.scenario,
                        str(d / "OurController.fmu")], check=True, capture_output=True)
        t_ours = time.perf_counter() - t0
        print(f"build: container {t_container:.1f} s, export-controller {t_ours:.1f} s")
        _child(OURS, args.scenario, args.stop, d, d / "gs.npz", "cs")
        gs = np.load(d / "gs.npz")["q"]
        for label, fmu in (("container", "ContainerController.fmu"), ("export-controller", "OurController.fmu")):
            t0 = time.perf_counter()
            _child(LOOP, d / fmu, d, args.scenario, args.stop, d / f"{label}.npz", "cs")
            wall = time.perf_counter() - t0
            q = np.load(d / f"{label}.npz")["q"]
            print(f"{label:18s} max |q - q_GS| = {float(np.max(np.abs(q - gs))):.3g} rad, loop {wall:.1f} s "
                  f"({args.stop:g} s simulated, in a child process)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
