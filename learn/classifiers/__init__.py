"""learn.classifiers: the multi-view classifiers, their training and what they produce.

The view encoder, the angular view graph (AVG), GMVATR and the baselines (View-GCN, SV), IMVP, the
frozen-classifier interface (:mod:`learn.classifiers.interface`) and the factory; one training loop
(:mod:`learn.classifiers.train`, resumable), evaluation by number of views, checkpoints with
provenance, the frozen classifier that policies use, and the feature tables (every view's frozen
encoder features, :mod:`learn.classifiers.features`, written by
:mod:`learn.classifiers.export_features`). May import :mod:`learn.core`, :mod:`learn.dataset` and
``sonarsim``.
"""

__all__ = [
    "aspect_readout",
    "avg",
    "baselines",
    "checkpoint",
    "encoder",
    "evaluate",
    "export_features",
    "factory",
    "features",
    "frozen",
    "gmvatr",
    "imvp",
    "interface",
    "resume",
    "train",
]
