"""Package discovery for pyproject.toml: the code packages, and ``assets/`` shipped as the data
package ``sonarsim_assets`` (pyproject's own package finder cannot map a folder to another name)."""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["sonarsim*", "learn*", "planning*"]), "sonarsim_assets"],
    package_dir={"sonarsim_assets": "assets"},
)
