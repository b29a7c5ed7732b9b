"""The view-selection environment as the Gymnasium ecosystem expects it (``learn.rl.env``): a registered
time limit, integer actions only, an action mask in ``info``, ``rgb_array`` rendering of the views
taken, ``gymnasium.make_vec`` and the package's ``gymnasium.envs`` entry point."""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from learn.rl.env import ENV_ID, MAX_EPISODE_STEPS, OPEN_RGB, TAKEN_RGB, ViewSelectionEnv, slot_centre_px
from sonarsim.core.errors import ConfigError
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)
from test_learn_env import K, STOP, SlotStub, random_table, slot_table

REPO = Path(__file__).resolve().parents[1]


def make(**kwargs):
    """The registered environment on one-hot slot features with the slot-3 stub."""
    return gym.make(ENV_ID, data=slot_table(4), classifier=SlotStub(3), **kwargs)


def test_registered_time_limit_truncates_revisits():
    """1,000 revisits of slot 0 do not run for ever: the spec's time limit truncates the episode at
    MAX_EPISODE_STEPS (before the fix: max_episode_steps None, never terminated nor truncated)."""
    assert gym.spec(ENV_ID).max_episode_steps == MAX_EPISODE_STEPS
    env = make()
    env.reset(seed=0)
    for step in range(1, 1001):
        _, reward, terminated, truncated, info = env.step(0)
        assert reward == -1.0 and not terminated
        if truncated:
            break
    assert truncated and step == MAX_EPISODE_STEPS
    assert MAX_EPISODE_STEPS >= 2 * (K + 1)  # an episode without revisits is never cut


@pytest.mark.parametrize("action", [2.5, "1", 1.0, True, np.float32(2.0), None, [1]],
                         ids=["float", "str", "integral-float", "bool", "numpy-float", "none", "list"])
def test_non_integer_actions_are_refused(action):
    """step(2.5), step('1') and every other non-integer are refused and change nothing (before
    the fix: int(action) accepted 2.5 as slot 2 and '1' as slot 1)."""
    env = ViewSelectionEnv(slot_table(), SlotStub())
    env.reset(seed=0, options={"target": 0, "rotation": 0})
    before = env.action_mask()
    with pytest.raises(ConfigError, match="integer"):
        env.step(action)
    np.testing.assert_array_equal(env.action_mask(), before)


@pytest.mark.parametrize("action", [1, np.int64(1), np.int32(1), np.uint8(1)], ids=["int", "int64", "int32", "uint8"])
def test_integer_actions_are_accepted(action):
    """Python ints and numpy integer scalars (what vector environments pass) capture the slot."""
    env = ViewSelectionEnv(slot_table(), SlotStub())
    env.reset(seed=0, options={"target": 0, "rotation": 0})
    _, reward, terminated, truncated, info = env.step(action)
    assert (reward, terminated, truncated) == (0.0, False, False)
    assert list(info["action_mask"]) == [0, 0, 1, 1, 1, 1, 1]


def test_action_mask_follows_the_captured_slots():
    """info['action_mask'] is int8 [K + 1]: 1 for each slot not captured and STOP, after reset and
    every step; a revisit leaves it unchanged; all 0 once the episode has ended."""
    env = ViewSelectionEnv(slot_table(), SlotStub())
    _, info = env.reset(seed=0, options={"target": 0, "rotation": 0})
    assert info["action_mask"].dtype == np.int8 and info["action_mask"].shape == (K + 1,)
    assert list(info["action_mask"]) == [0, 1, 1, 1, 1, 1, 1]
    for action, expected in ((3, [0, 1, 1, 0, 1, 1, 1]), (3, [0, 1, 1, 0, 1, 1, 1]), (5, [0, 1, 1, 0, 1, 0, 1])):
        *_, info = env.step(action)
        assert list(info["action_mask"]) == expected
    *_, terminated, _, info = env.step(STOP)
    assert terminated and not info["action_mask"].any()


def test_action_mask_allows_exactly_the_actions_that_change_the_state():
    """On random episodes, every masked action is a revisit (state unchanged, -1) and every allowed
    one changes the observation or ends the episode."""
    env = ViewSelectionEnv(random_table(6), SlotStub())
    rng = np.random.default_rng(0)
    for episode in range(6):
        obs, info = env.reset(seed=episode)
        done = False
        while not done:
            action = int(rng.integers(K + 1))
            allowed = bool(info["action_mask"][action])
            new_obs, reward, done, _, info = env.step(action)
            changed = done or not np.array_equal(new_obs["slots"], obs["slots"])
            assert changed == allowed, (action, obs["slots"])
            if not allowed:
                assert reward == -1.0
            obs = new_obs


def test_check_env_passes_with_rendering():
    """gymnasium's env checker passes, without its warnings, with render_mode='rgb_array'."""
    env = make(render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert not [w for w in caught if "gymnasium" in str(w.filename)], [str(w.message) for w in caught]


def test_rgb_array_shows_the_views_taken():
    """render() is uint8 [H, W, 3]; the discs of the slots captured are TAKEN_RGB, the others
    OPEN_RGB, and capturing a slot turns its disc (only its disc) to TAKEN_RGB."""
    env = make(render_mode="rgb_array")
    env.reset(seed=0, options={"target": 0, "rotation": 0})
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3 and first.shape[0] == first.shape[1]

    def colour(image, slot):
        row, col = slot_centre_px(slot, K, image.shape[0])
        return tuple(int(v) for v in image[int(row), int(col)])

    assert colour(first, 0) == TAKEN_RGB and all(colour(first, s) == OPEN_RGB for s in range(1, K))
    env.step(4)
    second = env.render()
    assert colour(second, 4) == TAKEN_RGB
    assert [colour(second, s) == TAKEN_RGB for s in range(K)] == [s in (0, 4) for s in range(K)]
    plain = ViewSelectionEnv(slot_table(), SlotStub())
    plain.reset(seed=0)
    assert plain.render() is None  # no render mode: nothing drawn
    with pytest.raises(ConfigError, match="render_mode"):
        ViewSelectionEnv(slot_table(), SlotStub(), render_mode="human")


def test_make_vec_matches_single_environments():
    """gymnasium.make_vec steps N environments at once and matches N single environments seeded
    seed, seed + 1, ...: same episodes, observations, rewards, ends and action masks."""
    count, seed = 3, 7
    data = random_table(8)
    vec = gym.make_vec(ENV_ID, num_envs=count, vectorization_mode="sync", data=data, classifier=SlotStub(3))
    singles = [gym.make(ENV_ID, data=data, classifier=SlotStub(3)) for _ in range(count)]
    obs, infos = vec.reset(seed=seed)
    for index, env in enumerate(singles):
        single_obs, single_info = env.reset(seed=seed + index)
        np.testing.assert_array_equal(obs["features"][index], single_obs["features"])
        assert (infos["target"][index], infos["rotation"][index]) == (single_info["target"], single_info["rotation"])
    assert len({(t, r) for t, r in zip(infos["target"], infos["rotation"])}) > 1  # the seeds differ
    for actions in ([1, 2, 3], [1, 4, 4], [STOP, 5, STOP]):  # revisits, then two of the three stop
        obs, rewards, terminated, truncated, infos = vec.step(np.array(actions))
        for index, env in enumerate(singles):
            single_obs, reward, single_terminated, single_truncated, single_info = env.step(actions[index])
            for key in ("features", "angles_rad", "slots", "visited"):
                np.testing.assert_array_equal(obs[key][index], single_obs[key])
            assert (rewards[index], terminated[index], truncated[index]) == (reward, single_terminated, single_truncated)
            np.testing.assert_array_equal(infos["action_mask"][index], single_info["action_mask"])
    assert list(terminated) == [True, False, True]
    vec.close()


def _fresh_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180, cwd=REPO)


def test_entry_point_registers_without_importing_learn():
    """The installed package's ``gymnasium.envs`` entry point (pyproject.toml) names a function that,
    called the way a plugin loader does in a fresh interpreter that never imported learn, registers
    the environment with its time limit; ``gymnasium.make('learn:learn/ViewSelection-v0')`` (the
    Gymnasium 1.x way to name a module to import) makes it too."""
    code = ("import sys, importlib.metadata as m, gymnasium; "
            "assert 'learn' not in sys.modules; "
            "eps = [e for e in m.entry_points(group='gymnasium.envs') if e.value.startswith('learn.')]; "
            "assert eps, 'no gymnasium.envs entry point: pip install -e .'; "
            "eps[0].load()(); "
            f"assert gymnasium.spec('{ENV_ID}').max_episode_steps == {MAX_EPISODE_STEPS}; "
            "assert 'learn.rl.env' not in sys.modules; "
            f"env = gymnasium.make('learn:{ENV_ID}'); env.reset(seed=0); print(type(env.unwrapped).__name__)")
    result = _fresh_python(code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ViewSelectionEnv"
