"""``python -m fobiped_fmu ...`` is the ``fobiped`` command line."""

import sys

from fobiped_fmu.app.cli import main

sys.exit(main())
