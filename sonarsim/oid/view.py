"""One OID view: image, labels, axes and metadata; rendering helpers and file output."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sonarsim import __version__
from sonarsim.core.atomic import atomic_write_bytes
from sonarsim.core.atomic import check_output_path as atomic_check_output_path
from sonarsim.physics.config import SonarConfig
from sonarsim.core.errors import ConfigError
from sonarsim.oid.palette import to_display
from sonarsim.oid.render import SideScanRenderer
from sonarsim.world.scene import SceneSpec

LABEL_NAMES = ("seabed", "highlight", "shadow", "no_data")
OUTPUT_SUFFIXES = (".png", ".npz")


@dataclass
class SonarView:
    """A rendered view."""

    image: np.ndarray
    """float32 [rows, cols]: linear intensity; rows along-track (pings), columns range."""
    labels: np.ndarray
    """uint8 [rows, cols]: 0 seabed, 1 target highlight, 2 shadow, 3 no data."""
    range_m: np.ndarray
    """float32 [cols]: slant (or ground) range of each column's centre [m]."""
    along_m: np.ndarray
    """float32 [rows]: along-track position of each row's ping relative to closest approach [m]."""
    meta: dict = field(default_factory=dict)
    """Class, dimensions, pose, theta, seeds, model settings, package version."""

    def save(self, path: str | os.PathLike, *, palette: str = "gray") -> Path:
        """Write a .png (8-bit display image) or .npz (all arrays + JSON meta), atomically."""
        path = Path(path)
        check_output_path(path)
        if path.suffix.lower() == ".png":
            import cv2

            rgb = to_display(self.image, palette=palette)
            ok, encoded = cv2.imencode(".png", rgb[..., ::-1] if rgb.ndim == 3 else rgb)
            if not ok:  # pragma: no cover - cv2 failure
                raise ConfigError(f"could not encode {path} as PNG")
            return atomic_write_bytes(path, encoded.tobytes())
        import io

        buffer = io.BytesIO()
        np.savez_compressed(
            buffer,
            image=self.image,
            labels=self.labels,
            range_m=self.range_m,
            along_m=self.along_m,
            meta=np.array(json.dumps(self.meta)),
        )
        return atomic_write_bytes(path, buffer.getvalue())


def check_output_path(path: Path) -> None:
    """Refuse, before rendering, an output that is not a .png or .npz or whose folder is missing,
    not writable, or that is a folder (:func:`sonarsim.core.atomic.check_output_path`)."""
    if path.suffix.lower() not in OUTPUT_SUFFIXES:
        raise ConfigError(f"output {path} must end in {' or '.join(OUTPUT_SUFFIXES)}")
    atomic_check_output_path(path, create_parents=False, what="--out")


def image_axes(config: SonarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Column ranges and row along-track positions of a view [m], float32 each."""
    u0 = config.bin_window_m[0]
    range_m = u0 + (np.arange(config.image_size) + 0.5) * config.bin_size_m
    along_m = -config.patch_size_m / 2 + (np.arange(config.image_size) + 0.5) * config.pixel_size_m
    return range_m.astype(np.float32), along_m.astype(np.float32)


def render_views(
    scenes: list[SceneSpec],
    views: list[tuple[int, float, int]],
    *,
    config: SonarConfig | None = None,
    device=None,
    renderer: SideScanRenderer | None = None,
) -> list[SonarView]:
    """Render views of scenes through one batched launch.

    Args:
        scenes: scene specs.
        views: (scene index, theta [deg], speckle seed) per view.
        config: sonar settings (ignored when ``renderer`` is given).
        device: Warp device (ignored when ``renderer`` is given).
        renderer: reuse a renderer (and its compiled kernels and buffers).
    """
    renderer = renderer or SideScanRenderer(config, device=device)
    cfg = renderer.config
    for _, theta_deg, _ in views:
        if not (isinstance(theta_deg, (int, float)) and math.isfinite(theta_deg)):
            raise ConfigError(f"theta must be a finite angle in degrees (got {theta_deg!r})")
    batch = renderer.build_scenes(scenes)
    # Reduce theta in degrees, exactly, so that theta + 360 casts bit-identical rays.
    heading_rad = [math.radians(float(t) % 360.0) for _, t, _ in views]
    out = renderer.render(
        batch, scene_index=[v[0] for v in views], heading_rad=heading_rad, seeds=[v[2] for v in views]
    )
    images = out.image.numpy()
    labels = out.labels.numpy()
    range_m, along_m = image_axes(cfg)
    results = []
    for i, (scene_index, theta_deg, seed) in enumerate(views):
        spec = scenes[scene_index]
        meta = {
            "class_name": spec.target.class_name,
            "class_index": spec.target.class_index,
            "theta_deg": float(theta_deg),
            "speckle_seed": int(seed),
            "scene": spec.to_dict(),
            "ground_height_m": float(batch.ground_height_m[scene_index]),
            "sonar": cfg.to_dict(),
            "range_axis": cfg.range_mode,
            "device": str(renderer.device),
            "version": __version__,
        }
        results.append(SonarView(images[i].copy(), labels[i].copy(), range_m, along_m, meta))
    return results
