"""What every ``python -m learn`` command line shares: the parser class with one-line errors, and
flags derived from the config dataclasses (default, type and help written once, in the dataclass).

Library modules never import a CLI module; the CLI modules (``learn.cli.main``, ``learn.cli.policy``)
import this one.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import sys
import re
import textwrap
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NoReturn

__all__ = ["LIBRARY_FLAGS", "ConfigFlag", "OneLineErrorParser", "add_config_flags", "config_kwargs", "field_docs", "fields_as_flags"]

#: The flag of each library field or argument an error of a ``learn`` command may name
#: (``ProjectError.fields``): ``run_command(..., flags=LIBRARY_FLAGS)`` writes them as these flags.
LIBRARY_FLAGS = {
    "out_path": "--out", "device": "--device", "data_path": "--data", "features_path": "--features",
    "classifier_path": "--classifier", "runs": "--runs", "lr": "--lr", "views": "--views", "split": "--split",
    "fusion": "--fusion", "draws": "--draws", "max_targets": "--max-targets",
}


class OneLineErrorParser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one ``error: ...`` line and exit status 2."""

    def error(self, message: str) -> NoReturn:
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)


def field_docs(config_class: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (``name: type = default`` then ``\"\"\"doc\"\"\"``),
    read from its source, first sentence-ish line joined to one line."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(config_class)))
    body = tree.body[0].body
    docs = {}
    for node, following in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)):
            docs[node.target.id] = " ".join(following.value.value.split())
    return docs


@dataclass(frozen=True)
class ConfigFlag:
    """One command-line flag that sets one field of a config dataclass.

    The default is the dataclass's, so it is typed once; the help is the field's docstring unless
    given. A bool field becomes a switch that sets the opposite of its default.
    """

    flag: str
    """e.g. ``--steps``"""
    field: str
    """the dataclass field, also the argparse ``dest``"""
    help: str | None = None
    """replaces the field's docstring (e.g. for a switch named after the opposite of the field)"""
    type: Callable[[str], Any] | None = None
    """parser of the value; None: the type of the default (needed where the default is None)"""
    metavar: str | None = None
    """shown in ``--help``"""
    choices: tuple[str, ...] | None = None
    """the values allowed (None: any the type accepts)"""


def _field_defaults(config_class: type) -> dict[str, Any]:
    """Each field's default as the dataclass declares it (fields without one are left out), so that a
    class with required fields (e.g. TrainConfig's paths) needs no instance."""
    defaults = {}
    for spec in dataclasses.fields(config_class):
        if spec.default is not dataclasses.MISSING:
            defaults[spec.name] = spec.default
        elif spec.default_factory is not dataclasses.MISSING:
            defaults[spec.name] = spec.default_factory()
    return defaults


def add_config_flags(parser: argparse.ArgumentParser, config_class: type, flags: Sequence[ConfigFlag]) -> None:
    """Add ``flags`` to ``parser`` with the defaults and docstrings of ``config_class``'s fields."""
    defaults, docs = _field_defaults(config_class), field_docs(config_class)
    for spec in flags:
        if spec.field not in defaults:
            raise TypeError(f"{config_class.__name__} has no field {spec.field!r} with a default (flag {spec.flag})")
        default = defaults[spec.field]
        text = spec.help or docs.get(spec.field, "")
        if isinstance(default, bool):  # a switch: absent unless given, so --help shows no default
            parser.add_argument(spec.flag, dest=spec.field, action="store_false" if default else "store_true",
                                default=argparse.SUPPRESS, help=text)
            continue
        kind = spec.type or type(default)
        metavar = spec.metavar or (None if spec.choices else spec.flag.lstrip("-").upper().replace("-", "_"))
        parser.add_argument(spec.flag, dest=spec.field, type=kind, default=default, metavar=metavar,
                            choices=spec.choices, help=text)


def config_kwargs(args: argparse.Namespace, flags: Sequence[ConfigFlag]) -> dict[str, Any]:
    """The fields the flags set, as keyword arguments of the config dataclass (a switch not given is
    left out: the dataclass's default applies)."""
    return {spec.field: getattr(args, spec.field) for spec in flags if hasattr(args, spec.field)}


def fields_as_flags(message: str, flags: Sequence[ConfigFlag] | Mapping[str, str]) -> str:
    """A library message with each config field (or argument) it names replaced by its flag.

    Library errors name fields (``lr must be ...``); the CLI shows the flag that set them
    (``--lr must be ...``). ``flags``: :class:`ConfigFlag` specs, or a mapping field -> flag.
    """
    names = {spec.field: spec.flag for spec in flags} if not isinstance(flags, Mapping) else dict(flags)
    for field_name in sorted(names, key=len, reverse=True):
        # a whole word: not inside a longer name, a flag or a path (lr.npz, /data/lr)
        message = re.sub(rf"(?<![\w./-]){re.escape(field_name)}(?![\w-]|\.\w)", names[field_name], message)
    return message

