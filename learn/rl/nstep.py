"""n-step returns for the V-QF DQN (Sutton and Barto, Sec. 7.1; Rainbow, Hessel et al. 2018).

The one-step target ``r_t + gamma max_a Q'(s_{t+1}, a)`` propagates the terminal +-10 back one
step per target-network sync. The n-step target

.. math::
    G_t^{(n)} = \\sum_{i=0}^{m-1} \\gamma^i r_{t+i} + [\\text{not done}]\\, \\gamma^m \\max_a Q'(s_{t+m}, a),
    \\qquad m = \\min(n, T - t)

sums up to n rewards and bootstraps from the state m steps later, or not at all where the episode
ended within those m steps (T: its last step). Episodes last at most K steps, so with n >= K
every target is the Monte Carlo return.

:func:`nstep_targets` is the reference on one trajectory (numpy, for tests and reading);
:class:`NStepAccumulator` does the same for B environments at once on the device, emitting each
transition ``(s_t, a_t, G, s_{t+m}, done, m)`` as soon as its m is known, for the replay buffer
(which stores m, so the loss discounts the bootstrap by gamma^m).
"""

from __future__ import annotations

import numpy as np
import torch

from sonarsim.core.errors import ConfigError
from learn.rl.replay import Transitions

__all__ = ["NStepAccumulator", "nstep_targets"]


def nstep_targets(rewards: np.ndarray, dones: np.ndarray, gamma: float, n: int) -> tuple[np.ndarray, np.ndarray,
                                                                                          np.ndarray]:
    """n-step reward sums of every step of one stream of episodes (reference implementation).

    Args:
        rewards: float [T], reward of step t.
        dones: bool [T], step t ended its episode (the stream must end with a done).
        gamma: discount.
        n: steps summed, >= 1.

    Returns:
        returns: float64 [T], sum_{i<m} gamma^i r_{t+i}.
        steps: int64 [T], m (1..n), the rewards summed.
        done: bool [T], the episode ended within those m steps (no bootstrap).
    """
    rewards, dones = np.asarray(rewards, np.float64), np.asarray(dones, bool)
    count = rewards.size
    returns, steps, done = np.zeros(count), np.zeros(count, np.int64), np.zeros(count, bool)
    for t in range(count):
        for i in range(n):
            if t + i >= count:
                raise ConfigError("the reward stream must end with a finished episode")
            returns[t] += gamma ** i * rewards[t + i]
            steps[t] = i + 1
            if dones[t + i]:
                done[t] = True
                break
    return returns, steps, done


class NStepAccumulator:
    """Pending transitions of B environments, n per environment at most, on one device.

    Call :meth:`push` once per vector step with the state and action *before* the step and the
    :class:`learn.rl.rollouts.VectorStep` it returned; it returns the transitions completed by
    this step. A transition completes when it has summed n rewards or its episode ended.

    Args:
        n: steps summed, >= 1 (1: plain one-step transitions).
        gamma: discount.
    """

    def __init__(self, n: int, gamma: float) -> None:
        if n < 1:
            raise ConfigError(f"n-step must be >= 1 (got {n})")
        self.n, self.gamma = n, gamma
        self._pending: dict[str, torch.Tensor] | None = None
        self._time = 0

    def _allocate(self, target, rotation, slots, probs, action) -> None:
        shape = (self.n, target.shape[0])

        def like(value: torch.Tensor) -> torch.Tensor:
            return torch.zeros(*shape, *value.shape[1:], dtype=value.dtype, device=value.device)

        self._pending = {"target": like(target), "rotation": like(rotation), "slots": like(slots),
                         "probs": like(probs), "action": like(action),
                         "reward": torch.zeros(shape, device=target.device),
                         "steps": torch.zeros(shape, dtype=torch.long, device=target.device),
                         "valid": torch.zeros(shape, dtype=torch.bool, device=target.device)}

    def push(self, target: torch.Tensor, rotation: torch.Tensor, slots: torch.Tensor, probs: torch.Tensor,
             action: torch.Tensor, step) -> Transitions:
        """Add this step's transitions and return those now complete (M rows, M varies per step;
        ``reward`` the n-step sum, ``next_*`` the state ``steps`` steps later, ``done`` whether the
        episode ended within them)."""
        if self._pending is None:
            self._allocate(target, rotation, slots, probs, action)
        pending, row = self._pending, self._time % self.n
        # The row about to be reused was emitted n - 1 steps after it was written, at the latest.
        for name, value in (("target", target), ("rotation", rotation), ("slots", slots), ("probs", probs),
                            ("action", action)):
            pending[name][row] = value
        pending["reward"][row] = 0.0
        pending["steps"][row] = 0
        pending["valid"][row] = True
        valid = pending["valid"]
        discount = self.gamma ** pending["steps"].float()
        pending["reward"] += torch.where(valid, discount * step.reward[None, :], torch.zeros_like(discount))
        pending["steps"] += valid.long()
        complete = valid & ((pending["steps"] >= self.n) | step.done[None, :])
        which, env = torch.nonzero(complete, as_tuple=True)
        batch = Transitions(
            pending["target"][which, env], pending["rotation"][which, env], pending["slots"][which, env],
            pending["probs"][which, env], pending["action"][which, env], pending["reward"][which, env],
            step.next_slots[env], step.next_probs[env], step.done[env], pending["steps"][which, env])
        pending["valid"] &= ~complete
        self._time += 1
        return batch
