"""sonarsim: a GPU ray-traced side scan sonar simulator on NVIDIA Warp.

Public API (the one import path users need)::

    from sonarsim import SonarConfig, SideScanRenderer, sample_scene, render_views
    from sonarsim import SwathConfig, SurveySpec, SurveyLine, render_survey, write_xtf   # survey lines
    from sonarsim import Scenario, SENSOR_PRESETS, render_oid_views                     # scenario files

Owns: scene building, the Warp kernels, views, dataset stores and their verification, and the
project's shared plumbing that imports neither Warp nor torch (``sonarsim.core.errors`` the error root,
``sonarsim.core.atomic`` atomic file output and outputs published together, ``sonarsim.core.interrupt`` Ctrl-C
in the CLIs, ``sonarsim.core.provenance`` the provenance record). Must not
import ``learn`` or ``planning``.

Symbols are imported on first use, so ``import sonarsim.core.atomic`` or ``sonarsim.core.provenance`` does
not load Warp; ``from sonarsim import SideScanRenderer`` does.
"""

from __future__ import annotations

from sonarsim.core.interrupt import install_if_program as _install_if_program

_install_if_program(__name__)  # Ctrl-C handled before any heavy import (sonarsim.core.interrupt)

import importlib
from typing import Any

__version__ = "0.1.0"

_HOME = {
    "CLASS_NAMES": "world.targets",
    "CLASS_SHAPES": "world.targets",
    "LABEL_NAMES": "oid.view",
    "ConfigError": "core.errors",
    "DatasetConfig": "dataset.config",
    "DatasetError": "core.errors",
    "GeoFrame": "world.geodesy",
    "Materials": "physics.config",
    "RenderedViews": "oid.render",
    "SENSOR_PRESETS": "physics.sensors",
    "Scenario": "world.scenario",
    "ScenarioError": "world.scenario",
    "SceneBatch": "oid.render",
    "SceneRanges": "world.scene",
    "SceneSpec": "world.scene",
    "SideScanRenderer": "oid.render",
    "SonarConfig": "physics.config",
    "SonarSimError": "core.errors",
    "SensorSpec": "physics.sensors",
    "SonarView": "oid.view",
    "SurveyLine": "survey.spec",
    "SurveySpec": "survey.spec",
    "SurveyTarget": "survey.spec",
    "SurveyViewRequest": "survey.views",
    "SwathConfig": "survey.spec",
    "SwathRenderer": "survey.render",
    "VehicleMotion": "survey.spec",
    "Water": "physics.sensors",
    "absorption_db_per_m": "physics.absorption",
    "TargetSpec": "world.targets",
    "TerrainSpec": "world.terrain",
    "default_device": "oid.render",
    "draw_view_noise_levels": "world.scene",
    "generate_dataset": "dataset.generate",
    "render_survey": "survey.store",
    "render_survey_view": "survey.views",
    "render_oid_views": "oid.scenario_render",
    "render_views": "oid.view",
    "sample_scene": "world.scene",
    "sample_target": "world.targets",
    "sample_terrain": "world.terrain",
    "verify_dataset": "dataset.verify",
    "write_xtf": "survey.xtf",
}

__all__ = sorted(_HOME) + ["__version__"]


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module 'sonarsim' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{home}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOME))
