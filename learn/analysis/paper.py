"""The paper's reported learning results, for the reports and tables that set ours beside them.

Data only: no torch, no imports of ours.
"""

from __future__ import annotations

__all__ = ["PAPER_TABLE_II"]

PAPER_TABLE_II: dict[str, dict[str, dict[str, float]]] = {
    "gmvatr-avg": {
        "rand1": {"accuracy": 0.97, "recall": 0.94, "average_views": 4.59},
        "rand2": {"accuracy": 0.92, "recall": 0.90, "average_views": 1.18},
        "exh": {"accuracy": 0.99, "recall": 0.98, "average_views": 6.00},
        "v-qf": {"accuracy": 0.95, "recall": 0.93, "average_views": 1.18},
    },
    "gmvatr": {
        "rand1": {"accuracy": 0.94, "recall": 0.92, "average_views": 4.59},
        "rand2": {"accuracy": 0.85, "recall": 0.81, "average_views": 1.18},
        "exh": {"accuracy": 0.97, "recall": 0.97, "average_views": 6.00},
        "v-qf": {"accuracy": 0.92, "recall": 0.89, "average_views": 2.35},
    },
}
"""The paper's Table II (survey ablations; its recall taken to be macro recall), by classifier kind."""
