"""A scenario's configs, scenes and OID views (its survey lines: ``sonarsim.survey.scenario``).

OID views: every target is the centre of its own scene (one per target, on the scenario's seabed
around its position), seen from each of ``trajectory.oid_headings_deg`` with the physical model
(``SonarConfig.physical``) and the scenario's sensor. A scene holds one target on the terrain grid
of its patch: a neighbour off the grid can only matter by shadowing the patch, and one within a few
metres of it, or on it, does not appear in another target's views. Survey lines: one ``SurveySpec``
with every target on one world seabed (``sonarsim.survey.scenario``), rendered with the swath's physics version
'physical-2': each target's material gives its Lambert mu and its specular lobe (the glint, with
Rician statistics); the survey seabed has no ripples (its relief is the fBm), so the ripples are the
OID views'.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from sonarsim.physics.config import SonarConfig
from sonarsim.core.errors import ConfigError
from sonarsim.oid.palette import to_display
from sonarsim.physics.materials import MATERIALS
from sonarsim.physics.motion import PassMotion
from sonarsim.world.scenario import Scenario
from sonarsim.world.scene import SceneSpec
from sonarsim.world.targets import TargetSpec
from sonarsim.world.terrain import HEIGHTMAP_KIND, SEABED_TYPES, TerrainSpec

SCENARIO_STREAM = 0x5343454E
"""Tag ("SCEN") of the scenario's seed streams."""


def _seed(scenario: Scenario, *key: int) -> int:
    """A 31-bit seed of the scenario's stream tagged by ``key``."""
    sequence = np.random.SeedSequence(int(scenario.seed), spawn_key=(SCENARIO_STREAM, *key))
    return int(sequence.generate_state(1)[0]) & 0x7FFFFFFF


def seabed_material(scenario: Scenario) -> str:
    """The seabed's material: the file's, else its type's (sand for 'flat' and 'heightmap')."""
    seabed = scenario.seabed
    if seabed.material:
        return seabed.material
    return SEABED_TYPES[seabed.type][0] if seabed.type in SEABED_TYPES else "sand"


def terrain_spec(scenario: Scenario, centre_xy_m=(0.0, 0.0), *, seed: int | None = None) -> TerrainSpec:
    """The scenario's seabed as a ``TerrainSpec`` whose scene origin lies at ``centre_xy_m`` (world)."""
    s = scenario.seabed
    seed = _seed(scenario, 0) if seed is None else seed
    if s.type == "flat":
        return TerrainSpec(kind="flat", seed=seed, amplitude_m=0.0)
    if s.type == HEIGHTMAP_KIND:
        return TerrainSpec(kind=HEIGHTMAP_KIND, seed=seed, amplitude_m=0.0, heightmap_file=s.file,
                           heightmap_origin_xy_m=s.origin_xy_m, heightmap_centre_xy_m=tuple(map(float, centre_xy_m)),
                           heightmap_offset_m=s.height_offset_m)
    ripples = s.type == "rippled_sand"
    stones = s.type == "gravel"
    return TerrainSpec(kind="perlin", seed=seed, amplitude_m=s.relief_amplitude_m, wavelength_m=s.relief_wavelength_m,
                       persistence=0.4, seabed_type=s.type,
                       ripple_height_m=s.ripple_height_m if ripples else 0.0, ripple_wavelength_m=s.ripple_wavelength_m,
                       ripple_direction_rad=math.radians(s.ripple_direction_deg), ripple_defects=s.ripple_defects if ripples else 0.0,
                       stone_height_m=s.stone_height_m if stones else 0.0, stone_size_m=s.stone_size_m)


def target_spec(scenario: Scenario, index: int) -> TargetSpec:
    """Target ``index`` as a ``TargetSpec`` (pose in radians)."""
    t = scenario.targets[index]
    return TargetSpec(class_name=t.class_name, dims_m=tuple(t.dims_m), yaw_rad=math.radians(t.yaw_deg),
                      tilt_rad=math.radians(t.pitch_deg), roll_rad=math.radians(t.roll_deg), burial_m=t.burial_m,
                      shape_seed=_seed(scenario, 1, index), mesh_file=t.mesh)


def scene_specs(scenario: Scenario) -> list[SceneSpec]:
    """One scene per target: the target at its scene's origin on the seabed around its position."""
    seabed = MATERIALS[seabed_material(scenario)]
    out = []
    for i, t in enumerate(scenario.targets):
        material = MATERIALS[t.material]
        out.append(SceneSpec(
            target=target_spec(scenario, i),
            terrain=terrain_spec(scenario, t.position_xy_m, seed=_seed(scenario, 0, i)),
            mu_target=material.lambert, mu_seabed=seabed.lambert, texture_seed=_seed(scenario, 2, i),
            target_material=t.material, specular=material.specular, rms_slope=material.rms_slope))
    return out


def sonar_config(scenario: Scenario, **changes) -> SonarConfig:
    """The OID views' config: the physical model, the trajectory's geometry and the sensor's fields."""
    traj = scenario.trajectory
    motion = PassMotion.documented() if traj.pass_motion == "documented" else PassMotion()
    base = SonarConfig.physical(altitude_m=traj.altitude_m, closest_range_m=traj.closest_range_m,
                                patch_size_m=traj.patch_size_m, motion=motion, **changes)
    return scenario.sensor.sonar_config(base, scenario.water)


def oid_views(scenario: Scenario) -> list[tuple[int, float, int]]:
    """(scene index, heading [deg], speckle seed) of every OID view, target-major."""
    return [(i, float(h), _seed(scenario, 3, i, k))
            for i in range(len(scenario.targets)) for k, h in enumerate(scenario.trajectory.oid_headings_deg)]


def render_oid_views(scenario: Scenario, *, device=None, **changes):
    """Render every target's OID views.

    Returns:
        (image float32 [target, view, rows, cols], labels uint8 [target, view, rows, cols],
        meta dict): the views in the order of ``scenario.targets`` and ``oid_headings_deg``.
    """
    from sonarsim.oid.view import render_views

    views = render_views(scene_specs(scenario), oid_views(scenario), config=sonar_config(scenario, **changes), device=device)
    count, per = len(scenario.targets), len(scenario.trajectory.oid_headings_deg)
    image = np.stack([v.image for v in views]).reshape(count, per, *views[0].image.shape)
    labels = np.stack([v.labels for v in views]).reshape(count, per, *views[0].labels.shape)
    meta = {"scenario": scenario.to_dict(), "views": [v.meta for v in views], "range_m": views[0].range_m.tolist(),
            "along_m": views[0].along_m.tolist()}
    return image, labels, meta


def save_oid_views(path, image: np.ndarray, labels: np.ndarray, meta: dict, *, palette: str = "gold") -> Path:
    """Write the views: ``.npz`` (image, labels [target, view, rows, cols], heading_deg [view], JSON
    meta) or ``.png`` (a contact sheet, a row per target, a column per heading), atomically."""
    from sonarsim.core.atomic import atomic_write_bytes

    path = Path(path)
    if path.suffix.lower() == ".png":
        import cv2

        rows = [np.concatenate([to_display(v, palette=palette) for v in target], axis=1) for target in image]
        sheet = np.concatenate(rows, axis=0)
        ok, encoded = cv2.imencode(".png", sheet[..., ::-1] if sheet.ndim == 3 else sheet)
        if not ok:  # pragma: no cover - cv2 failure
            raise ConfigError(f"could not encode {path} as PNG")
        return atomic_write_bytes(path, encoded.tobytes())
    import io

    buffer = io.BytesIO()
    headings = np.array(meta["scenario"]["trajectory"]["oid_headings_deg"], dtype=np.float32)
    np.savez_compressed(buffer, image=image, labels=labels, heading_deg=headings, meta=np.array(json.dumps(meta)))
    return atomic_write_bytes(path, buffer.getvalue())
