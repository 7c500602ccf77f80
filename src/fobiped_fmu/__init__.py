"""fobiped_fmu: fractional-order robust control of hybrid port-Hamiltonian bipeds as FMI components.

See README.md for the commands and docs/architecture.md for the layers and contracts.

    import fobiped_fmu
    res = fobiped_fmu.run("two_link_fractional", out_dir="results/two_link")   # -> Result
    table = fobiped_fmu.sweep("two_link_robustness")                              # -> SweepTable (Dask)
"""

__version__ = "0.1.0"

__all__ = ["run", "sweep", "load_scenario", "Result", "__version__"]


def __getattr__(name):  # lazy: importing fobiped_fmu (e.g. inside an FMU) stays cheap
    if name == "run":
        from fobiped_fmu.app.api import run
        return run
    if name == "sweep":
        from fobiped_fmu.app.study import sweep
        return sweep
    if name == "load_scenario":
        from fobiped_fmu.scenario.file import load_scenario
        return load_scenario
    if name == "Result":
        from fobiped_fmu.results.result import Result
        return Result
    raise AttributeError(f"module 'fobiped_fmu' has no attribute {name!r}")
