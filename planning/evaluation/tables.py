"""The methods of the paper's Tables I and II, how each one runs, and the tables' layout.

Every row pairs a classifier (which decides at STOP) with a view policy (which OID legs to fly);
all rows fly the same lawnmower and the first view of each contact is its closest OID leg:

==========================  ============  =============================================================
row                         classifier    views (after the closest leg, slot 0)
==========================  ============  =============================================================
Single Pass LM              sv            none: no reacquisition; the contact's one view is classified
SV + OR + EXH               sv, max       all K
SV + MEAN + EXH             sv, mean      all K
SV + OR + RAND              sv, max       RAND1: a count drawn uniformly in 1..K, random other slots
SV + MEAN + RAND            sv, mean      RAND1 (the same draws as SV + OR + RAND)
IMVP                        imvp          its Bayes net: next slot by expected classification
                                          likelihood, STOP once max_c p(c | views) >= 0.85
View-GCN                    view-gcn      the slots GMVATR + AVG + V-QF's policy chooses (or RAND1)
GMVATR + AVG + V-QF (ours)  gmvatr-avg    V-QF: masked greedy Q on GMVATR + AVG's features
GMVATR + RAND1 / + AVG      gmvatr(-avg)  RAND1 (the same draws for every RAND1 row)
GMVATR + RAND2 / + AVG      gmvatr(-avg)  as many views as GMVATR + AVG + V-QF takes for that target,
                                          random other slots
GMVATR + EXH / + AVG        gmvatr(-avg)  all K
GMVATR + V-QF               gmvatr        V-QF trained on GMVATR's (no AVG) features
==========================  ============  =============================================================

Choices where the paper is silent, and why:

- *Single Pass LM* classifies, with the SV classifier, the survey's own view of each contact: its
  crop of the survey line's swath at 10 m HFB and the target's across-track range (0 to 50 m), at
  the swath's resolution (``planning.survey_views``: rendered live, or replayed from the bank in
  ``assets/features/sv.survey-views.npz`` by 5 m range bin). Without that bank the view of the
  closest OID leg (slot 0, HFB 3 m, 12 m range) stands in, an upper bound on what a single pass gives.
- *View-GCN*'s AV in the paper (1.21) is close to V-QF's (1.18), far from RAND's or EXH's: it was
  run with a V-QF-like policy. We give it the GMVATR + AVG V-QF's view choices (its own features
  drive nothing: View-GCN has no policy of its own); ``view_gcn_policy="rand1"`` gives it RAND1.
- *RAND2* takes its counts from GMVATR + AVG + V-QF for both classifiers: the paper's Table II
  gives AV 1.18 for both RAND2 rows, which is GMVATR + AVG + V-QF's AV, not GMVATR + V-QF's 2.35.
- *RAND* in Table I is RAND1; its draws are shared by every RAND1 row (so the SV + OR and SV +
  MEAN rows fly identical surveys, as their identical times in the paper show).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from learn.analysis.paper import PAPER_TABLE_II

from sonarsim.core.errors import ConfigError

RESULT_FORMAT = "planning.tables/1"
"""Format tag of the tables' ``evaluation.json``."""

POLICY_KEYS: tuple[str, ...] = ("single-pass", "exh", "rand1", "rand2", "imvp", "vqf-gmvatr-avg", "vqf-gmvatr")
"""View policies the rows use. ``rand2`` takes its counts from ``vqf-gmvatr-avg``."""


@dataclass(frozen=True)
class Method:
    """One row of Table I or II."""

    key: str
    """Slug used in CSV, JSON and ``--methods``, e.g. ``gmvatr-avg+vqf``."""
    name: str
    """Row label as in the paper, e.g. ``GMVATR + AVG + V-QF (ours)``."""
    tables: tuple[int, ...]
    """The tables the row appears in (1, 2 or both)."""
    classifier: str
    """Classifier kind that decides at STOP (``learn.core.config.ModelKind`` value)."""
    fusion: str | None
    """SV only: ``or`` (max) or ``mean`` of the per-view probabilities."""
    policy: str
    """View policy (one of ``POLICY_KEYS``)."""
    how: str
    """One line: how the row runs."""

    @property
    def classifier_kinds(self) -> tuple[str, ...]:
        """Every classifier the row needs: its own and its policy's."""
        return tuple(dict.fromkeys((self.classifier, *policy_classifiers(self.policy))))

    @property
    def policy_kinds(self) -> tuple[str, ...]:
        """The V-QF policies (by classifier) the row needs."""
        return policy_vqf_kinds(self.policy)


def policy_classifiers(policy: str) -> tuple[str, ...]:
    """Classifiers whose outputs a view policy reads (IMVP's heads, V-QF's features)."""
    return {"imvp": ("imvp",), "vqf-gmvatr-avg": ("gmvatr-avg",), "rand2": ("gmvatr-avg",),
            "vqf-gmvatr": ("gmvatr",), "vqf-view-gcn": ("view-gcn",)}.get(policy, ())


def policy_vqf_kinds(policy: str) -> tuple[str, ...]:
    """V-QF checkpoints (by classifier) a view policy runs."""
    return {"vqf-gmvatr-avg": ("gmvatr-avg",), "rand2": ("gmvatr-avg",), "vqf-gmvatr": ("gmvatr",),
            "vqf-view-gcn": ("view-gcn",)}.get(policy, ())


def paper_methods(*, view_gcn_policy: str = "vqf") -> tuple[Method, ...]:
    """Every row of Tables I and II, in the paper's order (Table I, then Table II's others).

    Args:
        view_gcn_policy: ``vqf`` (GMVATR + AVG V-QF's view choices), ``own-vqf`` (a V-QF trained on
            View-GCN's own features, ``policies/vqf-view-gcn.pt``, as the paper's View-GCN had its
            own policy; its feature table must then keep its features) or ``rand1``.

    Raises:
        ConfigError: an unknown ``view_gcn_policy``.
    """
    if view_gcn_policy not in ("vqf", "own-vqf", "rand1"):
        raise ConfigError(f"view_gcn_policy must be vqf, own-vqf or rand1 (got {view_gcn_policy!r})")
    gcn_policy = {"vqf": "vqf-gmvatr-avg", "own-vqf": "vqf-view-gcn", "rand1": "rand1"}[view_gcn_policy]
    gcn_how = {"vqf": "View-GCN classifies the views GMVATR + AVG's V-QF chooses",
               "own-vqf": "View-GCN with its own V-QF (trained on View-GCN's features)",
               "rand1": "View-GCN classifies RAND1's views"}[view_gcn_policy]
    return (
        Method("single-pass", "Single Pass LM", (1,), "sv", "mean", "single-pass",
               "no reacquisition; SV classifies the contact's crop of the survey line's swath (planning.survey_views)"),
        Method("sv-or+exh", "SV + OR + EXH", (1,), "sv", "or", "exh", "all K views, SV max fusion"),
        Method("sv-mean+exh", "SV + MEAN + EXH", (1,), "sv", "mean", "exh", "all K views, SV mean fusion"),
        Method("sv-or+rand", "SV + OR + RAND", (1,), "sv", "or", "rand1",
               "RAND1 (count uniform in 1..K, random slots), SV max fusion"),
        Method("sv-mean+rand", "SV + MEAN + RAND", (1,), "sv", "mean", "rand1",
               "RAND1 (count uniform in 1..K, random slots), SV mean fusion"),
        Method("imvp", "IMVP", (1,), "imvp", None, "imvp",
               "Bayes-net planner: next view by expected classification likelihood, STOP at 0.85"),
        Method("view-gcn", "View-GCN", (1,), "view-gcn", None, gcn_policy, gcn_how),
        Method("gmvatr-avg+vqf", "GMVATR + AVG + V-QF (ours)", (1, 2), "gmvatr-avg", None, "vqf-gmvatr-avg",
               "V-QF masked greedy Q on GMVATR + AVG features; GMVATR + AVG in capture order"),
        Method("gmvatr+rand1", "GMVATR + RAND1", (2,), "gmvatr", None, "rand1", "RAND1 views, GMVATR"),
        Method("gmvatr+rand2", "GMVATR + RAND2", (2,), "gmvatr", None, "rand2",
               "random views, as many as GMVATR + AVG + V-QF takes for the target; GMVATR"),
        Method("gmvatr+exh", "GMVATR + EXH", (2,), "gmvatr", None, "exh", "all K views, GMVATR"),
        Method("gmvatr+vqf", "GMVATR + V-QF", (2,), "gmvatr", None, "vqf-gmvatr",
               "V-QF trained on GMVATR features; GMVATR"),
        Method("gmvatr-avg+rand1", "GMVATR + AVG + RAND1", (2,), "gmvatr-avg", None, "rand1",
               "RAND1 views, GMVATR + AVG in capture order"),
        Method("gmvatr-avg+rand2", "GMVATR + AVG + RAND2", (2,), "gmvatr-avg", None, "rand2",
               "random views, as many as GMVATR + AVG + V-QF takes; GMVATR + AVG in capture order"),
        Method("gmvatr-avg+exh", "GMVATR + AVG + EXH", (2,), "gmvatr-avg", None, "exh",
               "all K views, GMVATR + AVG in capture order"),
    )


TABLE_ORDER: dict[int, tuple[str, ...]] = {
    1: ("single-pass", "sv-or+exh", "sv-mean+exh", "sv-or+rand", "sv-mean+rand", "imvp", "view-gcn",
        "gmvatr-avg+vqf"),
    2: ("gmvatr+rand1", "gmvatr+rand2", "gmvatr+exh", "gmvatr+vqf", "gmvatr-avg+rand1", "gmvatr-avg+rand2",
        "gmvatr-avg+exh", "gmvatr-avg+vqf"),
}
"""Rows of each table, in the paper's order."""


def select_methods(methods: Sequence[Method], keys: Sequence[str] | None) -> tuple[Method, ...]:
    """The methods named by ``keys`` (None: all), in table order.

    Raises:
        ConfigError: an unknown key.
    """
    if keys is None:
        return tuple(methods)
    known = {method.key: method for method in methods}
    unknown = [key for key in keys if key not in known]
    if unknown:
        raise ConfigError(f"unknown method {unknown[0]!r}: choose from {', '.join(known)}")
    return tuple(method for method in methods if method.key in set(keys))


# The paper's numbers, Table I (mean, SD over 3 seeds x 100 surveys) and Table II (means only).
PAPER_TABLE_1: dict[str, dict[str, tuple[float, float]]] = {
    "single-pass": {"accuracy": (0.628, 0.136), "time_h": (3.871, 0.016), "recall": (0.558, 0.179),
                    "coverage_rate_km2_per_h": (0.442, 0.002), "classification_efficiency_per_h": (0.171, 0.055),
                    "views_over_targets": (1.00, 0.000)},
    "sv-or+exh": {"accuracy": (0.852, 0.089), "time_h": (7.380, 0.028), "recall": (0.802, 0.141),
                  "coverage_rate_km2_per_h": (0.195, 0.001), "classification_efficiency_per_h": (0.109, 0.023),
                  "views_over_targets": (6.000, 0.000)},
    "sv-mean+exh": {"accuracy": (0.919, 0.060), "time_h": (7.380, 0.028), "recall": (0.890, 0.114),
                    "coverage_rate_km2_per_h": (0.195, 0.001), "classification_efficiency_per_h": (0.121, 0.019),
                    "views_over_targets": (6.000, 0.000)},
    "sv-or+rand": {"accuracy": (0.786, 0.112), "time_h": (6.001, 0.219), "recall": (0.732, 0.169),
                   "coverage_rate_km2_per_h": (0.240, 0.009), "classification_efficiency_per_h": (0.122, 0.028),
                   "views_over_targets": (3.620, 1.719)},
    "sv-mean+rand": {"accuracy": (0.838, 0.087), "time_h": (6.001, 0.219), "recall": (0.769, 0.156),
                     "coverage_rate_km2_per_h": (0.240, 0.009), "classification_efficiency_per_h": (0.128, 0.033),
                     "views_over_targets": (3.620, 1.719)},
    "imvp": {"accuracy": (0.909, 0.070), "time_h": (5.963, 0.125), "recall": (0.872, 0.121),
             "coverage_rate_km2_per_h": (0.242, 0.312), "classification_efficiency_per_h": (0.146, 0.027),
             "views_over_targets": (3.576, 1.018)},
    "view-gcn": {"accuracy": (0.931, 0.061), "time_h": (4.880, 0.165), "recall": (0.910, 0.120),
                 "coverage_rate_km2_per_h": (0.295, 0.015), "classification_efficiency_per_h": (0.186, 0.026),
                 "views_over_targets": (1.210, 0.560)},
    "gmvatr-avg+vqf": {"accuracy": (0.952, 0.066), "time_h": (4.858, 0.172), "recall": (0.930, 0.108),
                       "coverage_rate_km2_per_h": (0.296, 0.010), "classification_efficiency_per_h": (0.191, 0.032),
                       "views_over_targets": (1.180, 0.686)},
}
"""The paper's Table I: method key -> metric -> (mean, SD)."""

PAPER_TABLE_2: dict[str, dict[str, float]] = {
    f"{kind}+{'vqf' if policy == 'v-qf' else policy}": {
        "accuracy": row["accuracy"], "recall": row["recall"], "views_over_targets": row["average_views"]}
    for kind in ("gmvatr", "gmvatr-avg")
    for policy, row in PAPER_TABLE_II[kind].items()
}
"""The paper's Table II (means only): method key -> metric -> mean, from its one home, ``learn.analysis.paper``."""


@dataclass(frozen=True)
class Column:
    """One metric column of the tables."""

    metric: str
    """Key in the per-survey metrics (``planning.evaluate.survey_metrics``)."""
    label: str
    """Header, with the direction that is better."""
    higher_is_better: bool
    """Which way "best" points."""
    digits: int = 3
    """Decimals shown."""


COLUMNS: tuple[Column, ...] = (
    Column("accuracy", "Accuracy ↑", True),
    Column("time_h", "Time (h) ↓", False),
    Column("recall", "Recall ↑", True),
    Column("coverage_rate_km2_per_h", "CR (km² h⁻¹) ↑", True),
    Column("classification_efficiency_per_h", "CE (h⁻¹) ↑", True),
    Column("views_over_targets", "AV ↓", False),
)
"""Columns of both tables, in Table I's order (Table II's paper columns are a subset). AV's SD is
over targets (``views_over_targets``), as the paper's; every other SD is over surveys."""


def _ranks(values: Sequence[float], column: Column) -> list[int]:
    """0 for the best value (ties share it), 1 for the second best, 2 for the rest.

    Values are compared as shown (rounded to the column's digits), so a bold cell is never beaten
    by a cell that reads the same.
    """
    shown = [round(value, column.digits) for value in values]
    distinct = sorted(set(shown), reverse=column.higher_is_better)
    return [min(distinct.index(value), 2) for value in shown]


def format_table(
    summary: Mapping[str, Mapping[str, Mapping[str, float]]],
    methods: Sequence[Method],
    table: int,
    *,
    caption: str,
) -> str:
    """A Markdown table in the paper's layout: mean ± SD, best per column bold, second italic.

    Args:
        summary: method key -> metric -> ``{"mean", "sd"}``.
        methods: the rows that were run.
        table: 1 or 2 (which rows, in the paper's order).
        caption: first line, above the table.

    Returns:
        Markdown text ending in a newline.
    """
    by_key = {method.key: method for method in methods}
    rows = [by_key[key] for key in TABLE_ORDER[table] if key in by_key and key in summary]
    lines = [caption, "", "| Method | " + " | ".join(c.label for c in COLUMNS) + " |",
             "|:--|" + "--:|" * len(COLUMNS)]
    if not rows:
        return "\n".join([*lines, "", "(no rows of this table were run)", ""])
    cells = {row.key: [] for row in rows}
    for column in COLUMNS:
        means = [summary[row.key][column.metric]["mean"] for row in rows]
        ranks = _ranks(means, column) if len(rows) > 1 else [2]
        for row, rank in zip(rows, ranks):
            value = summary[row.key][column.metric]
            text = f"{value['mean']:.{column.digits}f} ± {value['sd']:.{column.digits}f}"
            cells[row.key].append(f"**{text}**" if rank == 0 else f"*{text}*" if rank == 1 else text)
    lines += [f"| {row.name} | " + " | ".join(cells[row.key]) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def format_csv(
    summary: Mapping[str, Mapping[str, Mapping[str, float]]], methods: Sequence[Method], table: int,
    *, survey_count: int,
) -> str:
    """The rows of one table as CSV: identity columns, then mean and SD of every metric."""
    by_key = {method.key: method for method in methods}
    rows = [by_key[key] for key in TABLE_ORDER[table] if key in by_key and key in summary]
    metrics = [c.metric for c in COLUMNS]
    extra = sorted({name for row in rows for name in summary[row.key]} - set(metrics))
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    header = ["method", "key", "classifier", "fusion", "policy", "survey_count"]
    for name in [*metrics, *extra]:
        header += [f"{name}_mean", f"{name}_sd"]
    writer.writerow(header)
    for row in rows:
        values = [row.name, row.key, row.classifier, row.fusion or "", row.policy, survey_count]
        for name in [*metrics, *extra]:
            stat = summary[row.key].get(name, {"mean": math.nan, "sd": math.nan})
            values += [f"{stat['mean']:.6g}", f"{stat['sd']:.6g}"]
        writer.writerow(values)
    return buffer.getvalue()
