"""``python -m lightgluestick`` = the ``lightgluestick`` command."""

import sys

from .cli import main

sys.exit(main())
