"""learn/cli/: the command lines, ``python -m learn`` and the ``sonarsim-learn`` console script.

The parser and dispatch (:mod:`learn.cli.main`), the flags derived from the config dataclasses and
the field-to-flag translation of errors (:mod:`learn.cli.base`), the policy commands
(:mod:`learn.cli.policy`) and the comparison commands (:mod:`learn.cli.compare`). Only this layer
knows flags and argparse; it builds a config and calls the library. May import every layer; nothing
of ``learn`` imports it.
"""

__all__ = ["base", "compare", "main", "policy"]
