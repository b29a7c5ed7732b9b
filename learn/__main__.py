"""``python -m learn``: see :mod:`learn.cli`."""

from .cli import main

raise SystemExit(main())
