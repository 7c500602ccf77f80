"""Layer 8, what users call: the Python API (api.py), the `fobiped` command line (cli.py), the paper
comparison report (report.py), the fractional demo (demo.py), parameter studies on Dask (study/)."""
