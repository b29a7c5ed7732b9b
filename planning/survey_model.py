"""What a simulated survey is made of and what it returns: strategies, path pieces, contacts,
per-target records, the time breakdown and the survey result (``planning.survey`` flies them).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from planning.config import Side
from planning.dubins import DubinsPath, Pose

__all__ = ["Contact", "PathPiece", "PieceKind", "Strategy", "SurveyResult", "TargetRecord", "TimeBreakdown"]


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
