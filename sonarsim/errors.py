"""Exceptions for user mistakes: one line that names the value and the fix."""


class SonarSimError(Exception):
    """Base class: the CLI prints ``error: <message>`` and exits 2, without a traceback."""


class ConfigError(SonarSimError, ValueError):
    """A parameter is out of range or of the wrong kind."""


class DatasetError(SonarSimError):
    """A dataset store is missing, incomplete, corrupted or made with other arguments."""
