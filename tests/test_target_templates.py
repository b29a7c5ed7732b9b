"""The unit target templates the package ships are trimesh's, array for array, and loading them
does not import trimesh."""

import subprocess
import sys

import numpy as np

from sonarsim.world.targets import CLASS_NAMES, _template, trimesh_template


def test_shipped_templates_are_trimeshs():
    for name in CLASS_NAMES:
        points, faces = _template(name)
        made_points, made_faces = trimesh_template(name)
        assert points.dtype == np.float64 and faces.dtype == np.int32, name
        assert np.array_equal(points, made_points) and np.array_equal(faces, made_faces), name
        # Closed and outward-wound: the divergence theorem gives a positive volume.
        a, b, c = (points[faces[:, i]] for i in range(3))
        assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0 > 0, name


def test_drawing_and_meshing_targets_does_not_import_trimesh():
    code = ("import sys, numpy as np\n"
            "from sonarsim.world.scene import sample_scene\n"
            "from sonarsim.world.targets import CLASS_NAMES, target_mesh\n"
            "rng = np.random.default_rng(0)\n"
            "for name in CLASS_NAMES:\n"
            "    target_mesh(sample_scene(rng, name).target)\n"
            "print('trimesh' in sys.modules, 'scipy' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]
