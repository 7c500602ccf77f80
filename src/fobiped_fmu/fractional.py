"""Deprecated path, kept for one release (the README documented it): the fractional operators are
:mod:`fobiped_fmu.blocks.fractional`."""

from fobiped_fmu.blocks.fractional import *  # noqa: F401,F403
from fobiped_fmu.blocks.fractional import __all__  # noqa: F401
