"""Exceptions raised by ``learn`` for user mistakes.

Each message is one line that names the offending value and, where there is one, the fix. The CLI
prints ``error: <message>`` to stderr and exits with status 2 for these; any other exception is a
bug and keeps its traceback.
"""

from __future__ import annotations

from sonarsim.core.errors import ProjectError

__all__ = ["CheckpointError", "ConfigError", "DatasetError", "LearnError"]


class LearnError(ProjectError):
    """Base class of the user-facing errors of ``learn``."""


class ConfigError(LearnError, ValueError):
    """A configuration value or command-line argument is invalid."""


class DatasetError(LearnError):
    """The dataset store is missing, incomplete or does not have the expected layout."""


class CheckpointError(LearnError):
    """A checkpoint or weights file is missing, corrupted or does not match the model."""
