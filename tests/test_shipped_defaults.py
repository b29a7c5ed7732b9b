"""What an installed copy needs: the shipped assets found through importlib.resources, and the
registered Gymnasium environment built from them with no arguments (the wheel itself is built,
installed and run from outside the checkout by ``.ci/wheel``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_assets_dir_is_the_shipped_folder():
    """In a checkout, the assets are the repository's assets/ folder (installed or not)."""
    from sonarsim.core.shipped import assets_dir

    assert assets_dir().resolve() == (ROOT / "assets").resolve()
    assert (assets_dir() / "classifiers" / "gmvatr-avg.pt").is_file()


def test_make_without_arguments_plays_the_shipped_test_split():
    """``gymnasium.make("learn/ViewSelection-v0")`` builds from the shipped GMVATR + AVG table and
    checkpoint: an episode's first observation holds the shipped features of its first view, and
    the classifier's prediction is a probability vector over the 5 classes."""
    import gymnasium

    import learn  # noqa: F401  (registers the environment)
    from learn.classifiers.export_features import load_feature_table
    from sonarsim.core.shipped import assets_dir

    table = load_feature_table(assets_dir() / "features" / "gmvatr-avg.test-features.npz")
    env = gymnasium.make("learn/ViewSelection-v0")
    observation, info = env.reset(seed=0, options={"target": 3, "rotation": 0})
    expected = table["features"][3, 0].astype(np.float32)
    np.testing.assert_array_equal(observation["features"][0], expected)
    assert observation["count"] == 1 and info["label"] == table["classes"][3]
    assert info["probs"].shape == (5,) and info["probs"].sum() == pytest.approx(1.0, abs=1e-5)


def test_make_needs_both_overrides_or_neither():
    """Overriding only the data (or only the classifier) is refused with one line."""
    import gymnasium

    import learn  # noqa: F401
    from sonarsim.core.errors import ConfigError

    with pytest.raises(ConfigError, match="both data and classifier"):
        gymnasium.make("learn/ViewSelection-v0", data={"features": np.zeros((1, 6, 4))})
