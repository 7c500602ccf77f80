"""Where the runs of a study go and how they come back: :class:`Dispatch` on Dask.

* ``client`` (a ``distributed.Client`` the caller owns), else ``scheduler`` (``"tcp://host:8786"``,
  a running cluster), else a :func:`local_cluster` of ``workers`` worker *processes* (default: the
  machine's cores), one thread each: an FMU is loaded per process, never by two threads of one
  process.
* The LocalCluster's scheduler runs with ``distributed.scheduler.allowed-failures = 0``, so a run
  that kills its worker (a segfault in an FMU, SIGKILL, out of memory) becomes a ``killed`` row at
  once instead of being retried on the next worker; the nanny restarts the worker and the study
  goes on. An external scheduler keeps its own setting (start it with
  ``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=0``); the dispatch warns when it is larger.
* The client keeps at most one run per worker thread in flight (and submits the next as one
  finishes), so a worker never holds a queued run that its death would take down with the running
  one (measured: without this, the scheduler sent two runs to one worker and both became
  ``killed``).
* The FMUs the runs need are built once on the client before anything is sent (workers on other
  machines need them built there: ``fobiped build``).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import fobiped_fmu
from fobiped_fmu.errors import ParameterError

from fobiped_fmu.app.study.expand import RunSpec
from fobiped_fmu.app.study.table import base_row
from fobiped_fmu.app.study.worker import ensure_fmus_locked, fmus_of, run_one

#: the worker preload that cleans sys.path (loaded by Dask from this path, see its docstring)
WORKER_PRELOAD = Path(__file__).with_name("worker_sys_path.py")


def _silent(line: str) -> None:
    pass


def fmt_seconds(s: float) -> str:
    """A duration for the progress lines: 42s, 3m05s, 1h02m (``?`` when not finite)."""
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else (f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")


def local_cluster(workers: int | None = None, silence_logs: int | None = None):
    """A LocalCluster of worker processes, one thread each, on 127.0.0.1, whose scheduler has
    allowed-failures 0 (a run that kills its worker is not retried) and worker-saturation 1.0; every
    worker imports this package from where the client does (:data:`WORKER_PRELOAD`)."""
    import logging

    import dask
    from distributed import LocalCluster
    n = int(workers or os.cpu_count() or 1)
    if n < 1:
        raise ValueError(f"workers = {n}: need at least 1")
    keep = os.path.realpath(str(Path(fobiped_fmu.__file__).resolve().parents[1]))
    cluster = None
    try:
        # SIGINT blocked while the workers are spawned: they inherit the mask (and the preload makes
        # them ignore SIGINT), so Ctrl-C in a terminal, which reaches the whole process group, is the
        # client's alone; a Ctrl-C meanwhile is delivered to the client when the cluster is up
        with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                              "distributed.scheduler.worker-saturation": 1.0}), _sigint_blocked():
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address="127.0.0.1:0", scheduler_port=0,
                                   preload=[str(WORKER_PRELOAD)], preload_argv=[["--keep", keep]],
                                   silence_logs=logging.ERROR if silence_logs is None else silence_logs)
        return cluster
    except BaseException:   # e.g. that Ctrl-C: the cluster is closed, not left to atexit
        if cluster is not None:
            cluster.close()
        raise


@contextlib.contextmanager
def _sigint_blocked():
    """SIGINT blocked in this (main) thread and the threads and processes it starts meanwhile; a
    SIGINT that came is delivered when the block ends."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    # multiprocessing starts its resource tracker with the first process and then UNBLOCKS SIGINT in
    # the thread that started it (the thread that spawns the workers): started first, here, it does not
    from multiprocessing import resource_tracker
    resource_tracker.ensure_running()
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def run_fmus(r: RunSpec, fmus: str | None) -> str:
    """The kind of FMU run ``r`` uses (fobiped_fmu.fmi.build.run_kind: ``fmus``, default native
    where this client finds a C compiler; a Model Exchange plant: python)."""
    from fobiped_fmu.fmi.build import run_kind
    return run_kind(fmus, getattr(r.scenario, "plant_form", "cs"))


def ensure_study_fmus(runs: list[RunSpec], reference: bool, fmu_dir, echo, fmus: str | None = None) -> None:
    """Build (when missing or stale) every FMU the closed-loop runs need, once, on the client,
    of the kind each run uses (:func:`run_fmus`)."""
    if reference:
        return
    names: dict[str, list[str]] = {}
    for r in runs:
        sc = r.scenario
        if sc is None or sc.experiment != "closed_loop":
            continue
        kind = names.setdefault(run_fmus(r, fmus), [])
        kind += [n for n in fmus_of(sc) if n not in kind]
    for kind, todo in names.items():
        if todo:
            ensure_fmus_locked(todo, fmu_dir, echo=echo, kind=kind)


@dataclass
class Progress:
    """The progress lines of a study: ``[done/total] N not ok, elapsed, ETA`` at most once a second,
    and at once for the last run and for every run that is not ok (with its reason). The clock
    starts when the first runs are sent (cluster start-up and FMU builds not counted)."""

    say: Callable[[str], None]
    total: int          # runs in the study
    before: int = 0     # rows already written when the dispatch starts (kept, invalid)
    not_ok: int = 0     # of those, not ok

    def start(self, to_send: int) -> None:
        self.to_send, self.n, self.t0, self.last = to_send, 0, time.perf_counter(), 0.0

    def finished(self, r: RunSpec, row: dict) -> None:
        self.n += 1
        ok = row.get("status") == "ok"
        if not ok:
            self.not_ok += 1
        now = time.perf_counter()
        if now - self.last >= 1.0 or self.n == self.to_send or not ok:
            self.last = now
            el = now - self.t0
            eta = el / self.n * (self.to_send - self.n)
            bad = "" if ok else f"  run {r.index}: {row['status']}: {row.get('error', '')}"
            self.say(f"[{self.before + self.n}/{self.total}] {self.not_ok} not ok, {fmt_seconds(el)} elapsed, "
                     f"ETA {fmt_seconds(eta)}{bad}")


@dataclass
class Dispatch:
    """Sends the runs of a study to Dask workers and hands back each run's cells as it finishes
    (see the module docstring for where they go)."""

    client: Any = None                 # a distributed.Client the caller owns
    scheduler: str | None = None       # else the address of a running scheduler
    workers: int | None = None         # else a LocalCluster of this many worker processes
    reference: bool = False            # the runs use the reference loop (no FMUs)
    fmu_dir: str | Path | None = None
    fmus: str | None = None            # the kind of FMU: python | native (default: run_fmus)
    runs_dir: Path | None = None       # each run's own results folder goes to runs_dir/<run>_<key>/
    worker: Callable[[dict], dict] = run_one   # what a worker does with a task (run_one's contract)
    say: Callable[[str], None] = _silent

    def task(self, r: RunSpec) -> dict:
        """What a worker gets for run r (run_one's task)."""
        return {"scenario": r.scenario, "overrides": r.overrides, "reference": self.reference,
                "fmu_dir": str(self.fmu_dir) if self.fmu_dir else None,
                "fmus": run_fmus(r, self.fmus) if not self.reference and r.scenario is not None else None,
                "out_dir": str(self.runs_dir / f"{r.index:04d}_{r.key}") if self.runs_dir is not None else None}

    def run(self, runs: list[RunSpec], record: Callable[[dict], None], progress: Progress | None = None) -> None:
        """Build the FMUs, send the runs, and record each run's row as it comes back: its
        :func:`~fobiped_fmu.app.study.table.base_row` with the worker's cells, or ``killed`` /
        ``error`` cells when the worker died or the run could not be scheduled. Closes the client
        and cluster it opened."""
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        opened: list = []
        try:
            client = self._connect(opened)   # first: a scheduler that cannot be reached is refused before the builds
            ensure_study_fmus(runs, self.reference, self.fmu_dir, self.say, self.fmus)
            tasks: dict = {}
            token = uuid.uuid4().hex[:8]
            queue = list(reversed(runs))

            def submit_next(ac=None):
                # at most one run per worker thread in flight: a worker never holds a queued run that its
                # death would take down with the running one (the scheduler sends small task groups to
                # the workers at once, whatever worker-saturation says)
                try:
                    cap = max(1, sum(client.nthreads().values()))
                except Exception:  # noqa: BLE001 - scheduler busy: keep what is in flight
                    cap = 1
                new = []
                while queue and len(tasks) < cap:
                    r = queue.pop()
                    fut = client.submit(self.worker, self.task(r), key=f"fobiped-run-{token}-{r.index}-{r.key}",
                                        pure=False, retries=0)
                    tasks[fut.key] = r
                    new.append(fut)
                if ac is not None:
                    for fut in new:
                        ac.add(fut)
                return new

            ac = as_completed(submit_next())
            if progress is not None:
                progress.start(len(runs))
            for fut in ac:
                r = tasks.pop(fut.key)
                row = base_row(r)
                try:
                    row.update(fut.result())
                except KilledWorker as exc:
                    lw = getattr(exc, "last_worker", None)
                    where = getattr(lw, "address", None) or str(lw or "")
                    row.update(status="killed", error="KilledWorker: the worker process died during this run"
                                                      + (f" ({where})" if where else ""), worker=where)
                except Exception as exc:  # noqa: BLE001 - a scheduling/communication failure of this run
                    row.update(status="error", error=f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:500])
                fut.release()
                submit_next(ac)
                record(row)
                if progress is not None:
                    progress.finished(r, row)
        finally:
            for thing in opened:
                thing.close()

    def _connect(self, opened: list):
        """The client to use; what it opens (the client first, then the cluster) goes to opened."""
        from distributed import Client

        if self.client is not None:
            return self.client
        if self.scheduler:
            try:
                client = Client(self.scheduler, timeout=30)
            except (OSError, ValueError, TypeError, TimeoutError) as exc:   # a bad or unreachable address
                raise ParameterError(f"scheduler {self.scheduler!r}: cannot connect: "
                                     f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
            opened.append(client)
            try:
                af = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
                if af and af > 0:
                    self.say(f"warning: the scheduler retries a run that kills its worker {af} time(s) "
                             "(start it with DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=0)")
            except Exception:  # noqa: BLE001 - information only
                pass
            nw = len(client.scheduler_info().get("workers", {}))
            self.say(f"scheduler {self.scheduler}: {nw} worker(s)")
            return client
        cluster = local_cluster(self.workers)
        opened.append(cluster)
        client = Client(cluster)
        opened.insert(0, client)
        self.say(f"LocalCluster: {len(cluster.workers)} worker process(es), 1 thread each; "
                 f"dashboard: {cluster.dashboard_link}")
        return client
