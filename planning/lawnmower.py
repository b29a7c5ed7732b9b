"""The lawnmower (boustrophedon) survey: north-south lines joined by Dubins turns, and swaths.

The vehicle starts at the north end of the westernmost line heading south, flies each line over
the region's full height H, and turns (a Dubins path of ``lawnmower_turn_radius_m``, outside the
region) onto the next line, heading the other way. A line's swath is the ground its side scan
ensonifies: up to ``sensor_range_m`` to each side of the track, minus an optional nadir gap of
``nadir_gap_m`` on each side under the vehicle.

For the ``paper`` preset (W = 1200 m, spacing 100 m, range 50 m, inset placement) the lines are
at x = 50, 150, ..., 1150 m: 12 lines of 1200 m and 11 turns of pi * 15 + 70 = 117.12 m each,
15 688.4 m in all, 2.179 h at 2.0 m/s. For ``authors-code`` (spacing 60 m, lines on the edges,
radius 4 m) they are at x = 0, 60, ..., 1200 m: 21 lines and 20 turns of 4 pi + 52 = 64.57 m,
26 491.3 m, 3.680 h.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planning.config import LinePlacement, SurveyConfig
from planning.dubins import DubinsPath, Pose, shortest_path, straight_path

_SOUTH_RAD = -math.pi / 2.0
_NORTH_RAD = math.pi / 2.0
# Points exactly on a swath's edge count as inside it (a target at x = 0 seen from x = 50 m).
_EDGE_EPS_M = 1e-9


@dataclass(frozen=True)
class SurveyLeg:
    """One straight survey line of the lawnmower."""

    index: int
    """Position of the line in flight order, from 0."""
    start: Pose
    """Pose where the line starts ``(x_m, y_m, heading_rad)``."""
    length_m: float
    """Length of the line [m]."""

    @property
    def heading_rad(self) -> float:
        """Heading along the line [rad]."""
        return float(self.start[2])

    @property
    def end(self) -> Pose:
        """Pose where the line ends."""
        return self.pose_at(self.length_m)

    def pose_at(self, along_m: float) -> Pose:
        """Pose ``along_m`` [m] from the line's start, on the line."""
        x_m, y_m, heading_rad = self.start
        return (
            x_m + along_m * math.cos(heading_rad),
            y_m + along_m * math.sin(heading_rad),
            heading_rad,
        )

    def path(self, from_m: float = 0.0, to_m: float | None = None) -> DubinsPath:
        """The part of the line between two along-track distances [m], as a straight path."""
        to_m = self.length_m if to_m is None else to_m
        return straight_path(self.pose_at(from_m), to_m - from_m)

    def track_coordinates(self, points_xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Along-track and across-track coordinates of points in this line's frame.

        Args:
            points_xy_m: float [P, 2], positions [m].

        Returns:
            along_m: float64 [P], distance past the line's start along its heading [m].
            across_m: float64 [P], signed distance from the track [m], positive to port (left).
        """
        points = np.asarray(points_xy_m, dtype=float).reshape(-1, 2)
        x_m, y_m, heading_rad = self.start
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        dx, dy = points[:, 0] - x_m, points[:, 1] - y_m
        return dx * c + dy * s, -dx * s + dy * c

    def waypoints_m(self, spacing_m: float) -> np.ndarray:
        """Along-track distances of the line's waypoints [m]: every ``spacing_m`` and the end."""
        count = int(math.floor(self.length_m / spacing_m + 1e-9))
        along_m = np.arange(count + 1) * spacing_m
        if self.length_m - along_m[-1] > 1e-9:
            along_m = np.append(along_m, self.length_m)
        return along_m


@dataclass(frozen=True)
class Swath:
    """The ground a survey line ensonifies: two strips, port and starboard, along the line."""

    leg: SurveyLeg
    """The line this swath belongs to."""
    range_m: float
    """Outer edge of each strip, across-track from the track [m]."""
    nadir_gap_m: float = 0.0
    """Inner edge of each strip, across-track from the track [m]; 0 = no gap."""

    def contains(self, points_xy_m: np.ndarray) -> np.ndarray:
        """Whether each point is ensonified by this line: bool [P] for float [P, 2] points [m]."""
        along_m, across_m = self.leg.track_coordinates(points_xy_m)
        distance_m = np.abs(across_m)
        return (
            (along_m >= -_EDGE_EPS_M)
            & (along_m <= self.leg.length_m + _EDGE_EPS_M)
            & (distance_m <= self.range_m + _EDGE_EPS_M)
            & (distance_m >= self.nadir_gap_m - _EDGE_EPS_M)
        )

    def strips_xy_m(self) -> list[np.ndarray]:
        """Corners of the port and starboard strips, each float64 [4, 2] [m] (for plotting)."""
        x_m, y_m, heading_rad = self.leg.start
        along = np.array([math.cos(heading_rad), math.sin(heading_rad)])
        port = np.array([-along[1], along[0]])
        start, end = np.array([x_m, y_m]), np.array([x_m, y_m]) + self.leg.length_m * along
        strips = []
        for sign in (1.0, -1.0):
            inner, outer = sign * self.nadir_gap_m * port, sign * self.range_m * port
            strips.append(np.array([start + inner, end + inner, end + outer, start + outer]))
        return strips


@dataclass(frozen=True)
class LawnmowerPlan:
    """The lawnmower: survey lines in flight order, the turns between them, and their swaths."""

    legs: tuple[SurveyLeg, ...]
    """Survey lines in flight order."""
    turns: tuple[DubinsPath, ...]
    """Dubins turns; ``turns[i]`` joins the end of ``legs[i]`` to the start of ``legs[i + 1]``."""
    swaths: tuple[Swath, ...]
    """``swaths[i]`` is the ground ensonified along ``legs[i]``."""

    @property
    def leg_length_m(self) -> float:
        """Summed length of the survey lines [m]."""
        return float(sum(leg.length_m for leg in self.legs))

    @property
    def turn_length_m(self) -> float:
        """Summed length of the turns [m]."""
        return float(sum(turn.length_m for turn in self.turns))

    @property
    def length_m(self) -> float:
        """Total path length of the lawnmower [m]."""
        return self.leg_length_m + self.turn_length_m

    def sample(self, step_m: float) -> np.ndarray:
        """Poses along the whole lawnmower, float64 [M, 3] (x [m], y [m], heading [rad])."""
        pieces = []
        for index, leg in enumerate(self.legs):
            pieces.append(leg.path().sample(step_m))
            if index < len(self.turns):
                pieces.append(self.turns[index].sample(step_m))
        return np.concatenate(pieces)


def line_positions_m(width_m: float, spacing_m: float, placement: LinePlacement) -> np.ndarray:
    """x of the survey lines [m], west to east, at most ``spacing_m`` apart.

    ``INSET`` puts the outer lines half a spacing inside the edges, ``EDGES`` on them. When the
    width is not a whole number of spacings the last line is pulled in to its edge position, so
    the last gap is narrower and coverage stays complete.

    Returns:
        float64 [line_count].
    """
    offset_m = 0.5 * spacing_m if placement is LinePlacement.INSET else 0.0
    span_m = width_m - 2.0 * offset_m
    if span_m <= 0.0:
        return np.array([0.5 * width_m])
    gaps = int(math.ceil(span_m / spacing_m - 1e-9))
    x_m = offset_m + spacing_m * np.arange(gaps + 1, dtype=float)
    x_m[-1] = width_m - offset_m
    return x_m


def plan_lawnmower(config: SurveyConfig) -> LawnmowerPlan:
    """Plans the lawnmower of a survey configuration.

    Args:
        config: uses the region, line spacing and placement, sensor range, nadir gap and
            lawnmower turning radius.

    Returns:
        Lines from the north-west corner heading south, alternating direction, with Dubins turns.
    """
    x_lines_m = line_positions_m(
        config.region_width_m, config.resolved_line_spacing_m, config.line_placement
    )
    height_m = config.region_height_m
    legs = []
    for index, x_m in enumerate(x_lines_m):
        # Even lines run north to south from y = H, odd lines back north from y = 0.
        if index % 2 == 0:
            start = (float(x_m), height_m, _SOUTH_RAD)
        else:
            start = (float(x_m), 0.0, _NORTH_RAD)
        legs.append(SurveyLeg(index=index, start=start, length_m=height_m))
    turns = tuple(
        shortest_path(before.end, after.start, config.lawnmower_turn_radius_m)
        for before, after in zip(legs[:-1], legs[1:])
    )
    swaths = tuple(Swath(leg, config.sensor_range_m, config.nadir_gap_m) for leg in legs)
    return LawnmowerPlan(legs=tuple(legs), turns=turns, swaths=swaths)


def coverage_fraction(
    swaths: tuple[Swath, ...] | list[Swath],
    width_m: float,
    height_m: float,
    grid_step_m: float = 5.0,
) -> float:
    """Fraction of the region ``[0, W] x [0, H]`` ensonified by at least one swath.

    Measured on a grid of points ``grid_step_m`` apart that includes the region's edges, so a
    strip narrower than the step can be missed; use a step finer than the features checked.

    Args:
        swaths: the swaths to test.
        width_m: W [m].
        height_m: H [m].
        grid_step_m: grid spacing [m].

    Returns:
        Covered fraction of the grid points, in [0, 1].
    """
    xs_m = np.linspace(0.0, width_m, int(math.ceil(width_m / grid_step_m)) + 1)
    ys_m = np.linspace(0.0, height_m, int(math.ceil(height_m / grid_step_m)) + 1)
    grid_x, grid_y = np.meshgrid(xs_m, ys_m)
    points = np.column_stack([grid_x.ravel(), grid_y.ravel()])
    covered = np.zeros(len(points), dtype=bool)
    for swath in swaths:
        covered |= swath.contains(points)
    return float(covered.mean())
