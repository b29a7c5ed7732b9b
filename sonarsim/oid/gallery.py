"""Contact sheet of the five classes at six OID angles, rendered in one batch."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sonarsim.core.atomic import atomic_write_bytes
from sonarsim.physics.config import SonarConfig
from sonarsim.oid.palette import display_level, gold_lut
from sonarsim.world.scene import SceneRanges, sample_scene
from sonarsim.world.targets import CLASS_NAMES
from sonarsim.oid.view import render_views

GALLERY_THETAS_DEG = (0, 60, 120, 180, 240, 300)


def _row_display(image: np.ndarray, palette: str) -> np.ndarray:
    """uint8 display of a row of views on one scale: a high percentile (glints keep some headroom)
    and a gamma of 0.4 (seabed still visible)."""
    level = (display_level(image, percentile=99.9, gamma=0.4) * 255).round().astype(np.uint8)
    return level if palette == "gray" else gold_lut()[level]


def render_gallery(out: Path, *, config: SonarConfig, seed: int = 0, device=None, palette: str = "gold", scale: int = 2,
                   ranges: SceneRanges = SceneRanges()) -> Path:
    """Render every class at six headings and write a labelled PNG grid (rows classes, columns theta).

    Each row's label names the class, and under the physical model its material and seabed type. A row
    shares one display scale, so brightness compares across its headings.
    """
    import cv2

    rng = np.random.default_rng(seed)
    scenes = [sample_scene(rng, name, materials=config.materials, ranges=ranges) for name in CLASS_NAMES]
    views = [(s, float(t), seed * 1000 + 10 * s + k) for s in range(len(scenes)) for k, t in enumerate(GALLERY_THETAS_DEG)]
    rendered = render_views(scenes, views, config=config, device=device)
    size = config.image_size * scale
    pad, label_w, header_h = 4, 90, 22
    rows, cols = len(CLASS_NAMES), len(GALLERY_THETAS_DEG)
    sheet = np.full((header_h + rows * (size + pad), label_w + cols * (size + pad), 3), 255, np.uint8)
    for c, theta in enumerate(GALLERY_THETAS_DEG):
        x = label_w + c * (size + pad)
        cv2.putText(sheet, f"theta {theta}", (x + 4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for r, name in enumerate(CLASS_NAMES):
        y = header_h + r * (size + pad)
        cv2.putText(sheet, name, (4, y + size // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        for line, text in enumerate((scenes[r].target_material, scenes[r].terrain.seabed_type.replace("_", " "))):
            cv2.putText(sheet, text, (4, y + size // 2 + 16 * (line + 1)), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (60, 60, 60), 1, cv2.LINE_AA)
        # one display scale per row (the six views side by side), so that a glint's rise and fall
        # with the heading shows
        row = _row_display(np.concatenate([rendered[r * cols + c].image for c in range(cols)], axis=1), palette)
        for c in range(cols):
            tile = row[:, c * config.image_size : (c + 1) * config.image_size]
            if tile.ndim == 2:
                tile = np.repeat(tile[..., None], 3, axis=2)
            tile = cv2.resize(tile, (size, size), interpolation=cv2.INTER_NEAREST)
            x = label_w + c * (size + pad)
            sheet[y : y + size, x : x + size] = tile
    ok, encoded = cv2.imencode(".png", sheet[..., ::-1])
    atomic_write_bytes(out, encoded.tobytes())
    return out
