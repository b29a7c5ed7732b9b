"""sonarsim: a GPU ray-traced side scan sonar simulator on NVIDIA Warp.

Public API (the one import path users need)::

    from sonarsim import SonarConfig, SideScanRenderer, sample_scene, render_views
"""

__version__ = "0.1.0"

from .config import Materials, SonarConfig
from .dataset import DatasetConfig, generate_dataset
from .errors import ConfigError, DatasetError, SonarSimError
from .render import RenderedViews, SceneBatch, SideScanRenderer, default_device
from .scene import SceneRanges, SceneSpec, draw_view_noise_levels, sample_scene
from .targets import CLASS_NAMES, CLASS_SHAPES, TargetSpec, sample_target
from .terrain import TerrainSpec, sample_terrain
from .verify import verify_dataset
from .view import LABEL_NAMES, SonarView, render_views

__all__ = [
    "CLASS_NAMES",
    "CLASS_SHAPES",
    "LABEL_NAMES",
    "ConfigError",
    "DatasetConfig",
    "DatasetError",
    "Materials",
    "RenderedViews",
    "SceneBatch",
    "SceneRanges",
    "SceneSpec",
    "SideScanRenderer",
    "SonarConfig",
    "SonarSimError",
    "SonarView",
    "TargetSpec",
    "TerrainSpec",
    "__version__",
    "default_device",
    "draw_view_noise_levels",
    "generate_dataset",
    "render_views",
    "sample_scene",
    "sample_target",
    "sample_terrain",
    "verify_dataset",
]
