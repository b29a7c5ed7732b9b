"""Dubins paths: closed-form lengths, endpoints, curvature, and a geometric brute-force oracle."""

import math

import numpy as np
import pytest

from planning.dubins import WORDS, feasible_paths, shortest_length_m, shortest_path, straight_path, word_path

PI = math.pi
TURN = {"L": 1.0, "R": -1.0}


def _wrap(angle_rad):
    return math.remainder(angle_rad, 2 * PI)


def _random_cases(seed, count, box_m):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        start = (*rng.uniform(-box_m, box_m, 2), rng.uniform(-PI, PI))
        goal = (*rng.uniform(-box_m, box_m, 2), rng.uniform(-PI, PI))
        yield tuple(map(float, start)), tuple(map(float, goal)), float(rng.uniform(1.0, 20.0))


# Geometric oracle: circle centres and tangent lines, independent of the closed-form words.
def _centre(pose, turn, r):
    x, y, h = pose
    return np.array([x - turn * r * math.sin(h), y + turn * r * math.cos(h)])


def _arc_m(from_rad, to_rad, turn, r):
    return r * ((turn * (to_rad - from_rad)) % (2 * PI))


def _oracle_lengths(start, goal, r):
    """Every candidate length of every word, by construction: word -> list of lengths [m]."""
    lengths = {}
    for word in WORDS:
        t0, t1 = TURN[word[0]], TURN[word[2]]
        c0, c1 = _centre(start, t0, r), _centre(goal, t1, r)
        gap = c1 - c0
        dist = float(np.hypot(*gap))
        psi = math.atan2(gap[1], gap[0])
        candidates = []
        if word[1] == "S":
            if word[0] == word[2]:  # outer tangent, parallel to the centre line
                phi, straight_m = psi, dist
            elif dist >= 2 * r:  # inner tangent, crossing the centre line
                phi = psi + t0 * math.asin(2 * r / dist)
                straight_m = math.sqrt(dist * dist - 4 * r * r)
            else:
                lengths[word] = []
                continue
            candidates.append(_arc_m(start[2], phi, t0, r) + straight_m + _arc_m(phi, goal[2], t1, r))
        elif dist <= 4 * r:
            tm = -t0  # middle circle turns the other way, tangent to both end circles
            normal = np.array([-gap[1], gap[0]]) / max(dist, 1e-12)
            for sign in (1.0, -1.0):
                cm = 0.5 * (c0 + c1) + sign * math.sqrt(max(4 * r * r - dist * dist / 4, 0.0)) * normal
                headings = []
                for centre, turn in ((c0, t0), (c1, t1)):
                    v = (0.5 * (centre + cm) - centre) / r  # junction point, unit offset from centre
                    headings.append(math.atan2(v[0], -v[1]) if turn > 0 else math.atan2(-v[0], v[1]))
                ha, hb = headings
                candidates.append(
                    _arc_m(start[2], ha, t0, r) + _arc_m(ha, hb, tm, r) + _arc_m(hb, goal[2], t1, r)
                )
        lengths[word] = candidates
    return lengths


def _integrate(path, substeps=4000):
    """End pose by numerically integrating x' = cos h, y' = sin h, h' = kappa along the path."""
    x, y, h = path.start
    for kind, seg_m in path.segments:
        kappa = {"L": 1.0, "S": 0.0, "R": -1.0}[kind] / path.radius_m
        ds = seg_m / substeps
        for _ in range(substeps):
            mid = h + 0.5 * kappa * ds  # midpoint rule: second order in ds
            x, y, h = x + ds * math.cos(mid), y + ds * math.sin(mid), h + kappa * ds
    return x, y, h


def test_length_at_least_euclidean_distance():
    """A Dubins path is never shorter than the straight line between its end points."""
    for start, goal, r in _random_cases(1, 500, 100.0):
        assert shortest_path(start, goal, r).length_m >= math.dist(start[:2], goal[:2]) - 1e-9


@pytest.mark.parametrize(
    "start, goal",
    [
        pytest.param((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), id="east-10m"),
        pytest.param((5.0, -3.0, PI / 2), (5.0, 400.0, PI / 2), id="north-403m"),
        pytest.param((0.0, 0.0, -3 * PI / 4), (-70.0, -70.0, -3 * PI / 4), id="diagonal"),
        pytest.param((1.0, 2.0, 0.3), (1.0, 2.0, 0.3), id="same-pose"),
    ],
)
def test_aligned_collinear_equals_distance(start, goal):
    """Aligned collinear poses are joined by a straight line of exactly their distance."""
    path = shortest_path(start, goal, 15.0)
    assert path.length_m == pytest.approx(math.dist(start[:2], goal[:2]), abs=1e-9)


@pytest.mark.parametrize(
    "start, goal, radius_m, length_m",
    [
        pytest.param((0, 0, 0), (0, 30, PI), 15.0, PI * 15, id="u-turn-left-2r"),
        pytest.param((0, 0, 0), (0, -30, PI), 15.0, PI * 15, id="u-turn-right-2r"),
        pytest.param((0, 0, 0), (15, 15, PI / 2), 15.0, PI * 15 / 2, id="quarter-left"),
        pytest.param((0, 0, 0), (15, -15, -PI / 2), 15.0, PI * 15 / 2, id="quarter-right"),
        pytest.param((0, 0, 0), (25, 15, PI / 2), 15.0, 10 + PI * 15 / 2, id="straight-then-quarter"),
        pytest.param((0, 0, 0), (0, 0, 0), 10.0, 0.0, id="same-pose"),
        pytest.param((0, 0, 0), (0, 0, PI), 10.0, 7 * PI * 10 / 3, id="reverse-in-place-ccc"),
        pytest.param((50, 0, -PI / 2), (150, 0, PI / 2), 15.0, PI * 15 + 70, id="lawnmower-turn-100m"),
        pytest.param((0, 0, -PI / 2), (60, 0, PI / 2), 4.0, PI * 4 + 52, id="lawnmower-turn-60m-r4"),
    ],
)
def test_known_closed_form_lengths(start, goal, radius_m, length_m):
    """U-turns, quarter turns and lawnmower turns have their textbook lengths."""
    assert shortest_path(start, goal, radius_m).length_m == pytest.approx(length_m, abs=1e-6)


def test_sampled_path_ends_and_curvature():
    """Samples start and end at the given poses and never turn tighter than the radius."""
    for start, goal, r in _random_cases(2, 200, 60.0):
        path = shortest_path(start, goal, r)
        poses = path.sample(r / 50.0)
        np.testing.assert_allclose(poses[0, :2], start[:2], atol=1e-9)
        np.testing.assert_allclose(poses[-1, :2], goal[:2], atol=1e-6)
        assert abs(_wrap(poses[0, 2] - start[2])) < 1e-9
        assert abs(_wrap(poses[-1, 2] - goal[2])) < 1e-6
        step_m = np.hypot(*np.diff(poses[:, :2], axis=0).T)
        turn_rad = np.abs(np.diff(poses[:, 2]))
        # On an arc of radius r a chord c turns the heading by 2 asin(c / 2r); tighter turns more.
        assert np.all(turn_rad <= 2 * np.arcsin(np.minimum(step_m / (2 * r), 1.0)) + 1e-9)
        assert step_m.sum() == pytest.approx(path.length_m, rel=1e-3)


def test_shortest_matches_geometric_oracle():
    """The chosen word is the minimum over all words and agrees with a tangent-line construction."""
    winners = set()
    for box_m in (10.0, 40.0, 200.0):  # close poses make CCC words win, far ones CSC
        for start, goal, r in _random_cases(3, 400, box_m):
            best = shortest_path(start, goal, r)
            oracle = _oracle_lengths(start, goal, r)
            oracle_best = min(min(v) for v in oracle.values() if v)
            assert best.length_m == pytest.approx(oracle_best, abs=1e-6)
            assert best.length_m == pytest.approx(shortest_length_m(start, goal, r), abs=1e-9)
            for word, path in feasible_paths(start, goal, r).items():
                assert path.length_m >= best.length_m - 1e-9
                assert oracle[word], f"{word} feasible by formula but not by construction"
                assert path.length_m >= min(oracle[word]) - 1e-6
            winners.add(best.word)
    assert winners == set(WORDS), f"only {sorted(winners)} ever won: the hard cases did not run"


def test_every_word_integrates_to_the_goal():
    """Numerically integrating each feasible word's segments lands on the goal pose."""
    for start, goal, r in _random_cases(4, 15, 30.0):
        for path in feasible_paths(start, goal, r).values():
            x, y, h = _integrate(path)
            assert math.dist((x, y), goal[:2]) < 1e-4
            assert abs(_wrap(h - goal[2])) < 1e-6


@pytest.mark.parametrize(
    "word, start, goal",
    [
        pytest.param("RSL", (0, 0, 0), (40, -40, 0), id="rsl"),
        pytest.param("LSR", (0, 0, 0), (40, 40, 0), id="lsr"),
        pytest.param("LRL", (0, 0, 0), (0, 5, PI), id="lrl"),
    ],
)
def test_word_path_gives_the_requested_word(word, start, goal):
    """Asking for a word returns that word's segment kinds, ending at the goal."""
    path = word_path(start, goal, 10.0, word)
    assert path.word == word and [kind for kind, _ in path.segments] == list(word)
    end = path.end_pose
    assert math.dist(end[:2], goal[:2]) < 1e-6 and abs(_wrap(end[2] - goal[2])) < 1e-9


def test_straight_path_samples():
    """A straight path of 10 m sampled every 3 m has 5 poses, ends 10 m away."""
    poses = straight_path((0.0, 0.0, PI / 2), 10.0).sample(3.0)
    assert poses.shape == (5, 3)
    np.testing.assert_allclose(poses[-1], (0.0, 10.0, PI / 2), atol=1e-12)


@pytest.mark.parametrize(
    "radius_m, start",
    [
        pytest.param(0.0, (0, 0, 0), id="zero-radius"),
        pytest.param(-5.0, (0, 0, 0), id="negative-radius"),
        pytest.param(5.0, (0, 0, float("nan")), id="nan-heading"),
    ],
)
def test_bad_inputs_raise_one_line(radius_m, start):
    """A bad radius or pose raises a one-line ValueError."""
    with pytest.raises(ValueError) as error:
        shortest_path(start, (10, 0, 0), radius_m)
    assert "\n" not in str(error.value)
