"""``python -m bayespend``: the command line, as the ``bayespend`` script."""

import sys

from .app.cli import main

sys.exit(main())
