"""Write the unit target templates that sonarsim ships (sonarsim/world/target_templates.npz), as
trimesh makes them (``sonarsim.world.targets.trimesh_template``); run after changing a template.

    python scripts/make_target_templates.py
"""

from __future__ import annotations

import io

import numpy as np

from sonarsim.core.atomic import atomic_write_bytes
from sonarsim.world.targets import CLASS_NAMES, TEMPLATES_FILE, trimesh_template


def main() -> int:
    arrays = {}
    for name in CLASS_NAMES:
        arrays[f"{name}_points"], arrays[f"{name}_faces"] = trimesh_template(name)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    atomic_write_bytes(TEMPLATES_FILE, buffer.getvalue())
    print(f"wrote {TEMPLATES_FILE} ({len(buffer.getvalue())} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
