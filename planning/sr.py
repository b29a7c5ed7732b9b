"""The traditional survey then reacquisition (SR): the route.

Fly the whole lawnmower, then tour the contacts: from where the lawnmower ends, the next target is
the one whose slot-0 entry is nearest (Euclidean: nearest-neighbour order), and its legs are flown
in the order the policy chose, joined by Dubins transits. Dives: down once before the tour, which
ends at depth. The rules both strategies share are in :mod:`planning.survey`.
"""

from __future__ import annotations

import math

from planning.lawnmower import LawnmowerPlan
from planning.survey_model import Contact, PieceKind

__all__ = ["fly_traditional"]


def fly_traditional(flight, plan: LawnmowerPlan, contacts: list[Contact | None]) -> None:
    """The whole lawnmower, then a nearest-neighbour tour of the contacts' chosen legs.

    Args:
        flight: the survey being flown (:class:`planning.survey.SurveyFlight`: pieces, rings, dives,
            ``reacquire``).
        plan: the lawnmower.
        contacts: per target, its contact or None.
    """
    for index, leg in enumerate(plan.legs):
        flight.add(PieceKind.SURVEY_LINE, leg.path())
        if index < len(plan.turns):
            flight.add(PieceKind.SURVEY_TURN, plan.turns[index])
    pose = plan.legs[-1].end
    pending = {c.target_index: c for c in contacts if c is not None}
    first_entry = {i: legs[first].entry for i, (legs, first) in flight.rings.items()}
    dived = False
    while pending:
        nearest = min(
            pending,
            key=lambda i: (math.hypot(first_entry[i][0] - pose[0], first_entry[i][1] - pose[1]), i),
        )
        pose, flown = flight.reacquire(pending.pop(nearest), pose)
        if flown and not dived:  # one dive to reacquisition height; the tour ends there
            flight.dive_count += 1
            dived = True
