#!/usr/bin/env python3
"""The floor of an FMI call through pythonfmu 0.7.0 and fmpy, against our FMUs' calls, in one run.

    python benchmarks/fmi_floor.py [--calls N] [--repeat R]

Builds (in a temporary folder, with pythonfmu's own builder) an FMU whose Python does nothing: one
Real input, four Real outputs, ``do_step`` returning True, pythonfmu's stock accessors. Then, in
this process, times N calls of each kind through fmpy's FMU2Slave:

* ``setReal`` of 1 value, ``getReal`` of 1 and of 4 values, ``doStep``, on that FMU:
  the cost of fmpy's ctypes call plus pythonfmu's C++ binary calling into Python, with no work;
* the same four calls as the master makes them (``raw``: fmpy's ctypes functions ``dll.fmi2SetReal``
  etc. on preallocated arrays, fobiped_fmu.cosim.adapter), which skip fmpy's per-call array
  building;
* all of these on our TwoLinkGait.fmu (a sampled block: inputs impact_count,
  last_impact_time, outputs q_d, qdot_d; its doStep runs the gait's step), for comparison, and on
  the native C TwoLinkGait.fmu of ``--native-dir`` (default fmus/native/) when it is there: the
  cost of fmpy's ctypes call itself, with a C function behind it.

Then, for each FMU of the two loops' Gauss-Seidel systems, the cost of our wrapper: a raw doStep
with the core's step replaced by one that does nothing, minus the empty FMU's raw doStep.

Prints the median per call (µs) over R repetitions and the spread, and the floor of one
Gauss-Seidel step of either loop: its count of FMI calls per step (from the master's plan,
fobiped_fmu.cosim) times the empty FMU's cost per raw call kind (its fastest repetition). A co-simulation cannot step faster
than that floor with pythonfmu 0.7.0, whatever its blocks do.
"""

from __future__ import annotations

import argparse
import ctypes
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

EMPTY = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class Empty(Fmi2Slave):
    """An FMU that does nothing (benchmarks/fmi_floor.py)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y1 = self.y2 = self.y3 = self.y4 = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        for i in range(1, 5):
            self.register_variable(Real(f"y{i}", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
'''


def build_empty(dest: Path) -> Path:
    script = dest / "Empty.py"
    script.write_text(EMPTY)
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(dest)],
                   check=True, capture_output=True, text=True)
    return dest / "Empty.fmu"


def open_fmu(path: Path, name: str):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return fmu, vr


def per_call_us(fn, calls: int) -> float:
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls * 1e6


def measure(fmu, ins1, outs1, outs4, calls, step):
    t = [0.0]

    def do_step():
        fmu.doStep(t[0], step)
        t[0] += step

    # the master's form (fobiped_fmu.cosim.adapter.Block): the raw ctypes functions on
    # preallocated value-reference and value arrays, no fmpy method in between
    dll, handle = fmu.dll, fmu.component
    vr1, val1 = (ctypes.c_uint * 1)(*ins1), (ctypes.c_double * 1)(0.0)
    vro1, out1 = (ctypes.c_uint * 1)(*outs1), (ctypes.c_double * 1)()
    vro4, out4 = (ctypes.c_uint * 4)(*outs4), (ctypes.c_double * 4)()
    set_raw, get_raw, step_raw = dll.fmi2SetReal, dll.fmi2GetReal, dll.fmi2DoStep

    def do_step_raw():
        step_raw(handle, t[0], step, 1)
        t[0] += step

    return {"setReal x1": per_call_us(lambda: fmu.setReal(ins1, [0.0] * len(ins1)), calls),
            "getReal x1": per_call_us(lambda: fmu.getReal(outs1), calls),
            "getReal x4": per_call_us(lambda: fmu.getReal(outs4), calls),
            "doStep": per_call_us(do_step, calls),
            "raw setReal x1": per_call_us(lambda: set_raw(handle, vr1, 1, val1), calls),
            "raw getReal x1": per_call_us(lambda: get_raw(handle, vro1, 1, out1), calls),
            "raw getReal x4": per_call_us(lambda: get_raw(handle, vro4, 4, out4), calls),
            "raw doStep": per_call_us(do_step_raw, calls)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--fmu-dir", default=str(REPO / "fmus"))
    ap.add_argument("--native-dir", default=str(REPO / "fmus" / "native"),
                    help="its TwoLinkGait.fmu (the native C FMU) is timed too, when present")
    args = ap.parse_args(argv)
    # this tree's package first: an FMU opened before would make its bundled copy the process's
    # fobiped_fmu (module names are global), and that copy has no scenarios
    import fobiped_fmu  # noqa: F401

    gait_path = Path(args.fmu_dir) / "TwoLinkGait.fmu"
    if not gait_path.is_file():
        raise SystemExit(f"{gait_path} is missing: run python3 build_fmus.py first")
    with tempfile.TemporaryDirectory(prefix="fmi_floor_") as tmp:
        empty, evr = open_fmu(build_empty(Path(tmp)), "empty")
        gait, gvr = open_fmu(gait_path, "gait")
        gaits = [("TwoLinkGait", gait, gvr)]
        native_path = Path(args.native_dir) / "TwoLinkGait.fmu"
        if native_path.is_file():   # the native C FMU of the same block (same variables)
            ngait, nvr = open_fmu(native_path, "gait_native")
            gaits.append(("TwoLinkGait native", ngait, nvr))
        rows: dict[str, dict[str, list[float]]] = {"empty FMU": {}, **{g[0]: {} for g in gaits}}
        for _ in range(args.repeat):  # interleaved: all FMUs see the same machine load
            runs = [("empty FMU", measure(empty, [evr["u"]], [evr["y1"]],
                                          [evr[f"y{i}"] for i in range(1, 5)], args.calls, 1e-3))]
            for label, f, v in gaits:
                runs.append((label, measure(f, [v["last_impact_time"]], [v["q_d[1]"]],
                                            [v["q_d[1]"], v["q_d[2]"], v["qdot_d[1]"], v["qdot_d[2]"]],
                                            args.calls, 1e-3)))
            for label, res in runs:
                for k, v in res.items():
                    rows[label].setdefault(k, []).append(v)
        for f in [empty] + [g[1] for g in gaits]:
            f.terminate()
            f.freeInstance()
    print(f"per call (µs), median of {args.repeat} x {args.calls} calls (spread min-max):")
    print(f"{'call':<12}" + "".join(f"{label:>26}" for label in rows))
    for k in rows["empty FMU"]:
        cells = [f"{statistics.median(v):8.2f} ({min(v):.2f}-{max(v):.2f})" for v in (r[k] for r in rows.values())]
        print(f"{k:<12}" + "".join(f"{c:>26}" for c in cells))
    # a floor is a lower bound: the fastest repetition estimates it best on a loaded machine
    floor = {k: min(v) for k, v in rows["empty FMU"].items()}
    # the master makes the raw calls: their cost is the floor
    setget = 0.5 * (floor["raw setReal x1"] + floor["raw getReal x1"])
    for robot, scenario, goal in (("two-link", "two_link_fractional", 8.0), ("RABBIT", "rabbit_adaptive", 4.0)):
        pr = step_calls(scenario, args.fmu_dir)
        us = pr["setget_per_step"] * setget + pr["dostep_per_step"] * floor["raw doStep"]
        print(f"\n{robot} Gauss-Seidel step (1 ms): {pr['setget_per_step']:.0f} set/get + {pr['dostep_per_step']:.0f} "
              f"doStep calls. At the empty FMU's cost per call: {us:.0f} µs, a real-time factor of at most "
              f"{1e3 / us:.1f} (goal {goal:g}) before any block does any work. Measured in the same run: "
              f"{pr['total_us']:.0f} µs per step (FMI {pr['fmi_us']:.0f}, cores {pr['core_us']:.0f}, "
              f"master {pr['master_us']:.0f}): real-time factor {1e3 / pr['total_us']:.1f}")
        wrap = wrapper_costs(scenario, args.fmu_dir, args.calls, args.repeat, floor["raw doStep"])
        print(f"  our wrapper per doStep (raw doStep with a core that does nothing, minus the empty FMU's "
              f"{floor['raw doStep']:.2f} µs): " + ", ".join(f"{k} {v:.2f}" for k, v in wrap.items())
              + f"; {sum(wrap.values()):.1f} µs per step")
    return 0


def wrapper_costs(scenario: str, fmu_dir, calls: int, repeat: int, empty_dostep_us: float) -> dict[str, float]:
    """µs per raw doStep of each FMU of the scenario's Gauss-Seidel system with its core's ``step``
    replaced by one that returns the core's last outputs at once: pythonfmu's binary plus our
    wrapper (fobiped_fmu.fmi.base.CoreSlave.do_step: input checks and dict, outputs into the
    value list), with no block work. Minus the empty FMU's doStep, that is our wrapper's cost."""
    import gc

    from fobiped_fmu.cosim import Master
    from fobiped_fmu.scenario.file import load_scenario
    from fobiped_fmu.loop.fmu_system import system_from_scenario

    sc = load_scenario(scenario, {"time.stop": 0.1})
    out: dict[str, float] = {}
    with Master(system_from_scenario(sc, fmu_dir), step=sc.step, t0=sc.start, algorithm="gauss-seidel") as m:
        m.run(sc.stop)   # inputs and outputs of a running loop
        gc.collect()
        # this master's instances: earlier masters' (same names) are terminated
        slaves = [o for o in gc.get_objects() if any(c.__name__ == "CoreSlave" for c in type(o).__mro__)
                  and not o._terminated]
        for name, block in m._blocks.items():
            slave, = (s for s in slaves if s.instance_name == name)
            core = slave._core
            last = core.outputs
            core.step = lambda t, h, inputs, _out=last: _out   # instance attribute: no block work
            t = [1.0]

            def do_step(_b=block):
                _b._do_step(_b.handle, t[0], 1e-3, 1)
                t[0] += 1e-3

            try:
                times = [per_call_us(do_step, calls) for _ in range(repeat)]
            finally:
                del core.step
            out[f"{name} ({type(slave).__name__})"] = min(times) - empty_dostep_us   # fastest, as the floor
    return out


def step_calls(scenario: str, fmu_dir) -> dict:
    """FMI calls per Gauss-Seidel step of the scenario's FMU system (benchmarks/cosim.py's
    instrumented run: every fmi2Set*/Get*/DoStep the master makes, counted and timed)."""
    from cosim import _probe  # benchmarks/cosim.py

    from fobiped_fmu.scenario.file import load_scenario

    return _probe(load_scenario(scenario, {"time.stop": 1.0}), fmu_dir, "gauss-seidel")


if __name__ == "__main__":
    raise SystemExit(main())
