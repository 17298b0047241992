"""``python -m hibridge``: the same command line as the ``hibridge`` script, for a Python
whose scripts directory is not on the PATH."""

import sys

from hibridge.cli import main

sys.exit(main())
