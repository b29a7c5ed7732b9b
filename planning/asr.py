"""The two survey strategies: traditional survey then reacquisition (SR), and the paper's
adaptive survey and reacquisition (ASR, Algorithm 1).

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

import enum
import math
from dataclasses import dataclass

import numpy as np

from .config import Side, SurveyConfig
from .dubins import DubinsPath, Pose, shortest_path
from .errors import LayoutError, PolicyError
from .lawnmower import LawnmowerPlan, plan_lawnmower
from .oid_legs import OIDLeg, get_closest_oid_leg, oid_legs_for, slot_ring_index, target_side
from .policies import ViewContext, ViewPolicy


class Strategy(enum.StrEnum):
    """Survey strategy."""

    SR = "sr"
    """Traditional: the whole lawnmower, then a tour reacquiring every contact."""
    ASR = "asr"
    """Adaptive (Algorithm 1): reacquire each contact when it is found, then resume."""


class PieceKind(enum.StrEnum):
    """What the vehicle is doing along a piece of its trajectory."""

    SURVEY_LINE = "survey-line"
    SURVEY_TURN = "survey-turn"
    TRANSIT = "transit"
    OID_PASS = "oid-pass"


@dataclass(frozen=True)
class PathPiece:
    """A piece of the trajectory."""

    kind: PieceKind
    """What the vehicle does along it."""
    path: DubinsPath
    """Its geometry (straight, or a Dubins path)."""
    target_index: int | None = None
    """Target being reacquired (transits and OID passes), else None."""
    slot: int | None = None
    """View slot the piece flies (OID pass) or leads to (transit), else None."""


@dataclass(frozen=True)
class Contact:
    """Where and how the survey first saw a target."""

    target_index: int
    """Index of the target in the layout."""
    leg_index: int
    """Survey line on which it became a contact."""
    along_m: float
    """Distance along that line where the vehicle decides to reacquire it [m]."""
    pose: Pose
    """Vehicle pose there: where ASR leaves (and rejoins) the lawnmower."""
    side: Side | None
    """Side of the survey track the target is on (None: right under it)."""


@dataclass(frozen=True)
class TargetRecord:
    """What the survey captured of one target: enough to run a classifier afterwards."""

    target_index: int
    """Index of the target in the layout."""
    xy_m: tuple[float, float]
    """Target position [m]."""
    contact: Contact | None
    """First contact, or None if no swath ever held the target."""
    first_ring_index: int | None
    """Ring index of slot 0 (the closest leg from the contact pose); None if not contacted."""
    captured_slots: tuple[int, ...]
    """Slots flown, in flight order (slot 0 first); empty for a single pass."""
    slot_headings_rad: tuple[float, ...]
    """Heading of every slot's leg [rad], shape [K]; empty if not contacted."""

    @property
    def contacted(self) -> bool:
        """Whether the survey found the target."""
        return self.contact is not None

    @property
    def view_count(self) -> int:
        """Images for the classifier: OID legs flown, else 1 survey view, 0 if never seen."""
        if self.contact is None:
            return 0
        return max(len(self.captured_slots), 1)


@dataclass(frozen=True)
class TimeBreakdown:
    """Where the survey's distance and time went."""

    survey_line_m: float
    """Along survey lines [m]."""
    survey_turn_m: float
    """Along the turns between survey lines [m]."""
    transit_m: float
    """Dubins transits to, between and back from OID legs [m]."""
    oid_pass_m: float
    """Along OID passes [m]."""
    dive_count: int
    """Dives or climbs between the survey and reacquisition heights."""
    dive_time_s: float
    """Time spent on them [s] (0 when vertical speed is not modelled)."""
    speed_mps: float
    """Horizontal speed [m/s]."""

    @property
    def path_length_m(self) -> float:
        """Total horizontal path length [m]."""
        return self.survey_line_m + self.survey_turn_m + self.transit_m + self.oid_pass_m

    @property
    def travel_time_s(self) -> float:
        """Horizontal travel time [s]."""
        return self.path_length_m / self.speed_mps

    @property
    def total_time_s(self) -> float:
        """Total survey time T [s]."""
        return self.travel_time_s + self.dive_time_s


@dataclass(frozen=True)
class SurveyResult:
    """One simulated survey."""

    strategy: Strategy
    """SR or ASR."""
    policy_name: str
    """Name of the view policy."""
    pieces: tuple[PathPiece, ...]
    """The trajectory, piece by piece, in flight order."""
    targets: tuple[TargetRecord, ...]
    """Per target, in layout order."""
    breakdown: TimeBreakdown
    """Distances and times."""

    @property
    def total_time_s(self) -> float:
        """Total survey time T [s]."""
        return self.breakdown.total_time_s

    @property
    def path_length_m(self) -> float:
        """Total path length [m]."""
        return self.breakdown.path_length_m

    @property
    def captured_slots(self) -> list[list[int]]:
        """Per target, the slots flown in order (what a classifier is applied to)."""
        return [list(record.captured_slots) for record in self.targets]

    @property
    def view_counts(self) -> np.ndarray:
        """int64 [N]: views per target (see ``TargetRecord.view_count``)."""
        return np.array([record.view_count for record in self.targets], dtype=np.int64)

    def sample(self, step_m: float = 1.0) -> np.ndarray:
        """The trajectory as a polyline of poses, float64 [M, 3] (x [m], y [m], heading [rad])."""
        return np.concatenate([piece.path.sample(step_m) for piece in self.pieces])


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

    Returns:
        Trajectory, per-target captured slots and the time breakdown.

    Raises:
        LayoutError: a malformed layout or a target outside the region.
        PolicyError: the policy returned an invalid slot.
    """
    strategy = Strategy(strategy)
    targets = validate_layout(targets_xy_m, config)
    plan = plan_lawnmower(config) if plan is None else plan
    contacts = detect_contacts(plan, targets, config)
    survey = _Survey(targets, contacts, policy, config, policy_seed)
    if strategy is Strategy.ASR:
        survey.fly_adaptive(plan, contacts)
    else:
        survey.fly_traditional(plan, contacts)
    return survey.result(strategy, contacts)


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


class _Survey:
    """Flies one survey, recording pieces, per-target slots and dives."""

    def __init__(self, targets, contacts, policy, config, policy_seed):
        self.targets = targets
        self.policy = policy
        self.config = config
        self.policy_seed = policy_seed
        self.pieces: list[PathPiece] = []
        self.dive_count = 0
        self.slots: dict[int, list[int]] = {}
        # Each contact's ring and first (closest) leg, fixed by the contact pose for both
        # strategies, so that SR and ASR fly the same ring legs.
        self.rings: dict[int, tuple[tuple[OIDLeg, ...], int]] = {}
        for contact in contacts:
            if contact is None:
                continue
            legs = oid_legs_for(tuple(targets[contact.target_index]), config)
            first = get_closest_oid_leg(
                contact.pose,
                legs,
                turn_radius_m=config.reacquisition_turn_radius_m,
                metric=config.closest_leg_metric,
            )
            self.rings[contact.target_index] = (legs, first)

    # Strategies
    def fly_adaptive(self, plan: LawnmowerPlan, contacts: list[Contact | None]) -> None:
        """Algorithm 1: follow the lawnmower; reacquire each contact when it is found."""
        radius_m = self.config.reacquisition_turn_radius_m
        for leg in plan.legs:
            on_leg = sorted(
                (c for c in contacts if c is not None and c.leg_index == leg.index),
                key=lambda c: (c.along_m, c.target_index),
            )
            done_m = 0.0
            for group in _group_by_along(on_leg):
                leave_m = group[0].along_m
                if leave_m > done_m:
                    self._add(PieceKind.SURVEY_LINE, leg.path(done_m, leave_m))
                    done_m = leave_m
                pose = leave_pose = group[0].pose
                flown = False
                for contact in group:
                    pose, flown_here = self.reacquire(contact, pose)
                    flown |= flown_here
                if flown:  # come back to where the lawnmower was left, and climb
                    self._add(PieceKind.TRANSIT, shortest_path(pose, leave_pose, radius_m))
                    self.dive_count += 2
            self._add(PieceKind.SURVEY_LINE, leg.path(done_m, leg.length_m))
            if leg.index < len(plan.turns):
                self._add(PieceKind.SURVEY_TURN, plan.turns[leg.index])

    def fly_traditional(self, plan: LawnmowerPlan, contacts: list[Contact | None]) -> None:
        """The whole lawnmower, then a nearest-neighbour tour of the contacts' chosen legs."""
        for index, leg in enumerate(plan.legs):
            self._add(PieceKind.SURVEY_LINE, leg.path())
            if index < len(plan.turns):
                self._add(PieceKind.SURVEY_TURN, plan.turns[index])
        pose = plan.legs[-1].end
        pending = {c.target_index: c for c in contacts if c is not None}
        first_entry = {i: legs[first].entry for i, (legs, first) in self.rings.items()}
        dived = False
        while pending:
            nearest = min(
                pending,
                key=lambda i: (math.hypot(first_entry[i][0] - pose[0], first_entry[i][1] - pose[1]), i),
            )
            pose, flown = self.reacquire(pending.pop(nearest), pose)
            if flown and not dived:  # one dive to reacquisition height; the tour ends there
                self.dive_count += 1
                dived = True

    # Reacquisition of one target (shared by both strategies)
    def reacquire(self, contact: Contact, pose: Pose) -> tuple[Pose, bool]:
        """Asks the policy for slots and flies them from ``pose``.

        Returns:
            The pose after the last leg (``pose`` if none was flown), and whether any was.
        """
        config, index = self.config, contact.target_index
        legs, first = self.rings[index]
        view_count = config.view_count
        slot_legs = [legs[slot_ring_index(slot, first, view_count)] for slot in range(view_count)]
        context = ViewContext(
            target_index=index,
            view_count=view_count,
            slot_headings_rad=tuple(leg.heading_rad for leg in slot_legs),
            target_xy_m=(float(self.targets[index, 0]), float(self.targets[index, 1])),
            survey_heading_rad=float(contact.pose[2]),
            first_ring_index=first,
        )
        captured: list[int] = []
        self.slots[index] = captured
        self.policy.reset(index, target_generator(self.policy_seed, index))
        while len(captured) < view_count:
            slot = self.policy.next_view(list(captured), context)
            if slot is None:
                break
            slot = _checked_slot(slot, captured, view_count, self.policy)
            leg = slot_legs[slot]
            transit = shortest_path(pose, leg.entry, config.reacquisition_turn_radius_m)
            self._add(PieceKind.TRANSIT, transit, index, slot)
            self._add(PieceKind.OID_PASS, leg.path(), index, slot)
            captured.append(slot)
            pose = leg.exit
        return pose, bool(captured)

    def _add(self, kind: PieceKind, path: DubinsPath, target_index=None, slot=None) -> None:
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


def _group_by_along(contacts: list[Contact]) -> list[list[Contact]]:
    """Consecutive contacts at the same along-track distance, grouped (waypoint mode)."""
    groups: list[list[Contact]] = []
    for contact in contacts:
        if groups and abs(contact.along_m - groups[-1][0].along_m) < 1e-9:
            groups[-1].append(contact)
        else:
            groups.append([contact])
    return groups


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
