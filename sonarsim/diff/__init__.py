"""Differentiable side scan rendering: gradients of a view with respect to the scene.

What lives here: a forward model of the physical model's intensity image (before speckle, or
times a fixed speckle field) written as Warp kernels recorded on a ``wp.Tape``
(``forward``, its kernels in ``_kernels``, the only module of the project compiled with
adjoints), and two uses built on it: bathymetry from side scan (``bathymetry``) and target pose
and size refinement (``pose``), with what they share (``fitting``: Adam, the misfit, resumable
partial records), their runs that write results (``runs``) and their command line (``cli``,
``python -m sonarsim.diff``).

What it may import: ``sonarsim``'s configs, materials, targets, terrain, errors, provenance and
atomic writes, the ``@wp.func`` helpers of the renderer's kernels (the backscatter per area, the
beam pattern), so that one formula serves both paths, and the ordinary renderer itself (only to
render observed views). The ordinary renderer imports nothing from here.
"""

from sonarsim.diff.forward import DiffConfig, DiffRenderer, DiffScene, SceneParams, flat_heights, scene_params

__all__ = ["DiffConfig", "DiffRenderer", "DiffScene", "SceneParams", "flat_heights", "scene_params"]
