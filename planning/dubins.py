"""Dubins paths: the shortest curvature-bounded paths between two poses, in closed form.

A pose is ``(x_m, y_m, heading_rad)``, heading counter-clockwise from +x. A Dubins path is three
segments, each a left arc (L), a straight line (S) or a right arc (R) of radius ``radius_m``;
Dubins (1957) proved the shortest path is one of the six words LSL, RSR, LSR, RSL, RLR, LRL.

Each word below is a tiny function of the normalised problem of Shkel & Lumelsky (2001),
"Classification of the Dubins set": scale by the radius, so that the start is at the origin,
the goal at distance ``d`` along +x, and the headings become ``alpha`` and ``beta`` measured from
the line joining them. A word returns its segment lengths ``(t, p, q)`` (arc angles in radians,
straight length in radii) or None when that word cannot join the two poses.

Example:
    >>> path = shortest_path((0.0, 0.0, 0.0), (0.0, 30.0, math.pi), radius_m=15.0)
    >>> path.word, round(path.length_m, 3)   # a U-turn: half a circle, pi * r
    ('LSL', 47.124)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Pose = tuple[float, float, float]
"""``(x_m, y_m, heading_rad)``; heading counter-clockwise from +x."""

WORDS: tuple[str, ...] = ("LSL", "RSR", "LSR", "RSL", "RLR", "LRL")
"""The six Dubins words, in the order they are tried (ties keep the earlier word)."""

_TWO_PI = 2.0 * math.pi
# Arc angles within this of a full turn are numerically zero: without it, an aligned pair of
# poses can come out as a 2 pi loop because -1e-17 mod 2 pi is just under 2 pi.
_ANGLE_EPS = 1e-9
# Tangency cases (a zero-length straight, a CCC at its limit) sit on the feasibility boundary, where
# rounding can push p^2 a hair below 0 or |cos p| a hair above 1: accept them within this.
_FEASIBLE_EPS = 1e-10
_CURVATURE = {"L": 1.0, "S": 0.0, "R": -1.0}


def _mod2pi(angle_rad: float) -> float:
    wrapped = angle_rad % _TWO_PI
    return 0.0 if _TWO_PI - wrapped < _ANGLE_EPS else wrapped


# Each word: (d, alpha, beta, sin/cos of alpha and beta) -> (t, p, q) or None.
def _lsl(d, a, b, sa, ca, sb, cb):
    p_sq = 2.0 + d * d - 2.0 * math.cos(a - b) + 2.0 * d * (sa - sb)
    if p_sq < -_FEASIBLE_EPS:
        return None
    p_sq = max(p_sq, 0.0)
    tangent = math.atan2(cb - ca, d + sa - sb)
    return _mod2pi(tangent - a), math.sqrt(p_sq), _mod2pi(b - tangent)


def _rsr(d, a, b, sa, ca, sb, cb):
    p_sq = 2.0 + d * d - 2.0 * math.cos(a - b) + 2.0 * d * (sb - sa)
    if p_sq < -_FEASIBLE_EPS:
        return None
    p_sq = max(p_sq, 0.0)
    tangent = math.atan2(ca - cb, d - sa + sb)
    return _mod2pi(a - tangent), math.sqrt(p_sq), _mod2pi(tangent - b)


def _lsr(d, a, b, sa, ca, sb, cb):
    p_sq = -2.0 + d * d + 2.0 * math.cos(a - b) + 2.0 * d * (sa + sb)
    if p_sq < -_FEASIBLE_EPS:
        return None
    p_sq = max(p_sq, 0.0)
    p = math.sqrt(p_sq)
    tangent = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
    return _mod2pi(tangent - a), p, _mod2pi(tangent - b)


def _rsl(d, a, b, sa, ca, sb, cb):
    p_sq = -2.0 + d * d + 2.0 * math.cos(a - b) - 2.0 * d * (sa + sb)
    if p_sq < -_FEASIBLE_EPS:
        return None
    p_sq = max(p_sq, 0.0)
    p = math.sqrt(p_sq)
    tangent = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
    return _mod2pi(a - tangent), p, _mod2pi(b - tangent)


def _rlr(d, a, b, sa, ca, sb, cb):
    cos_p = (6.0 - d * d + 2.0 * math.cos(a - b) + 2.0 * d * (sa - sb)) / 8.0
    if abs(cos_p) > 1.0 + _FEASIBLE_EPS:
        return None
    cos_p = min(max(cos_p, -1.0), 1.0)
    # The middle arc of an optimal CCC path is longer than pi (Dubins 1957): the 2 pi - acos root.
    p = _mod2pi(_TWO_PI - math.acos(cos_p))
    t = _mod2pi(a - math.atan2(ca - cb, d - sa + sb) + p / 2.0)
    return t, p, _mod2pi(a - b - t + p)


def _lrl(d, a, b, sa, ca, sb, cb):
    cos_p = (6.0 - d * d + 2.0 * math.cos(a - b) + 2.0 * d * (sb - sa)) / 8.0
    if abs(cos_p) > 1.0 + _FEASIBLE_EPS:
        return None
    cos_p = min(max(cos_p, -1.0), 1.0)
    p = _mod2pi(_TWO_PI - math.acos(cos_p))
    t = _mod2pi(-a + math.atan2(cb - ca, d + sa - sb) + p / 2.0)
    return t, p, _mod2pi(b - a - t + p)


_WORD_SOLVERS = {"LSL": _lsl, "RSR": _rsr, "LSR": _lsr, "RSL": _rsl, "RLR": _rlr, "LRL": _lrl}


@dataclass(frozen=True)
class DubinsPath:
    """A path of straight segments and arcs of one radius, from a start pose.

    ``shortest_path`` returns three-letter Dubins words; ``straight_path`` returns the word "S".
    """

    start: Pose
    """Start pose ``(x_m, y_m, heading_rad)``."""
    word: str
    """Segment kinds, one letter each: L (left arc), S (straight), R (right arc)."""
    segment_lengths_m: tuple[float, ...]
    """Length of each segment along the path [m], one per letter of ``word``."""
    radius_m: float
    """Radius of the arcs [m]."""

    @property
    def length_m(self) -> float:
        """Total path length [m]."""
        return float(sum(self.segment_lengths_m))

    @property
    def segments(self) -> tuple[tuple[str, float], ...]:
        """``((kind, length_m), ...)``, one pair per segment."""
        return tuple(zip(self.word, self.segment_lengths_m))

    @property
    def end_pose(self) -> Pose:
        """Pose at the end of the path; heading continuous (not wrapped)."""
        return self.pose_at(self.length_m)

    def pose_at(self, distance_m: float) -> Pose:
        """Pose after ``distance_m`` along the path (clipped to [0, length_m])."""
        poses = self._poses_at(np.array([distance_m], dtype=float))
        return tuple(float(v) for v in poses[0])

    def sample(self, step_m: float) -> np.ndarray:
        """Poses every ``step_m`` along the path, both ends included.

        Args:
            step_m: spacing of the samples along the path [m], > 0.

        Returns:
            float64 [M, 3]: x [m], y [m], heading [rad] (continuous, not wrapped to (-pi, pi]).
        """
        if not step_m > 0:
            raise ValueError(f"step_m must be > 0 (got {step_m})")
        length_m = self.length_m
        count = max(int(math.ceil(length_m / step_m - 1e-9)), 1) + 1
        return self._poses_at(np.linspace(0.0, length_m, count))

    def _poses_at(self, distance_m: np.ndarray) -> np.ndarray:
        x_m, y_m, heading_rad = (float(v) for v in self.start)
        out = np.empty((distance_m.size, 3))
        s_m = np.clip(distance_m, 0.0, self.length_m)
        done_m = 0.0
        for index, (kind, seg_m) in enumerate(self.segments):
            # Samples past this segment's end take its end; later segments overwrite them.
            local_m = np.clip(s_m - done_m, 0.0, seg_m)
            mask = s_m >= done_m if index else np.ones(s_m.shape, bool)
            px, py, ph = _advance(x_m, y_m, heading_rad, kind, local_m, self.radius_m)
            out[mask, 0], out[mask, 1], out[mask, 2] = px[mask], py[mask], ph[mask]
            x_m, y_m, heading_rad = _advance_scalar(x_m, y_m, heading_rad, kind, seg_m, self.radius_m)
            done_m += seg_m
        return out


def _advance(x_m, y_m, heading_rad, kind, s_m, radius_m):
    """Poses after moving s_m (array) along one segment of the given kind."""
    curvature = _CURVATURE[kind]
    if curvature == 0.0:
        x_out = x_m + s_m * math.cos(heading_rad)
        return x_out, y_m + s_m * math.sin(heading_rad), heading_rad + 0.0 * s_m
    turn_rad = curvature * s_m / radius_m
    end_heading = heading_rad + turn_rad
    # Exact arc integration: the centre sits radius_m to the turning side of the vehicle.
    x_out = x_m + curvature * radius_m * (np.sin(end_heading) - math.sin(heading_rad))
    y_out = y_m - curvature * radius_m * (np.cos(end_heading) - math.cos(heading_rad))
    return x_out, y_out, end_heading


def _advance_scalar(x_m, y_m, heading_rad, kind, s_m, radius_m):
    px, py, ph = _advance(x_m, y_m, heading_rad, kind, np.array([s_m]), radius_m)
    return float(px[0]), float(py[0]), float(ph[0])


def _normalise(start: Pose, goal: Pose, radius_m: float):
    if not (isinstance(radius_m, (int, float)) and math.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"radius_m must be > 0 (got {radius_m!r})")
    for name, pose in (("start", start), ("goal", goal)):
        if len(pose) != 3 or not all(math.isfinite(float(v)) for v in pose):
            raise ValueError(f"{name} must be a finite (x_m, y_m, heading_rad) (got {pose!r})")
    dx, dy = float(goal[0]) - float(start[0]), float(goal[1]) - float(start[1])
    d = math.hypot(dx, dy) / radius_m
    line_rad = math.atan2(dy, dx) if d > 0 else 0.0
    a = _mod2pi(float(start[2]) - line_rad)
    b = _mod2pi(float(goal[2]) - line_rad)
    return d, a, b, math.sin(a), math.cos(a), math.sin(b), math.cos(b)


def _start_tuple(start: Pose) -> Pose:
    return (float(start[0]), float(start[1]), float(start[2]))


def word_path(start: Pose, goal: Pose, radius_m: float, word: str) -> DubinsPath | None:
    """The path of one Dubins word from ``start`` to ``goal``, or None when it has none.

    Args:
        start: start pose ``(x_m, y_m, heading_rad)``.
        goal: goal pose ``(x_m, y_m, heading_rad)``.
        radius_m: minimum turning radius [m], > 0.
        word: one of ``WORDS``.
    """
    if word not in _WORD_SOLVERS:
        raise ValueError(f"word must be one of {', '.join(WORDS)} (got {word!r})")
    tpq = _WORD_SOLVERS[word](*_normalise(start, goal, radius_m))
    if tpq is None:
        return None
    return DubinsPath(_start_tuple(start), word, tuple(v * radius_m for v in tpq), float(radius_m))


def feasible_paths(start: Pose, goal: Pose, radius_m: float) -> dict[str, DubinsPath]:
    """Every Dubins word that joins the poses, word -> path (CSC words need room to turn)."""
    paths = {word: word_path(start, goal, radius_m, word) for word in WORDS}
    return {word: path for word, path in paths.items() if path is not None}


def shortest_length_m(start: Pose, goal: Pose, radius_m: float) -> float:
    """Length of the shortest Dubins path [m], without building the path (fast)."""
    problem = _normalise(start, goal, radius_m)
    best = math.inf
    for solver in _WORD_SOLVERS.values():
        tpq = solver(*problem)
        if tpq is not None:
            best = min(best, tpq[0] + tpq[1] + tpq[2])
    return best * radius_m


def shortest_path(start: Pose, goal: Pose, radius_m: float) -> DubinsPath:
    """The shortest path from ``start`` to ``goal`` that never turns tighter than ``radius_m``.

    Args:
        start: start pose ``(x_m, y_m, heading_rad)``.
        goal: goal pose ``(x_m, y_m, heading_rad)``.
        radius_m: minimum turning radius [m], > 0.

    Returns:
        The shortest of the six words (at least one, CCC or CSC, always exists).

    Raises:
        ValueError: radius not > 0, or a pose not three finite numbers.
    """
    problem = _normalise(start, goal, radius_m)
    best_word, best_tpq, best_length = "", None, math.inf
    for word, solver in _WORD_SOLVERS.items():
        tpq = solver(*problem)
        if tpq is not None and sum(tpq) < best_length:
            best_word, best_tpq, best_length = word, tpq, sum(tpq)
    lengths_m = tuple(v * radius_m for v in best_tpq)
    return DubinsPath(_start_tuple(start), best_word, lengths_m, float(radius_m))


def straight_path(start: Pose, length_m: float) -> DubinsPath:
    """A straight segment of ``length_m`` [m] from ``start`` along its heading (word "S")."""
    if not length_m >= 0:
        raise ValueError(f"length_m must be >= 0 (got {length_m})")
    return DubinsPath(_start_tuple(start), "S", (float(length_m),), 1.0)
