"""Packaging beyond pyproject.toml: the top-level data folders as subpackages of fobiped_fmu.

``scenarios/``, ``fmus/`` (the FMU scripts) and ``studies/`` stay at the top of the repository and
are shipped as the data subpackages ``fobiped_fmu._data.<folder>`` (setuptools ``package_dir``), so
a wheel carries them and fobiped_fmu.resources finds them with importlib.resources, installed or
editable. A folder that does not exist is skipped.
"""

from pathlib import Path

from setuptools import find_packages, setup

HERE = Path(__file__).resolve().parent
#: data subpackage -> (top-level folder, file patterns it ships)
DATA = {
    "fobiped_fmu._data.scenarios": ("scenarios", ["*.toml"]),
    "fobiped_fmu._data.fmus": ("fmus", ["*.py"]),
    "fobiped_fmu._data.studies": ("studies", ["*.toml", "*.json", "*.csv"]),
}
DATA = {pkg: spec for pkg, spec in DATA.items() if (HERE / spec[0]).is_dir()}

setup(
    packages=find_packages("src") + list(DATA),
    package_dir={"": "src", **{pkg: folder for pkg, (folder, _) in DATA.items()}},
    package_data={"fobiped_fmu": ["**/*.json", "**/*.npz", "**/*.pkl", "**/*.toml",
                                  "native/c/**/*.c", "native/c/**/*.h"],   # the native FMUs build from these
                  **{pkg: patterns for pkg, (_, patterns) in DATA.items()}},
)
