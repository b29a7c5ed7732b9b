"""The Gymnasium registration of the view-selection environment (``learn.rl.env``), kept apart so that
registering imports neither torch nor the environment: ``import learn`` calls
:func:`register_environments`, and so does the package's ``gymnasium.envs`` entry point
(pyproject.toml) for Gymnasium releases that load plugins."""

from __future__ import annotations

__all__ = ["ENV_ID", "MAX_EPISODE_STEPS", "register_environments"]

ENV_ID = "learn/ViewSelection-v0"
"""Gymnasium id of :class:`learn.rl.env.ViewSelectionEnv`."""
MAX_EPISODE_STEPS = 24
"""Registered time limit [steps]: four times the K + 1 = 7 steps a six-view episode can take without
revisits (``gymnasium.make(ENV_ID, max_episode_steps=N)`` for tables of more views)."""


def register_environments() -> None:
    """Register :data:`ENV_ID` (:class:`learn.rl.env.ViewSelectionEnv`, imported on make) with its time
    limit :data:`MAX_EPISODE_STEPS`; a second call changes nothing."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="learn.rl.env:ViewSelectionEnv", max_episode_steps=MAX_EPISODE_STEPS)
