"""Package discovery for pyproject.toml: the code packages, and ``assets/`` shipped as the data
package ``sonarsim_assets`` (pyproject's own package finder cannot map a folder to another name).
Its subfolders (classifiers/, features/, policies/) are listed as its data subpackages; sonarsim ships
its published JSON schemas (``sonarsim/schemas``) and the unit target templates
(``sonarsim/world/target_templates.npz``)."""

from setuptools import find_namespace_packages, find_packages, setup

ASSETS = "sonarsim_assets"
data_folders = [f"{ASSETS}.{name}" for name in find_namespace_packages(where="assets", exclude=["*__pycache__*"])]

setup(
    packages=[*find_packages(include=["sonarsim*", "learn*", "planning*"]), "sonarsim.schemas", ASSETS, *data_folders],
    package_dir={ASSETS: "assets"},
    package_data={
        "sonarsim": ["py.typed"], "sonarsim.schemas": ["*.json"], "sonarsim.world": ["*.npz"], "learn": ["py.typed"], "planning": ["py.typed"],
        ASSETS: ["*.md", "*.png", "*.json"], **{folder: ["*"] for folder in data_folders},
    },
)
