#!/usr/bin/env python3
"""Model Exchange plant vs co-simulation plant: wall time and agreement in the closed loop.

    python benchmarks/me.py [--stop 3] [--scenario two_link_fractional] [--fmu-dir DIR]

Builds the FMUs it needs (build_fmus.py --stale) into --fmu-dir (default: a temporary folder),
then runs the scenario through the master with plant_form = "cs" and "me" (Gauss-Seidel), each in
a child process, and prints wall time per simulated second, the ME driver's derivative
evaluations and events, and the largest differences in impact times and joint angles. Also times
fmpy's own simulate_fmu (Model Exchange, CVode) on the passive two-link gait of tests/fmi/test_me.py.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
import numpy as np
from fobiped_fmu.cosim import Master
from fobiped_fmu.scenario.file import load_scenario
from fobiped_fmu.loop.fmu_system import system_from_scenario
name, stop, form, fmu_dir, out = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]
sc = load_scenario(name, {"time.stop": stop, "plant_form": form})
system = system_from_scenario(sc, fmu_dir)
with Master(system, step=sc.step, t0=sc.start, algorithm="gauss-seidel") as m:
    for b in m._blocks.values():
        b.slave.freeLibrary = lambda: None
    r = m.run(sc.stop)
    extra = {}
    if form == "me":
        d = system.drivers["plant"]
        extra = {"rhs": d.n_rhs, "events": len(d.event_log), "impacts": sum(c for _, c in d.event_log)}
n = sum(1 for c in r.columns if c.startswith("plant.q["))
np.savez(out, t=np.unique(r.columns["plant.last_impact_time"]),
         q=np.array([r.columns[f"plant.q[{i}]"] for i in range(1, n + 1)]))
print(json.dumps({"wall": r.wall_time_s, "steps": r.steps, **extra}))
"""

PASSIVE = r"""
import json, time, sys
from fmpy import simulate_fmu
q1, qd1, qd2, phi = 0.21714329367205334, -1.0854128896102242, -0.3945852632439673, 0.0504
sv = {"slope": phi, "q0[1]": q1, "q0[2]": -q1 - 2 * phi, "qdot0[1]": qd1, "qdot0[2]": qd2}
t0 = time.perf_counter()
r = simulate_fmu(sys.argv[1], fmi_type="ModelExchange", start_values=sv, stop_time=3.0,
                 output=["impact_count"])
print(json.dumps({"wall": time.perf_counter() - t0, "impacts": int(r["impact_count"][-1])}))
"""


def main() -> int:
    import numpy as np

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=3.0)
    ap.add_argument("--scenario", default="two_link_fractional")
    ap.add_argument("--fmu-dir", default=None)
    args = ap.parse_args()
    fmu_dir = Path(args.fmu_dir or tempfile.mkdtemp(prefix="fobiped_me_bench_"))
    subprocess.run([sys.executable, str(REPO / "build_fmus.py"), "--dest", str(fmu_dir), "--stale"],
                   check=True, capture_output=True)
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for form in ("cs", "me"):
            out = Path(tmp) / f"{form}.npz"
            proc = subprocess.run([sys.executable, "-c", CHILD, args.scenario, str(args.stop), form, str(fmu_dir),
                                   str(out)], capture_output=True, text=True, check=True)
            res[form] = json.loads(proc.stdout.strip().splitlines()[-1])
            res[form]["data"] = dict(np.load(out))
        for form in ("cs", "me"):
            r = res[form]
            extra = f", {r['rhs']} derivative calls, {r['events']} events ({r['impacts']} impacts)" if form == "me" else ""
            print(f"{args.scenario} {form}: {r['wall'] / args.stop:.3f} s wall per simulated s "
                  f"({r['steps']} steps{extra})")
        a, b = res["cs"]["data"], res["me"]["data"]
        if len(a["t"]) == len(b["t"]):
            print(f"max |impact time cs - me| = {np.abs(a['t'] - b['t']).max():.3g} s over {len(a['t']) - 1} impacts")
        else:
            print(f"impact counts differ: cs {len(a['t']) - 1}, me {len(b['t']) - 1}")
        print(f"max |q cs - q me| = {np.abs(a['q'] - b['q']).max():.3g} rad")
    proc = subprocess.run([sys.executable, "-c", PASSIVE, str(fmu_dir / "TwoLinkWalkerME.fmu")],
                          capture_output=True, text=True, check=True)
    p = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"fmpy simulate_fmu (ME, CVode) passive two-link gait, 3 s: {p['wall']:.3f} s wall, {p['impacts']} impacts")
    return 0


if __name__ == "__main__":
    sys.exit(main())
