"""Where the shipped files are: the repository's ``assets/`` folder, in a checkout or an install.

A wheel installs ``assets/`` as the data package ``sonarsim_assets`` (``setup.py`` maps the folder),
found through :mod:`importlib.resources`, so an installed copy reads the same files as the
checkout, from any working directory. Imports neither Warp nor torch.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["assets_dir"]

ASSETS_PACKAGE = "sonarsim_assets"
"""Import name of the installed ``assets/`` folder."""


def assets_dir() -> Path:
    """The folder of the shipped classifiers, feature tables, policies and gallery.

    The installed package ``sonarsim_assets`` where there is one (a wheel or an editable install);
    otherwise (a checkout run through ``PYTHONPATH``, not installed) the ``assets/`` folder beside
    this package.
    """
    try:
        root = resources.files(ASSETS_PACKAGE)
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[2] / "assets"
    return Path(str(root))
