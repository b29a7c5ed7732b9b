"""learn.dataset: the multi-view views as the classifiers read them.

Reading the Zarr store that ``sonarsim dataset`` writes as a PyTorch dataset
(:mod:`learn.dataset.store`), the training augmentation (subgraph subsets, a sonar RandAugment:
:mod:`learn.dataset.augment`) and the part of the train split kept from the classifier for the
policy (:mod:`learn.dataset.holdout`). May import :mod:`learn.core` and ``sonarsim``.
"""

__all__ = ["augment", "holdout", "store"]
