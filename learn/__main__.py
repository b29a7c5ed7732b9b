"""``python -m learn``: see :mod:`learn.cli` (Ctrl-C at any moment: :mod:`sonarsim.core.interrupt`)."""

from sonarsim.core.interrupt import run_main


def _main() -> int:
    from .cli import main

    return main()


run_main(_main)
