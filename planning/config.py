"""Survey configuration: region, lawnmower, OID reacquisition legs and vehicle.

Frame and units: x east, y north, in metres; the region is ``[0, W] x [0, H]``; headings in
radians, counter-clockwise from +x (east), so north is +pi/2 and south is -pi/2. Speeds in m/s,
times in seconds inside the package (hours only in metrics and results).

Two presets, side by side (``python -m planning presets`` prints the same table):

==================================  =====================  ====================================
field                               ``paper`` (default)    ``authors-code``
==================================  =====================  ====================================
region W x H [m]                    1200 x 1200            1200 x 1200
targets N                           16                     16
line spacing [m]                    100                    60
sensor range [m]                    50                     30
overlap                             0 %                    0 %
line placement                      inset: x = 50 .. 1150  edges: x = 0, 60, .., 1200
                                    (12 lines)             (21 lines)
lawnmower turn radius [m]           15                     4
reacquisition turn radius [m]       15                     10
contact rule                        abeam, inside swath    within 30 m across and 25 m along
                                                           a waypoint (every 50 m)
closest OID leg by                  Dubins length          Euclidean distance to the entry
speed [m/s]                         2.0                    2.0
HFB survey / reacquisition [m]      10 / 3                 10 / 3
vertical speed (dives)              not modelled           not modelled
K, L, R                             6, 75 m, 12 m          6, 75 m, 12 m
==================================  =====================  ====================================

``paper`` is the paper's text (Sec. IV, "Path Planning" and "Simulator Details"); where the text
is silent (where the lines sit, when a target counts as a contact, which OID leg is "closest")
it takes the choices a survey engineer would expect, each documented at its field. With spacing
100 m and range 50 m the 12 lines at x = 50, 150, ..., 1150 each ensonify +-50 m, so the swaths
tile the 1.2 km width exactly: 100 % coverage with 0 % overlap. ``authors-code`` follows the
authors' published code as described in the project's design notes, without its two
double-counted distances (each pass counted once more, and a jump back to the waypoint).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass
from typing import Any, Callable

from sonarsim.core.errors import ConfigError


class LinePlacement(enum.StrEnum):
    """Where the lawnmower's survey lines sit across the region."""

    INSET = "inset"
    """Outer lines half a spacing inside the west and east edges (lines at cell centres)."""
    EDGES = "edges"
    """Outer lines on the west and east edges (x = 0 and x = W)."""


class Side(enum.StrEnum):
    """Side of the vehicle's track, looking along its heading."""

    PORT = "port"
    """Left of the track."""
    STARBOARD = "starboard"
    """Right of the track."""


class LegMetric(enum.StrEnum):
    """How ``get_closest_OID_leg`` measures the distance from the vehicle to a leg."""

    DUBINS = "dubins"
    """Length of the Dubins path from the vehicle's pose to the leg's entry pose."""
    EUCLIDEAN = "euclidean"
    """Straight-line distance from the vehicle's position to the leg's entry point."""


@dataclass(frozen=True)
class SurveyConfig:
    """Everything a survey simulation needs, with the paper's text as the defaults.

    Raises:
        ConfigError: on construction, with one line naming the bad value and the fix.
    """

    # Region and targets
    region_width_m: float = 1200.0
    """W: east-west extent of the search region [m]; targets have x in [0, W]."""
    region_height_m: float = 1200.0
    """H: north-south extent of the search region [m]; targets have y in [0, H]."""
    target_count: int = 16
    """N: targets per survey, drawn uniformly in the region."""

    # Lawnmower (survey)
    line_spacing_m: float | None = 100.0
    """Across-track distance between adjacent survey lines [m]; None derives it as
    ``2 * sensor_range_m * (1 - overlap_fraction)``. Must not exceed that value, since the paper
    requires 100 % coverage."""
    sensor_range_m: float = 50.0
    """Maximum ground range of the side scan on each side of the track [m]."""
    overlap_fraction: float = 0.0
    """Fraction of a swath's full width (``2 * sensor_range_m``) shared with the next line, in
    [0, 1)."""
    nadir_gap_m: float = 0.0
    """Half-width of the unensonified strip under the vehicle [m]; 0 = not modelled. A target
    with ``|across-track| < nadir_gap_m`` is not seen from that line. With a gap, 0 % overlap
    leaves strips unseen; ``planning.lawnmower.coverage_fraction`` measures how much."""
    line_placement: LinePlacement = LinePlacement.INSET
    """Where the outer lines sit (see ``LinePlacement``). Lines run north-south; the survey
    starts at the north-west end of the first line heading south."""
    lawnmower_turn_radius_m: float = 15.0
    """Minimum turning radius of the Dubins turns between survey lines [m]."""
    waypoint_spacing_m: float | None = None
    """Contact rule. None: a target becomes a contact where the vehicle is abeam of it on the
    first line whose swath holds it. A value [m]: lines carry waypoints this far apart (and one
    at each end), and a target in a line's swath becomes a contact at the waypoint nearest to it
    along-track (within half a spacing), as in the authors' code."""

    # Reacquisition (OID legs)
    view_count: int = 6
    """K: OID legs per target, at headings ``oid_heading0_rad + 2 pi k / K``."""
    oid_pass_length_m: float = 75.0
    """L: length of one straight OID pass [m]."""
    oid_radius_m: float = 12.0
    """R: ground distance from a pass's closest point to the target [m]."""
    oid_heading0_rad: float = 0.0
    """Heading of ring leg k = 0 [rad, CCW from east]. The ring is fixed in the world; view
    slots count from the leg flown first (the closest), so slot s is ring leg (c + s) mod K."""
    oid_target_side: Side = Side.PORT
    """Side of the pass on which the target lies."""
    reacquisition_turn_radius_m: float = 15.0
    """Minimum turning radius of the Dubins transits to, between and back from OID legs [m]."""
    closest_leg_metric: LegMetric = LegMetric.DUBINS
    """How the closest OID leg (the first one flown) is chosen from the contact pose."""

    # Vehicle
    speed_mps: float = 2.0
    """Horizontal speed along every path [m/s]."""
    survey_altitude_m: float = 10.0
    """Height from bottom (HFB) while surveying [m]."""
    reacquisition_altitude_m: float = 3.0
    """Height from bottom while flying OID legs [m]."""
    vertical_speed_mps: float | None = None
    """Speed of the dives between the two heights [m/s]; None = dives not modelled (no time).
    A dive's time is added to the horizontal travel time (not overlapped with it)."""

    def __post_init__(self) -> None:
        # Enums may arrive as strings (from a CLI or a JSON result): coerce them once, here.
        for name, kind in (
            ("line_placement", LinePlacement),
            ("oid_target_side", Side),
            ("closest_leg_metric", LegMetric),
        ):
            object.__setattr__(self, name, _coerce_enum(name, getattr(self, name), kind))

        for name in (
            "region_width_m",
            "region_height_m",
            "sensor_range_m",
            "lawnmower_turn_radius_m",
            "oid_pass_length_m",
            "oid_radius_m",
            "reacquisition_turn_radius_m",
            "speed_mps",
        ):
            _require_positive(name, getattr(self, name))
        for name in ("line_spacing_m", "waypoint_spacing_m", "vertical_speed_mps"):
            if getattr(self, name) is not None:
                _require_positive(name, getattr(self, name))
        for name in ("nadir_gap_m", "survey_altitude_m", "reacquisition_altitude_m"):
            _require_non_negative(name, getattr(self, name))
        for name in ("target_count", "view_count"):
            _require_count(name, getattr(self, name))
        _require_finite("oid_heading0_rad", self.oid_heading0_rad)

        if not 0.0 <= self.overlap_fraction < 1.0:
            raise ConfigError(
                f"overlap_fraction must be in [0, 1) (got {self.overlap_fraction})"
            )
        if self.nadir_gap_m >= self.sensor_range_m:
            raise ConfigError(
                f"nadir_gap_m must be < sensor_range_m = {self.sensor_range_m} "
                f"(got {self.nadir_gap_m})"
            )
        widest_m = 2.0 * self.sensor_range_m * (1.0 - self.overlap_fraction)
        if self.line_spacing_m is not None and self.line_spacing_m > widest_m * (1 + 1e-12):
            raise ConfigError(
                f"line_spacing_m = {self.line_spacing_m} leaves gaps between swaths: use at most "
                f"2 * sensor_range_m * (1 - overlap_fraction) = {widest_m:g} m"
            )

    # Presets
    @classmethod
    def paper(cls) -> SurveyConfig:
        """The paper's text (Sec. IV): 1.2 km square, N = 16, spacing 100 m, range 50 m,
        turning radius 15 m, 2.0 m/s, K = 6, L = 75 m, R = 12 m."""
        return cls()

    @classmethod
    def authors_code(cls) -> SurveyConfig:
        """As the authors' published code ran: spacing 60 m, range 30 m, lines on the edges,
        turning radius 4 m (lawnmower) and 10 m (reacquisition), waypoint contacts every 50 m,
        closest leg by Euclidean distance to its entry."""
        return cls(
            line_spacing_m=60.0,
            sensor_range_m=30.0,
            line_placement=LinePlacement.EDGES,
            lawnmower_turn_radius_m=4.0,
            reacquisition_turn_radius_m=10.0,
            waypoint_spacing_m=50.0,
            closest_leg_metric=LegMetric.EUCLIDEAN,
        )

    @classmethod
    def from_preset(cls, name: str, **overrides: Any) -> SurveyConfig:
        """Builds a preset by name (see ``PRESETS``) with some fields replaced.

        Args:
            name: ``"paper"`` or ``"authors-code"``.
            **overrides: field values replacing the preset's; None values are ignored.

        Raises:
            ConfigError: unknown preset or field, or an invalid value.
        """
        if name not in PRESETS:
            raise ConfigError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}")
        config = PRESETS[name]()
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ConfigError(f"unknown SurveyConfig field {unknown[0]!r}")
        given = {key: value for key, value in overrides.items() if value is not None}
        return dataclasses.replace(config, **given) if given else config

    # Derived values
    @property
    def resolved_line_spacing_m(self) -> float:
        """Line spacing actually flown [m]: ``line_spacing_m`` or the overlap-derived value."""
        if self.line_spacing_m is not None:
            return float(self.line_spacing_m)
        return 2.0 * self.sensor_range_m * (1.0 - self.overlap_fraction)

    @property
    def dive_depth_m(self) -> float:
        """Vertical distance between the survey and reacquisition heights [m]."""
        return abs(self.survey_altitude_m - self.reacquisition_altitude_m)

    @property
    def dive_time_s(self) -> float:
        """Time of one dive (or climb) between the two heights [s]; 0 when not modelled."""
        if self.vertical_speed_mps is None:
            return 0.0
        return self.dive_depth_m / self.vertical_speed_mps

    @property
    def region_area_km2(self) -> float:
        """H * W [km^2]."""
        return self.region_width_m * self.region_height_m / 1e6

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready field values (enums as their strings), plus the resolved spacing [m]."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        values = {k: (str(v) if isinstance(v, enum.Enum) else v) for k, v in values.items()}
        values["resolved_line_spacing_m"] = self.resolved_line_spacing_m
        return values


PRESETS: dict[str, Callable[[], SurveyConfig]] = {
    "paper": SurveyConfig.paper,
    "authors-code": SurveyConfig.authors_code,
}
"""Preset name -> factory. ``paper`` is the default everywhere."""


def describe_presets() -> str:
    """Every field of every preset, one row per field, presets side by side.

    Returns:
        A plain-text table; rows whose values differ are marked with ``*``.
    """
    configs = {name: factory().to_dict() for name, factory in PRESETS.items()}
    names = list(configs)
    rows = [("field", *names)]
    for key in configs[names[0]]:
        values = [repr(configs[name][key]) for name in names]
        marker = " *" if len(set(values)) > 1 else ""
        rows.append((key + marker, *values))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in rows)


def _coerce_enum(name: str, value: Any, kind: type[enum.StrEnum]) -> enum.StrEnum:
    try:
        return kind(value)
    except ValueError:
        choices = ", ".join(member.value for member in kind)
        raise ConfigError(f"{name} must be one of {choices} (got {value!r})") from None


def _require_finite(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number (got {value!r})")


def _require_positive(name: str, value: Any) -> None:
    _require_finite(name, value)
    if value <= 0:
        raise ConfigError(f"{name} must be > 0 (got {value})")


def _require_non_negative(name: str, value: Any) -> None:
    _require_finite(name, value)
    if value < 0:
        raise ConfigError(f"{name} must be >= 0 (got {value})")


def _require_count(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{name} must be an integer >= 1 (got {value!r})")
