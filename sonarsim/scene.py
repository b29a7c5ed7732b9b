"""A scene: one target on one seabed, with its materials. Views of a scene differ only in theta."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .config import Materials
from .errors import ConfigError
from .targets import CLASS_SHAPES, TargetSpec, sample_target
from .terrain import TerrainSpec, sample_terrain

MU_JITTER = (0.5, 1.5)
"""Random factor on each scene's seabed and target backscatter strengths."""


@dataclass(frozen=True)
class SceneSpec:
    """Everything that makes a scene, reproducible from its fields alone."""

    target: TargetSpec
    terrain: TerrainSpec
    mu_target: float
    """Backscatter strength of the target (dimensionless)."""
    mu_seabed: float
    """Mean backscatter strength of the seabed (dimensionless)."""
    texture_seed: int = 0
    """Seed of the seabed reflectivity texture."""

    def __post_init__(self) -> None:
        for name in ("mu_target", "mu_seabed"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be > 0 (got {value!r})")

    def to_dict(self) -> dict:
        """Plain-JSON description (for metadata)."""
        out = dataclasses.asdict(self)
        out["target"]["volume_m3"] = self.target.volume_m3
        return out


def sample_scene(
    rng: np.random.Generator,
    class_name: str,
    *,
    materials: Materials = Materials(),
    terrain_kind: str = "perlin",
    dims_m=None,
    yaw_rad=None,
    jitter_materials: bool = True,
) -> SceneSpec:
    """Draw a random scene of a class: size, pose, burial, terrain and materials.

    Args:
        rng: the only source of randomness.
        class_name: target class.
        materials: nominal backscatter strengths.
        terrain_kind: 'perlin' or 'flat'.
        dims_m: explicit dimensions (else drawn from the class's ranges) [m].
        yaw_rad: explicit yaw (else uniform) [rad].
        jitter_materials: draw mu around the nominal values (off for exact physics checks).
    """
    target = sample_target(rng, class_name, dims_m=dims_m, yaw_rad=yaw_rad)
    terrain = sample_terrain(rng, terrain_kind)
    jitter = rng.uniform(*MU_JITTER, size=2) if jitter_materials else np.ones(2)
    mu_nominal = getattr(materials, CLASS_SHAPES[class_name].material)
    return SceneSpec(
        target=target,
        terrain=terrain,
        mu_target=float(mu_nominal * jitter[0]),
        mu_seabed=float(materials.seabed * jitter[1]),
        texture_seed=int(rng.integers(0, 2**31 - 1)),
    )
