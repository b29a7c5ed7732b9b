"""learn.analysis: what the trained classifiers and policies are worth, and the reports.

The "which side" headroom and the diagnostic before any policy (with the second-view choosers),
paired comparisons on the same test episodes, the shadow and highlight ablation, the paper's
reported figures beside ours, the result tables and ``results/summary.json``. May import every
layer below it (:mod:`learn.core`, :mod:`learn.dataset`, :mod:`learn.classifiers`,
:mod:`learn.rl`) and ``sonarsim``.
"""

__all__ = ["ablate", "choosers", "diagnose", "diagnostic", "headroom", "paired", "paper", "report", "summary"]
