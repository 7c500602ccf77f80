"""First statement of every FMU script: make sure ``fobiped_fmu`` imports from a live folder.

pythonfmu FMUs run inside the host's Python process, and each puts its own ``resources/`` folder
(which holds a copy of this package) at the front of ``sys.path``. The first FMU instantiated
decides where ``fobiped_fmu`` is imported from. Hosts such as ``fmpy.simulate_fmu`` extract an FMU
to a temporary folder and delete it after the run; a second FMU instantiated later in the same
process would then find ``fobiped_fmu`` in ``sys.modules`` pointing at a deleted folder and fail on
its first not-yet-imported submodule ("No module named 'fobiped_fmu.blocks.control'", seen here).
:func:`ensure_fresh_package` drops such a stale package from ``sys.modules`` so that it is imported
again from the FMU being instantiated. This module imports nothing from the package, so it works
from the cache even when its own folder is gone.

Not handled (documented in docs/other-tools.md): FMUs built from *different* versions of the
package share whichever copy was imported first while that copy's folder exists.
"""

import os
import sys


def ensure_fresh_package(package: str = "fobiped_fmu") -> bool:
    """Forget ``package`` (and its submodules) if the folder it was imported from is gone.

    Returns True when modules were dropped.
    """
    mod = sys.modules.get(package)
    origin = getattr(mod, "__file__", None) if mod is not None else None
    if origin is None or os.path.isdir(os.path.dirname(origin)):
        return False
    for name in [m for m in sys.modules if m == package or m.startswith(package + ".")]:
        del sys.modules[name]
    return True
