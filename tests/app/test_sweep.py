"""fobiped sweep on Dask: study files, a LocalCluster of worker processes, failures as rows, resume,
and an external scheduler with two workers started as separate processes on 127.0.0.1.

The runs are the real thing (FMUs through the fmpy master in Dask worker processes) but short
(0.3 s of simulated time, ~1 s each), so the file stays well under 90 s on 2 shared cores.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import fobiped_fmu
from fobiped_fmu.errors import ScenarioError
from fobiped_fmu.scenario.file import load_scenario
from fobiped_fmu.app.study import (StudyError, expand, holds_up_to, list_studies, load_study, read_table, run_one,
                                   sweep)

STOP = 0.3


def _study(tmp_path: Path, name: str, alphas, extra: str = "") -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(f"""
name = "{name}"
scenario = "two_link_fractional"

[set]
"time.stop" = {STOP}
"metrics.window" = [0.0, {STOP}]
{extra}

[grid]
"fopid.alpha" = {json.dumps(alphas)}

[[plot]]
kind = "line"
x = "fopid.alpha"
y = "rmse_1"
""")
    return p


def _killing_worker(key: str, value: str):
    """run_one, except that a run whose overrides set key to value (as written by str) kills its own
    worker process with SIGKILL first. A local function: cloudpickle sends it to the workers by value."""
    def worker(task: dict) -> dict:
        ov = task.get("overrides", {})
        if key in ov and str(ov[key]) == value:
            os.kill(os.getpid(), signal.SIGKILL)
        return run_one(task)
    return worker


# ------------------------------------------------------------------------------- no cluster needed
def test_disturbance_scale_and_phase_overrides():
    base = load_scenario("two_link_fractional")
    assert load_scenario("two_link_fractional", {"disturbance_scale": 1.0, "disturbance_phase": 0.0}
                         ).disturbances == base.disturbances  # defaults: the terms exactly as written
    sc = load_scenario("two_link_fractional", {"disturbance_scale": 2.5, "disturbance_phase": 0.7})
    # d1 = 25 cos(2t) on [2, 4), d2 = 25 sin(2.5t) on [5, 7) in the file
    for t in (2.0, 2.31, 3.999, 5.0, 6.2, 6.999):
        d = sc.d_ext(t, 2)
        want = (2.5 * 25 * math.cos(2 * t + 0.7), 0.0) if t < 4 else (0.0, 2.5 * 25 * math.sin(2.5 * t + 0.7))
        assert d == pytest.approx(want, abs=1e-12)  # cos/sin sum identity: round-off only
    assert sc.d_ext(4.0, 2).tolist() == [0.0, 0.0] and sc.disturbance_windows() == [(2.0, 4.0), (5.0, 7.0)]
    with pytest.raises(ScenarioError, match="disturbance_scale"):
        load_scenario("two_link_fractional", {"disturbance_scale": -1.0})
    with pytest.raises(ScenarioError, match="disturbance_phase"):
        load_scenario("two_link_fractional", {"disturbance_phase": "half"})


def test_study_files_validate_and_expand(tmp_path):
    names = list_studies()
    for n in ("two_link_robustness", "rabbit_robustness", "fopid_alpha", "two_link_monte_carlo"):
        assert n in names
    runs = expand(load_study("two_link_robustness"))
    assert len(runs) == 6 * 3 * 5 and not any(r.error for r in runs)
    assert len({r.key for r in runs}) == len(runs)          # every run its own parameter set
    none = [r for r in runs if r.params["estimator"] == "none"][0]
    assert none.scenario.estimator == "none" and none.scenario.fsmc["use_estimate"] is False
    mc = expand(load_study("two_link_monte_carlo"))
    assert len(mc) == 201
    again = expand(load_study("two_link_monte_carlo"))       # seeded: the same samples every time
    assert [r.key for r in again] == [r.key for r in mc]
    ph = [r.params["disturbance_phase"] for r in mc]
    assert 0.0 <= min(ph) and max(ph) <= 2 * math.pi
    alpha = expand(load_study("fopid_alpha"))
    assert all(r.scenario.sweep["alpha"] == [r.params["sweep.alpha"]] for r in alpha)
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nscenario = "two_link_fractional"\n[grid]\n"plnt.kappa" = [0.1]\n')
    with pytest.raises(StudyError, match=r"grid\.plnt\.kappa.*not a scenario override"):
        load_study(bad)
    bad.write_text('name = "bad"\nscenario = "two_link_fractional"\n[grid]\n"plant.kappa" = 0.1\n')
    with pytest.raises(StudyError, match=r"grid\.plant\.kappa.*non-empty list"):
        load_study(bad)
    with pytest.raises(StudyError, match="no study 'nope'"):
        load_study("nope")


def test_holds_up_to():
    rows = [{"x": 1, "g": "a", "status": "ok"}, {"x": 2, "g": "a", "status": "ok"}, {"x": 3, "g": "a", "status": "fallen"},
            {"x": 1, "g": "b", "status": "fallen"}, {"x": 2, "g": "b", "status": "ok"}]
    assert holds_up_to(rows, "x", "g") == {"a": 2, "b": None}


# ------------------------------------------------------------------------------- LocalCluster
def test_local_cluster_rows_failures_kill_and_resume(tmp_path, monkeypatch, fmu_dir):
    """4 runs on 2 worker processes: alpha 0.5 kills its worker (SIGKILL), 1.5 is an
    invalid value, 0.75 and 0.6 finish; the study goes on. Then resume of a changed study."""
    study = _study(tmp_path, "tiny", [0.5, 0.75, 1.5, 0.6])
    out = tmp_path / "out"
    # what a process that has run FMUs looks like: an FMU's extracted resources/ folder, with a
    # bundled copy of fobiped_fmu, in front of sys.path (spawned workers inherit sys.path). The
    # workers must import the real package, not this copy (it raises on import).
    fake = tmp_path / "extracted_fmu"
    (fake / "resources" / "fobiped_fmu").mkdir(parents=True)
    (fake / "modelDescription.xml").write_text("<fmiModelDescription/>")
    (fake / "resources" / "fobiped_fmu" / "__init__.py").write_text("raise ImportError('the bundled copy')\n")
    monkeypatch.syspath_prepend(str(fake / "resources"))
    lines: list[str] = []
    t0 = time.perf_counter()
    table = sweep(study, out_dir=out, workers=2, echo=lines.append, fmu_dir=fmu_dir,
                  worker=_killing_worker("fopid.alpha", "0.5"))
    first_s = time.perf_counter() - t0
    assert len(table) == 4
    by = {r["fopid.alpha"]: r for r in table.rows}
    assert by[0.5]["status"] == "killed" and "KilledWorker" in by[0.5]["error"]
    assert by[1.5]["status"] == "invalid" and "alpha = 1.5 is outside (0, 1]" in by[1.5]["error"]
    for a in (0.75, 0.6):
        assert by[a]["status"] == "ok" and by[a]["error"] in (None, ""), by[a]
        assert by[a]["worker"].startswith("tcp://127.0.0.1:")
    assert any("dashboard:" in ln for ln in lines) and any("[4/4]" in ln or "[3/4]" in ln for ln in lines)
    # a sweep row is the ordinary run: the same RMSE as fobiped_fmu.run in this process, bit for bit
    direct = fobiped_fmu.run("two_link_fractional", overrides={"time.stop": STOP, "metrics.window": [0.0, STOP],
                                                                "fopid.alpha": 0.75}, fmu_dir=fmu_dir)
    assert by[0.75]["rmse_1"] == direct.summary["rmse"]["1"] and by[0.75]["rmse_2"] == direct.summary["rmse"]["2"]
    assert by[0.75]["n_impacts"] == direct.summary["n_impacts"] and by[0.75]["fallen"] is False
    # the CSV on disk holds the same 4 rows (written as they finished)
    cols, disk = read_table(out / "sweep.csv")
    assert sorted(r["run"] for r in disk) == [0, 1, 2, 3] and "rmse_1" in cols and "chat_hf_1" in cols
    assert (out / "summary.md").read_text().count("| killed |") == 1
    assert (out / "line_rmse_1_vs_fopid_alpha.png").stat().st_size > 5000

    # resume with one value changed (0.6 -> 0.65): 0.75 and the invalid 1.5 are kept as they are,
    # 0.65 is new, the killed 0.5 runs again (a worker death may be transient); 0.6 is dropped.
    study2 = _study(tmp_path, "tiny", [0.5, 0.75, 1.5, 0.65])
    lines2: list[str] = []
    table2 = sweep(study2, out_dir=out, workers=2, resume=True, echo=lines2.append, fmu_dir=fmu_dir)
    assert any("resume: 2 of 4 runs already finished" in ln for ln in lines2), lines2
    by2 = {r["fopid.alpha"]: r for r in table2.rows}
    assert sorted(by2) == [0.5, 0.65, 0.75, 1.5]
    assert by2[0.75]["wall_time_s"] == by[0.75]["wall_time_s"] and by2[0.75]["key"] == by[0.75]["key"]
    assert by2[0.5]["status"] == "ok" and by2[0.65]["status"] == "ok", (by2[0.5], by2[0.65])
    assert by2[0.65]["key"] != by[0.6]["key"]
    _, disk2 = read_table(out / "sweep.csv")
    assert len(disk2) == 4 and 0.6 not in [r["fopid.alpha"] for r in disk2]
    assert first_s < 90


def _raising_worker(key: str, value: str):
    """run_one, except that a run whose overrides set key to value (as written by str) reaches it
    without a scenario, so that run_one raises inside the worker (AttributeError)."""
    def worker(task: dict) -> dict:
        if str(task.get("overrides", {}).get(key)) == value:
            task = dict(task, scenario=None)
        return run_one(task)
    return worker


def test_failing_run_in_worker_is_a_row(tmp_path):
    """A run that raises inside the worker is an error row; a fall (the hip "below" a fall height of
    5 m: fallen at the first step) is a fallen row; a RABBIT gait file that does not exist is
    refused on the client (the scenario validation builds the gait: issue 26) as an invalid row,
    never sent; each with its reason. Reference loop: no FMUs."""
    p = tmp_path / "fail.toml"
    p.write_text(f"""
name = "fail"
scenario = "two_link_fractional"
reference = true
[set]
"time.stop" = {STOP}
"metrics.window" = [0.0, {STOP}]
[cases.what]
missing_gait = {{ scenario = "rabbit_fractional", "gait.gait_file" = "no_such_gait.json" }}
raises = {{ "fopid.alpha" = 0.55 }}
falls = {{ "plant.fall_height" = 5.0 }}
ok = {{}}
""")
    table = sweep(p, out_dir=tmp_path / "o", workers=1, worker=_raising_worker("fopid.alpha", "0.55"))
    by = {r["what"]: r for r in table.rows}
    assert by["missing_gait"]["status"] == "invalid" and "no_such_gait.json" in by["missing_gait"]["error"]
    assert by["raises"]["status"] == "error" and by["raises"]["error"].startswith("AttributeError:"), by["raises"]
    assert by["ok"]["status"] == "ok" and by["ok"]["robot"] == "two_link", by["ok"]
    assert by["falls"]["status"] == "fallen" and by["falls"]["fallen"] is True
    assert by["falls"]["error"].startswith("fell")


# ------------------------------------------------------------------------------- external scheduler
def _spawn(args, env, log):
    return subprocess.Popen([sys.executable, "-m", "dask", *args], env=env, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL)


@pytest.mark.slow
def test_external_scheduler_two_workers(tmp_path, fmu_dir):
    """`dask scheduler` + two `dask worker` processes on 127.0.0.1, a tiny study through
    `fobiped sweep --scheduler`, then everything shut down (bounded waits)."""
    from distributed import Client

    from fobiped_fmu.app import cli

    env = dict(os.environ, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="0")
    sfile = tmp_path / "scheduler.json"
    log = (tmp_path / "dask.log").open("w")
    procs = []
    try:
        procs.append(_spawn(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                             "--scheduler-file", str(sfile)], env, log))
        deadline = time.monotonic() + 60
        while not sfile.exists() and time.monotonic() < deadline:
            assert procs[0].poll() is None, "the scheduler exited"
            time.sleep(0.2)
        assert sfile.exists(), "no scheduler file after 60 s"
        addr = json.loads(sfile.read_text())["address"]
        assert addr.startswith("tcp://127.0.0.1:")
        for _ in range(2):
            procs.append(_spawn(["worker", addr, "--host", "127.0.0.1", "--nthreads", "1", "--nworkers", "1",
                                 "--no-dashboard", "--death-timeout", "60"], env, log))
        with Client(addr, timeout=30) as c:
            c.wait_for_workers(2, timeout=60)
            workers = set(c.scheduler_info()["workers"])
            assert c.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures) == 0
        study = _study(tmp_path, "ext", [0.75, 0.6])
        out = tmp_path / "ext_out"
        rc = cli.main(["sweep", str(study), "--scheduler", addr, "--out", str(out), "--fmu-dir", str(fmu_dir)])
        assert rc == 0
        _, rows = read_table(out / "sweep.csv")
        assert len(rows) == 2 and all(r["status"] == "ok" for r in rows), rows
        assert {r["worker"] for r in rows} <= workers       # ran on the external workers
        assert all(r["rmse_1"] > 0 and math.isfinite(r["rmse_1"]) for r in rows)
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)
        log.close()
