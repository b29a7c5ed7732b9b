"""Contact sheet of the five classes at six OID angles, rendered in one batch."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_write_bytes
from .config import SonarConfig
from .palette import to_display
from .scene import sample_scene
from .targets import CLASS_NAMES
from .view import render_views

GALLERY_THETAS_DEG = (0, 60, 120, 180, 240, 300)


def render_gallery(out: Path, *, config: SonarConfig, seed: int = 0, device=None, palette: str = "gold", scale: int = 2) -> Path:
    """Render every class at six headings and write a labelled PNG grid (rows classes, columns theta)."""
    import cv2

    rng = np.random.default_rng(seed)
    scenes = [sample_scene(rng, name, materials=config.materials) for name in CLASS_NAMES]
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
        for c in range(cols):
            tile = to_display(rendered[r * cols + c].image, palette=palette)
            if tile.ndim == 2:
                tile = np.repeat(tile[..., None], 3, axis=2)
            tile = cv2.resize(tile, (size, size), interpolation=cv2.INTER_NEAREST)
            x = label_w + c * (size + pad)
            sheet[y : y + size, x : x + size] = tile
    ok, encoded = cv2.imencode(".png", sheet[..., ::-1])
    atomic_write_bytes(out, encoded.tobytes())
    return out
