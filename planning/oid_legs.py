"""Object identification (OID) legs: the K straight passes that reacquire one target.

Ring leg k is a straight pass of length L at heading ``theta_k = theta_0 + 2 pi k / K`` whose
closest point of approach is R from the target, with the target on a chosen side (port by
default), and centred on that closest point: it runs from ``entry`` (L/2 before it) to ``exit``
(L/2 after). The ring is fixed in the world; the planner flies the closest leg first and counts
view slots from it: slot s is ring leg ``(c + s) mod K`` for a first leg c, so increasing slots
are increasing angles (counter-clockwise), and slot s views the target from ``2 pi s / K``
relative to the first view, as in the paper's action space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from planning.config import LegMetric, Side, SurveyConfig
from planning.dubins import DubinsPath, Pose, shortest_length_m, straight_path


@dataclass(frozen=True)
class OIDLeg:
    """One OID pass of a target's ring."""

    ring_index: int
    """k in 0..K-1: the leg's place in the ring (heading theta_0 + 2 pi k / K)."""
    heading_rad: float
    """Heading along the pass [rad, CCW from east]."""
    entry: Pose
    """Pose where the pass starts."""
    exit: Pose
    """Pose where the pass ends."""
    closest_xy_m: tuple[float, float]
    """Point of the pass closest to the target [m] (its midpoint)."""

    @property
    def length_m(self) -> float:
        """Pass length L [m]."""
        return math.hypot(self.exit[0] - self.entry[0], self.exit[1] - self.entry[1])

    def path(self) -> DubinsPath:
        """The pass as a straight path from entry to exit."""
        return straight_path(self.entry, self.length_m)


def oid_legs(
    target_xy_m: tuple[float, float],
    *,
    view_count: int,
    pass_length_m: float,
    radius_m: float,
    heading0_rad: float = 0.0,
    target_side: Side = Side.PORT,
) -> tuple[OIDLeg, ...]:
    """The K OID legs around a target.

    Args:
        target_xy_m: target position (x, y) [m].
        view_count: K >= 1.
        pass_length_m: L [m], > 0.
        radius_m: R, ground distance from each pass's closest point to the target [m], > 0.
        heading0_rad: theta_0, heading of ring leg 0 [rad].
        target_side: side of each pass on which the target lies.

    Returns:
        K legs, ``legs[k].ring_index == k``.
    """
    if view_count < 1:
        raise ValueError(f"view_count must be >= 1 (got {view_count})")
    tx_m, ty_m = float(target_xy_m[0]), float(target_xy_m[1])
    # Port is to the left of the heading: the track sits R to the right of the target.
    side_sign = 1.0 if Side(target_side) is Side.PORT else -1.0
    legs = []
    for k in range(view_count):
        heading_rad = heading0_rad + 2.0 * math.pi * k / view_count
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        cx_m = tx_m + side_sign * radius_m * s
        cy_m = ty_m - side_sign * radius_m * c
        half_m = 0.5 * pass_length_m
        entry = (cx_m - half_m * c, cy_m - half_m * s, heading_rad)
        exit_ = (cx_m + half_m * c, cy_m + half_m * s, heading_rad)
        legs.append(OIDLeg(k, heading_rad, entry, exit_, (cx_m, cy_m)))
    return tuple(legs)


def oid_legs_for(target_xy_m: tuple[float, float], config: SurveyConfig) -> tuple[OIDLeg, ...]:
    """The K OID legs of a target with the geometry of a survey configuration."""
    return oid_legs(
        target_xy_m,
        view_count=config.view_count,
        pass_length_m=config.oid_pass_length_m,
        radius_m=config.oid_radius_m,
        heading0_rad=config.oid_heading0_rad,
        target_side=config.oid_target_side,
    )


def target_side(pose: Pose, target_xy_m: tuple[float, float]) -> Side | None:
    """Which side of a vehicle's track a target lies on.

    Args:
        pose: vehicle pose ``(x_m, y_m, heading_rad)``.
        target_xy_m: target position [m].

    Returns:
        ``Side.PORT`` (left of the heading), ``Side.STARBOARD``, or None on the track line.
    """
    x_m, y_m, heading_rad = pose
    dx, dy = target_xy_m[0] - x_m, target_xy_m[1] - y_m
    cross = math.cos(heading_rad) * dy - math.sin(heading_rad) * dx
    if abs(cross) < 1e-9:
        return None
    return Side.PORT if cross > 0 else Side.STARBOARD


def get_closest_oid_leg(
    pose: Pose,
    legs: tuple[OIDLeg, ...],
    *,
    turn_radius_m: float,
    metric: LegMetric = LegMetric.DUBINS,
) -> int:
    """Algorithm 1's ``get_closest_OID_leg``: the ring index of the leg to fly first.

    Args:
        pose: vehicle pose where it leaves the lawnmower.
        legs: the target's ring.
        turn_radius_m: reacquisition turning radius [m] (used by the Dubins metric).
        metric: ``DUBINS`` measures the shortest path to each entry pose (what it costs to
            get there); ``EUCLIDEAN`` the straight-line distance to each entry point.

    Returns:
        The ring index of the closest leg (the lower index on a tie).
    """
    if LegMetric(metric) is LegMetric.DUBINS:
        costs = [shortest_length_m(pose, leg.entry, turn_radius_m) for leg in legs]
    else:
        costs = [math.hypot(leg.entry[0] - pose[0], leg.entry[1] - pose[1]) for leg in legs]
    return min(range(len(legs)), key=costs.__getitem__)


def slot_ring_index(slot: int, first_ring_index: int, view_count: int) -> int:
    """Ring index of a view slot, slots counted from the first leg flown (slot 0)."""
    return (first_ring_index + slot) % view_count
