"""``python -m sonarsim``: see :mod:`sonarsim.cli` (Ctrl-C at any moment: :mod:`sonarsim.core.interrupt`)."""

from sonarsim.core.interrupt import run_main


def _main() -> int:
    from sonarsim.cli import main

    return main()


run_main(_main)
