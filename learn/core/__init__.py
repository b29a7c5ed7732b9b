"""learn.core: what every layer of learn shares.

The user-facing errors (:mod:`learn.core.errors`; an invalid value raises the project's one
:class:`sonarsim.core.errors.ConfigError`), the classifier and training configs (:mod:`learn.core.config`),
devices and seeding (:mod:`learn.core.runtime`), up-front size checks of training jobs
(:mod:`learn.core.limits`), the plateau rule that stops both classifier and V-QF training
(:mod:`learn.core.stopping`) and every plot (:mod:`learn.core.plots`). May import ``sonarsim``'s
shared base and third-party packages only: nothing else of ``learn``.
"""

__all__ = ["config", "errors", "limits", "plots", "runtime", "stopping"]
