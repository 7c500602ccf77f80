"""The exported SSP packages run in libcosim (libcosimpy) and ecos (ecospy) like in our master.

Both engines are fixed-step Jacobi masters, so the yardstick is our master's Jacobi run of the very
same package (``engines.run_fobiped`` reads the .ssp back). Each run is a child process
(``engines.run_isolated``). Measured here (see docs/other-tools.md for the figures):

* paper case two_link_fractional, 10 s at 1 ms: the walker walks the 10 s (9 impacts) in all three
  engines, with the loop of docs/equations.md §8 (before it, it fell at t = 1.586 s in all three);
  the joint angles agree with our Jacobi run to ~1e-13 rad (libcosim's nanosecond clock moves the
  times the FMUs see by an ulp); tracking RMSE under the paper's 1e-3 rad in every engine.
* the same case with its disturbances moved inside [0, 1.5) s (so that the disturbance FMU acts
  before the fall) run 1.5 s: same agreement; our master with the disturbance as an external
  input equals the package with the Disturbance2 FMU bit for bit.
* the swap: FOPID -> Pid2 (Kd = 0.2) walks the 10 s under Jacobi in libcosim, within 1e-6 rad of
  our master's Jacobi run (the ulp-level time differences grow across impacts).

Engines record row k after the step that ends at t_k: a sampled block's output there was computed
at t_(k-1), so tracking errors pair plant.q at row k with gait.q_d at row k + 1 (:func:`rmse`).
"""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from fobiped_fmu.interop.engines import preload_tbb, run_isolated, tbb_library
from fobiped_fmu.scenario.file import load_scenario
from fobiped_fmu.interop.ssp import export_ssp

Q = ["plant.q[1]", "plant.q[2]"]
RECORD = Q + ["plant.impact_count", "disturbance.d[1]", "disturbance.d[2]", "gait.q_d[1]", "gait.q_d[2]"]
AGREE = 1e-9  # rad, up to the fall / over 1.5 s; measured <= 3e-12 (goal of the issue: 1e-6)
AGREE_WALK = 1e-6  # rad, 10 s of walking with 9 impacts (the PID swap); measured 5.1e-8


def frozen_from(res) -> float:
    """First t_k from which q never changes again (the plant freezes when it falls); nan if never."""
    q = np.column_stack([res.columns[c] for c in Q])
    moving = np.flatnonzero(np.any(q[1:] != q[:-1], axis=1))
    k = 0 if moving.size == 0 else moving[-1] + 1
    return math.nan if k >= len(res.time) - 1 else float(res.time[k])


def max_dq(a, b, until=math.inf) -> float:
    rows = a.time < until
    return max(float(np.max(np.abs(a.columns[c][rows] - b.columns[c][rows]))) for c in Q)


def early_disturbances():
    raw = load_scenario("two_link_fractional").to_dict()
    raw["name"] = "two_link_early_disturbances"
    raw["time"]["stop"] = 1.5
    raw["disturbance"][0].update(t_start=0.2, t_end=0.6)
    raw["disturbance"][1].update(t_start=0.8, t_end=1.2)
    return load_scenario(raw)


@pytest.fixture(scope="module")
def paper_runs(fmu_dir, tmp_path_factory):
    ssp = export_ssp("two_link_fractional", tmp_path_factory.mktemp("eng") / "two_link.ssp", fmu_dir=fmu_dir)
    runs = {e: run_isolated(e, ssp, 1e-3, 10.0, RECORD + (["plant.fallen"] if e != "libcosim" else []))
            for e in ("fobiped-jacobi", "libcosim", "ecos")}
    return {**runs, "ssp": ssp}


def test_tbb_is_found_from_the_distribution_and_ecospy_imports():
    path = tbb_library()
    assert path is not None and path.name.startswith("libtbb.so.12")
    preload_tbb()
    code = "from fobiped_fmu.interop.engines import import_ecospy; print(import_ecospy().EcosLib.version())"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.startswith("v0.7"), proc.stderr


def rmse(res, i: int, shift: int, t_from: float = 0.5) -> float:
    """Tracking RMSE of joint i over t >= t_from; shift = 1 for the engines' recording (see above)."""
    q, qd = res.columns[f"plant.q[{i}]"], res.columns[f"gait.q_d[{i}]"]
    e = q[:len(q) - shift] - qd[shift:]
    return float(np.sqrt(np.mean(e[res.time[:len(e)] >= t_from] ** 2)))


@pytest.mark.slow
def test_paper_case_10s_walks_in_every_engine(paper_runs):
    ours = paper_runs["fobiped-jacobi"]
    assert not ours.columns["plant.fallen"].any()
    for name in ("fobiped-jacobi", "libcosim", "ecos"):
        res = paper_runs[name]
        assert len(res.time) == 10001 and not np.isnan(res.columns["plant.q[1]"]).any(), name
        assert math.isnan(frozen_from(res)), name            # never frozen: no fall
        assert res.columns["plant.impact_count"][-1] == 9, name
        assert max_dq(res, ours) <= AGREE_WALK, (name, max_dq(res, ours))
        shift = 0 if name.startswith("fobiped") else 1
        assert max(rmse(res, i, shift) for i in (1, 2)) < 1e-3, name      # the paper's figure
        # the disturbance FMU's output is the master's d_ext(t_k), bit for bit, in every engine
        for c in ("disturbance.d[1]", "disturbance.d[2]"):
            assert np.array_equal(res.columns[c], ours.columns[c]), (name, c)
    assert not paper_runs["ecos"].columns["plant.fallen"].any()
    d1 = ours.columns["disturbance.d[1]"]
    assert d1[1999] == 0.0 and d1[2000] == 25.0 * math.cos(4.0) and d1[4000] == 0.0


@pytest.mark.slow
def test_early_disturbances_before_the_fall(fmu_dir, tmp_path):
    """The disturbance FMU acting while the walker walks; and = the master's external input."""
    sc = early_disturbances()
    ssp = export_ssp(sc, tmp_path / "early.ssp", fmu_dir=fmu_dir)
    runs = {e: run_isolated(e, ssp, 1e-3, 1.5, RECORD) for e in ("fobiped-jacobi", "libcosim", "ecos")}
    ours = runs["fobiped-jacobi"]
    assert np.count_nonzero(ours.columns["disturbance.d[1]"]) == 400
    assert np.count_nonzero(ours.columns["disturbance.d[2]"]) == 400
    for name, res in runs.items():
        assert math.isnan(frozen_from(res)), name  # still walking at 1.5 s
        # the gait's impact at ~1 s (the loop of docs/equations.md §8 holds the 1 s step through
        # the early disturbances; before it, the second impact came at ~1.4 s)
        assert res.columns["plant.impact_count"][-1] == 1, name
        assert max_dq(res, ours) <= AGREE, (name, max_dq(res, ours))
    # our master with ExternalInput functions (systems.system_from_scenario) = the package
    code = f"""
import json, sys, numpy as np
from fobiped_fmu.cosim import Master
from fobiped_fmu.scenario.file import load_scenario
from fobiped_fmu.loop.fmu_system import system_from_scenario
sc = load_scenario(json.loads(sys.argv[1]))
with Master(system_from_scenario(sc, sys.argv[2], "jacobi"), step=sc.step, algorithm="jacobi") as m:
    r = m.run(sc.stop, record={Q!r}, stop_on=[])
np.save(sys.argv[3], np.column_stack([r.columns[c] for c in {Q!r}]))
"""
    out = tmp_path / "external.npy"
    proc = subprocess.run([sys.executable, "-c", code, json.dumps(sc.to_dict()), str(fmu_dir), str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    ext = np.load(out)
    assert np.array_equal(ext, np.column_stack([ours.columns[c] for c in Q]))


@pytest.mark.slow
def test_swap_fopid_for_pid_runs_in_libcosim(fmu_dir, tmp_path, paper_runs):
    """Pid2 in place of Fopid2 (same ports, Kd = 0.2): the system still runs in libcosim, walks
    the 10 s under Jacobi (9 impacts), and agrees with our master's Jacobi run of the package."""
    ssp = export_ssp("two_link_fractional", tmp_path / "pid.ssp", fmu_dir=fmu_dir,
                     swap={"fopid": "Pid2"}, parameters={"fopid": {"Kd": 0.2}})
    lc = run_isolated("libcosim", ssp, 1e-3, 10.0, RECORD)
    ours = run_isolated("fobiped-jacobi", ssp, 1e-3, 10.0, RECORD)
    assert math.isnan(frozen_from(lc)) and lc.columns["plant.impact_count"][-1] == 9
    assert max_dq(lc, ours) <= AGREE_WALK, max_dq(lc, ours)
    # tracking difference against the FOPID: the paper's package in our Jacobi master (walks the 10 s)
    pid = lc
    fop = paper_runs["fobiped-jacobi"]
    rmse = [float(np.sqrt(np.mean((pid.columns[c] - fop.columns[c]) ** 2))) for c in Q]
    track = {name: [float(np.sqrt(np.mean((r.columns[f"plant.q[{i}]"] - r.columns[f"gait.q_d[{i}]"]) ** 2)))
                    for i in (1, 2)] for name, r in (("pid", pid), ("fopid", fop))}
    print(f"\nPID (libcosim, Jacobi) vs FOPID (fobiped, Gauss-Seidel), 10 s: RMSE q = {rmse} rad; "
          f"tracking RMSE q - q_d: {track}")
    assert all(0.01 < r < 0.2 for r in rmse), rmse  # measured 0.078, 0.086
    assert all(1e-3 < r < 0.1 for r in track["pid"]), track  # measured 0.024, 0.042
    assert all(r < 1e-3 for r in track["fopid"]), track  # the paper's bound
