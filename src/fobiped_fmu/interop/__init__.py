"""Layer 7, other tools: SSP 1.0 export / import (ssp.py) and the same package run by libcosim, ecos
and our master (engines.py)."""
