"""FMI layer: one pythonfmu base over the block cores, the table of FMUs, and the builder.

    CoreSlave                    base of every FMU script in fmus/ (fobiped_fmu.fmi.base)
    CoreFactory, PlantFactory    how a script names its core and dimensions (fmi.factories)
    FMUS, FMU_NAMES, fmu_for     the co-simulation FMUs (fmi.table)
    build_fmus(dest, names)      build + validate (fmi.build; also `python build_fmus.py`)

Only this package imports pythonfmu (the builder also uses fmpy.validation).
"""

from fobiped_fmu.fmi.table import FMU_NAMES, FMUS, FmuEntry, fmu_for

__all__ = ["FMUS", "FMU_NAMES", "FmuEntry", "fmu_for"]
