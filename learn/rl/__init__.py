"""learn.rl: which side to scan next, as reinforcement learning (paper, Sec. III-C).

The V-QF MDP (the Gymnasium environment :mod:`learn.rl.env` and its registration, the batched
rollouts :mod:`learn.rl.rollouts`), the V-QF network and greedy action (:mod:`learn.rl.vqf`) and its
checkpoints, experience replay and n-step returns, DQN training (:mod:`learn.rl.dqn`, a batched
group of runs :mod:`learn.rl.dqn_group`, what a run records :mod:`learn.rl.dqn_log`), what one run
trains on (:mod:`learn.rl.run_inputs`) and the check that its data are not the classifier's own
(:mod:`learn.rl.leakage`), choosing a variant on validation, and the view policies
(:mod:`learn.rl.view_policies`, numpy only, which ``planning`` drives; :mod:`learn.rl.policies` and
:mod:`learn.rl.reference_policies` on feature tables). May import :mod:`learn.core`,
:mod:`learn.dataset`, :mod:`learn.classifiers` and ``sonarsim``.
"""

__all__ = [
    "dqn",
    "dqn_group",
    "dqn_log",
    "env",
    "leakage",
    "nstep",
    "policies",
    "policy_checkpoint",
    "reference_policies",
    "registration",
    "replay",
    "rollouts",
    "run_inputs",
    "selection",
    "shipped",
    "view_policies",
    "vqf",
]
