"""A Dask worker preload (loaded from this file's path, never imported as part of the package):
the worker's ``sys.path`` without the folders that would give it another ``fobiped_fmu``.

A worker process spawned by a process that has run FMUs inherits its ``sys.path``
(multiprocessing's spawn passes it on), with the FMUs' extracted ``resources/`` folders in front:
each holds a bundled copy of fobiped_fmu, which the worker would then import instead of the
installed package (measured: ``sys.path`` gains one ``<tmp>/fmuN/resources`` entry per FMU of a
run; in the full test suite a worker imported the copy of an FMU an earlier test had extracted and
failed on its ``fmus/`` path). :func:`dask_setup` runs in every LocalCluster worker before it takes
a task: it drops FMU ``resources/`` folders and every entry that holds another fobiped_fmu than the
client's (``--keep``, the folder the client imports fobiped_fmu from).

It also makes the worker ignore SIGINT: Ctrl-C in a terminal goes to the whole process group, and a
LocalCluster worker that took it printed a 33-line KeyboardInterrupt traceback (measured, one per
worker) while the client was already closing the cluster, which stops the workers anyway.
(:func:`fobiped_fmu.app.study.dispatch.local_cluster` blocks SIGINT while it spawns them, so a
Ctrl-C before this preload ran is not taken by them either.)

It imports nothing but the standard library and click (a dependency of distributed).
"""

import os
import signal
import sys

import click


def foreign(entry: str, keep: str) -> bool:
    """A sys.path entry that is an FMU's resources/ folder (or a resources/ folder that is gone), or
    a folder holding a fobiped_fmu other than the one in keep."""
    q = os.path.normpath(entry or os.getcwd())
    if os.path.basename(q) == "resources" and (not os.path.isdir(q) or os.path.isfile(
            os.path.join(os.path.dirname(q), "modelDescription.xml"))):
        return True
    return os.path.isdir(os.path.join(q, "fobiped_fmu")) and os.path.realpath(q) != keep


@click.command()
@click.option("--keep", required=True, help="the folder that holds the client's fobiped_fmu")
def dask_setup(worker, keep):
    sys.path[:] = [p for p in sys.path if not foreign(p, keep)]
    try:   # the client stops the workers on Ctrl-C (it closes the cluster): no traceback from each
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:   # pragma: no cover - not the worker process's main thread
        pass
