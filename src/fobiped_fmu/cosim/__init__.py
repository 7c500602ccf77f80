"""Co-simulation of fobiped_fmu FMUs with fmpy: a system as data, its validation, and a master.

    from fobiped_fmu.cosim import Component, Connection, ExternalInput, System, Master
    system = System([Component("plant", "fmus/Plant.fmu", {"kappa": 0.1}), ...],
                    [Connection("plant.q[1]", "fopid.q[1]"), ...],
                    [ExternalInput("plant.d_ext[1]", lambda t: 25.0 * math.cos(2.0 * t))])
    print(system.connection_table())
    with Master(system, step=1e-3, algorithm="gauss-seidel") as master:
        result = master.run(10.0, record_every=10)
    result.to_csv("run.csv")

``Result`` lives in :mod:`fobiped_fmu.results.result` (numpy only) and is shared with the monolithic
reference loop; importing it does not import fmpy.
"""

from fobiped_fmu.results.result import Result
from fobiped_fmu.cosim.system import Component, Connection, ExternalInput, System

__all__ = ["Component", "Connection", "ExternalInput", "System", "Master", "FmuStepError", "Result", "ALGORITHMS"]


def __getattr__(name):  # the master imports fmpy only when it is used
    if name in ("Master", "FmuStepError", "ALGORITHMS"):
        from fobiped_fmu.cosim import master

        return getattr(master, name)
    raise AttributeError(f"module 'fobiped_fmu.cosim' has no attribute {name!r}")
