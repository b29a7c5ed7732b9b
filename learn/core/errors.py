"""Exceptions raised by ``learn`` for user mistakes.

Each message is one line that names the offending value (a config field, never a flag) and, where
there is one, the fix. The CLI prints ``error: <message>`` to stderr and exits with status 2 for
these; any other exception is a bug and keeps its traceback. An invalid configuration value raises
the project's one :class:`sonarsim.core.errors.ConfigError`; the errors here are learn's own.
"""

from __future__ import annotations

from sonarsim.core.errors import ProjectError

__all__ = ["CheckpointError", "DatasetError", "LearnError"]


class LearnError(ProjectError):
    """Base class of the user-facing errors of ``learn``."""


class DatasetError(LearnError):
    """The dataset store is missing, incomplete or does not have the expected layout."""


class CheckpointError(LearnError):
    """A checkpoint or weights file is missing, corrupted or does not match the model."""
