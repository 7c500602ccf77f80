"""``python -m fobiped_fmu ...`` is the ``fobiped`` command line."""

import sys

from .cli import main

sys.exit(main())
