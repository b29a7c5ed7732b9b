"""Exceptions of the planning package.

User mistakes (a bad preset, a negative speed, a target outside the region) raise one of these
with a single line that names the value and the fix; ``planning.cli.main`` prints that line as
``error: ...`` and exits 2. A ``PolicyError`` is a bug in a view policy and keeps its traceback.
"""

from sonarsim.core.errors import ProjectError


class PlanningError(ProjectError):
    """Base class of the planning package's exceptions."""


class ConfigError(PlanningError, ValueError):
    """A survey parameter is out of range, of the wrong kind, or names an unknown preset."""


class LayoutError(PlanningError, ValueError):
    """A target layout is malformed or places a target outside the survey region."""


class PolicyError(PlanningError):
    """A view policy returned a slot that is out of range, repeated, or not 0 as its first."""
