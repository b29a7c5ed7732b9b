"""What every ``python -m learn`` command line shares: the parser class with one-line errors.

Library modules never import a CLI module; the CLI modules (``learn.cli``, ``learn.policy_cli``)
import this one.
"""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

__all__ = ["OneLineErrorParser"]


class OneLineErrorParser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one ``error: ...`` line and exit status 2."""

    def error(self, message: str) -> NoReturn:
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)
