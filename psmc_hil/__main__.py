"""``python -m psmc_hil``: the ``psmc-hil`` command (:func:`psmc_hil.cli.main`)."""

import sys

from psmc_hil.cli import main

sys.exit(main())
