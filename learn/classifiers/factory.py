"""The model factory: one classifier class per :class:`learn.core.config.ModelKind`.

It sits apart from :mod:`learn.classifiers.interface` (the base class every model derives from) so that the
models import their base and the factory imports the models, never the other way round.
"""

from __future__ import annotations

from learn.core.config import ModelConfig, ModelKind
from learn.classifiers.interface import MultiViewClassifier

__all__ = ["build_model"]


def build_model(config: ModelConfig) -> MultiViewClassifier:
    """Construct the classifier named by ``config.kind`` (weights freshly initialised)."""
    if config.kind in (ModelKind.GMVATR_AVG, ModelKind.GMVATR):
        from learn.classifiers.gmvatr import GMVATR

        return GMVATR(config)
    if config.kind == ModelKind.VIEW_GCN:
        from learn.classifiers.baselines import ViewGCN

        return ViewGCN(config)
    if config.kind == ModelKind.SV:
        from learn.classifiers.baselines import SingleViewClassifier

        return SingleViewClassifier(config)
    from learn.classifiers.imvp import IMVPClassifier

    return IMVPClassifier(config)
