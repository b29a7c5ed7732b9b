"""``python -m learn``: see :mod:`learn.cli.main` (Ctrl-C at any moment: :mod:`sonarsim.core.interrupt`)."""

from sonarsim.core.interrupt import run_main


def _main() -> int:
    from learn.cli.main import main

    return main()


run_main(_main)
