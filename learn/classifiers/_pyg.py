"""The one home of PyTorch Geometric in ``learn``: the graph layers and pools the models use.

Every learn module that needs a graph convolution, a graph readout or a dense batch imports it
from here, so that torch_geometric is imported in one place and a missing or broken install gives
one clear :class:`learn.core.errors.LearnError` (printed by the CLIs as one ``error:`` line).
Importing this module imports torch and torch_geometric.
"""

from __future__ import annotations

from learn.core.errors import LearnError

INSTALL_HINT = 'pip install "torch-geometric>=2.5"'
"""How to install the dependency (a core dependency of the project, see ``pyproject.toml``)."""

try:
    from torch_geometric.nn import GCNConv, global_add_pool, global_max_pool, global_mean_pool
    from torch_geometric.utils import to_dense_batch
except ImportError as error:
    raise LearnError(f"the graph models need torch_geometric, which could not be imported ({error}); "
                     f"install it with {INSTALL_HINT}") from None

__all__ = ["GCNConv", "global_add_pool", "global_max_pool", "global_mean_pool", "to_dense_batch"]
