"""Wall time per simulated second of the monolithic reference loop (two-link scenarios).

    python benchmarks/reference_loop.py [scenario ...] [--stop 10] [--profile]

Goal: at least 5x faster than real time (wall time per simulated second <= 0.2 s). With --profile
the run is profiled and the time spent in each part (fractional operators, plant, own cores) is
printed.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

from fobiped_fmu.loop.reference import run_reference

PARTS = {"fractional": "/fractional/", "plant+robots": ("/plant.py", "/robots/"), "control": "/control/",
         "estimators": "/estimators/", "gait": "/gait/", "reference+scenario": ("/reference.py", "/scenario.py"),
         "core checks": "/core.py"}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", default=["two_link_fractional", "two_link_no_estimate", "two_link_adaptive"])
    ap.add_argument("--stop", type=float, default=10.0)
    ap.add_argument("--profile", action="store_true")
    a = ap.parse_args(argv)
    for name in a.scenarios:
        ov = {"time.stop": a.stop}
        if a.profile:
            prof = cProfile.Profile()
            prof.enable()
        t0 = time.perf_counter()
        res = run_reference(name, overrides=ov, summarize=False)
        total = time.perf_counter() - t0
        if a.profile:
            prof.disable()
        sim = res.time[-1] - res.time[0]
        print(f"{name:24s} simulated {sim:5.2f} s  loop {res.wall_time_s:6.3f} s  (with setup {total:6.3f} s)  "
              f"{res.wall_time_s / sim:6.4f} s per simulated s  = {sim / res.wall_time_s:5.2f}x real time")
        if a.profile:
            st = pstats.Stats(prof).stats
            shares = {k: 0.0 for k in PARTS}
            for (fname, _, _), (_, _, tt, _, _) in st.items():
                for k, pat in PARTS.items():
                    pats = pat if isinstance(pat, tuple) else (pat,)
                    if any(p in fname for p in pats):
                        shares[k] += tt
            other = sum(v[2] for v in st.values()) - sum(shares.values())
            print("   own time by part (profiled, s): " +
                  ", ".join(f"{k} {v:.3f}" for k, v in shares.items()) + f", numpy/other {other:.3f}")


if __name__ == "__main__":
    main()
