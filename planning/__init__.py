"""Survey planning for side scan sonar: lawnmower, Dubins paths, OID legs, SR and ASR surveys.

Owns, as planning proper: Dubins paths (``dubins``), the lawnmower (``lawnmower``), OID legs
(``oid_legs``), presets (``config``), errors, one simulated survey (``survey``, its result types in
``survey_model``, the routes of the paper's Algorithm 1 in ``asr`` and of the traditional baseline in
``sr``), the survey metrics and their protocol over seeds x surveys (``metrics``, ``evaluate``), the
view-policy adapter to ``learn.rl.view_policies`` (``policies``) and survey plots (``plot``). Planning
proper imports numpy and ``learn.rl.view_policies`` only: no torch, no Warp, and nothing of
``planning.evaluation``, the end-to-end harness of Tables I and II (assets, view banks, reports),
which sits on top of it. matplotlib only when plotting. Import everything from here::

    from planning import SurveyConfig, Exhaustive, evaluate
    result = evaluate(SurveyConfig.paper(), Exhaustive(), seeds=[0, 1, 2], surveys=100)
"""

from sonarsim.core.interrupt import install_if_program as _install_if_program

_install_if_program(__name__)  # Ctrl-C handled before any heavy import (sonarsim.core.interrupt)

from planning.survey import (
    SurveyGeometry, detect_contacts, simulate_asr, simulate_sr, simulate_survey, survey_geometry, target_generator,
    validate_layout,
)
from planning.survey_model import Contact, PathPiece, PieceKind, Strategy, SurveyResult, TargetRecord, TimeBreakdown
from planning.config import PRESETS, LegMetric, LinePlacement, Side, SurveyConfig, describe_presets
from planning.dubins import (
    WORDS, DubinsPath, Pose, feasible_paths, shortest_length_m, shortest_path, straight_path, word_path,
)
from planning.errors import LayoutError, PlanningError, PolicyError
from planning.evaluate import EvaluationResult, evaluate, lawnmower_summary, random_layout, survey_metrics
from planning.lawnmower import LawnmowerPlan, SurveyLeg, Swath, coverage_fraction, line_positions_m, plan_lawnmower
from planning.metrics import (
    accuracy, average_views, classification_efficiency, coverage_rate_km2_per_h, mean_sd, per_target_time_h, recall,
    summarize, total_time_h, true_positive_false_negative,
)
from planning.oid_legs import OIDLeg, get_closest_oid_leg, oid_legs, oid_legs_for, slot_ring_index, target_side
from planning.plot import plot_surveys
from planning.policies import (
    POLICY_NAMES, Exhaustive, FirstK, RandomK, SinglePass, ViewContext, ViewPolicy, make_policy,
)

__all__ = [
    # config and errors
    "SurveyConfig", "PRESETS", "describe_presets", "LinePlacement", "Side", "LegMetric",
    "PlanningError", "LayoutError", "PolicyError",
    # geometry
    "Pose", "WORDS", "DubinsPath", "shortest_path", "shortest_length_m", "word_path",
    "feasible_paths", "straight_path",
    "LawnmowerPlan", "SurveyLeg", "Swath", "plan_lawnmower", "line_positions_m", "coverage_fraction",
    "OIDLeg", "oid_legs", "oid_legs_for", "target_side", "get_closest_oid_leg", "slot_ring_index",
    # policies
    "ViewPolicy", "ViewContext", "SinglePass", "Exhaustive", "FirstK", "RandomK",
    "POLICY_NAMES", "make_policy",
    # surveys
    "Strategy", "PieceKind", "PathPiece", "Contact", "TargetRecord", "TimeBreakdown",
    "SurveyResult", "simulate_survey", "simulate_asr", "simulate_sr", "detect_contacts", "SurveyGeometry", "survey_geometry",
    "validate_layout", "target_generator",
    # metrics and evaluation
    "accuracy", "recall", "true_positive_false_negative", "total_time_h", "per_target_time_h",
    "classification_efficiency", "coverage_rate_km2_per_h", "average_views", "mean_sd", "summarize",
    "EvaluationResult", "evaluate", "random_layout", "survey_metrics", "lawnmower_summary",
    # plotting
    "plot_surveys",
]
