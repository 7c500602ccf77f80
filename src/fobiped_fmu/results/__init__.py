"""Layer 3, results: the Result of a run (result.py), the one recorder every loop fills
(recorder.py), the summary metrics (metrics.py) and the PNG figures (plots.py)."""
