"""OID legs, view policies, and the SR / ASR survey simulators with their time accounting."""

import dataclasses
import math

import numpy as np
import pytest

from planning import (
    Exhaustive,
    FirstK,
    LayoutError,
    LegMetric,
    PieceKind,
    PolicyError,
    RandomK,
    Side,
    SinglePass,
    Strategy,
    SurveyConfig,
    ViewContext,
    evaluate,
    get_closest_oid_leg,
    make_policy,
    oid_legs,
    plan_lawnmower,
    random_layout,
    simulate_asr,
    simulate_sr,
    target_side,
)

PI = math.pi
PAPER = SurveyConfig.paper()
AUTHORS = SurveyConfig.authors_code()


def _layouts(config, count, seed=0):
    return [random_layout(config, g) for g in np.random.default_rng(seed).spawn(count)]


def _context(view_count=6):
    return ViewContext(0, view_count, tuple(2 * PI * k / view_count for k in range(view_count)), (0.0, 0.0), 0.0)


# OID legs
@pytest.mark.parametrize("side", [Side.PORT, Side.STARBOARD], ids=["port", "starboard"])
def test_oid_leg_geometry(side):
    """K legs of length L at theta_0 + 2 pi k / K pass R from the target on the chosen side."""
    target = (300.0, 700.0)
    legs = oid_legs(target, view_count=6, pass_length_m=75.0, radius_m=12.0, heading0_rad=0.3, target_side=side)
    assert len(legs) == 6
    for k, leg in enumerate(legs):
        assert leg.ring_index == k
        assert leg.heading_rad == pytest.approx(0.3 + 2 * PI * k / 6)
        assert leg.length_m == pytest.approx(75.0)
        assert math.dist(leg.closest_xy_m, target) == pytest.approx(12.0)
        # The closest point is the foot of the perpendicular: the midpoint of the pass.
        mid = ((leg.entry[0] + leg.exit[0]) / 2, (leg.entry[1] + leg.exit[1]) / 2)
        assert math.dist(mid, leg.closest_xy_m) < 1e-9
        assert target_side(leg.entry, target) is side
        assert leg.entry[2] == leg.exit[2] == leg.heading_rad


@pytest.mark.parametrize(
    "pose, target, side",
    [
        pytest.param((0, 0, 0), (10, 5), Side.PORT, id="east-left"),
        pytest.param((0, 0, 0), (10, -5), Side.STARBOARD, id="east-right"),
        pytest.param((0, 0, -PI / 2), (10, -50), Side.PORT, id="south-east-is-port"),
        pytest.param((0, 0, PI / 2), (10, 50), Side.STARBOARD, id="north-east-is-starboard"),
        pytest.param((0, 0, 0), (10, 0), None, id="on-track"),
    ],
)
def test_target_side(pose, target, side):
    """Port is left of the heading, starboard right, None on the track line."""
    assert target_side(pose, target) is side


def test_closest_leg_by_metric():
    """The closest leg by Euclidean distance has the nearest entry; Dubins cost never exceeds any other."""
    from planning import shortest_length_m

    target = (500.0, 500.0)
    legs = oid_legs(target, view_count=6, pass_length_m=75.0, radius_m=12.0)
    for pose in [(450.0, 560.0, -PI / 2), (560.0, 450.0, PI / 2), (500.0, 380.0, 0.0)]:
        euclid = get_closest_oid_leg(pose, legs, turn_radius_m=15.0, metric=LegMetric.EUCLIDEAN)
        dubins = get_closest_oid_leg(pose, legs, turn_radius_m=15.0, metric=LegMetric.DUBINS)
        distances = [math.dist(pose[:2], leg.entry[:2]) for leg in legs]
        costs = [shortest_length_m(pose, leg.entry, 15.0) for leg in legs]
        assert distances[euclid] == min(distances)
        assert costs[dubins] == min(costs)


# Policies
@pytest.mark.parametrize(
    "policy, slots",
    [
        pytest.param(SinglePass(), [], id="single-pass"),
        pytest.param(Exhaustive(), [0, 1, 2, 3, 4, 5], id="exhaustive"),
        pytest.param(FirstK(1), [0], id="first-1"),
        pytest.param(FirstK(3), [0, 1, 2], id="first-3"),
    ],
)
def test_simple_policies(policy, slots):
    """Deterministic policies return their slots in order, then STOP."""
    policy.reset(0, np.random.default_rng(0))
    captured = []
    while (slot := policy.next_view(list(captured), _context())) is not None:
        captured.append(slot)
    assert captured == slots


@pytest.mark.parametrize("k", [None, 1, 4, 6])
def test_random_k_policy(k):
    """RandomK starts at slot 0, never repeats, takes k views (or 1..K), and is seeded."""
    counts = set()
    for seed in range(40):
        runs = []
        for _ in range(2):
            policy = RandomK(k)
            policy.reset(3, np.random.default_rng(seed))
            captured = []
            while (slot := policy.next_view(list(captured), _context())) is not None:
                captured.append(slot)
            runs.append(captured)
        assert runs[0] == runs[1]
        captured = runs[0]
        assert captured[0] == 0 and len(set(captured)) == len(captured)
        assert len(captured) == k if k else 1 <= len(captured) <= 6
        counts.add(len(captured))
    if k is None:
        assert len(counts) > 3


# Surveys
def test_single_pass_equals_lawnmower_for_both_strategies():
    """With no view added, SR and ASR both take exactly the lawnmower's time, one view per target."""
    for config in (PAPER, AUTHORS):
        plan = plan_lawnmower(config)
        for layout in _layouts(config, 5):
            for simulate in (simulate_asr, simulate_sr):
                result = simulate(layout, SinglePass(), config, plan=plan)
                assert result.path_length_m == pytest.approx(plan.length_m, abs=1e-6)
                assert result.total_time_s == pytest.approx(plan.length_m / config.speed_mps)
                assert result.view_counts.tolist() == [1] * config.target_count
                assert result.breakdown.transit_m == 0.0 and result.breakdown.dive_count == 0


@pytest.mark.parametrize(
    "config, policy",
    [
        pytest.param(PAPER, Exhaustive(), id="paper-exhaustive"),
        pytest.param(PAPER, FirstK(2), id="paper-first-2"),
        pytest.param(PAPER, RandomK(), id="paper-random-count"),
        pytest.param(AUTHORS, Exhaustive(), id="authors-exhaustive"),
    ],
)
def test_asr_faster_than_sr_with_the_same_views(config, policy):
    """Over the same layouts and seeds, ASR captures the same slots as SR, in less time on average."""
    evaluation = evaluate(config, policy, seeds=[0], surveys=30, keep_results=True)
    for asr, sr in zip(evaluation.results[Strategy.ASR], evaluation.results[Strategy.SR]):
        assert asr.captured_slots == sr.captured_slots
        assert [r.first_ring_index for r in asr.targets] == [r.first_ring_index for r in sr.targets]
    asr_h = evaluation.summary[Strategy.ASR]["time_h"]["mean"]
    sr_h = evaluation.summary[Strategy.SR]["time_h"]["mean"]
    assert asr_h < sr_h, f"ASR {asr_h:.3f} h vs SR {sr_h:.3f} h"


@pytest.mark.parametrize("strategy", [Strategy.ASR, Strategy.SR])
@pytest.mark.parametrize("config", [PAPER, AUTHORS], ids=["paper", "authors-code"])
def test_trajectory_is_continuous(config, strategy):
    """Every piece starts where the previous one ended, with the same heading."""
    layout = _layouts(config, 1, seed=5)[0]
    simulate = simulate_asr if strategy is Strategy.ASR else simulate_sr
    result = simulate(layout, RandomK(), config)
    for before, after in zip(result.pieces[:-1], result.pieces[1:]):
        end, start = before.path.end_pose, after.path.start
        assert math.dist(end[:2], start[:2]) < 1e-6
        assert abs(math.remainder(end[2] - start[2], 2 * PI)) < 1e-6


def test_exhaustive_time_accounting():
    """Exhaustive flies N x K passes of L; time = path length / speed; the breakdown sums up."""
    config = PAPER
    layout = _layouts(config, 1, seed=7)[0]
    for simulate in (simulate_asr, simulate_sr):
        result = simulate(layout, Exhaustive(), config)
        b = result.breakdown
        passes = [p for p in result.pieces if p.kind is PieceKind.OID_PASS]
        assert len(passes) == 16 * 6
        assert b.oid_pass_m == pytest.approx(16 * 6 * 75.0)
        assert b.survey_line_m + b.survey_turn_m == pytest.approx(plan_lawnmower(config).length_m)
        total_m = sum(p.path.length_m for p in result.pieces)
        assert result.path_length_m == pytest.approx(total_m)
        assert result.total_time_s == pytest.approx(total_m / config.speed_mps)
        assert all(r.captured_slots == tuple(range(6)) for r in result.targets)
        assert result.view_counts.tolist() == [6] * 16


def test_dives_when_vertical_speed_is_set():
    """At 0.5 m/s, each ASR excursion adds two 7 m dives (28 s); SR adds one before its tour."""
    config = dataclasses.replace(PAPER, vertical_speed_mps=0.5)
    layout = _layouts(config, 1, seed=8)[0]
    asr = simulate_asr(layout, FirstK(1), config)
    sr = simulate_sr(layout, FirstK(1), config)
    excursions = len({(r.contact.leg_index, r.contact.along_m) for r in asr.targets})
    assert asr.breakdown.dive_count == 2 * excursions
    assert asr.breakdown.dive_time_s == pytest.approx(2 * excursions * 7.0 / 0.5)
    assert sr.breakdown.dive_time_s == pytest.approx(7.0 / 0.5)
    no_dive = simulate_asr(layout, FirstK(1), PAPER)
    assert asr.total_time_s - no_dive.total_time_s == pytest.approx(asr.breakdown.dive_time_s)


def test_paper_contacts_are_abeam_and_inside_the_swath():
    """Paper preset: each target is found on the first line whose swath holds it, abeam of it."""
    config = PAPER
    plan = plan_lawnmower(config)
    layout = _layouts(config, 1, seed=9)[0]
    result = simulate_asr(layout, SinglePass(), config, plan=plan)
    for record in result.targets:
        contact = record.contact
        leg = plan.legs[contact.leg_index]
        along_m, across_m = leg.track_coordinates(np.array([record.xy_m]))
        assert abs(across_m[0]) <= config.sensor_range_m + 1e-9
        assert contact.along_m == pytest.approx(along_m[0])
        assert not any(s.contains(np.array([record.xy_m]))[0] for s in plan.swaths[: contact.leg_index])
        assert contact.side is (Side.PORT if across_m[0] > 0 else Side.STARBOARD)


def test_authors_code_contacts_at_waypoints():
    """Authors-code preset: a contact is at a 50 m waypoint within 25 m along and 30 m across."""
    config = AUTHORS
    plan = plan_lawnmower(config)
    layout = _layouts(config, 1, seed=10)[0]
    result = simulate_asr(layout, SinglePass(), config, plan=plan)
    for record in result.targets:
        contact = record.contact
        along_m, across_m = plan.legs[contact.leg_index].track_coordinates(np.array([record.xy_m]))
        assert contact.along_m % 50.0 == pytest.approx(0.0, abs=1e-9) or contact.along_m == 1200.0
        assert abs(along_m[0] - contact.along_m) <= 25.0 + 1e-9
        assert abs(across_m[0]) <= 30.0 + 1e-9


def test_missed_targets_have_no_views():
    """A target in an unensonified nadir strip is never a contact and gets 0 views."""
    config = dataclasses.replace(PAPER, nadir_gap_m=5.0)
    layout = np.array([[50.0, 600.0], [300.0, 300.0]])  # the first sits under line 0
    result = simulate_asr(layout, Exhaustive(), config)
    assert [r.contacted for r in result.targets] == [False, True]
    assert result.view_counts.tolist() == [0, 6]


@pytest.mark.parametrize(
    "layout",
    [
        pytest.param([[100.0, 100.0], [1300.0, 20.0]], id="east-of-region"),
        pytest.param([[-1.0, 100.0]], id="west-of-region"),
        pytest.param([[100.0, float("nan")]], id="nan"),
        pytest.param(np.zeros((0, 2)), id="empty"),
        pytest.param([[1.0, 2.0, 3.0]], id="three-columns"),
    ],
)
def test_bad_layouts_raise_one_line(layout):
    """Targets outside the region (or a malformed layout) raise a one-line LayoutError."""
    with pytest.raises(LayoutError) as error:
        simulate_asr(layout, SinglePass(), PAPER)
    assert "\n" not in str(error.value)


class _BadPolicy:
    name = "bad"

    def __init__(self, slots):
        self.slots = slots

    def reset(self, target_index, rng):
        self.queue = list(self.slots)

    def next_view(self, captured_slots, context):
        return self.queue.pop(0) if self.queue else None


@pytest.mark.parametrize(
    "slots",
    [
        pytest.param([1], id="first-not-zero"),
        pytest.param([0, 0], id="repeated"),
        pytest.param([0, 6], id="out-of-range"),
        pytest.param([0, 1.5], id="not-an-int"),
    ],
)
def test_invalid_policy_slots_raise(slots):
    """A policy returning an invalid slot is a bug: PolicyError."""
    with pytest.raises(PolicyError):
        simulate_asr([[300.0, 300.0]], _BadPolicy(slots), PAPER)


def test_policy_sees_target_and_captured_slots():
    """A policy is reset with each contact's index and sees the slots captured so far."""
    seen = []

    class Recorder:
        name = "recorder"

        def reset(self, target_index, rng):
            self.index = target_index

        def next_view(self, captured_slots, context):
            seen.append((self.index, context.target_index, tuple(captured_slots)))
            return len(captured_slots) if len(captured_slots) < 2 else None

    simulate_asr([[300.0, 300.0], [800.0, 900.0]], Recorder(), PAPER)
    assert sorted(seen) == sorted((i, i, c) for i in (0, 1) for c in ((), (0,), (0, 1)))


def test_evaluation_is_reproducible_and_seeded():
    """Same seed, same metrics; another seed, other layouts."""
    a = evaluate(PAPER, RandomK(), seeds=[4], surveys=5)
    b = evaluate(PAPER, RandomK(), seeds=[4], surveys=5)
    c = evaluate(PAPER, RandomK(), seeds=[5], surveys=5)
    assert a.rows == b.rows
    assert a.rows != c.rows
    assert np.array_equal(a.example_layout, b.example_layout)


def test_make_policy_names():
    """make_policy builds each named policy; k is required for first-k."""
    assert make_policy("exhaustive").name == "exhaustive"
    assert make_policy("first-k", 2).name == "first-2"
    assert make_policy("random-k").name == "random-k"
    assert make_policy("single-pass").name == "single-pass"


@pytest.mark.parametrize("strategy", [Strategy.SR, Strategy.ASR], ids=["sr", "asr"])
def test_shared_survey_geometry_gives_the_same_survey(strategy, monkeypatch):
    """A survey flown with its layout's ``survey_geometry`` made once is the survey flown without it
    (the same pieces, slots and times), and flying it then picks no closest leg again: the rings are
    shared, not rebuilt per row and strategy. A geometry of another layout is refused."""
    import planning.survey as survey_module
    from planning import simulate_survey, survey_geometry

    plan = plan_lawnmower(PAPER)
    layout, other = _layouts(PAPER, 2, seed=3)
    policy = RandomK(3)
    expected = simulate_survey(strategy, layout, policy, PAPER, plan=plan, policy_seed=7)
    geometry = survey_geometry(layout, PAPER, plan)
    assert geometry.rings, "the layout has contacts"
    calls = []
    monkeypatch.setattr(survey_module, "get_closest_oid_leg", lambda *a, **k: calls.append(a) or 0)
    shared = simulate_survey(strategy, layout, policy, PAPER, plan=plan, policy_seed=7, geometry=geometry)
    assert calls == []
    assert shared.pieces == expected.pieces
    assert shared.targets == expected.targets
    assert shared.breakdown == expected.breakdown
    with pytest.raises(LayoutError, match="another layout"):
        simulate_survey(strategy, other, policy, PAPER, plan=plan, policy_seed=7, geometry=geometry)
