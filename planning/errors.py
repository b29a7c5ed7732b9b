"""Exceptions of the planning package.

User mistakes raise a one-line error that names the value and the fix: a bad survey parameter or
preset the project's one ``sonarsim.core.errors.ConfigError``, a malformed target layout a
:class:`LayoutError`; ``planning.cli.main`` prints that line as ``error: ...`` and exits 2. A
``PolicyError`` is a bug in a view policy and keeps its traceback.
"""

from sonarsim.core.errors import ProjectError


class PlanningError(ProjectError):
    """Base class of the planning package's exceptions."""


class LayoutError(PlanningError, ValueError):
    """A target layout is malformed or places a target outside the survey region."""


class PolicyError(PlanningError):
    """A view policy returned a slot that is out of range, repeated, or not 0 as its first."""
