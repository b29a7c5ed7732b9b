"""One simulated survey with either strategy: traditional survey then reacquisition (SR), or the
paper's adaptive survey and reacquisition (ASR, Algorithm 1). Their routes are
:func:`planning.sr.fly_traditional` and :func:`planning.asr.fly_adaptive`; the result types are
:mod:`planning.survey_model`; this module holds what both share.

Both fly the same lawnmower and find the same contacts: a target becomes a contact on the first
survey line whose swath holds it, at the point abeam of it (or, with waypoints, at the waypoint
nearest to it along-track). For each contact the first OID leg flown is the one closest to that
contact pose (``get_closest_oid_leg``), which fixes its slot 0; the view policy then picks slots
until STOP. Targets are reacquired one at a time and the policy gets the target's own generator,
so SR and ASR capture the same slots of the same ring legs for the same seed; only the travel
between them differs.

- SR flies the whole lawnmower, then tours the contacts: from where the lawnmower ends, the next
  target is the one whose slot-0 entry is nearest (Euclidean: nearest-neighbour order), and its
  legs are flown in the order the policy chose, joined by Dubins transits.
- ASR leaves the lawnmower at each contact pose, flies a Dubins transit to each chosen leg's
  entry, flies the leg, and at STOP flies a Dubins transit back to the contact pose, heading
  along the line, and carries on. Contacts that share a pose (waypoint mode) are reacquired in
  one excursion, one after the other, before the return.

Only survey lines make contacts (a target passed during a transit or an OID leg is not one).

What counts as a view: the images handed to a classifier, i.e. the OID legs flown, or, when no
leg is flown for a contact (the single pass), its one survey image. So a single pass has one view
per contact, exhaustive has K, and a target never contacted has none.

Time: path length / speed, plus dives at ``vertical_speed_mps`` when modelled (ASR: down and up
once per excursion; SR: down once before the tour, which ends at depth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planning.asr import fly_adaptive
from planning.config import SurveyConfig
from planning.dubins import DubinsPath, Pose, shortest_path
from planning.errors import LayoutError, PolicyError
from planning.lawnmower import LawnmowerPlan, plan_lawnmower
from planning.oid_legs import OIDLeg, get_closest_oid_leg, oid_legs_for, slot_ring_index, target_side
from planning.policies import ViewContext, ViewPolicy
from planning.sr import fly_traditional
from planning.survey_model import Contact, PathPiece, PieceKind, Strategy, SurveyResult, TargetRecord, TimeBreakdown

__all__ = ["SurveyFlight", "SurveyGeometry", "detect_contacts", "simulate_asr", "simulate_sr", "simulate_survey",
           "survey_geometry", "target_generator", "validate_layout"]


def validate_layout(targets_xy_m: np.ndarray, config: SurveyConfig) -> np.ndarray:
    """Checks a target layout: float [N, 2] positions [m], N >= 1, all inside the region.

    Returns:
        float64 [N, 2], a copy.

    Raises:
        LayoutError: with one line naming the first bad target.
    """
    targets = np.array(targets_xy_m, dtype=float)
    if targets.ndim != 2 or targets.shape[1] != 2 or len(targets) == 0:
        raise LayoutError(
            f"targets must be an [N, 2] array of (x_m, y_m) with N >= 1 (got shape {targets.shape})"
        )
    width_m, height_m = config.region_width_m, config.region_height_m
    inside = (
        np.isfinite(targets).all(axis=1)
        & (targets[:, 0] >= 0) & (targets[:, 0] <= width_m)
        & (targets[:, 1] >= 0) & (targets[:, 1] <= height_m)
    )
    if not inside.all():
        index = int(np.flatnonzero(~inside)[0])
        x_m, y_m = targets[index]
        raise LayoutError(
            f"target {index} at ({x_m:g}, {y_m:g}) m lies outside the region "
            f"[0, {width_m:g}] x [0, {height_m:g}] m: place every target inside it"
        )
    return targets


def detect_contacts(
    plan: LawnmowerPlan, targets_xy_m: np.ndarray, config: SurveyConfig
) -> list[Contact | None]:
    """When the lawnmower first sees each target.

    Args:
        plan: the lawnmower.
        targets_xy_m: float [N, 2] target positions [m].
        config: uses ``waypoint_spacing_m`` (the contact rule).

    Returns:
        Per target, its contact on the first line whose swath holds it, or None.
    """
    targets = np.asarray(targets_xy_m, dtype=float).reshape(-1, 2)
    inside = np.array([swath.contains(targets) for swath in plan.swaths]).reshape(len(plan.swaths), -1)
    contacts: list[Contact | None] = []
    for index, xy in enumerate(targets):
        seen_on = np.flatnonzero(inside[:, index])
        if seen_on.size == 0:
            contacts.append(None)
            continue
        leg = plan.legs[int(seen_on[0])]
        along_m, _ = leg.track_coordinates(xy)
        along_m = min(max(float(along_m[0]), 0.0), leg.length_m)
        if config.waypoint_spacing_m is not None:
            waypoints_m = leg.waypoints_m(config.waypoint_spacing_m)
            along_m = float(waypoints_m[np.argmin(np.abs(waypoints_m - along_m))])
        pose = leg.pose_at(along_m)
        contacts.append(Contact(index, leg.index, along_m, pose, target_side(pose, tuple(xy))))
    return contacts


def simulate_survey(
    strategy: Strategy | str,
    targets_xy_m: np.ndarray,
    policy: ViewPolicy,
    config: SurveyConfig,
    *,
    plan: LawnmowerPlan | None = None,
    policy_seed: int | np.random.SeedSequence = 0,
    geometry: SurveyGeometry | None = None,
) -> SurveyResult:
    """Simulates one survey.

    Args:
        strategy: ``"sr"`` or ``"asr"``.
        targets_xy_m: float [N, 2] target positions [m], inside the region.
        policy: chooses the OID legs of each contact.
        config: survey parameters.
        plan: the lawnmower of ``config`` (pass it to reuse it across surveys); planned if None.
        policy_seed: seeds the policy; target i gets its own generator derived from it and i,
            so its slots do not depend on the order in which targets are reacquired.
        geometry: this layout's :func:`survey_geometry` (pass it to reuse it across the rows and
            strategies of one survey); computed if None.

    Returns:
        Trajectory, per-target captured slots and the time breakdown.

    Raises:
        LayoutError: a malformed layout or a target outside the region.
        PolicyError: the policy returned an invalid slot.
    """
    strategy = Strategy(strategy)
    plan = plan_lawnmower(config) if plan is None else plan
    if geometry is None:
        geometry = survey_geometry(targets_xy_m, config, plan)  # validates the layout
    elif not np.array_equal(geometry.targets_xy_m, validate_layout(targets_xy_m, config)):
        raise LayoutError("geometry was made for another layout than targets_xy_m: pass survey_geometry(targets_xy_m, ...)")
    flight = SurveyFlight(geometry, policy, config, policy_seed)
    contacts = list(geometry.contacts)
    fly = fly_adaptive if strategy is Strategy.ASR else fly_traditional
    fly(flight, plan, contacts)
    return flight.result(strategy, contacts)


def simulate_asr(targets_xy_m, policy, config, **kwargs) -> SurveyResult:
    """``simulate_survey("asr", ...)``: the paper's Algorithm 1."""
    return simulate_survey(Strategy.ASR, targets_xy_m, policy, config, **kwargs)


def simulate_sr(targets_xy_m, policy, config, **kwargs) -> SurveyResult:
    """``simulate_survey("sr", ...)``: the whole lawnmower, then reacquisition."""
    return simulate_survey(Strategy.SR, targets_xy_m, policy, config, **kwargs)


def target_generator(
    policy_seed: int | np.random.SeedSequence, target_index: int
) -> np.random.Generator:
    """The generator a policy gets for one target: a child of ``policy_seed`` keyed by index.

    Built from the seed's entropy and spawn key without spawning, so it is the same however
    often and in whatever order it is asked for.
    """
    root = policy_seed
    if not isinstance(root, np.random.SeedSequence):
        root = np.random.SeedSequence(policy_seed)
    child = np.random.SeedSequence(
        root.entropy, spawn_key=(*root.spawn_key, target_index), pool_size=root.pool_size
    )
    return np.random.default_rng(child)


@dataclass(frozen=True)
class SurveyGeometry:
    """What every row and both strategies of one survey share: the layout, its contacts, and each
    contact's ring of OID legs with its first (closest) leg, fixed by the contact pose, so that SR
    and ASR fly the same ring legs. It depends on the layout and the survey configuration alone,
    not on the view policy: build it once per survey (:func:`survey_geometry`)."""

    targets_xy_m: np.ndarray
    """float64 [N, 2]: the validated target positions [m]."""
    contacts: tuple[Contact | None, ...]
    """Per target, its contact (``detect_contacts``) or None."""
    rings: dict[int, tuple[tuple[OIDLeg, ...], int]]
    """Contacted target index -> (its ring of OID legs, the ring index of the first leg flown)."""
    contact_heading_rad: dict[int, float]
    """Contacted target index -> the vehicle's heading at the contact [rad]."""


def survey_geometry(targets_xy_m: np.ndarray, config: SurveyConfig, plan: LawnmowerPlan | None = None) -> SurveyGeometry:
    """The contacts and rings of a layout (see :class:`SurveyGeometry`).

    Args:
        targets_xy_m: float [N, 2] target positions [m], inside the region.
        config: survey parameters.
        plan: the lawnmower of ``config``; planned if None.

    Raises:
        LayoutError: a malformed layout or a target outside the region.
    """
    targets = validate_layout(targets_xy_m, config)
    plan = plan_lawnmower(config) if plan is None else plan
    contacts = tuple(detect_contacts(plan, targets, config))
    rings: dict[int, tuple[tuple[OIDLeg, ...], int]] = {}
    headings: dict[int, float] = {}
    for contact in contacts:
        if contact is None:
            continue
        headings[contact.target_index] = float(contact.pose[2])
        legs = oid_legs_for(tuple(targets[contact.target_index]), config)
        first = get_closest_oid_leg(
            contact.pose,
            legs,
            turn_radius_m=config.reacquisition_turn_radius_m,
            metric=config.closest_leg_metric,
        )
        rings[contact.target_index] = (legs, first)
    return SurveyGeometry(targets, contacts, rings, headings)


class SurveyFlight:
    """Flies one survey, recording pieces, per-target slots and dives: the state that both strategies'
    routes (``planning.asr.fly_adaptive``, ``planning.sr.fly_traditional``) move through."""

    def __init__(self, geometry: SurveyGeometry, policy, config, policy_seed):
        self.targets = geometry.targets_xy_m
        self.policy = policy
        self.config = config
        self.policy_seed = policy_seed
        self.pieces: list[PathPiece] = []
        self.dive_count = 0
        self.slots: dict[int, list[int]] = {}
        # Shared with the survey's other flights, read only.
        self.rings = geometry.rings
        self.contact_heading_rad = geometry.contact_heading_rad

    # Reacquisition of one target (shared by both strategies)
    def choose_slots(self, index: int) -> list[int]:
        """The slots the policy picks for contacted target ``index``, in capture order.

        The policy sees only the slots captured so far and the target's context, never the route,
        so the slots can be chosen before (or without) flying them: a live evaluation asks every
        target's policy ahead of the flights to render the views they need in batches.

        Raises:
            PolicyError: the policy returned an invalid slot.
        """
        config = self.config
        legs, first = self.rings[index]
        view_count = config.view_count
        context = ViewContext(
            target_index=index,
            view_count=view_count,
            slot_headings_rad=tuple(legs[slot_ring_index(slot, first, view_count)].heading_rad
                                    for slot in range(view_count)),
            target_xy_m=(float(self.targets[index, 0]), float(self.targets[index, 1])),
            survey_heading_rad=float(self.contact_heading_rad[index]),
            first_ring_index=first,
        )
        captured: list[int] = []
        self.policy.reset(index, target_generator(self.policy_seed, index))
        while len(captured) < view_count:
            slot = self.policy.next_view(list(captured), context)
            if slot is None:
                break
            captured.append(_checked_slot(slot, captured, view_count, self.policy))
        return captured

    def reacquire(self, contact: Contact, pose: Pose) -> tuple[Pose, bool]:
        """Asks the policy for slots (:meth:`choose_slots`) and flies them from ``pose``.

        Returns:
            The pose after the last leg (``pose`` if none was flown), and whether any was.
        """
        config, index = self.config, contact.target_index
        legs, first = self.rings[index]
        captured = self.choose_slots(index)
        self.slots[index] = captured
        for slot in captured:
            leg = legs[slot_ring_index(slot, first, config.view_count)]
            transit = shortest_path(pose, leg.entry, config.reacquisition_turn_radius_m)
            self.add(PieceKind.TRANSIT, transit, index, slot)
            self.add(PieceKind.OID_PASS, leg.path(), index, slot)
            pose = leg.exit
        return pose, bool(captured)

    def add(self, kind: PieceKind, path: DubinsPath, target_index=None, slot=None) -> None:
        self.pieces.append(PathPiece(kind, path, target_index, slot))

    def result(self, strategy: Strategy, contacts: list[Contact | None]) -> SurveyResult:
        lengths = {kind: 0.0 for kind in PieceKind}
        for piece in self.pieces:
            lengths[piece.kind] += piece.path.length_m
        breakdown = TimeBreakdown(
            survey_line_m=lengths[PieceKind.SURVEY_LINE],
            survey_turn_m=lengths[PieceKind.SURVEY_TURN],
            transit_m=lengths[PieceKind.TRANSIT],
            oid_pass_m=lengths[PieceKind.OID_PASS],
            dive_count=self.dive_count,
            dive_time_s=self.dive_count * self.config.dive_time_s,
            speed_mps=self.config.speed_mps,
        )
        records = []
        for index, xy in enumerate(self.targets):
            legs, first = self.rings.get(index, ((), None))
            headings = tuple(
                legs[slot_ring_index(slot, first, len(legs))].heading_rad for slot in range(len(legs))
            )
            records.append(
                TargetRecord(
                    target_index=index,
                    xy_m=(float(xy[0]), float(xy[1])),
                    contact=contacts[index],
                    first_ring_index=first,
                    captured_slots=tuple(self.slots.get(index, ())),
                    slot_headings_rad=headings,
                )
            )
        name = getattr(self.policy, "name", type(self.policy).__name__)
        return SurveyResult(strategy, str(name), tuple(self.pieces), tuple(records), breakdown)


def _checked_slot(slot, captured: list[int], view_count: int, policy: ViewPolicy) -> int:
    name = getattr(policy, "name", type(policy).__name__)
    if isinstance(slot, bool) or not isinstance(slot, (int, np.integer)):
        raise PolicyError(f"policy {name} returned {slot!r}: expected an int slot or None")
    slot = int(slot)
    if not 0 <= slot < view_count:
        raise PolicyError(f"policy {name} returned slot {slot}: slots are 0..{view_count - 1}")
    if not captured and slot != 0:
        raise PolicyError(
            f"policy {name} returned slot {slot} first: the first view is slot 0 (the closest leg)"
        )
    if slot in captured:
        raise PolicyError(f"policy {name} returned slot {slot} again (captured: {captured})")
    return slot
