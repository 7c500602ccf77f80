"""The `fobiped` command line and the Python API: results folder, summary, errors.

The co-simulation run goes through the `fobiped` console script in a child process (its exit
status after loading and freeing the FMUs is part of what is tested); the reference run and the
argument errors are checked in-process with cli.main(argv).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fobiped_fmu.app import cli
from fobiped_fmu.fmi.table import FMU_NAMES
from fobiped_fmu.fmi.fmi3 import ME_FMU_NAMES
from fobiped_fmu.scenario.file import list_scenarios

SUMMARY_KEYS = {"rmse", "impacts", "fallen", "estimator_error_rms", "steps", "wall_time_s", "algorithm",
                "peak_tau", "window", "scenario"}
PNGS = {"joint_angles.png", "position_errors.png", "phase_portraits.png", "torques.png", "velocities.png",
        "disturbance_estimate.png", "sliding_variables.png", "strobe.png"}


def fobiped(*args, cwd=None):
    """The console script (``fobiped = fobiped_fmu.app.cli:main``) in a child process."""
    code = "import sys; from fobiped_fmu.app.cli import main; sys.argv[0] = 'fobiped'; sys.exit(main())"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def _header(path: Path) -> list[str]:
    with path.open() as fh:
        return next(csv.reader(fh))


@pytest.fixture(scope="module")
def two_link_runs(fmu_dir, tmp_path_factory):
    base = tmp_path_factory.mktemp("cli")
    args = ["run", "two_link_fractional", "--stop", "1.5", "--no-progress", "--fmu-dir", str(fmu_dir)]
    d = base / "cosim"
    proc = fobiped(*args, "--out", str(d))
    assert proc.returncode == 0, proc.stderr[-2000:]   # the process ends normally after the FMUs
    out = {"cosim": (d, proc.stdout)}
    d = base / "reference"
    with contextlib.redirect_stdout(io.StringIO()) as stdout:
        assert cli.main([*args, "--out", str(d), "--reference"]) == 0
    out["reference"] = (d, stdout.getvalue())
    return out


def test_run_writes_every_file(two_link_runs):
    d, stdout = two_link_runs["cosim"]
    names = {p.name for p in d.iterdir()}
    assert {"results.csv", "summary.json"} | PNGS <= names
    for png in PNGS:
        data = (d / png).read_bytes()
        assert len(data) > 5000 and data[:8] == b"\x89PNG\r\n\x1a\n", png
    header = _header(d / "results.csv")
    assert header[0] == "time"
    for col in ("plant.q[1]", "plant.q[2]", "gait.q_d[1]", "fopid.qdot_r[2]", "fsmc.tau[1]",
                "estimator.d_hat[2]", "plant.d_ext[1]", "plant.d_ext[2]", "plant.impact_count"):
        assert col in header
    assert all(h == "time" or "." in h for h in header)
    rows = np.loadtxt(d / "results.csv", delimiter=",", skiprows=1)
    assert rows.shape == (1501, len(header))
    assert rows[-1, 0] == 1.5
    s = json.loads((d / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(s)
    assert set(s["rmse"]) == {"1", "2"} and set(s["estimator_error_rms"]) == {"1", "2"}
    assert s["algorithm"] == "gauss-seidel" and s["steps"] == 1500 and s["fallen"] is False
    assert s["impacts"] == [pytest.approx(0.999996797629, abs=1e-10)]   # measured (Tf, Phi of the scenario)
    assert 0.0 < s["rmse"]["1"] < 1e-3 and s["wall_time_s"] > 0
    assert str(d / "results.csv") in stdout and "RMSE" in stdout and "impacts: 1" in stdout


def test_reference_writes_the_same_names_and_numbers(two_link_runs):
    dc, _ = two_link_runs["cosim"]
    dr, _ = two_link_runs["reference"]
    assert _header(dr / "results.csv") == _header(dc / "results.csv")
    sc, sr = (json.loads((d / "summary.json").read_text()) for d in (dc, dr))
    assert sr["algorithm"] == "reference" and set(sr) == set(sc)
    for j in ("1", "2"):     # Gauss-Seidel = reference loop to round-off (bit-identical, measured)
        assert sr["rmse"][j] == sc["rmse"][j]
        assert sr["estimator_error_rms"][j] == sc["estimator_error_rms"][j]
    a = np.loadtxt(dc / "results.csv", delimiter=",", skiprows=1)
    b = np.loadtxt(dr / "results.csv", delimiter=",", skiprows=1)
    assert np.max(np.abs(a - b)) <= 1e-9


def test_api_run_in_process_equals_the_cli_run(fmu_dir, two_link_runs):
    """fobiped_fmu.run co-simulates in this process, twice, with full garbage collections after
    the FMUs are freed: the same numbers as the console script's run."""
    import gc

    import fobiped_fmu

    cli_summary = json.loads((two_link_runs["cosim"][0] / "summary.json").read_text())
    for _ in range(2):
        res = fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 1.5}, fmu_dir=fmu_dir)
        gc.collect()
        assert res.summary["algorithm"] == "gauss-seidel" and res.summary["steps"] == 1500
        assert {str(k): v for k, v in res.summary["rmse"].items()} == cli_summary["rmse"]
        assert list(res.summary["impacts"]) == cli_summary["impacts"]


def test_missing_scenario_is_one_line_exit_2(capsys):
    assert cli.main(["run", "no_such_scenario"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "no scenario 'no_such_scenario'" in err and "two_link_fractional" in err


def test_bad_set_key_names_it_and_the_valid_ones(capsys):
    assert cli.main(["run", "two_link_fractional", "--set", "plant.kapa=0.2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'kapa'" in err and "valid keys: kappa, q0" in err
    assert cli.main(["run", "two_link_fractional", "--set", "fopid.alpha=1.5"]) == 2
    assert "alpha = 1.5 is outside (0, 1]" in capsys.readouterr().err
    assert cli.main(["run", "two_link_fractional", "--set", "plant.kappa=abc"]) == 2
    assert "plant.kappa: expected a number, got str" in capsys.readouterr().err
    assert cli.main(["run", "two_link_fractional", "--set", "noequals"]) == 2
    assert cli.main(["run", "two_link_fractional", "--stop", "1.0005"]) == 2
    assert "does not divide" in capsys.readouterr().err


def test_parse_set_values():
    assert cli.parse_set(["plant.kappa=-0.1", "estimator=adaptive", "fsmc.use_estimate=false",
                          "metrics.window=[0.5, 2.0]"]) == {
        "plant.kappa": -0.1, "estimator": "adaptive", "fsmc.use_estimate": False, "metrics.window": [0.5, 2.0]}


def test_list_and_validate(fmu_dir, tmp_path, capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == list_scenarios()
    assert cli.main(["validate", "--dir", str(fmu_dir)]) == 0
    n = len(FMU_NAMES) + len(ME_FMU_NAMES)  # validate covers the Model Exchange plants too
    assert f"{n} of {n} FMUs valid" in capsys.readouterr().out
    assert cli.main(["validate", "--dir", str(tmp_path)]) == 1
    assert "TwoLinkWalker" in capsys.readouterr().out


def test_report_table_rows():
    from fobiped_fmu.app.report import Case, table_rows
    s = {"rmse": {"1": 0.012, "4": 0.02, "2": 0.001, "3": 0.002}, "estimator_error_rms": None,
         "peak_tau": {"1": 10.0, "2": 1.0, "3": 2.0, "4": 3.0}, "n_impacts": 13, "fallen": False}
    lines = table_rows([(Case("rabbit_robustness_adaptive", "adaptive x1.5"), s)])
    assert "paper RMSE q1" in lines[0] and "paper RMSE q4" in lines[0]
    assert "| 0.0106 | 0.0139 |" in lines[2] and "| 0.0120 |" in lines[2]
    assert "chattering [N m/sample]" in lines[0] and lines[2].count("| - |") >= 2   # no index: "-"
    s["chattering"] = {"rms_dtau": {"1": 0.25, "2": 0.5, "3": 1.5, "4": 0.125}, "hf_fraction": {c: 0.01 for c in "1234"}}
    row = table_rows([(Case("rabbit_robustness_adaptive", "adaptive x1.5", "printed_law"), s)])[2]
    assert "| 0.25, 0.12, 0.50, 1.5 |" in row and "(printed_law)" in row   # channels in rmse order 1, 4, 2, 3
    assert "0.0106" not in row      # the paper's figure is for the default law only


@pytest.mark.slow
def test_run_model_exchange_plant_from_an_empty_fmu_dir(fmu_dir, tmp_path):
    """plant_form = "me": run() builds the ME plant (and the other FMUs) into an empty folder, finds
    them up to date the second time, and walks like the co-simulation plant (to 1e-6 rad)."""
    import fobiped_fmu
    from fobiped_fmu.app.api import ensure_fmus

    empty = tmp_path / "fmus"
    me = fobiped_fmu.run("two_link_fractional", overrides={"plant_form": "me", "time.stop": 1.2}, fmu_dir=empty)
    built = sorted(p.stem for p in empty.glob("*.fmu"))
    assert built == ["Fopid2", "FractionalEstimator2", "FsmcTwoLink", "TwoLinkGait", "TwoLinkWalkerME"]
    lines: list = []
    ensure_fmus(built, empty, echo=lines.append)
    assert lines == []  # nothing stale, the ME plant included
    cs = fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 1.2}, fmu_dir=fmu_dir)
    assert np.array_equal(me.time, cs.time)
    dq = max(float(np.max(np.abs(me.columns[f"plant.q[{i}]"] - cs.columns[f"plant.q[{i}]"]))) for i in (1, 2))
    assert dq < 1e-6, dq


def test_run_writes_the_animated_walk(two_link_runs):
    """walk.gif: one frame per 1/20 s of simulated time (1.5 s -> 31 frames, 50 ms each), small."""
    from PIL import Image

    from fobiped_fmu.results.plots import WALK_FPS

    d, stdout = two_link_runs["cosim"]
    gif = d / "walk.gif"
    assert gif.read_bytes()[:6] == b"GIF89a"
    with Image.open(gif) as im:
        assert im.n_frames == int(1.5 * WALK_FPS) + 1
        assert im.info["duration"] == 1000 // WALK_FPS
        first = np.asarray(im.convert("RGB"))
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("RGB"))
    assert (first != last).any()  # the figure moves
    # <= 2 MB for 10 s (issue 17): scaled to 1.5 s, with margin for the frame overhead
    assert gif.stat().st_size < 2e6 * 1.5 / 10, gif.stat().st_size
    assert "walk.gif" in json.loads((d / "summary.json").read_text())["files"] and "walk:" in stdout


def test_no_animation(tmp_path):
    d = tmp_path / "noanim"
    with contextlib.redirect_stdout(io.StringIO()):
        assert cli.main(["run", "two_link_fractional", "--reference", "--stop", "0.6", "--no-progress",
                         "--no-animation", "--out", str(d)]) == 0
    assert (d / "strobe.png").is_file() and not (d / "walk.gif").exists()
    import fobiped_fmu
    res = fobiped_fmu.run("two_link_fractional", reference=True, overrides={"time.stop": 0.6},
                          out_dir=tmp_path / "api", animation=False)
    assert "walk.gif" not in res.summary["files"] and not (tmp_path / "api" / "walk.gif").exists()
