"""V-QF decisions of a view bank in fixed-size padded forwards (``planning.evaluation.classified``).

A decision made alone (a flight asking for it) and the same decision made beside others
(``ViewBank.decide_due``, the batched live loop's way) must be the same bits: every forward holds
``decision_batch`` states of one view count. Tiny assets as in ``test_planning_evaluate``.
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
import torch

from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)
from test_planning_evaluate import tiny_assets  # noqa: F401  (module fixture)

from learn.rl.vqf import QNetworkConfig, ViewQNetwork
from planning.evaluation.classified import DecisionsPending, ReplayBank
from sonarsim.core.errors import ConfigError

KIND = "gmvatr-avg"


def _states(row_count: int, view_count: int, count: int, seed: int = 0) -> list[tuple[int, int, tuple[int, ...]]]:
    """(table row, first ring index, slots) states: slot 0 then distinct slots, 1..K views each."""
    rng = np.random.default_rng(seed)
    states = []
    for index in range(count):
        size = 1 + index % view_count
        others = rng.permutation(np.arange(1, view_count))[:size - 1]
        states.append((int(rng.integers(row_count)), int(rng.integers(view_count)), (0, *map(int, others))))
    return list(dict.fromkeys(states))


def _bank(assets, network: ViewQNetwork, decision_batch: int) -> tuple[ReplayBank, list]:
    """A replay bank whose V-QF for KIND is a copy of ``network``, recording every forward's real rows
    (features, angles, visited, probs -> Q-values, as bytes)."""
    bank = ReplayBank(assets, decision_batch=decision_batch)
    network = copy.deepcopy(network)
    records = []
    forward = network.forward_padded

    def recording(features, angles_rad, captured, visited, class_probs=None):
        q = forward(features, angles_rad, captured, visited, class_probs)
        for row in range(q.shape[0]):
            if bool(visited[row].any()):  # a real state (slot 0 is always captured); blanks have none
                probs = b"" if class_probs is None else class_probs[row].numpy().tobytes()
                records.append(((features[row].numpy().tobytes(), angles_rad[row].numpy().tobytes(),
                                 visited[row].numpy().tobytes(), probs), q[row].numpy().tobytes()))
        return q

    network.forward_padded = recording
    bank.policies = {KIND: network}
    return bank, records


@pytest.mark.parametrize("class_prob_input", [pytest.param(False, id="views-only"),
                                              pytest.param(True, id="with-class-probs")])
def test_decisions_made_together_are_the_bits_of_decisions_made_alone(tiny_assets, class_prob_input):
    """Every state's V-QF inputs (features, angles, visited, the classifier's probabilities) and
    Q-values are the same bytes whether it was decided alone (one padded forward each) or noted
    as due while collecting and decided with the others (one forward per view count and
    ``decision_batch`` states), and so are the actions; the batched path runs far fewer forwards."""
    from planning.evaluation.assets import load_assets

    assets = load_assets(tiny_assets, classifier_kinds=[KIND], table_kinds=[KIND], policy_kinds=[KIND])
    torch.manual_seed(7)
    reference = assets.policies[KIND]
    network = ViewQNetwork(QNetworkConfig(reference.config.feature_dim, 6, 5, class_prob_input=class_prob_input))
    with torch.no_grad():  # its feature statistics; the layers random
        network.feature_mean.copy_(reference.feature_mean)
        network.feature_scale.copy_(reference.feature_scale)
    network.eval()
    batch = 8
    alone, alone_records = _bank(assets, network, batch)
    states = _states(alone.row_count, alone.view_count, 120)
    actions = [alone.vqf_next(KIND, *state) for state in states]
    assert alone.vqf_forwards == len(states) == alone.decision_counts["vqf"]
    together, together_records = _bank(assets, network, batch)
    together.collecting = True
    for state in states:
        with pytest.raises(DecisionsPending):
            together.vqf_next(KIND, *state)
    together.collecting = False
    assert together.decide_due() == len(states) and together.decide_due() == 0
    sizes = np.bincount([len(slots) for _, _, slots in states])
    assert together.vqf_forwards == sum(math.ceil(n / batch) for n in sizes) < len(states) / 4
    assert [together.vqf_next(KIND, *state) for state in states] == actions
    assert together.vqf_forwards == sum(math.ceil(n / batch) for n in sizes)  # cached: no forward more
    assert len(alone_records) == len(together_records) == len(states)
    assert dict(alone_records) == dict(together_records)
    assert len(set(actions)) > 1  # the states ask for several different actions


def test_decision_batch_must_be_positive(tiny_assets):
    """A bank refuses a decision batch below one, naming the setting."""
    from planning.evaluation.assets import load_assets

    assets = load_assets(tiny_assets, classifier_kinds=[KIND], table_kinds=[KIND], policy_kinds=[KIND])
    with pytest.raises(ConfigError, match="decision_batch"):
        ReplayBank(assets, decision_batch=0)


def test_replayed_tables_do_not_depend_on_deciding_ahead(tiny_assets, monkeypatch):
    """A replayed evaluation (1 seed x 4 surveys, ASR and SR, every row) gives the same summaries and
    per-seed metrics, and the same first survey, whether its V-QF decisions were made ahead of the
    flights, all of a group's together (``decide_ahead``), or one by one as the flights asked; the
    ahead pass runs far fewer V-QF forwards."""
    import dataclasses

    from planning import SurveyConfig
    from planning.evaluation import experiment
    from planning.evaluation.experiment import TablesConfig, run_tables

    forwards = []
    make_bank = experiment.ReplayBank

    def counting_bank(*args, **kwargs):
        bank = make_bank(*args, **kwargs)
        forwards.append(bank)
        return bank

    monkeypatch.setattr(experiment, "ReplayBank", counting_bank)
    survey = dataclasses.replace(SurveyConfig.paper(), target_count=6)
    config = TablesConfig(survey=survey, seeds=(0,), surveys=4, views="replay", strategies=("asr", "sr"),
                          assets_dir=tiny_assets, progress=False)
    ahead = run_tables(config)
    monkeypatch.setattr(experiment, "decide_ahead", lambda *args, **kwargs: 0)
    one_by_one = run_tables(config)
    assert ahead.summary == one_by_one.summary and ahead.per_seed == one_by_one.per_seed
    for part in ("views", "predictions", "classes", "layout_m"):  # the first survey, as the JSON keeps it
        assert json.dumps(ahead.example[part]) == json.dumps(one_by_one.example[part])
    ahead_bank, alone_bank = forwards
    assert ahead_bank.decision_counts["vqf"] == alone_bank.decision_counts["vqf"] == alone_bank.vqf_forwards > 0
    assert ahead_bank.vqf_forwards * 3 < alone_bank.vqf_forwards


def test_imvp_next_view_is_the_argmax_of_each_candidates_expected_likelihood():
    """IMVP's next view (which computes the evidence's joint once per decision) is the lowest uncaptured
    slot with the largest ``expected_classification_likelihood`` (which computes it per slot), over
    random Bayes nets of 6 slots and random evidence; and None once every slot is captured."""
    from learn.classifiers.imvp import IMVPBayesNet, Observation

    rng = np.random.default_rng(4)
    chosen = set()
    for _ in range(40):
        classes, volumes, aspects, shapes, outcomes = 5, 4, 6, 3, 4

        def cpt(*shape):
            table = rng.uniform(0.05, 1.0, size=shape)
            return table / table.sum(axis=-1, keepdims=True)

        net = IMVPBayesNet(class_prior=cpt(classes), volume_given_class=cpt(classes, volumes),
                           shape_cpt=cpt(classes, aspects, shapes), volume_obs_cpt=cpt(volumes, aspects, outcomes),
                           view_count=6)
        slots = rng.permutation(6)[:rng.integers(1, 6)]
        evidence = [Observation(int(s), int(rng.integers(shapes)), int(rng.integers(outcomes))) for s in slots]
        candidates = [k for k in range(6) if k not in set(slots.tolist())]
        scores = [net.expected_classification_likelihood(evidence, k) for k in candidates]
        expected = candidates[int(np.argmax(scores))]
        assert net.next_view(evidence) == expected
        chosen.add(expected)
    assert len(chosen) > 2  # the cases choose several different slots
    everything = [Observation(k, 0, 0) for k in range(6)]
    assert IMVPBayesNet(class_prior=np.ones(2) / 2, volume_given_class=np.ones((2, 2)) / 2,
                        shape_cpt=np.ones((2, 6, 2)) / 2, volume_obs_cpt=np.ones((2, 6, 2)) / 2,
                        view_count=6).next_view(everything) is None
