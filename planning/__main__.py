"""``python -m planning``: see ``planning.cli``."""

import sys

from .cli import main

sys.exit(main())
