"""Parameter studies on Dask: a study file -> many ordinary :func:`fobiped_fmu.run` calls -> one table.

    import fobiped_fmu
    table = fobiped_fmu.sweep("two_link_robustness", out_dir="results/sweep/two_link_robustness")
    table.rows[0]["rmse_1"], table.column("fallen")

``sweep(study, client=None, out_dir=None, workers=None, scheduler=None, resume=False,
keep_runs=False, fmu_dir=None, echo=None, plots=True, worker=None, fmus=None, force=False) -> SweepTable``

One module per idea:

* ``format``: the study file format -> :class:`Study` (:func:`load_study`, :class:`StudyError`);
* ``expand``: the runs, resolved on the client, each with the hash of its scenario (:func:`expand`);
* ``table``: the columns, ``sweep.csv`` and :class:`SweepTable` (:func:`read_table`);
* ``worker``: what a worker process does with one run (:func:`run_one`);
* ``dispatch``: where the runs go and how they come back (:class:`Dispatch`, :func:`local_cluster`);
* ``figures`` and ``summary``: the ``[[plot]]`` PNGs and ``summary.md``.

:func:`sweep`:

* ``study``: a name in :func:`studies_dir` (``studies/`` or ``$FOBIPED_STUDIES``), a path to a TOML
  file, a dict in the same format (docs/sweep.md has every key and unit) or a :class:`Study`.
* where the runs go: ``client``, else ``scheduler``, else a LocalCluster of ``workers`` worker
  processes (:mod:`fobiped_fmu.app.study.dispatch`).
* every run is resolved on the client; a run whose scenario is invalid is a row with status
  ``invalid`` and its reason, never sent.
* ``DIR/sweep.csv`` (``out_dir``, default ``results/sweep/<study>``) gets one row per run as it
  finishes (appended and flushed); the columns are in :mod:`fobiped_fmu.app.study.table`.
* ``resume=True`` keeps the rows of ``DIR/sweep.csv`` whose key is one of this study's runs
  (except ``killed`` rows, which may be transient: they run again), drops the others and runs only
  the missing ones; a changed study therefore recomputes exactly its changed runs.
* an existing ``sweep.csv`` with rows is never discarded: without ``resume`` the study refuses
  before any work (StudyError: resume to keep its finished rows, or ``force=True``); ``force=True``
  renames it to ``sweep.<its mtime, UTC>.csv`` beside the new one and starts afresh; a resume that
  drops rows (of runs the study no longer has) keeps the old table under that name too.
* ``keep_runs=True`` writes each run's own results folder to ``DIR/runs/<run>_<key>/``
  (results.csv, summary.json, plots; on the worker's filesystem).
* ``echo`` (e.g. ``print``) gets the progress lines; ``worker`` replaces :func:`run_one` as what a
  worker does with a run's task (same contract: a dict of the row's result cells).
* at the end (``plots=True``): the study's ``[[plot]]`` figures and ``DIR/summary.md``.
"""

from __future__ import annotations

import time
from pathlib import Path

from fobiped_fmu.errors import StudyError
from fobiped_fmu.resources import studies_dir

from fobiped_fmu.app.study.dispatch import Dispatch, Progress, fmt_seconds, local_cluster
from fobiped_fmu.app.study.expand import RunSpec, expand
from fobiped_fmu.app.study.figures import draw_plots
from fobiped_fmu.app.study.format import Study, list_studies, load_study
from fobiped_fmu.app.study.summary import holds_up_to, write_summary
from fobiped_fmu.app.study.table import (SweepTable, TableWriter, base_row, earlier_table, finished_rows, read_table,
                                        set_aside, table_columns)
from fobiped_fmu.app.study.worker import run_one


def sweep(study, client=None, out_dir: str | Path | None = None, workers: int | None = None,
          scheduler: str | None = None, resume: bool = False, keep_runs: bool = False,
          fmu_dir: str | Path | None = None, echo=None, plots: bool = True, worker=None,
          fmus: str | None = None, force: bool = False) -> SweepTable:
    """Run a study on Dask; see the package docstring. Returns the table (also in DIR/sweep.csv).
    fmus: the kind of FMU every closed-loop run uses (native | python; default native where a C
    compiler is found on this client, fobiped_fmu.fmi.build.run_kind)."""
    say = echo if echo is not None else (lambda line: None)
    if resume and force:
        raise StudyError("resume and force exclude each other: resume keeps the finished rows of sweep.csv, "
                         "force starts afresh (keeping the old table beside the new)")
    st = load_study(study)
    out = Path(out_dir) if out_dir is not None else Path("results") / "sweep" / st.name
    csv_path = out / "sweep.csv"
    old = 0 if resume else earlier_table(csv_path)
    if old and not force:   # before any work: an earlier table is never discarded
        raise StudyError(f"{csv_path} holds {old} row(s) of an earlier sweep: use --resume (resume=True) to "
                         "keep its finished rows or --force (force=True) to start afresh (the old table is "
                         "kept beside the new)")
    runs = expand(st)
    if all(r.error for r in runs):
        raise StudyError(f"study {st.name!r}: every run is invalid; the first: {runs[0].error}")
    out.mkdir(parents=True, exist_ok=True)
    columns = table_columns(st, runs)
    kept: list[dict] = []
    if old:
        say(f"{csv_path}: its {old} row(s) kept as {set_aside(csv_path).name}; starting afresh")
    if resume and csv_path.exists():
        kept = finished_rows(csv_path, runs)
        dropped = earlier_table(csv_path, count_killed=False) - len(kept)
        if dropped > 0:   # rows of runs this study no longer has: kept in the old table, beside the new
            say(f"resume: {dropped} row(s) of {csv_path.name} are not runs of this study; the old table "
                f"kept as {set_aside(csv_path).name}")
    if resume:
        say(f"resume: {len(kept)} of {len(runs)} runs already finished in {csv_path}; {len(runs) - len(kept)} to run")
    kept_idx = {row["run"] for row in kept}
    todo = [r for r in runs if r.index not in kept_idx]
    rows: list[dict] = list(kept)
    writer = TableWriter(csv_path, columns, kept)

    def record(row: dict) -> None:
        writer.write(row)
        rows.append(row)

    t_start = time.perf_counter()
    try:
        invalid = [r for r in todo if r.error]
        for r in invalid:
            record({**base_row(r), "status": "invalid", "error": r.error})
        send = [r for r in todo if not r.error]
        if invalid:
            say(f"{len(invalid)} run(s) invalid (recorded, not sent); first: {invalid[0].error}")
        if send:
            dispatch = Dispatch(client=client, scheduler=scheduler, workers=workers, reference=st.reference,
                                fmu_dir=fmu_dir, fmus=fmus, runs_dir=out / "runs" if keep_runs else None,
                                worker=worker or run_one, say=say)
            dispatch.run(send, record, Progress(say, total=len(runs), before=len(runs) - len(send),
                                                not_ok=len(invalid)))
    finally:
        writer.close()
    rows.sort(key=lambda row: int(row["run"]))
    say(f"study {st.name}: {len(rows)} rows in {csv_path} ({fmt_seconds(time.perf_counter() - t_start)})")
    table = SweepTable(study=st.name, columns=columns, rows=rows, csv=csv_path,
                       params=list(dict.fromkeys(c for r in runs for c in r.params)))
    if plots:
        table.plots = draw_plots(st, table, out)
        table.summary = write_summary(st, table, out)
    return table


__all__ = ["sweep", "load_study", "expand", "studies_dir", "list_studies", "Study", "RunSpec", "SweepTable",
           "StudyError", "run_one", "read_table", "table_columns", "local_cluster", "draw_plots", "write_summary",
           "holds_up_to", "Dispatch"]
