"""Data subpackages mapped onto the repository's top-level folders (setup.py ``package_dir``):
``fobiped_fmu._data.scenarios`` is ``scenarios/``, ``fobiped_fmu._data.fmus`` is ``fmus/`` (the
FMU scripts), ``fobiped_fmu._data.studies`` is ``studies/`` (when present). Found at run time by
fobiped_fmu.resources with importlib.resources, in a wheel and in an editable install alike."""
