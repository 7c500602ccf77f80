"""Issue 26, items 5, 6 (the name), 7 and 8 (falls, a window past the stop, one message per mistake),
replayed: each defect found by the probe of the issue and the behaviour that replaces it.

* 5: scenario files that hung or traced back (a FIFO, a symlink to /dev/zero, a 1 MB name, deep
  nesting, a 5000-digit integer, a BOM) are refused at once, one line naming the file (and the line
  and column where there is one). The FIFO and /dev/zero cases run the command in a child process
  with a timeout: a hang fails the test instead of blocking it.
* 6: ``name`` is a safe folder name (the results folder is named after it).
* 7: nonsense values are refused before any work, once, with file and key; a file cut short is
  refused; duplicate [[variants]] names are refused.
* 8: one message per mistake; a fall is named as a fall before any metric; a run whose metrics
  window starts after its stop runs and says "no metric", exit 0, null metrics in summary.json.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fobiped_fmu.app.cli import main
from fobiped_fmu.errors import ScenarioError
from fobiped_fmu.scenario.file import MAX_FILE_BYTES, load_scenario, scenarios_dir

SHIPPED = scenarios_dir() / "two_link_fractional.toml"
TEXT = SHIPPED.read_text()
#: the least a closed loop must state (every other value: its default)
MINIMAL = 'name = "fine"\nrobot = "two_link"\n[time]\nstop = 1.0\nstep = 0.001\n[plant]\n[gait]\n[fopid]\n[fsmc]\n'


def refusal(spec, overrides=None) -> list[str]:
    """The problems of the ScenarioError load_scenario raises (it must raise one)."""
    with pytest.raises(ScenarioError) as info:
        load_scenario(spec, overrides)
    problems = getattr(info.value, "problems", None) or [str(info.value)]
    assert all("\n" not in p and len(p) < 1000 for p in problems), problems   # one short line each
    return problems


def cli(argv, capsys) -> tuple[int, list[str], list[str]]:
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out.splitlines(), err.splitlines()


def child(*args, timeout=60) -> subprocess.CompletedProcess:
    """``fobiped ARGS`` in a child process, killed after ``timeout`` s (a hang fails, not blocks)."""
    code = "import sys; from fobiped_fmu.app.cli import main; sys.argv[0] = 'fobiped'; sys.exit(main())"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=timeout)


# ---- 5. scenario files that hung or traced back ---------------------------------------------------
@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_fifo_is_refused_without_reading_it(tmp_path):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    t0 = time.monotonic()
    p = child("run", str(fifo), "--reference", "--no-progress", "--out", str(tmp_path / "out"))
    assert time.monotonic() - t0 < 60
    assert p.returncode == 2, p.stderr
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "is a FIFO (named pipe), not a regular scenario file" in err[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero here")
def test_a_symlink_to_dev_zero_is_refused_without_reading_it(tmp_path):
    link = tmp_path / "zero.toml"
    link.symlink_to("/dev/zero")
    p = child("run", str(link), "--reference", "--no-progress", "--out", str(tmp_path / "out"))
    assert p.returncode == 2, p.stderr
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "is a character device, not a regular scenario file" in err[0], err


def test_a_file_above_the_size_limit_is_refused(tmp_path):
    big = tmp_path / "big.toml"
    big.write_text(TEXT + "\n# " + "x" * MAX_FILE_BYTES + "\n")
    (problem,) = refusal(big)
    assert problem.startswith(f"{big}: ") and "larger than a scenario file can be (1048576 bytes)" in problem


@pytest.mark.parametrize("value, needle", [   # (the value starts at column 21; the 33rd level is named)
    ("[" * 900 + "]" * 900, "line 1, column 53: arrays or inline tables nested deeper than 32 levels"),
    ("{a = " * 50_000 + "1" + "}" * 50_000, "line 1, column 181: arrays or inline tables nested deeper than 32"),
    ("1" * 5000, "line 1, column 21: a number of 5000 digits (at most 100)"),
], ids=["arrays-900", "inline-tables-50000", "digits-5000"])
def test_deep_nesting_and_huge_integers_are_one_line(tmp_path, value, needle):
    # before: RecursionError (nesting) and ValueError (int of > 4300 digits) tracebacks
    f = tmp_path / "deep.toml"
    f.write_text(f"disturbance_scale = {value}\n" + TEXT)
    t0 = time.monotonic()
    (problem,) = refusal(f)
    assert time.monotonic() - t0 < 5.0   # the text scan of 100 kB is milliseconds
    assert problem == f"deep.toml: {needle}" or problem.startswith(f"deep.toml: {needle}"), problem


def test_nesting_and_digits_inside_strings_and_comments_are_text(tmp_path):
    # the scan skips strings and comments: brackets and digit runs there are text
    f = tmp_path / "fine.toml"
    f.write_text("# " + "[" * 100 + "9" * 500 + "\n"
                 + 'description = """' + "{[" * 100 + "1" * 500 + '\n"""\n' + MINIMAL
                 + "[[variants]]\nname = 'v'\ndescription = '''" + "[" * 100 + "'''\n")
    sc = load_scenario(f)
    assert sc.name == "fine" and sc.description.endswith("1" * 500 + "\n") and sc.variants[0].name == "v"


def test_a_bom_is_named(tmp_path):
    f = tmp_path / "bom.toml"
    f.write_bytes(b"\xef\xbb\xbf" + TEXT.encode())
    # before: "Invalid statement (at line 1, column 1)"
    assert refusal(f) == ["bom.toml: line 1, column 1: starts with a UTF-8 byte order mark (BOM); save it as "
                          "UTF-8 without a BOM"]


@pytest.mark.parametrize("text, where", [
    ('name = "x"\n[time\nstop = 1\n', "x.toml: line 2, column 6: invalid TOML: "),
    ('name = "x"\nrobot = \n', "x.toml: line 2, column 9: invalid TOML: "),
    ('name = "x"\ndescription = """never closed\n', "x.toml: "),
    ('name = "x"\nname = "y"\n', "x.toml: line 2, column "),
    ('name = "x\x00"\n', "x.toml: line 1, column 10: a NUL character"),
])
def test_toml_errors_are_one_line_with_file_line_and_column(tmp_path, text, where):
    f = tmp_path / "x.toml"
    f.write_text(text)
    (problem,) = refusal(f)
    assert problem.startswith(where), problem


def test_a_one_megabyte_name_is_refused_at_once():
    # before: accepted; the plot titles then took minutes (10 kB: 38 s)
    t0 = time.monotonic()
    (problem,) = refusal("two_link_fractional", {"name": "w" * (1 << 20)})
    assert time.monotonic() - t0 < 2.0
    assert problem.startswith("two_link_fractional.toml: name: 'wwww") and "not a safe folder name" in problem
    assert len(problem) < 400   # the value is cut in the message


# ---- 6. the name chooses the results folder: a safe folder name -----------------------------------
@pytest.mark.parametrize("name", ["../../x", "/tmp/abs", "a/b", "a\nb", "a\x00b", ".", "..", "", " x",
                                  "x" * 101, "é", "a:b"])
def test_unsafe_names_are_refused_with_the_key(name):
    (problem,) = refusal("two_link_fractional", {"name": name})
    assert problem.startswith("two_link_fractional.toml: name: "), problem


@pytest.mark.parametrize("name", ["x", "two_link_fractional", "run-1.v2", "A_b-c.d", "x" * 100])
def test_safe_names_load(name):
    assert load_scenario("two_link_fractional", {"name": name}).name == name


def test_variant_names_are_safe_and_unique():
    raw = load_scenario("two_link_fractional").to_dict()
    raw["variants"] = [{"name": "../up", "overrides": {}}]
    (problem,) = refusal(raw)
    assert problem.startswith("variants[0].name: '../up' is not a safe folder name"), problem
    raw["variants"] = [{"name": "a", "overrides": {"plant.kappa": 0.0}}, {"name": "a", "overrides": {}}]
    # before: accepted (the second variant unreachable)
    assert refusal(raw) == ["variants[1].name: 'a' is also the name of variants[0]: variant names must be unique"]


def test_a_name_in_the_command_line_is_checked_before_any_work(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, err = cli(["run", "two_link_fractional", "--reference", "--no-progress", "--set", "name='../../x'"],
                       capsys)
    assert rc == 2 and len(err) == 1 and "two_link_fractional.toml: name: '../../x' is not a safe folder name" in err[0]
    assert list(tmp_path.iterdir()) == [] and not (tmp_path.parent.parent / "x").exists()


# ---- 7. nonsense refused before any work, once, with file and key ---------------------------------
@pytest.mark.parametrize("overrides, needle", [
    # ran to the end with exit 0 before
    ({"gait.step_time": 1e-9}, "gait: step_time = 1e-09 is outside"),
    ({"fsmc.sigma": 1e-300}, "fsmc: sigma = 1e-300 is outside"),
    ({"fsmc.beta": 1e300}, "fsmc: beta = 1e+300 is outside"),
    ({"fsmc.Phi": 1e300}, "fsmc: Phi = 1e+300 is outside"),
    ({"estimator_params.rho": 1e300}, "estimator_params: rho = 1e+300 is outside"),
    ({"metrics.exclude_after_impact": 1e9}, "metrics.exclude_after_impact: 1000000000.0 s is longer than the metrics window"),
    ({"cosim.record_every": 1_000_000}, "cosim.record_every: 1000000 is more than the run's 10000 steps"),
    ({"cosim.record_every": 2000}, "cosim.record_every: 2000 leaves 5 recorded sample(s) in the metrics window [0.5, 10] s"),
    # refused only by an FMU at start-up before (exit 1, FmuStepError)
    ({"gait.step_time": 1e9}, "gait: step_time = 1000000000.0 is outside"),
    ({"gait.clearance": 1e300}, "gait: clearance = 1e+300 is outside"),
    ({"fopid.alpha": 1e-300}, "fopid: alpha = 1e-300 is outside"),
    ({"plant.qdot0": [1e300, 0]}, "qdot0[1] = 1e+300 is outside"),
    ({"disturbance_scale": 1e306}, "disturbance_scale: 1e+306 makes disturbance[0].amplitude 25 x 1e+306 = 2.5e+307, "
                                   "disturbance[1].amplitude 25 x 1e+306 = 2.5e+307: outside |x| <= 1e+06"),
    ({"disturbance_scale": 10.0, "disturbance": [{"joint": 1, "kind": "cos", "amplitude": 1e308}]},
     "disturbance[0].amplitude: 1e+308 is outside |x| <= 1e+06"),
    # refused only after the whole run before
    ({"metrics.window": [-10, -5]}, "metrics.window: [-10, -5] starts before time.start = 0 s"),
    ({"metrics.window": [5, 2]}, "metrics.window: [5, 2]: the end must be after the start"),
])
def test_nonsense_is_refused_once_with_file_and_key(overrides, needle):
    problems = refusal("two_link_fractional", overrides)
    assert len(problems) == 1, problems
    assert problems[0].startswith("two_link_fractional.toml: ") and needle in problems[0], problems


def test_record_every_that_leaves_samples_in_the_window_is_accepted():
    # 10 s window at h = 1 ms, every 100th point: 96 samples in [0.5, 10] s
    assert load_scenario("two_link_fractional", {"cosim.record_every": 100}).cosim["record_every"] == 100


def test_nonsense_is_refused_before_any_work_on_the_command_line(tmp_path, capsys):
    # the FMU path: refused before any FMU is built (the FMU folder stays empty) or any folder made
    fmus = tmp_path / "fmus"
    fmus.mkdir()
    rc, out, err = cli(["run", "two_link_fractional", "--fmus", "python", "--fmu-dir", str(fmus), "--no-progress",
                        "--out", str(tmp_path / "out"), "--set", "gait.step_time=1e9"], capsys)
    assert rc == 2 and out == [] and len(err) == 1, (out, err)
    assert err[0].startswith("fobiped run: error: two_link_fractional.toml: gait: step_time = 1000000000.0 is outside")
    assert list(fmus.iterdir()) == [] and not (tmp_path / "out").exists()


def _cut_at_line_ends(text: str):
    lines = text.splitlines(keepends=True)
    return ["".join(lines[:k]) for k in range(1, len(lines))]


def test_a_file_cut_short_is_refused_not_run_on_defaults(tmp_path):
    # every cut of a shipped closed loop at a line end that drops a section it states is refused,
    # naming what is missing (before: run on the defaults of every missing section)
    cuts = _cut_at_line_ends(TEXT)
    refused = 0
    for k, cut in enumerate(cuts):
        f = tmp_path / "cut.toml"
        f.write_text(cut)
        try:
            sc = load_scenario(f)
        except ScenarioError as exc:
            refused += 1
            assert all("\n" not in p for p in getattr(exc, "problems", [str(exc)]))
            continue
        # accepted: only cuts inside the last sections (disturbances, metrics, variants), which
        # state no section the experiment needs; every required section is as in the file
        for sec in ("time", "plant", "gait", "fopid", "fsmc", "estimator_params"):
            assert f"[{sec}]" in cut, (k, sec)
        assert sc.fopid == load_scenario(SHIPPED).fopid
    assert refused >= len(cuts) // 2, (refused, len(cuts))
    f.write_text(TEXT.split("[gait]")[0])
    (problem,) = refusal(f)
    assert problem == ("cut.toml: scenario: does not state [gait], [fopid], [fsmc], [estimator_params] (a "
                       "closed_loop scenario must state name, robot, [time], [plant], [gait], [fopid], [fsmc]; "
                       "a file cut short is refused, not run on defaults)"), problem


def test_every_shipped_scenario_states_what_it_must():
    for f in sorted(scenarios_dir().glob("*.toml")):
        sc = load_scenario(f)
        for v in sc.variants:
            sc.variant(v.name)


# ---- 8. one message per mistake; falls; a window past the stop ------------------------------------
@pytest.mark.parametrize("overrides, needle", [
    ({"fsmc.use_estimate": "yes"}, "fsmc: use_estimate = 'yes' is not a boolean"),
    ({"estimator": "bogus"}, "estimator: 'bogus' is not one of ('none', 'fractional', 'adaptive')"),
])
def test_one_mistake_one_message(overrides, needle):
    # before: two lines each (the block's check and the scenario's own; estimator_params "given but
    # estimator = 'none'" after the bad estimator fell back to none)
    assert refusal("two_link_fractional", overrides) == [f"two_link_fractional.toml: {needle}"]


def test_a_window_past_the_stop_runs_and_says_no_metric(tmp_path, capsys):
    out_dir = tmp_path / "smoke"
    rc, out, err = cli(["run", "two_link_fractional", "--stop", "0.2", "--reference", "--no-progress",
                        "--no-animation", "--out", str(out_dir)], capsys)
    assert rc == 0 and err == [], err
    assert "no metric: the window [0.5, 10] s starts after the stop (t = 0.2 s)" in out, out
    assert not any(line.startswith("RMSE") for line in out), out
    s = json.loads((out_dir / "summary.json").read_text())
    assert s["no_metric"] == "the window [0.5, 10] s starts after the stop (t = 0.2 s)"
    assert s["rmse"] == {"1": None, "2": None} and s["peak_tau"] == {"1": None, "2": None}
    assert s["estimator_error_rms"] == {"1": None, "2": None} and s["window_empty"] and not s["fallen"]
    assert s["steps"] == 200 and (out_dir / "joint_angles.png").is_file()   # the plots are written


def test_a_window_inside_the_run_has_its_metrics():
    import fobiped_fmu

    s = fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 0.6}, reference=True).summary
    assert s["no_metric"] is None and not s["fallen"] and "fall" not in s
    assert all(0.0 < v < 1.0 for v in s["rmse"].values()), s["rmse"]   # rad: finite tracking errors


FALL = {"time.stop": 1.0, "plant.fall_height": 0.999}   # the hip (0.948 m at t = 0) is below: falls at once


def _check_fall(s: dict, out: list[str] | None = None):
    assert s["fallen"] and s["fall_time"] == pytest.approx(0.001, abs=1e-12) and s["steps"] == 1, s
    assert s["fall_reason"].startswith("hip height 0.9478") and "below fall_height = 0.999 m" in s["fall_reason"]
    assert s["fall"] == f"fell at t = 0.001 s: {s['fall_reason']}"
    assert s["no_metric"] == "the robot fell at t = 0.001 s, before the window [0.5, 10] s"
    if out is not None:   # the fall first, then no metric; never "RMSE is not a number"
        i = out.index(f"the robot {s['fall']}")
        assert out[i + 1] == f"no metric: {s['no_metric']}", out
        assert not any("not a number" in line or line.startswith("RMSE") for line in out), out


def test_a_fall_at_once_is_named_before_any_metric_reference(tmp_path, capsys):
    out_dir = tmp_path / "fall"
    rc, out, err = cli(["run", "two_link_fractional", "--reference", "--no-progress", "--no-animation",
                        "--out", str(out_dir)] + [f"--set={k}={v}" for k, v in FALL.items()], capsys)
    assert rc == 0 and err == [], err
    s = json.loads((out_dir / "summary.json").read_text())
    _check_fall(s, out)
    assert s["rmse"] == {"1": None, "2": None}


def test_a_fall_at_once_is_named_with_the_fmus(fmu_dir):
    import fobiped_fmu

    s = fobiped_fmu.run("two_link_fractional", overrides=FALL, fmu_dir=fmu_dir, fmus="python").summary
    # the reason the plant FMU logged (the master's log), as the reference loop's plant gives it
    _check_fall(s)
    assert s["stopped_on"] == "plant.fallen" and s["stop_time"] == pytest.approx(0.001, abs=1e-12)


def test_the_report_says_no_metric_not_nan():
    import fobiped_fmu
    from fobiped_fmu.app.report import Case, table_rows

    smoke = fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 0.2}, reference=True).summary
    fell = fobiped_fmu.run("two_link_fractional", overrides=FALL, reference=True).summary
    head, _, a, b = table_rows([(Case("two_link_fractional", "smoke"), smoke), (Case("two_link_fractional", "fall"), fell)])
    cells = [[c.strip() for c in row.strip("|").split("|")] for row in (head, a, b)]
    assert cells[1][0] == "smoke (no metric: the window [0.5, 10] s starts after the stop (t = 0.2 s))"
    assert cells[2][0] == "fall (no metric: the robot fell at t = 0.001 s, before the window [0.5, 10] s)"
    for row in cells[1:]:
        assert row[2:-2] == ["-"] * (len(row) - 4) and "nan" not in " ".join(row), row
    assert cells[1][-1] == "no" and cells[2][-1] == "yes (t = 0.001 s)"


@pytest.mark.parametrize("value, needle", [
    ("[" * 3000 + "]" * 3000, "--set fopid.Kp: line 1, column 33: arrays or inline tables nested deeper than 32"),
    ("1" * 5000, "--set fopid.Kp: line 1, column 1: a number of 5000 digits (at most 100)"),
], ids=["nested", "digits"])
def test_set_values_are_bounded_like_files(capsys, value, needle):
    # before: RecursionError / ValueError tracebacks from the --set parse
    rc, out, err = cli(["run", "two_link_fractional", "--reference", "--no-progress", "--set", f"fopid.Kp={value}"],
                       capsys)
    assert rc == 2 and out == [] and len(err) == 1 and err[0].startswith(f"fobiped run: {needle}"), err


def test_a_short_run_keeps_the_default_exclusion():
    """A smoke run shorter than the default exclusion after impacts (0.05 s) is valid: the default is
    never refused, and a stated exclusion is bounded by the metrics window, not by the stop."""
    from fobiped_fmu.scenario.file import load_scenario
    sc = load_scenario("two_link_fractional", overrides={"time.stop": 0.01})
    assert sc.stop == 0.01 and sc.metrics["exclude_after_impact"] == 0.05
    sc = load_scenario("two_link_fractional", overrides={"time.stop": 0.01, "metrics.exclude_after_impact": 5.0})
    assert sc.metrics["exclude_after_impact"] == 5.0     # inside the window [0.5, 10]
