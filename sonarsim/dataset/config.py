"""The dataset's identity: ``DatasetConfig`` (everything that defines a store's bytes) and its limits.

Imports no Warp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sonarsim.physics.config import Materials, SonarConfig
from sonarsim.core.errors import ConfigError
from sonarsim.world.scene import DEFAULT_DIFFICULTY, DIFFICULTIES, SceneRanges
from sonarsim.core.storable import float16_refusal
from sonarsim.world.targets import CLASS_NAMES
from sonarsim.world.terrain import TERRAIN_KINDS

FORMAT = "sonarsim-dataset/2"
"""Layout and randomness scheme of the store; a store of another format is never resumed or read.
Format 2: completion records bind each target's index and the store's config (``integrity``)."""
DEFAULT_CLASS_WEIGHTS = (0.125, 0.125, 0.125, 0.125, 0.5)
"""Class balance of the paper's data: about half rocks, the four man-made classes alike."""
SPLIT_NAMES = ("train", "val", "test")
SPLIT_PERCENT = (70, 10, 20)
MAX_VIEW_COUNT = 12
IMAGE_DTYPES = ("float16", "float32")
DEFAULT_BATCH_TARGETS = {"cuda": 256, "cpu": 16}
"""Targets per launch: ~1500 views on a GPU; on the CPU a launch runs on one core whatever its
size, so smaller batches only make the progress bar move more often."""


@dataclass(frozen=True)
class DatasetConfig:
    """Everything that defines a store's bytes (its identity). Defaults: the paper's 8000 x 6."""

    target_count: int = 8000
    """Targets N (one scene each)."""
    view_count: int = 6
    """Views K per target, 360/K deg apart (1..12)."""
    seed: int = 0
    """Dataset seed in [0, 2^32): every scene, heading, speckle and the split derive from it."""
    class_weights: tuple[float, ...] = DEFAULT_CLASS_WEIGHTS
    """Relative frequency of cylinder, cone, block, pyramid, rock (normalised to sum 1)."""
    dtype: str = "float16"
    """Storage type of ``images``: 'float16' (half the size) or 'float32'."""
    terrain: str = "perlin"
    """Seabed relief of every scene: 'perlin' or 'flat'."""
    sonar: SonarConfig = field(default_factory=lambda: DIFFICULTIES[DEFAULT_DIFFICULTY].sonar_config())
    """Sonar, pass and image settings; default: the default preset's sonar model (legacy for the
    calibrated preset, ``SonarConfig.physical()`` for the physical one), so that the default config
    is one preset whole."""
    scene: SceneRanges = field(default_factory=lambda: DIFFICULTIES[DEFAULT_DIFFICULTY].scene)
    """Randomisation ranges of the scenes and views (the difficulty knobs); default: the default
    preset's (``scene.DEFAULT_DIFFICULTY`` in ``scene.DIFFICULTIES``)."""

    def __post_init__(self) -> None:
        def is_int(value) -> bool:
            return isinstance(value, (int, np.integer)) and not isinstance(value, bool)

        if not (is_int(self.target_count) and self.target_count >= 1):
            raise ConfigError(f"target_count must be an integer >= 1 (got {self.target_count!r})", fields=("target_count",))
        if not (is_int(self.view_count) and 1 <= self.view_count <= MAX_VIEW_COUNT):
            raise ConfigError(f"view_count must be an integer in 1..{MAX_VIEW_COUNT} (got {self.view_count!r})",
                              fields=("view_count",))
        if not (is_int(self.seed) and 0 <= self.seed < 2**32):
            raise ConfigError(f"seed must be an integer in [0, 2^32) (got {self.seed!r})", fields=("seed",))
        weights = tuple(float(w) for w in self.class_weights)
        if (
            len(weights) != len(CLASS_NAMES)
            or not all(math.isfinite(w) and w >= 0 for w in weights)
            or sum(weights) <= 0
        ):
            raise ConfigError(
                f"class_weights takes {len(CLASS_NAMES)} numbers >= 0 ({' '.join(CLASS_NAMES)}) "
                f"with a positive sum (got {' '.join(str(w) for w in self.class_weights)})", fields=("class_weights",)
            )
        total = sum(weights)
        # Normalise once: weights that already sum to 1 (as stored) are kept as they are, so a
        # config read back from a store is exactly the one that made it.
        if abs(total - 1.0) > 1e-12:
            weights = tuple(w / total for w in weights)
        object.__setattr__(self, "class_weights", weights)
        object.__setattr__(self, "target_count", int(self.target_count))
        object.__setattr__(self, "view_count", int(self.view_count))
        object.__setattr__(self, "seed", int(self.seed))
        if self.dtype not in IMAGE_DTYPES:
            raise ConfigError(f"dtype must be one of {', '.join(IMAGE_DTYPES)} (got {self.dtype!r})", fields=("dtype",))
        if self.terrain not in TERRAIN_KINDS:
            raise ConfigError(f"terrain must be one of {', '.join(TERRAIN_KINDS)} (got {self.terrain!r})", fields=("terrain",))
        if not isinstance(self.sonar, SonarConfig):
            raise ConfigError(f"sonar must be a SonarConfig (got {type(self.sonar).__name__})")
        if not isinstance(self.scene, SceneRanges):
            raise ConfigError(f"scene must be a SceneRanges (got {type(self.scene).__name__})")
        why = float16_refusal(self.sonar, self.scene.view_noise_level) if self.dtype == "float16" else None
        if why:
            raise ConfigError(f"dtype float16 cannot hold these images: {why}; use dtype float32 or a "
                              "setting a sonar can have", fields=("dtype",))

    def to_dict(self) -> dict:
        """Plain-JSON view (the store's ``attrs["config"]``)."""
        return {
            "target_count": self.target_count,
            "view_count": self.view_count,
            "seed": self.seed,
            "class_weights": list(self.class_weights),
            "dtype": self.dtype,
            "terrain": self.terrain,
            "sonar": self.sonar.to_dict(),
            "scene": self.scene.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "DatasetConfig":
        """Inverse of ``to_dict``. Raises ConfigError on unknown or missing keys.

        A config without ``scene`` (stores made before the ranges were settings) has the easy
        ranges (``SceneRanges()``), which is what made it; a ``scene`` without a later knob has
        that knob's ``SceneRanges`` default, which is what the earlier code did.
        """
        try:
            sonar = dict(data["sonar"])
            materials = Materials(**sonar.pop("materials"))
            fields = {k: v for k, v in data.items() if k not in ("sonar", "scene")}
            fields["class_weights"] = tuple(fields["class_weights"])
            scene = SceneRanges.from_dict(data["scene"]) if "scene" in data else SceneRanges()
            return cls(**fields, sonar=SonarConfig(**sonar, materials=materials), scene=scene)
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"not a dataset config ({type(exc).__name__}: {exc})") from None

    @property
    def image_shape(self) -> tuple[int, int]:
        """(H, W) of a view [px]."""
        return (self.sonar.image_size, self.sonar.image_size)


