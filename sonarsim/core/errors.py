"""The project's error root, and sonarsim's errors. Imports nothing of ours at load, so every package can use it.

Every user-facing error of the project (``sonarsim``, ``learn``, ``planning``) derives from
:class:`ProjectError`: each CLI prints its message as one ``error: ...`` line and exits 2
("could not run"); ``verify`` exits 1 for "found problems". Any other exception is a bug and keeps
its traceback.
"""

import re
from collections.abc import Mapping

from sonarsim.core.interrupt import begin_work, interrupted, interrupted_exit


class ProjectError(Exception):
    """Root of every user-facing error: a one-line message that names the value and the fix.

    Library code names config fields, never command-line flags: ``fields`` lists the fields the
    message names (``ConfigError("target_count must be >= 1 (got 0)", fields=("target_count",))``),
    and a CLI's :func:`run_command` writes each as the flag that sets it (``--targets``).
    """

    def __init__(self, *args, fields: tuple[str, ...] = ()) -> None:
        super().__init__(*args)
        self.fields = tuple(fields)
        """The config fields the message names, as they are spelled in it."""


class SonarSimError(ProjectError):
    """Base class: the CLI prints ``error: <message>`` and exits 2, without a traceback."""


class ConfigError(SonarSimError, ValueError):
    """A parameter is out of range or of the wrong kind."""


class DatasetError(SonarSimError):
    """A dataset store is missing, incomplete, corrupted or made with other arguments."""


class OutputError(SonarSimError):
    """An output path cannot be written (missing or read-only folder, a folder in its place, disk full)."""


def os_error_line(exc: OSError) -> str:
    """One line for an environment failure (a full disk, a vanished folder): what failed, and where."""
    where = f": {exc.filename}" if exc.filename else ""
    return f"{exc.strerror or exc}{where}"


def flag_message(exc: BaseException, flags: Mapping[str, str]) -> str:
    """``exc``'s message with each config field it names (``exc.fields``) written as the flag that
    ``flags`` (field -> flag, the CLI's table) maps it to; a field without a flag stays as it is."""
    message = str(exc)
    for name in getattr(exc, "fields", ()):
        flag = flags.get(name)
        if flag:
            # a whole word, never part of a path or of a longer name
            message = re.sub(rf"(?<![\w./-]){re.escape(name)}(?![\w/])", flag, message)
    return message


def run_command(handler, args, *, flags: Mapping[str, str] | None = None) -> int:
    """Run one CLI command: ``handler(args)``'s exit status (an int; any other result counts as 0), or, for a user
    mistake (:class:`ProjectError`, its config fields written as the flags of ``flags``) or an environment failure (``OSError``: a full disk, a vanished
    folder), one ``error:`` line on stderr and status 2; status 130 on Ctrl-C; status 0 and no word
    when the reader of stdout closed the pipe. Any other exception is a bug and keeps its traceback."""
    import os
    import sys

    try:
        begin_work()  # a Ctrl-C during the imports and the parsing is answered here
        status = handler(args)
        sys.stdout.flush()  # a reader that closed the pipe shows here, not at interpreter exit
    except BrokenPipeError:
        # The reader of our output went away (`... | head`): stop quietly, as Unix tools do.
        # Python would report the failed flush of stdout again at exit unless stdout is retired.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except ProjectError as exc:
        print(f"error: {flag_message(exc, flags or {})}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {os_error_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return interrupted_exit()
    if interrupted():  # a library swallowed the KeyboardInterrupt and the command ran on
        return interrupted_exit()
    return status if isinstance(status, int) and not isinstance(status, bool) else 0
