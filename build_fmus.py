#!/usr/bin/env python3
"""Build every FMU of fobiped_fmu into fmus/ (or --dest) and validate each with fmpy.

Placeholder until the FMU wrappers land: it reports that there is nothing to build yet.
"""
import sys

if __name__ == "__main__":
    print("build_fmus.py: no FMU definitions yet (fmus/*.py); nothing to build")
    sys.exit(0)
