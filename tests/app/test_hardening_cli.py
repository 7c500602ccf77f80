"""Issue 26, the command line's share, replayed: item 1 (a sweep rerun never loses its table), item 6's
and item 8's names and paths (a bare name is a shipped scenario, a SIGKILLed run's staging folder is
removed by the next run, a symlinked --out keeps its link), exit status 2 for user errors, and Ctrl-C
of a sweep (one line, not a traceback per Dask worker).

Every run here is a reference-loop run (no FMUs) of 0.3 s; the studies have 2 or 3 runs. A child
process is used where the thing tested is a signal (SIGKILL, SIGINT) or a closed pipe, with timeouts.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fobiped_fmu.app import cli
from fobiped_fmu.app.study import StudyError, load_study, read_table, sweep
from fobiped_fmu.errors import ScenarioError
from fobiped_fmu.files import atomic_write_text, new_staging_folder, publish, remove_stale
from fobiped_fmu.scenario.file import load_scenario, resolve_scenario, scenarios_dir

STOP = 0.3
QUICK = ["--reference", "--no-progress", "--no-animation", "--stop", str(STOP), "--set", f"metrics.window=[0,{STOP}]"]
CONSOLE = "import sys; from fobiped_fmu.app.cli import main; sys.argv[0] = 'fobiped'; sys.exit(main())"


def _study(path: Path, grid: str, name: str = "tiny") -> Path:
    path.write_text(f"""
name = "{name}"
scenario = "two_link_fractional"
reference = true

[set]
"time.stop" = {STOP}
"metrics.window" = [0.0, {STOP}]

[grid]
{grid}
""")
    return path


def _dead_pid() -> int:
    """The pid of a process that has exited (and been reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait(timeout=30)
    return p.pid


@pytest.fixture(scope="module")
def client():
    """One LocalCluster worker for this module's in-process studies (its start-up paid once)."""
    from distributed import Client

    from fobiped_fmu.app.study import local_cluster

    cluster = local_cluster(1)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


# ------------------------------------------------------------------------------- item 1: studies keep their rows
def test_sweep_rerun_refuses_and_force_keeps_the_old_table(tmp_path, client, capsys):
    study = _study(tmp_path / "tiny.toml", '"fopid.alpha" = [0.6, 0.8]')
    out = tmp_path / "out"
    first = sweep(study, client=client, out_dir=out, plots=False)
    assert [r["status"] for r in first.rows] == ["ok", "ok"]
    table = (out / "sweep.csv").read_bytes()

    # a rerun without resume refuses before any work: the scheduler it would connect to does not
    # exist (connecting would fail with another error after 30 s), and nothing in DIR changes
    t0 = time.perf_counter()
    with pytest.raises(StudyError, match=r"holds 2 row\(s\) of an earlier sweep: use --resume .* or --force"):
        sweep(study, scheduler="tcp://127.0.0.1:1", out_dir=out)
    assert time.perf_counter() - t0 < 10
    assert (out / "sweep.csv").read_bytes() == table and sorted(p.name for p in out.iterdir()) == ["sweep.csv"]
    # the command line: exit 2, one line, same refusal
    rc = cli.main(["sweep", str(study), "--out", str(out), "--scheduler", "tcp://127.0.0.1:1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--resume" in err[0] and "--force" in err[0], err
    assert (out / "sweep.csv").read_bytes() == table
    with pytest.raises(StudyError, match="exclude each other"):
        sweep(study, client=client, out_dir=out, resume=True, force=True)

    # --force: afresh, and the old table is kept beside the new one, byte for byte
    lines: list[str] = []
    again = sweep(study, client=client, out_dir=out, force=True, plots=False, echo=lines.append)
    kept = [p for p in out.iterdir() if p.name.startswith("sweep.") and p.name != "sweep.csv"]
    assert len(kept) == 1 and kept[0].read_bytes() == table, [p.name for p in out.iterdir()]
    assert any(f"kept as {kept[0].name}" in ln for ln in lines), lines
    assert len(again.rows) == 2 and read_table(out / "sweep.csv")[1][0]["key"] == first.rows[0]["key"]
    # the reference loop is deterministic: the fresh rows have the same metrics
    assert [r["rmse_1"] for r in again.rows] == [r["rmse_1"] for r in first.rows]

    # a resume of a changed study (0.8 -> 0.7) drops the 0.8 row from sweep.csv: the old table is kept too
    before = (out / "sweep.csv").read_bytes()
    changed = _study(tmp_path / "tiny.toml", '"fopid.alpha" = [0.6, 0.7]')
    lines.clear()
    resumed = sweep(changed, client=client, out_dir=out, resume=True, plots=False, echo=lines.append)
    assert [r["fopid.alpha"] for r in resumed.rows] == [0.6, 0.7] and resumed.rows[0]["key"] == first.rows[0]["key"]
    kept2 = [p for p in out.iterdir() if p.name.startswith("sweep.") and p.name != "sweep.csv" and p != kept[0]]
    assert len(kept2) == 1 and kept2[0].read_bytes() == before, [p.name for p in out.iterdir()]
    assert any("1 row(s) of sweep.csv are not runs of this study" in ln for ln in lines), lines


def test_a_table_with_no_rows_is_replaced_and_a_foreign_file_is_not(tmp_path):
    from fobiped_fmu.app.study.table import earlier_table

    p = tmp_path / "sweep.csv"
    assert earlier_table(p) == 0
    p.write_text("run,key,status\n")            # a header only (a study stopped before its first row)
    assert earlier_table(p) == 0
    p.write_text("run,key,status\n0,abc,ok\n1,def,ok\n")
    assert earlier_table(p) == 2
    p.write_text("")                            # not a table of ours: not discarded either
    assert earlier_table(p) == 1


# ------------------------------------------------------------------------------- item 8: names and paths
def test_a_bare_name_is_the_shipped_scenario(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    # the case: the results folder named like the scenario (as a first run leaves it) is not
    # taken for the scenario by the second run (before: "two_link_fractional: is a folder")
    # (the runs through such folders are test_symlinked_out_keeps_its_link's and the SIGKILL test's)
    Path("two_link_fractional").mkdir()
    (Path("two_link_fractional") / "summary.json").write_text("{}")
    sc = resolve_scenario("two_link_fractional")
    assert sc.name == "two_link_fractional" and Path(sc.source).parent == scenarios_dir()
    assert cli.main(["run", "two_link_fractional", "--out", "two_link_fractional", "--stop", "-1"]) == 2
    err = capsys.readouterr().err   # the shipped scenario's refusal of the value, not "is a folder"
    assert "time.stop" in err and "folder" not in err, err
    # the same with a variant: a folder named NAME:VARIANT does not stop the split
    Path("two_link_fractional:kappa_minus").mkdir()
    assert load_scenario("two_link_fractional:kappa_minus").name == "two_link_fractional:kappa_minus"
    # a file of the name here is not a scenario path; the message says how to give it
    Path("mine").write_text('name = "mine"\n')
    with pytest.raises(ScenarioError, match=r"no scenario 'mine' in .*for the file 'mine' here write \./mine"):
        load_scenario("mine")
    # a path needs .toml or a separator (and still takes :VARIANT)
    src = Path(load_scenario("two_link_fractional").source).read_text()
    Path("mine.toml").write_text(src)
    assert load_scenario("mine.toml").name == "two_link_fractional"
    assert load_scenario("./mine.toml:kappa_minus").name == "two_link_fractional:kappa_minus"
    # studies alike
    Path("fopid_alpha").mkdir()
    assert load_study("fopid_alpha").name == "fopid_alpha"
    with pytest.raises(StudyError, match="is a folder, not a study file"):
        load_study("./fopid_alpha")
    # a study's name chooses results/sweep/<name>: a safe folder name, as a scenario's
    for bad in ("../../x", "/tmp/x", "a\nb"):
        with pytest.raises(StudyError, match="name: .* is not a safe folder name"):
            load_study({"name": bad, "scenario": "two_link_fractional", "grid": {"fopid.alpha": [0.5]}})


def test_sigkilled_run_leaves_a_staging_folder_that_the_next_run_removes(tmp_path):
    out = tmp_path / "res"
    # a live process's staging folder (a child that sleeps) must survive the next run
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        live = tmp_path / f".res.part-{sleeper.pid}-a1b2c3d4"
        live.mkdir()
        proc = subprocess.Popen([sys.executable, "-c", CONSOLE, "run", "two_link_fractional", "--out", str(out),
                                 "--reference", "--no-progress", "--no-animation", "--stop", "0.5"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        staged: list[Path] = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            staged = [p for p in tmp_path.glob(f".res.part-{proc.pid}-*")]
            if staged and any(staged[0].iterdir()):   # it is writing the results: kill it there
                proc.kill()
                break
            time.sleep(0.005)
        proc.wait(timeout=30)
        assert staged and proc.returncode == -signal.SIGKILL, "the run ended before its staging folder was seen"
        assert staged[0].is_dir() and not out.exists()          # what SIGKILL leaves behind
        # a temporary file of another dead writer in the same folder
        stray = tmp_path / f".notes.txt.part-{_dead_pid()}-0badc0de"
        stray.write_text("partial")
        assert cli.main(["run", "two_link_fractional", "--out", str(out), *QUICK]) == 0
        left = sorted(p.name for p in tmp_path.iterdir())
        assert left == sorted(["res", live.name]), left           # the dead ones gone, the live one kept
        assert json.loads((out / "summary.json").read_text())["steps"] == 300
    finally:
        sleeper.kill()
        sleeper.wait(timeout=30)


def test_remove_stale_touches_only_dead_writers_temporary_names(tmp_path):
    dead, me = _dead_pid(), os.getpid()
    names = {f".a.part-{dead}-0123abcd": True, f".a.old-{dead}-0123abcd": True,     # ours, dead: removed
             f".a.part-{me}-0123abcd": False, ".a.part-0123abcd": False,          # ours alive; old naming
             f"a.part-{dead}-0123abcd": False, f".a.part-{dead}-xyz": False}      # not hidden; not our suffix
    for n in names:
        (tmp_path / n).mkdir()
    removed = {p.name for p in remove_stale(tmp_path)}
    assert removed == {n for n, gone in names.items() if gone}
    assert {p.name for p in tmp_path.iterdir()} == {n for n, gone in names.items() if not gone}


def test_symlinked_out_keeps_its_link(tmp_path, capsys):
    real = tmp_path / "store" / "real"
    real.mkdir(parents=True)
    (real / "summary.json").write_text("{}")     # a previous run's results, replaced through the link
    (real / "results.csv").write_text("time\n")
    link = tmp_path / "link"
    link.symlink_to(real)
    assert cli.main(["run", "two_link_fractional", "--out", str(link), *QUICK]) == 0, capsys.readouterr().err
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert json.loads((real / "summary.json").read_text())["steps"] == 300
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "store"]       # no .old-PID, no .part
    assert sorted(p.name for p in real.parent.iterdir()) == ["real"]
    # a dangling link: the folder it names is created, the link kept
    gone = tmp_path / "store" / "later"
    dangling = tmp_path / "dangling"
    dangling.symlink_to(gone)
    d = new_staging_folder(dangling)
    (d / "x").write_text("1")
    assert publish(d, dangling) == dangling and dangling.is_symlink() and (gone / "x").is_file()
    # the file writers too: a symlinked file keeps its link
    target = tmp_path / "store" / "report.md"
    target.write_text("old")
    (tmp_path / "report.md").symlink_to(target)
    atomic_write_text(tmp_path / "report.md", "new")
    assert (tmp_path / "report.md").is_symlink() and target.read_text() == "new"
    # publish of a folder through a link: the link kept, the previous content gone
    d = new_staging_folder(link)
    assert d.parent == real.parent
    (d / "x").write_text("1")
    publish(d, link)
    assert link.is_symlink() and sorted(p.name for p in real.iterdir()) == ["x"]


# ------------------------------------------------------------------------------- exit status 2 for user errors
def test_user_errors_exit_2_with_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    Path("afile").write_text("")
    Path("adir").mkdir()
    study = str(_study(tmp_path / "tiny.toml", '"fopid.alpha" = [0.6]'))
    cases = [
        ["run", "no_such_scenario"],
        ["run", "adir/"],
        ["run", "two_link_fractional", "--set", "plnt.kappa=1", *QUICK],
        ["run", "two_link_fractional", "--set", "plant.kappa", *QUICK],
        ["run", "two_link_fractional", "--set", "time.step=0", *QUICK],
        ["run", "two_link_fractional", "--variant", "nope", *QUICK],
        ["run", "two_link_fractional", "--out", "afile", *QUICK],
        ["run", "two_link_fractional", "--fmu-dir", "afile", *QUICK],
        ["sweep", "no_such_study"],
        ["sweep", "adir/"],                                  # was an IsADirectoryError traceback
        ["sweep", study, "--workers", "0"],
        ["sweep", study, "--out", "afile"],                  # was a FileExistsError traceback, exit 1
        ["sweep", study, "--fmu-dir", "afile"],              # the same
        ["sweep", study, "--scheduler", "nonsense", "--out", "s"],   # was a ValueError traceback, exit 1
        ["export-ssp", "two_link_fractional", "x.ssp", "--swap", "fopid=Nope"],   # was exit 1 (BuildError)
        ["export-ssp", "two_link_fractional", "adir"],
        ["export-controller", "two_link_fractional", "afile/c.fmu"],
        ["validate", "--dir", "no_such_folder"],             # was exit 1 with no message
        ["validate", "--dir", "afile"],
        ["build", "--dest", "afile/fmus"],
        ["report", "--out", "adir"],
    ]
    for argv in cases:
        rc = cli.main(argv)
        cap = capsys.readouterr()
        err = cap.err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and err[0].startswith(f"fobiped {argv[0]}:"), (argv, rc, cap.err[-800:])
    assert not Path("x.ssp").exists() and not list(Path(".").glob(".*part*"))   # refused before any work
    for argv in (["run", "two_link_fractional", "--algorithm", "nope"], ["sweep", study, "--resume", "--force"]):
        with pytest.raises(SystemExit) as exc:   # argparse: usage and one error line, status 2
            cli.main(argv)
        assert exc.value.code == 2
        assert capsys.readouterr().err.strip().splitlines()[-1].startswith(f"fobiped {argv[0]}: error: argument")


def test_closed_stdout_is_not_a_traceback():
    proc = subprocess.Popen([sys.executable, "-c", CONSOLE, "list"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()   # the reader has gone (`fobiped list | head -0`)
    rc = proc.wait(timeout=120)
    err = proc.stderr.read().decode()
    proc.stderr.close()
    assert rc == 128 + signal.SIGPIPE and err == "", (rc, err)


# ------------------------------------------------------------------------------- Ctrl-C of a sweep
def _spawned_workers(pid: int) -> list:
    import psutil   # a dependency of distributed
    return [c for c in psutil.Process(pid).children(recursive=True)
            if "spawn_main" in " ".join(c.cmdline()) and "resource_tracker" not in " ".join(c.cmdline())]


def _interrupted_sweep(tmp_path: Path, after: str | None, delay: float, workers: int = 2):
    """``fobiped sweep`` in a child process (its own process group, as a terminal's foreground job);
    SIGINT to the whole group ``delay`` s after the first stdout line containing ``after`` (None:
    after the first worker process is spawned, while the cluster starts)."""
    # run 0 is quick, runs 1 and 2 are long (30 s of reference loop): in flight when SIGINT comes
    study = _study(tmp_path / "ctrlc.toml", '"time.stop" = [0.3, 30.0, 30.0]', name="ctrlc")
    out = tmp_path / "ctrlc_out"
    proc = subprocess.Popen([sys.executable, "-c", CONSOLE, "sweep", str(study), "--out", str(out),
                             "--workers", str(workers)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    lines = []
    try:
        if after is None:
            deadline = time.monotonic() + 120
            while not _spawned_workers(proc.pid) and time.monotonic() < deadline and proc.poll() is None:
                time.sleep(0.01)
            assert proc.poll() is None, "the sweep ended before its cluster started"
            time.sleep(delay)
        else:
            for line in proc.stdout:
                lines.append(line)
                if after in line:
                    time.sleep(delay)
                    break
        os.killpg(proc.pid, signal.SIGINT)
        t0 = time.monotonic()
        rest, err = proc.communicate(timeout=120)
        return proc.returncode, err, lines + rest.splitlines(), out, time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)


def test_ctrl_c_of_a_sweep_is_one_line_and_keeps_the_table(tmp_path):
    """Before: 67 stderr lines for 2 workers (a 33-line KeyboardInterrupt traceback from each)."""
    t0 = time.monotonic()
    rc, err, out_lines, out, dt = _interrupted_sweep(tmp_path, "[1/3]", 0.5)
    print(f"sweep interrupted after {time.monotonic() - t0 - dt:.1f} s, exited {dt:.1f} s after SIGINT")
    errs = err.strip().splitlines()
    assert rc == 130, (rc, err[-2000:])
    assert len(errs) <= 2 and "Traceback" not in err and errs[-1] == "fobiped sweep: interrupted", err[-2000:]
    _, rows = read_table(out / "sweep.csv")          # the run that finished is kept
    assert [(r["run"], r["status"]) for r in rows] == [(0, "ok")], rows


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.0, 0.5, 1.5])
def test_ctrl_c_while_the_cluster_starts(tmp_path, delay):
    """SIGINT while the LocalCluster spawns its workers (they import dask then: before, each printed
    an import traceback, and atexit's cluster close a third): one line, exit 130."""
    rc, err, _, _, _ = _interrupted_sweep(tmp_path, None, delay)
    assert rc == 130 and err.strip().splitlines() == ["fobiped sweep: interrupted"], err[-2000:]


@pytest.mark.slow
def test_unreachable_scheduler_is_a_user_error(tmp_path, capsys):
    study = _study(tmp_path / "tiny.toml", '"fopid.alpha" = [0.6]')
    rc = cli.main(["sweep", str(study), "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "cannot connect" in err[0], err
