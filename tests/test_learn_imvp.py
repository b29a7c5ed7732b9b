"""Tests of the IMVP Bayes net: posteriors against hand computation, pgmpy and brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from learn.classifiers.imvp import IMVPBayesNet, Observation
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)


def toy_net(aspect_bins: int = 1) -> IMVPBayesNet:
    """Two classes, two volume bins, two view slots."""
    shape = np.array([[0.9, 0.1], [0.3, 0.7]])  # P(shape | class)
    volume_obs = np.array([[0.8, 0.2], [0.1, 0.9]])  # P(observed volume | volume)
    if aspect_bins == 1:
        shape_cpt, volume_obs_cpt = shape[:, None, :], volume_obs[:, None, :]
    else:  # the second aspect flips what the shape head tends to say
        shape_cpt = np.stack([shape, shape[:, ::-1]], axis=1)
        volume_obs_cpt = np.stack([volume_obs, volume_obs], axis=1)
    return IMVPBayesNet(class_prior=np.array([0.6, 0.4]), volume_given_class=np.array([[0.7, 0.3], [0.2, 0.8]]),
                        shape_cpt=shape_cpt, volume_obs_cpt=volume_obs_cpt, view_count=2)


def brute_force_posterior(net: IMVPBayesNet, observations) -> np.ndarray:
    """Pure-numpy reference: sum the full joint over every latent state with explicit loops."""
    classes, volumes, aspects = net.class_count, net.volume_bin_count, net.aspect_bin_count
    totals = np.zeros(classes)
    for c, v, a in itertools.product(range(classes), range(volumes), range(aspects)):
        p = net.class_prior[c] * net.volume_given_class[c, v] / aspects
        for obs in observations:
            seen_aspect = (a - obs.slot) % aspects
            p *= net.shape_cpt[c, seen_aspect, obs.shape] * net.volume_obs_cpt[v, seen_aspect, obs.volume]
        totals[c] += p
    return totals / totals.sum()


def test_posterior_matches_hand_computation_on_two_class_toy():
    """P(class | two views) equals the posterior worked out by hand."""
    net = toy_net()
    observations = [Observation(0, 0, 1), Observation(1, 1, 1)]
    # class 0: 0.6 * (0.9 * 0.1) * (0.7 * 0.2 * 0.2 + 0.3 * 0.9 * 0.9) = 0.054 * 0.271 = 0.014634
    # class 1: 0.4 * (0.3 * 0.7) * (0.2 * 0.2 * 0.2 + 0.8 * 0.9 * 0.9) = 0.084 * 0.656 = 0.055104
    hand = np.array([0.014634, 0.055104]) / (0.014634 + 0.055104)
    np.testing.assert_allclose(net.posterior(observations), hand, rtol=1e-9)
    np.testing.assert_allclose(net.pgmpy_posterior(observations), hand, rtol=1e-6)


def test_prior_is_posterior_without_views():
    """With no views the posterior is the class prior."""
    np.testing.assert_allclose(toy_net().posterior([]), [0.6, 0.4])


@pytest.mark.parametrize("aspect_bins", [1, 2])
def test_posterior_matches_pgmpy_and_brute_force(aspect_bins):
    """Closed form, pgmpy variable elimination and brute force agree for every evidence."""
    net = toy_net(aspect_bins)
    network = net.to_pgmpy()
    for shapes in itertools.product([0, 1], repeat=2):
        for volumes in itertools.product([0, 1], repeat=2):
            observations = [Observation(k, shapes[k], volumes[k]) for k in range(2)]
            expected = brute_force_posterior(net, observations)
            np.testing.assert_allclose(net.posterior(observations), expected, rtol=1e-9)
            np.testing.assert_allclose(net.pgmpy_posterior(observations, network), expected, rtol=1e-6)


def test_expected_classification_likelihood_by_enumeration():
    """ECL(k) equals the enumerated sum over outcomes of P(outcome) * max posterior."""
    net = toy_net(2)
    evidence = [Observation(0, 1, 0)]
    expected = 0.0
    for shape, volume in itertools.product([0, 1], repeat=2):
        outcome = Observation(1, shape, volume)
        joint = np.exp(net.log_joint(evidence + [outcome])).sum()
        p_outcome = joint / np.exp(net.log_joint(evidence)).sum()
        expected += p_outcome * net.posterior(evidence + [outcome]).max()
    assert net.expected_classification_likelihood(evidence, 1) == pytest.approx(expected, rel=1e-9)


def test_greedy_stops_at_threshold_or_when_all_views_are_taken():
    """The planner stops once max posterior >= 0.85, else captures every slot."""
    net = toy_net()
    # Slot 1 alone: P(class 0) = 0.54 * 0.59 / (0.54 * 0.59 + 0.12 * 0.24) = 0.917 >= 0.85.
    confident = net.run_greedy([0, 0], [0, 0], first_slot=1, threshold=0.85)
    assert confident.slots == [1] and confident.predicted_class == 0
    assert confident.posterior[0] == pytest.approx(0.3186 / (0.3186 + 0.0288))
    never = net.run_greedy([0, 1], [1, 0], first_slot=0, threshold=0.999)
    assert never.slots == [0, 1]
    single = net.run_greedy([0, 1], [1, 0], first_slot=0, threshold=0.0)
    assert single.slots == [0]


def test_fit_recovers_cpts_from_records():
    """pgmpy's estimator recovers the generating CPTs from many per-view records."""
    truth = toy_net(2)
    rng = np.random.default_rng(0)
    count = 20000
    classes = rng.choice(2, count, p=truth.class_prior)
    volumes = np.array([rng.choice(2, p=truth.volume_given_class[c]) for c in classes])
    aspects = rng.integers(0, 2, count)
    shapes = np.array([rng.choice(2, p=truth.shape_cpt[c, a]) for c, a in zip(classes, aspects)])
    volume_obs = np.array([rng.choice(2, p=truth.volume_obs_cpt[v, a]) for v, a in zip(volumes, aspects)])
    fitted = IMVPBayesNet.fit(classes, volumes, aspects, shapes, volume_obs, class_count=2, volume_bin_count=2,
                              aspect_bin_count=2, view_count=2)
    for name in ("class_prior", "volume_given_class", "shape_cpt", "volume_obs_cpt"):
        np.testing.assert_allclose(getattr(fitted, name), getattr(truth, name), atol=0.03, err_msg=name)


def test_numpy_counting_equals_pgmpy_estimator():
    """Without pgmpy the CPTs come from plain Dirichlet counting, identical to pgmpy's estimator."""
    import numpy as np

    from learn.classifiers.imvp import IMVPBayesNet

    rng = np.random.default_rng(0)
    records = 400
    columns = {"CLASS": rng.integers(0, 5, records), "VOLUME": rng.integers(0, 4, records),
               "ASPECT": rng.integers(0, 6, records), "SHAPE": rng.integers(0, 5, records),
               "VOLOBS": rng.integers(0, 4, records)}
    cards = {"CLASS": 5, "VOLUME": 4, "ASPECT": 6, "SHAPE": 5, "VOLOBS": 4}
    via_pgmpy = IMVPBayesNet.fit(columns["CLASS"], columns["VOLUME"], columns["ASPECT"], columns["SHAPE"],
                                 columns["VOLOBS"], class_count=5, volume_bin_count=4, aspect_bin_count=6,
                                 view_count=6, prior_count=1.0)
    via_counts = IMVPBayesNet.fit_counts(columns, cards, view_count=6, prior_count=1.0)
    for name in ("class_prior", "volume_given_class", "shape_cpt", "volume_obs_cpt"):
        np.testing.assert_allclose(getattr(via_pgmpy, name), getattr(via_counts, name), atol=1e-12)
    np.testing.assert_allclose(via_counts.shape_cpt.sum(axis=-1), 1.0)
