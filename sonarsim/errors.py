"""The project's error root, and sonarsim's errors. Imports nothing, so every package can use it.

Every user-facing error of the project (``sonarsim``, ``learn``, ``planning``) derives from
:class:`ProjectError`: each CLI prints its message as one ``error: ...`` line and exits 2
("could not run"); ``verify`` exits 1 for "found problems". Any other exception is a bug and keeps
its traceback.
"""


class ProjectError(Exception):
    """Root of every user-facing error: a one-line message that names the value and the fix."""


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
