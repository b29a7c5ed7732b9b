"""The IMVP baseline: a two-head view classifier and a Bayes net over its outputs.

IMVP (the paper's ref. [imvp], re-implemented as in its Sec. IV-D) classifies each view into
categorical features, SHAPE (5 classes) and VOLUME (4 bins at 0.02 / 0.035 / 0.05 m^3), and fuses
views with a Bayes net; the next view is the one with the highest expected classification
likelihood, and the survey stops once the class posterior reaches 0.85.

The Bayes net (one target, K view slots; states in brackets)::

    CLASS [C] ---------> VOLUME [Vb]                  true class and true volume bin
      |                    |
      v                    v
    SHAPE_k [C]  <-- ASPECT [A] -->  VOLOBS_k [Vb]    k = 0..K-1: the heads' argmax at slot k

ASPECT is the target's aspect bin at slot 0 (its yaw relative to that pass, in 360/A deg bins),
latent and uniform; view k sees aspect ``(ASPECT - k) mod A``. SHAPE_k depends on (CLASS, aspect
of view k) and VOLOBS_k on (VOLUME, aspect of view k), with CPTs shared by all slots. With A = 1
the aspect drops out (used when the store has no ``yaw_deg``).

The CPTs are fitted with pgmpy's Bayesian (Dirichlet) estimator on a one-view template net from
the classifier's predictions on the training split. Inference for surveys uses the closed form
(:class:`IMVPBayesNet`, numpy, and :meth:`IMVPClassifier._classify`, torch); :meth:`IMVPBayesNet.to_pgmpy`
builds the unrolled pgmpy network, whose variable elimination is the reference in the tests.
pgmpy is imported in one place, :func:`_pgmpy`, by the functions that need it.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from learn.classifiers.avg import graph_positions
from learn.core.config import ModelConfig
from learn.core.errors import LearnError
from learn.classifiers.interface import MultiViewClassifier

__all__ = ["GreedyResult", "IMVPBayesNet", "IMVPClassifier", "Observation", "STOP_THRESHOLD"]

STOP_THRESHOLD = 0.85
"""epsilon_CL of the paper: stop once max_c p(c | views) reaches it."""


class Observation(NamedTuple):
    """One captured view as the Bayes net sees it."""

    slot: int
    """view slot k in [0, K): angle 2*pi*k/K from the reference view"""
    shape: int
    """argmax of the shape head"""
    volume: int
    """argmax of the volume head"""


class GreedyResult(NamedTuple):
    """Outcome of the greedy IMVP view planner on one target."""

    slots: list[int]
    """slots captured, in capture order"""
    posterior: np.ndarray
    """float64 [C], class posterior after the last view"""

    @property
    def predicted_class(self) -> int:
        """argmax of the final posterior"""
        return int(np.argmax(self.posterior))


@dataclass(frozen=True)
class IMVPBayesNet:
    """Parameters of the IMVP Bayes net and its exact inference (numpy).

    Attributes:
        class_prior: [C], P(CLASS).
        volume_given_class: [C, Vb], P(VOLUME | CLASS).
        shape_cpt: [C, A, C], P(SHAPE = s | CLASS = c, aspect of the view = a).
        volume_obs_cpt: [Vb, A, Vb], P(VOLOBS = o | VOLUME = v, aspect of the view = a).
        view_count: K, the slots of a full pattern.
    """

    class_prior: np.ndarray
    volume_given_class: np.ndarray
    shape_cpt: np.ndarray
    volume_obs_cpt: np.ndarray
    view_count: int

    @property
    def class_count(self) -> int:
        return int(self.class_prior.shape[0])

    @property
    def volume_bin_count(self) -> int:
        return int(self.volume_given_class.shape[1])

    @property
    def aspect_bin_count(self) -> int:
        return int(self.shape_cpt.shape[1])

    def _aspect_of_view(self, slot: int) -> np.ndarray:
        """[A]: aspect bin seen at ``slot`` for each value of ASPECT (the slot-0 aspect)."""
        aspects = self.aspect_bin_count
        return np.mod(np.arange(aspects) - int(slot), aspects)

    def log_joint(self, observations: Sequence[Observation]) -> np.ndarray:
        """log P(CLASS, VOLUME, ASPECT, observations) up to a constant, [C, Vb, A]."""
        log_joint = (np.log(self.class_prior)[:, None, None]
                     + np.log(self.volume_given_class)[:, :, None]
                     - math.log(self.aspect_bin_count))
        for obs in observations:
            aspect = self._aspect_of_view(obs.slot)
            log_joint = log_joint + np.log(self.shape_cpt[:, aspect, obs.shape])[:, None, :]
            log_joint = log_joint + np.log(self.volume_obs_cpt[:, aspect, obs.volume])[None, :, :]
        return log_joint

    def _joint(self, observations: Sequence[Observation]) -> np.ndarray:
        log_joint = self.log_joint(observations)
        joint = np.exp(log_joint - log_joint.max())
        return joint / joint.sum()

    def posterior(self, observations: Sequence[Observation]) -> np.ndarray:
        """P(CLASS | observations), float64 [C]."""
        return self._joint(observations).sum(axis=(1, 2))

    def expected_classification_likelihood(self, observations: Sequence[Observation], slot: int) -> float:
        """Expected max class posterior after also observing ``slot``.

        ECL(k) = sum_{s, o} P(SHAPE_k = s, VOLOBS_k = o | e) * max_c P(c | e, s, o)
               = sum_{s, o} max_c P(c, s, o | e).
        """
        return self._expected_likelihood(self._joint(observations), slot)

    def _expected_likelihood(self, joint: np.ndarray, slot: int) -> float:
        """:meth:`expected_classification_likelihood` from the joint [C, Vb, A] of the evidence."""
        aspect = self._aspect_of_view(slot)
        shape_like = self.shape_cpt[:, aspect, :]  # [C, A, S]
        volume_like = self.volume_obs_cpt[:, aspect, :]  # [Vb, A, O]
        class_and_outcome = np.einsum("cva,cas,vao->cso", joint, shape_like, volume_like)
        return float(class_and_outcome.max(axis=0).sum())

    def next_view(self, observations: Sequence[Observation]) -> int | None:
        """Uncaptured slot with the highest expected classification likelihood (ties: lowest
        slot), or None when every slot is captured."""
        captured = {obs.slot for obs in observations}
        candidates = [k for k in range(self.view_count) if k not in captured]
        if not candidates:
            return None
        joint = self._joint(observations)  # the same for every candidate: computed once
        scores = [self._expected_likelihood(joint, k) for k in candidates]
        return candidates[int(np.argmax(scores))]

    def run_greedy(self, shape_obs: Sequence[int], volume_obs: Sequence[int], first_slot: int,
                   threshold: float = STOP_THRESHOLD) -> GreedyResult:
        """Greedy IMVP view planning on one target whose every view is known in advance.

        Args:
            shape_obs: [K] shape-head argmax of each slot.
            volume_obs: [K] volume-head argmax of each slot.
            first_slot: slot captured first (the contact's closest leg).
            threshold: stop once max posterior >= threshold.

        Returns:
            The slots captured and the final posterior.
        """
        observations = [Observation(first_slot, int(shape_obs[first_slot]), int(volume_obs[first_slot]))]
        while True:
            posterior = self.posterior(observations)
            if posterior.max() >= threshold:
                break
            slot = self.next_view(observations)
            if slot is None:
                break
            observations.append(Observation(slot, int(shape_obs[slot]), int(volume_obs[slot])))
        return GreedyResult([obs.slot for obs in observations], posterior)

    # -- pgmpy ---------------------------------------------------------------------------------

    def to_pgmpy(self) -> Any:
        """The unrolled network over all K slots as a pgmpy ``DiscreteBayesianNetwork``."""
        pgmpy = _pgmpy()
        DiscreteBayesianNetwork, TabularCPD = pgmpy.DiscreteBayesianNetwork, pgmpy.TabularCPD
        classes, volumes, aspects = self.class_count, self.volume_bin_count, self.aspect_bin_count
        edges = [("CLASS", "VOLUME")]
        for k in range(self.view_count):
            edges += [("CLASS", f"SHAPE_{k}"), ("ASPECT", f"SHAPE_{k}"),
                      ("VOLUME", f"VOLOBS_{k}"), ("ASPECT", f"VOLOBS_{k}")]
        network = DiscreteBayesianNetwork(edges)
        cpds = [
            TabularCPD("CLASS", classes, self.class_prior.reshape(classes, 1)),
            TabularCPD("ASPECT", aspects, np.full((aspects, 1), 1.0 / aspects)),
            TabularCPD("VOLUME", volumes, self.volume_given_class.T, evidence=["CLASS"],
                       evidence_card=[classes]),
        ]
        for k in range(self.view_count):
            aspect = self._aspect_of_view(k)
            shape = self.shape_cpt[:, aspect, :].transpose(2, 0, 1)  # [S, C, ASPECT]
            volume = self.volume_obs_cpt[:, aspect, :].transpose(2, 0, 1)  # [O, Vb, ASPECT]
            cpds.append(TabularCPD(f"SHAPE_{k}", classes, shape.reshape(classes, classes * aspects),
                                   evidence=["CLASS", "ASPECT"], evidence_card=[classes, aspects]))
            cpds.append(TabularCPD(f"VOLOBS_{k}", volumes, volume.reshape(volumes, volumes * aspects),
                                   evidence=["VOLUME", "ASPECT"], evidence_card=[volumes, aspects]))
        network.add_cpds(*cpds)
        network.check_model()
        return network

    def pgmpy_posterior(self, observations: Sequence[Observation], network: Any | None = None) -> np.ndarray:
        """P(CLASS | observations) by pgmpy variable elimination (reference, slow), [C]."""
        VariableElimination = _pgmpy().VariableElimination
        network = self.to_pgmpy() if network is None else network
        evidence = {}
        for obs in observations:
            evidence[f"SHAPE_{obs.slot}"] = int(obs.shape)
            evidence[f"VOLOBS_{obs.slot}"] = int(obs.volume)
        factor = VariableElimination(network).query(["CLASS"], evidence=evidence, show_progress=False)
        return np.asarray(factor.values, dtype=np.float64)

    @classmethod
    def fit(
        cls,
        classes: np.ndarray,
        volume_bins: np.ndarray,
        aspect_bins: np.ndarray,
        shape_obs: np.ndarray,
        volume_obs: np.ndarray,
        *,
        class_count: int,
        volume_bin_count: int,
        aspect_bin_count: int,
        view_count: int,
        prior_count: float = 1.0,
    ) -> IMVPBayesNet:
        """Fit the CPTs with pgmpy's Bayesian estimator on per-view records.

        Every argument array is int [R], one record per (target, view): the target's true class,
        true volume bin, the view's aspect bin, and the heads' argmax on that view.

        Args:
            prior_count: Dirichlet pseudo count added to every CPT cell (1 is the K2 prior).

        Returns:
            The fitted net.
        """
        cards = {"CLASS": class_count, "VOLUME": volume_bin_count, "ASPECT": aspect_bin_count,
                 "SHAPE": class_count, "VOLOBS": volume_bin_count}
        columns = {"CLASS": classes, "VOLUME": volume_bins, "ASPECT": aspect_bins,
                   "SHAPE": shape_obs, "VOLOBS": volume_obs}
        for name, values in columns.items():
            values = np.asarray(values)
            if values.size and (values.min() < 0 or values.max() >= cards[name]):
                raise ValueError(f"IMVP records: {name} values outside [0, {cards[name]})")
        try:
            import pandas as pd

            pgmpy = _pgmpy()
        except (ImportError, LearnError):
            # Without pgmpy (e.g. on a GPU machine without it) the same estimator in numpy.
            return cls.fit_counts(columns, cards, view_count=view_count, prior_count=prior_count)
        DiscreteBayesianNetwork, DiscreteBayesianEstimator = pgmpy.DiscreteBayesianNetwork, pgmpy.DiscreteBayesianEstimator
        frame = pd.DataFrame({name: np.asarray(v, dtype=np.int64).reshape(-1) for name, v in columns.items()})
        template = DiscreteBayesianNetwork([("CLASS", "VOLUME"), ("CLASS", "SHAPE"), ("ASPECT", "SHAPE"),
                                            ("VOLUME", "VOLOBS"), ("ASPECT", "VOLOBS")])
        estimator = DiscreteBayesianEstimator(
            state_names={name: list(range(card)) for name, card in cards.items()},
            prior_type="dirichlet", pseudo_counts=float(prior_count))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            template.fit(frame, estimator=estimator)

        def table(variable: str, parents: list[str]) -> np.ndarray:
            cpd = template.get_cpds(variable)
            values = np.asarray(cpd.values, dtype=np.float64)  # axes in cpd.variables order
            order = [cpd.variables.index(name) for name in parents + [variable]]
            values = values.transpose(order)
            for name in parents + [variable]:  # states are 0..n-1 by construction; check order
                if list(cpd.state_names[name]) != list(range(cards[name])):
                    raise RuntimeError(f"pgmpy returned unexpected states for {name}")
            return values

        return cls(
            class_prior=table("CLASS", []),
            volume_given_class=table("VOLUME", ["CLASS"]),
            shape_cpt=table("SHAPE", ["CLASS", "ASPECT"]),
            volume_obs_cpt=table("VOLOBS", ["VOLUME", "ASPECT"]),
            view_count=view_count,
        )


def _fit_counts(cls, columns: dict, cards: dict, *, view_count: int, prior_count: float) -> "IMVPBayesNet":
    """The Dirichlet (pseudo-count) estimator that pgmpy applies, as plain counting.

    P(child | parents) = (count(parents, child) + prior_count) / sum over the child's states.
    """

    def table(variable: str, parents: list[str]) -> np.ndarray:
        names = parents + [variable]
        counts = np.full([cards[n] for n in names], float(prior_count))
        index = tuple(np.asarray(columns[n], dtype=np.int64).reshape(-1) for n in names)
        np.add.at(counts, index, 1.0)
        return counts / counts.sum(axis=-1, keepdims=True)

    return cls(
        class_prior=table("CLASS", []),
        volume_given_class=table("VOLUME", ["CLASS"]),
        shape_cpt=table("SHAPE", ["CLASS", "ASPECT"]),
        volume_obs_cpt=table("VOLOBS", ["VOLUME", "ASPECT"]),
        view_count=view_count,
    )


IMVPBayesNet.fit_counts = classmethod(_fit_counts)


class _PgmpyClasses(NamedTuple):
    """The pgmpy classes that IMVP uses."""

    DiscreteBayesianNetwork: type
    TabularCPD: type
    VariableElimination: type
    DiscreteBayesianEstimator: type


def _pgmpy() -> _PgmpyClasses:
    """pgmpy's classes: the one place in ``learn`` that imports pgmpy.

    Raises:
        LearnError: pgmpy is missing or cannot be imported (how to install it in the message).
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            from pgmpy.factors.discrete import TabularCPD
            from pgmpy.inference import VariableElimination
            from pgmpy.models import DiscreteBayesianNetwork
            from pgmpy.parameter_estimator import DiscreteBayesianEstimator
    except ImportError as error:
        raise LearnError(f"IMVP's Bayes net needs pgmpy, which could not be imported ({error}); "
                         'install it with pip install "pgmpy>=0.1.25"') from None
    return _PgmpyClasses(DiscreteBayesianNetwork, TabularCPD, VariableElimination, DiscreteBayesianEstimator)


class IMVPClassifier(MultiViewClassifier):
    """Two-head view classifier (class, volume bin) with the Bayes net fusing its views.

    The CPTs are buffers (saved in the checkpoint, covered by its hash) filled by
    :meth:`set_bayes_net` after the heads are trained. Until then ``classify_features`` falls back
    to the mean of the shape head's probabilities (used for model selection during training).

    Args:
        config: model configuration (``volume_bin_edges_m3``, ``aspect_bins``).

    Shapes:
        view_heads: features (V, F) -> shape logits (V, C), volume logits (V, Vb)
        classify_features: features (V, F), angles_rad (V,), batch (V,) -> log P(CLASS | views) (G, C)
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config)
        classes, volumes, aspects = config.class_count, config.volume_bin_count, config.aspect_bins
        self.dropout = nn.Dropout(config.dropout)
        self.shape_head = nn.Linear(self.feature_dim, classes)
        self.volume_head = nn.Linear(self.feature_dim, volumes)
        self.register_buffer("class_prior", torch.full((classes,), 1.0 / classes))
        self.register_buffer("volume_given_class", torch.full((classes, volumes), 1.0 / volumes))
        self.register_buffer("shape_cpt", torch.full((classes, aspects, classes), 1.0 / classes))
        self.register_buffer("volume_obs_cpt", torch.full((volumes, aspects, volumes), 1.0 / volumes))
        self.register_buffer("bayes_fitted", torch.tensor(False))

    def view_heads(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Shape logits [V, C] and volume-bin logits [V, Vb] of each view."""
        x = self.dropout(features.float())
        return self.shape_head(x), self.volume_head(x)

    def observations(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The Bayes net's evidence per view: shape and volume argmax, int64 [V] each."""
        shape_logits, volume_logits = self.view_heads(features)
        return shape_logits.argmax(-1), volume_logits.argmax(-1)

    def bayes_net(self) -> IMVPBayesNet:
        """The Bayes net held in the buffers (float64 numpy copies)."""
        def as_numpy(t: torch.Tensor) -> np.ndarray:
            return t.detach().double().cpu().numpy()

        return IMVPBayesNet(as_numpy(self.class_prior), as_numpy(self.volume_given_class),
                            as_numpy(self.shape_cpt), as_numpy(self.volume_obs_cpt), self.config.view_count)

    def set_bayes_net(self, net: IMVPBayesNet) -> None:
        """Copy a fitted net's CPTs into the buffers."""
        for name in ("class_prior", "volume_given_class", "shape_cpt", "volume_obs_cpt"):
            buffer = getattr(self, name)
            value = torch.as_tensor(getattr(net, name), dtype=buffer.dtype)
            if value.shape != buffer.shape:
                raise ValueError(f"IMVP {name} has shape {tuple(value.shape)}, model expects {tuple(buffer.shape)}")
            buffer.copy_(value)
        self.bayes_fitted.fill_(True)

    def view_slots(self, angles_rad: torch.Tensor, batch: torch.Tensor, graph_count: int) -> torch.Tensor:
        """Slot of each view relative to its graph's first view, int64 [V] in [0, K)."""
        _, ptr, _ = graph_positions(batch, graph_count)
        step_rad = 2.0 * math.pi / self.config.view_count
        relative = angles_rad - angles_rad[ptr[batch]]
        return torch.remainder(torch.round(relative / step_rad).long(), self.config.view_count)

    def _classify(self, features: torch.Tensor, angles_rad: torch.Tensor, batch: torch.Tensor,
                  graph_count: int) -> torch.Tensor:
        # Deferred so that importing IMVP's constants and Bayes net loads no torch_geometric.
        from learn.classifiers._pyg import global_add_pool, global_mean_pool

        if not bool(self.bayes_fitted):
            probs = torch.softmax(self.view_heads(features)[0], dim=-1)
            return torch.log(global_mean_pool(probs, batch, size=graph_count).clamp_min(1e-12))
        shape_obs, volume_obs = self.observations(features)
        slots = self.view_slots(angles_rad, batch, graph_count)
        aspects = self.shape_cpt.shape[1]
        # aspect[v, a0]: aspect bin view v sees when the slot-0 aspect is a0.
        aspect = torch.remainder(torch.arange(aspects, device=slots.device)[None, :] - slots[:, None], aspects)
        log_shape = torch.log(self.shape_cpt.float())
        log_volume = torch.log(self.volume_obs_cpt.float())
        shape_term = log_shape[:, aspect, shape_obs[:, None]].permute(1, 0, 2)  # [V, C, A]
        volume_term = log_volume[:, aspect, volume_obs[:, None]].permute(1, 0, 2)  # [V, Vb, A]
        per_view = shape_term[:, :, None, :] + volume_term[:, None, :, :]  # [V, C, Vb, A]
        summed = global_add_pool(per_view.flatten(1), batch, size=graph_count).view(-1, *per_view.shape[1:])
        log_joint = (summed + torch.log(self.class_prior.float())[:, None, None]
                     + torch.log(self.volume_given_class.float())[:, :, None])
        log_class = torch.logsumexp(log_joint.flatten(2), dim=-1)  # uniform ASPECT prior cancels
        return torch.log_softmax(log_class, dim=-1)
