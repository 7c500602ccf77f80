"""Generated plain-Python robot functions (see scripts/derive_robots.py). Do not edit."""
