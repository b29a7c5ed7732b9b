"""The paper's adaptive survey and reacquisition (ASR, Algorithm 1): the route.

Follow the lawnmower; leave it at each contact pose, fly a Dubins transit to each chosen leg's
entry, fly the leg, and at STOP fly a Dubins transit back to the contact pose, heading along the
line, and carry on. Contacts that share a pose (waypoint mode) are reacquired in one excursion, one
after the other, before the return. Dives: down and up once per excursion. The rules both
strategies share (contacts, first legs, policies, time) are in :mod:`planning.survey`.
"""

from __future__ import annotations

from planning.dubins import shortest_path
from planning.lawnmower import LawnmowerPlan
from planning.survey_model import Contact, PieceKind

__all__ = ["fly_adaptive"]


def fly_adaptive(flight, plan: LawnmowerPlan, contacts: list[Contact | None]) -> None:
    """Algorithm 1: follow the lawnmower; reacquire each contact when it is found.

    Args:
        flight: the survey being flown (:class:`planning.survey.SurveyFlight`: pieces, dives,
            ``reacquire``).
        plan: the lawnmower.
        contacts: per target, its contact or None.
    """
    radius_m = flight.config.reacquisition_turn_radius_m
    for leg in plan.legs:
        on_leg = sorted(
            (c for c in contacts if c is not None and c.leg_index == leg.index),
            key=lambda c: (c.along_m, c.target_index),
        )
        done_m = 0.0
        for group in _group_by_along(on_leg):
            leave_m = group[0].along_m
            if leave_m > done_m:
                flight.add(PieceKind.SURVEY_LINE, leg.path(done_m, leave_m))
                done_m = leave_m
            pose = leave_pose = group[0].pose
            flown = False
            for contact in group:
                pose, flown_here = flight.reacquire(contact, pose)
                flown |= flown_here
            if flown:  # come back to where the lawnmower was left, and climb
                flight.add(PieceKind.TRANSIT, shortest_path(pose, leave_pose, radius_m))
                flight.dive_count += 2
        flight.add(PieceKind.SURVEY_LINE, leg.path(done_m, leg.length_m))
        if leg.index < len(plan.turns):
            flight.add(PieceKind.SURVEY_TURN, plan.turns[leg.index])


def _group_by_along(contacts: list[Contact]) -> list[list[Contact]]:
    """Consecutive contacts at the same along-track distance, grouped (waypoint mode)."""
    groups: list[list[Contact]] = []
    for contact in contacts:
        if groups and abs(contact.along_m - groups[-1][0].along_m) < 1e-9:
            groups[-1].append(contact)
        else:
            groups.append([contact])
    return groups
