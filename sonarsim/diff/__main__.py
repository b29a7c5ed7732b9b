import sys

from sonarsim.diff.cli import main

sys.exit(main())
