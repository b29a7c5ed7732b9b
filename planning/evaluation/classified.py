"""View banks (the views, V-QF's and IMVP's decisions on them) and the classification at STOP.

The survey policies that ask a bank for decisions are ``planning.policies`` (V-QF, RAND2, IMVP).

**Views by ring index.** The planner flies a target's OID legs by slot: slot 0 is the closest leg
and slot s is ring leg ``r = (c + s) mod K`` (``c`` the first leg's ring index,
``ViewContext.first_ring_index``). A stored target's view k was taken 360 k / K deg from its first
stored view; the ring of legs is taken to be that same ring, so flying ring leg r captures stored
view r. (As in ``learn.rl.env``: an episode's rotation is c, and its slot s is physical view
``(c + s) mod K``.) Everything below names views by ring index, in capture order, and gives the
models angles measured from the first captured view, ``(angle[r] - angle[c]) mod 2 pi``.

**Where views come from.** A :class:`ViewBank` hands out each view as every classifier sees it:
:class:`ReplayBank` reads the test split's exported feature tables (``learn.classifiers.export_features``);
``planning.evaluation.live.LiveBank`` renders the view with the simulator when it is first asked for and
encodes it with each classifier's encoder.

**Classification at STOP** (:meth:`ViewBank.predict`), on the captured views in capture order:

- GMVATR + AVG: the model itself on the features in capture order (its output depends on the
  order);
- GMVATR, View-GCN (order-free): the table's ``subset_probs`` row of the captured set when
  replaying, else the model;
- SV + OR / SV + MEAN: max / mean of the per-view probabilities (``view_probs``), then argmax;
- IMVP: the posterior of its Bayes net given the heads' per-view outputs (``shape_obs``,
  ``volume_obs`` and the CPTs), the same net its planner uses.

A target the survey never found gets no prediction (label -1) and counts as wrong: a false
negative of its class. Results are cached per (classifier, target, views in capture order) for the
whole run, and the V-QF's and IMVP's decisions per (target, first leg, slots captured), so the SR and
ASR surveys of a layout and RAND2's look-ups of V-QF's counts cost nothing twice.

**V-QF decisions in fixed-size batches.** Every forward of a V-QF network (and of the classifier
whose probabilities it takes as input) holds exactly ``decision_batch`` states that all have the same
number of captured views, real ones first, then blanks (zero features, zero angles). A forward's
float sums depend on its shapes, not on what its other rows hold, so a decision's Q-values are the
same bits whether it was computed alone (a flight asking for it) or beside other targets' decisions
(:meth:`ViewBank.decide_due`, which the batched live loop uses); the tables do not depend on how
decisions were grouped. While :attr:`ViewBank.collecting`, a decision not made yet is noted as due
and :class:`DecisionsPending` raised, as a live bank does for views not rendered yet.
"""

from __future__ import annotations

import abc
import contextlib
import math
import time
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from sonarsim.core.errors import ConfigError
from planning.config import SurveyConfig
from planning.policies import make_view_policy
from planning.survey import SurveyFlight, SurveyGeometry
from planning.survey_model import SurveyResult
from planning.evaluation.tables import Method
from learn.rl.vqf import greedy_padded_actions

ORDER_FREE_KINDS = frozenset({"gmvatr", "view-gcn"})
"""Graph classifiers whose output does not depend on the capture order (``subset_probs`` exact)."""

Item = tuple[Hashable, tuple[int, ...]]
"""(target key, ring indices in capture order): one captured view set."""

DECISION_BATCH = 64
"""States per V-QF forward (``ViewBank.decision_batch``): every forward is padded to this size."""


class Pending(Exception):
    """Raised while a bank is :attr:`ViewBank.collecting` when a decision needs something not computed
    yet (a V-QF decision, a live view); it is noted as due, and the caller resolves what is due
    (:meth:`ViewBank.decide_due`, ``LiveBank.render_due``) and asks again."""


class DecisionsPending(Pending):
    """A V-QF decision was noted as due (:meth:`ViewBank.decide_due` makes it)."""


@dataclass(frozen=True)
class SurveyTargets:
    """The targets of one survey, by layout index."""

    keys: tuple[Hashable, ...]
    """Per layout index, the bank's key of the target (a table row, or a live target id)."""
    classes: np.ndarray
    """int64 [N], true classes."""


def ring_of(record, view_count: int) -> tuple[int, ...]:
    """Ring indices of the views a survey gives the classifier for one target, capture order.

    The legs flown; for a single pass (none flown) the closest leg's view, slot 0, stands for
    the survey view. Empty if the target was never a contact.
    """
    if record.first_ring_index is None:
        return ()
    slots = record.captured_slots or (0,)
    return tuple((record.first_ring_index + slot) % view_count for slot in slots)


class ViewBank(abc.ABC):
    """Views of targets as each classifier sees them, and the decisions made from them.

    Subclasses provide the views (:meth:`ring_features`, :meth:`sv_view_probs`,
    :meth:`imvp_observations`, :meth:`_compute_probs`); this class caches predictions and runs the
    V-QF and IMVP planners on them.

    Args:
        view_count: K.
        class_count: C.
        policies: classifier kind -> V-QF network (``learn.rl.vqf.ViewQNetwork``).
        imvp_net: IMVP's Bayes net (``learn.classifiers.imvp.IMVPBayesNet``), or None without IMVP.
        device: torch device of the V-QF networks.
        decision_batch: states per V-QF forward (see the module docstring); the tables depend on it at
            float rounding only.
    """

    def __init__(self, *, view_count: int, class_count: int, policies: dict, imvp_net, device: str = "cpu",
                 decision_batch: int = DECISION_BATCH):
        if isinstance(decision_batch, bool) or not isinstance(decision_batch, int) or decision_batch < 1:
            raise ConfigError(f"decision_batch must be an integer >= 1 (got {decision_batch!r})")
        self.view_count = view_count
        self.decision_batch = decision_batch
        self.class_count = class_count
        self.policies = dict(policies)
        self.imvp_net = imvp_net
        self.device = torch.device(device)
        self.classifiers: dict = {}
        """kind -> ``learn.classifiers.frozen.FrozenClassifier``, set by subclasses."""
        self.survey_views = None
        """The Single Pass LM row's survey-geometry views (``planning.survey_views``), or None: the
        closest OID leg's view stands in."""
        self._probs: dict[tuple, np.ndarray] = {}
        self._vqf: dict[tuple, int | None] = {}
        self._imvp: dict[tuple, int | None] = {}
        self.decision_seconds = {"class_probs": 0.0, "vqf": 0.0, "imvp": 0.0}
        """Wall seconds spent computing (not looking up) each kind of prediction, less the rendering
        and encoding of live views made on first use inside them (:meth:`view_seconds`)."""
        self.stage_seconds: dict[str, float] = {}
        """Wall seconds of an evaluation's stages around the bank (:meth:`stage`)."""
        self.decision_counts = {"class_probs": 0, "vqf": 0, "imvp": 0}
        """How many of each were computed (a batch of class probabilities counts its view sets)."""
        self.vqf_forwards = 0
        """V-QF forwards run (each holds up to ``decision_batch`` decisions)."""
        self.decision_steps = 0
        """Rounds of :func:`decide_ahead` that rendered views (one launch each, live)."""
        self.collecting = False
        """While True, a V-QF decision not made yet is noted as due and :class:`DecisionsPending` raised."""
        self._due_vqf: dict[tuple, None] = {}

    # -- views (subclasses) ---------------------------------------------------------------------
    @abc.abstractmethod
    def ring_features(self, kind: str, key: Hashable, ring: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Encoder features and angles of views in capture order.

        Returns:
            features: float32 [n, F] of classifier ``kind``; angles_rad: float32 [n], each view's
            angle from the first one, in [0, 2 pi).
        """

    @abc.abstractmethod
    def sv_view_probs(self, key: Hashable, ring: Sequence[int]) -> np.ndarray:
        """The SV classifier's class probabilities of each view on its own, float32 [n, C]."""

    @abc.abstractmethod
    def imvp_observations(self, key: Hashable, ring: Sequence[int]) -> list:
        """IMVP's evidence, one ``learn.classifiers.imvp.Observation(slot=r, shape, volume)`` per view."""

    @abc.abstractmethod
    def _compute_probs(self, kind: str, items: Sequence[Item]) -> np.ndarray:
        """Class probabilities float32 [Q, C] of view sets (graph classifiers), uncached."""

    def ensure_views(self, key: Hashable, ring: Sequence[int]) -> None:
        """Makes sure views ``ring`` of target ``key`` are at hand (replayed views always are; a live
        bank renders them, or notes them as due while collecting)."""

    def begin_group(self, surveys: Sequence[SurveyTargets]) -> None:
        """Called before :func:`decide_ahead` walks these surveys (a live bank builds their scenes)."""

    def render_due(self) -> int:
        """Renders the views noted as due (a live bank; replayed views are never due); returns how many."""
        return 0

    def end_group(self) -> None:
        """Called after :func:`decide_ahead`: forgets what was due."""
        self._due_vqf.clear()

    def end_survey(self) -> None:
        """Called after each survey. The classifier outputs are dropped, so that every survey's come
        from its own batch whatever surveys this process ran before (Ray workers split them)."""
        self._probs.clear()

    # -- classification -------------------------------------------------------------------------
    def class_probs(self, kind: str, items: Sequence[Item]) -> np.ndarray:
        """Cached class probabilities float32 [Q, C] of graph classifier ``kind`` on view sets."""
        keys = [(kind, key, tuple(ring)) for key, ring in items]
        missing = list(dict.fromkeys(k for k in keys if k not in self._probs))
        if missing:
            started = self._clock()
            computed = self._compute_probs(kind, [(k[1], k[2]) for k in missing])
            self._probs.update(zip(missing, computed))
            self._count("class_probs", started, len(missing))
        if not keys:
            return np.zeros((0, self.class_count), np.float32)
        return np.stack([self._probs[k] for k in keys])

    def predict(self, classifier: str, fusion: str | None, items: Sequence[Item]) -> np.ndarray:
        """Predicted classes int64 [Q] of view sets (rules in the module docstring)."""
        if not items:
            return np.zeros(0, np.int64)
        if classifier == "sv":
            fused = []
            for key, ring in items:
                probs = self.sv_view_probs(key, ring).astype(np.float64)
                fused.append(probs.max(axis=0) if fusion == "or" else probs.mean(axis=0))
            return np.argmax(np.stack(fused), axis=1).astype(np.int64)
        if classifier == "imvp":
            net = self._require_imvp()
            return np.array([int(np.argmax(net.posterior(self.imvp_observations(key, ring))))
                             for key, ring in items], np.int64)
        return np.argmax(self.class_probs(classifier, items), axis=1).astype(np.int64)

    def warm(self, classifier: str, items: Sequence[Item]) -> None:
        """Computes the graph classifier's probabilities of many view sets in one batch."""
        if classifier not in ("sv", "imvp") and items:
            self.class_probs(classifier, items)

    # -- V-QF -----------------------------------------------------------------------------------
    def vqf_next(self, kind: str, key: Hashable, first_ring: int, slots: tuple[int, ...]) -> int | None:
        """V-QF's masked greedy action after ``slots`` (slot 0 first): the next slot, or None (STOP).

        Raises:
            DecisionsPending: while :attr:`collecting`, for a decision not made yet (noted as due, once
                its views are at hand).
        """
        cache_key = (kind, key, first_ring, slots)
        if cache_key not in self._vqf:
            if self.collecting:
                self.ensure_views(key, [(first_ring + slot) % self.view_count for slot in slots])
                self._due_vqf[cache_key] = None
                raise DecisionsPending(cache_key)
            started = self._clock()
            self._vqf[cache_key] = self._vqf_actions(kind, [(key, first_ring, slots)])[0]
            self._count("vqf", started)
        return self._vqf[cache_key]

    def decide_due(self) -> int:
        """Makes every V-QF decision noted as due, in batches of ``decision_batch``; returns how many."""
        due, self._due_vqf = list(self._due_vqf), {}
        if not due:
            return 0
        started = self._clock()
        by_kind: dict[str, list[tuple]] = {}
        for kind, *state in due:
            by_kind.setdefault(kind, []).append(tuple(state))
        for kind, states in by_kind.items():
            self._vqf.update(zip([(kind, *state) for state in states], self._vqf_actions(kind, states)))
        self._count("vqf", started, len(due))
        return len(due)

    def _clock(self) -> tuple[float, float]:
        """Now, and the seconds on the bank's view timers (what a decision's time must not include)."""
        return time.perf_counter(), self.view_seconds()

    def _count(self, kind: str, started: tuple[float, float], count: int = 1) -> None:
        wall, views = started
        self.decision_seconds[kind] += time.perf_counter() - wall - (self.view_seconds() - views)
        self.decision_counts[kind] += count

    def view_seconds(self) -> float:
        """Seconds spent making views (none for replayed ones; a live bank's rendering, encoding and
        survey crops)."""
        return 0.0

    @contextlib.contextmanager
    def stage(self, name: str):
        """Adds the wall seconds of the ``with`` block to ``stage_seconds[name]``, less what the bank's
        own timers (views, decisions) took inside it: an evaluation's host work around the bank."""
        wall, inside = time.perf_counter(), self.view_seconds() + sum(self.decision_seconds.values())
        try:
            yield
        finally:
            own = self.view_seconds() + sum(self.decision_seconds.values()) - inside
            self.stage_seconds[name] = self.stage_seconds.get(name, 0.0) + time.perf_counter() - wall - own

    def _vqf_actions(self, kind: str, states: Sequence[tuple[Hashable, int, tuple[int, ...]]]) -> list[int | None]:
        """V-QF's actions of (target key, first ring index, slots) states: forwards of
        ``decision_batch`` states, grouped by how many views each has captured (module docstring)."""
        network = self.policies.get(kind)
        if network is None:
            raise ConfigError(f"no V-QF policy for {kind} was loaded")
        by_size: dict[int, list[int]] = {}
        for position, (_, _, slots) in enumerate(states):
            by_size.setdefault(len(slots), []).append(position)
        actions: list[int | None] = [None] * len(states)
        for positions in by_size.values():
            for start in range(0, len(positions), self.decision_batch):
                chunk = positions[start:start + self.decision_batch]
                for position, action in zip(chunk, self._vqf_forward(network, kind, [states[p] for p in chunk])):
                    actions[position] = action
        return actions

    @torch.no_grad()
    def _vqf_forward(self, network, kind: str,
                     states: Sequence[tuple[Hashable, int, tuple[int, ...]]]) -> list[int | None]:
        """One padded forward: at most ``decision_batch`` states, each with the same number of captured views."""
        view_count, batch = self.view_count, self.decision_batch
        size = len(states[0][2])
        view_sets = [self.ring_features(kind, key, [(first + slot) % view_count for slot in slots])
                     for key, first, slots in states]
        feature_dim = view_sets[0][0].shape[1]
        features = np.zeros((batch, view_count, feature_dim), np.float32)
        angles = np.zeros((batch, view_count), np.float32)
        masks = np.zeros((2, batch, view_count), bool)  # captured columns, visited slots
        masks[0, :, :size] = True
        for row, ((row_features, row_angles), (_, _, slots)) in enumerate(zip(view_sets, states)):
            features[row, :size] = row_features
            angles[row, :size] = row_angles
            masks[1, row, list(slots)] = True
        probs = None
        if network.config.class_prob_input:
            # The model itself, as in training (learn.rl.env), not a float16 subset_probs row; blank
            # sets of the same size fill the batch.
            blank = (np.zeros((size, feature_dim), np.float32), np.zeros(size, np.float32))
            padded_sets = [*view_sets, *[blank] * (batch - len(states))]
            probs = torch.as_tensor(model_probs(self.classifiers[kind], padded_sets), dtype=torch.float32,
                                    device=self.device)
        device = self.device
        masks_t = torch.as_tensor(masks, device=device)
        chosen = greedy_padded_actions(network, torch.as_tensor(features, device=device),
                                       torch.as_tensor(angles, device=device), masks_t[0], masks_t[1], probs)
        self.vqf_forwards += 1
        return [None if action == view_count else action for action in chosen[:len(states)].tolist()]

    def vqf_slots(self, kind: str, key: Hashable, first_ring: int) -> tuple[int, ...]:
        """The slots V-QF would fly for a target from a first leg, in order (slot 0 first)."""
        slots = (0,)
        while len(slots) < self.view_count:
            action = self.vqf_next(kind, key, first_ring, slots)
            if action is None:
                break
            slots = (*slots, action)
        return slots

    # -- IMVP -----------------------------------------------------------------------------------
    def _require_imvp(self):
        if self.imvp_net is None:
            raise ConfigError("the IMVP classifier was not loaded")
        return self.imvp_net

    def imvp_next(self, key: Hashable, first_ring: int, slots: tuple[int, ...]) -> int | None:
        """IMVP's next slot after ``slots``, or None once max_c p(c | views) >= 0.85 (or all K)."""
        cache_key = (key, first_ring, slots)
        if cache_key not in self._imvp:
            from learn.classifiers.imvp import STOP_THRESHOLD

            started = self._clock()
            net = self._require_imvp()
            view_count = self.view_count
            ring = [(first_ring + slot) % view_count for slot in slots]
            observations = self.imvp_observations(key, ring)
            action = None
            if net.posterior(observations).max() < STOP_THRESHOLD:
                ring_next = net.next_view(observations)
                action = None if ring_next is None else (ring_next - first_ring) % view_count
            self._imvp[cache_key] = action
            self._count("imvp", started)
        return self._imvp[cache_key]


def survey_items(result: SurveyResult, targets: SurveyTargets, view_count: int) -> tuple[list[int], list[Item]]:
    """The contacted targets' layout indices and view sets (ring indices, capture order)."""
    indices, items = [], []
    for record in result.targets:
        ring = ring_of(record, view_count)
        if ring:
            indices.append(record.target_index)
            items.append((targets.keys[record.target_index], ring))
    return indices, items


def classify_survey(
    bank: ViewBank, targets: SurveyTargets, method: Method, result: SurveyResult
) -> tuple[np.ndarray, np.ndarray]:
    """``(y_true, y_pred)`` int64 [N] of one survey; -1 for targets never contacted."""
    indices, items = survey_items(result, targets, bank.view_count)
    predicted = np.full(len(result.targets), -1, dtype=np.int64)
    if items and method.policy == "single-pass" and bank.survey_views is not None:
        # the survey's own view of each contact: its crop of the survey line's swath
        predicted[indices] = bank.survey_views.predict([targets.keys[i] for i in indices],
                                                       [result.targets[i] for i in indices])
    elif items:
        predicted[indices] = bank.predict(method.classifier, method.fusion, items)
    return np.asarray(targets.classes, np.int64), predicted


class ReplayBank(ViewBank):
    """Views from the test split's feature tables (the paper's protocol: a fixed dataset replayed).

    Keys are table rows. ``draw_targets`` draws a survey's N rows without replacement.

    Args:
        assets: loaded assets with the tables of every classifier used.
        device: torch device of the models.
        decision_batch: states per V-QF forward (:class:`ViewBank`).
    """

    def __init__(self, assets, *, device: str = "cpu", decision_batch: int = DECISION_BATCH) -> None:
        from learn.classifiers.imvp import IMVPBayesNet

        tables = assets.tables
        if not tables:
            raise ConfigError("replayed views need at least one feature table")
        reference = next(iter(tables.values()))
        self.classes = np.asarray(reference["classes"], np.int64)
        self.class_names = list(reference.get("class_names", ()))
        counts = {kind: _table_view_count(table) for kind, table in tables.items()}
        view_count = next(iter(counts.values()))
        if len(set(counts.values())) > 1:
            raise ConfigError(f"the feature tables disagree on the views per target: {counts}")
        class_count = len(self.class_names) or int(self.classes.max()) + 1
        imvp_net = None
        if "imvp" in tables:
            table = tables["imvp"]
            imvp_net = IMVPBayesNet(*(np.asarray(table[name], np.float64) for name in
                                      ("class_prior", "volume_given_class", "shape_cpt", "volume_obs_cpt")),
                                    view_count=view_count)
        super().__init__(view_count=view_count, class_count=class_count, policies=assets.policies,
                         imvp_net=imvp_net, device=device, decision_batch=decision_batch)
        self.classifiers = assets.classifiers
        self.row_count = int(self.classes.shape[0])
        # float16 in the files; converted once, as the env and the export did before classifying.
        self._features = {k: np.asarray(t["features"], np.float32) for k, t in tables.items() if "features" in t}
        self._angles = {k: np.asarray(t["angles_rad"], np.float64) for k, t in tables.items() if "angles_rad" in t}
        self._subset = {k: t["subset_probs"] for k, t in tables.items()
                        if k in ORDER_FREE_KINDS and "subset_probs" in t}
        self._sv = np.asarray(tables["sv"]["view_probs"], np.float32) if "sv" in tables else None
        self._shape = np.asarray(tables["imvp"]["shape_obs"], np.int64) if "imvp" in tables else None
        self._volume = np.asarray(tables["imvp"]["volume_obs"], np.int64) if "imvp" in tables else None

    def draw_targets(self, rng: np.random.Generator, count: int) -> SurveyTargets:
        """N distinct test targets for one survey (with replacement across surveys)."""
        if count > self.row_count:
            raise ConfigError(f"the feature tables hold {self.row_count} test targets, fewer than the "
                              f"{count} a survey needs: set target_count to {self.row_count} or fewer",
                              fields=("target_count",))
        rows = rng.choice(self.row_count, size=count, replace=False)
        return SurveyTargets(tuple(int(row) for row in rows), self.classes[rows])

    def ring_features(self, kind: str, key: Hashable, ring: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        if kind not in self._features:
            raise ConfigError(f"the {kind} feature table has no per-view features")
        ring = list(ring)
        angles = self._angles[kind][key, ring]
        relative = np.mod(angles - angles[0], 2.0 * math.pi)
        return self._features[kind][key, ring], relative.astype(np.float32)

    def sv_view_probs(self, key: Hashable, ring: Sequence[int]) -> np.ndarray:
        if self._sv is None:
            raise ConfigError("the sv feature table was not loaded")
        return self._sv[key, list(ring)]

    def imvp_observations(self, key: Hashable, ring: Sequence[int]) -> list:
        from learn.classifiers.imvp import Observation

        if self._shape is None:
            raise ConfigError("the imvp feature table was not loaded")
        return [Observation(int(r), int(self._shape[key, r]), int(self._volume[key, r])) for r in ring]

    def _compute_probs(self, kind: str, items: Sequence[Item]) -> np.ndarray:
        if kind in self._subset:
            table = self._subset[kind]
            masks = [sum(1 << r for r in ring) for _, ring in items]
            rows = [key for key, _ in items]
            return np.asarray(table[rows, masks], np.float32)
        return model_probs(self.classifiers[kind], [self.ring_features(kind, key, ring) for key, ring in items])


def _table_view_count(table: dict) -> int:
    """K of a feature table, from whichever per-view array it has."""
    for key in ("angles_rad", "view_probs", "shape_obs"):
        if key in table:
            return int(np.asarray(table[key]).shape[1])
    return int(round(math.log2(np.asarray(table["subset_probs"]).shape[1])))


def model_probs(classifier, view_sets: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """A frozen classifier on many view sets in one batch: float32 [Q, C].

    Args:
        classifier: ``learn.classifiers.frozen.FrozenClassifier``.
        view_sets: (features [n, F], angles_rad [n]) per set, rows in capture order.
    """
    if not view_sets:
        return np.zeros((0, classifier.class_count), np.float32)
    features = np.concatenate([f for f, _ in view_sets])
    angles = np.concatenate([a for _, a in view_sets])
    batch = np.repeat(np.arange(len(view_sets)), [len(a) for _, a in view_sets])
    return classifier.predict_proba_batch(features, angles, batch, len(view_sets))


def decide_ahead(bank: ViewBank, surveys: Sequence[tuple[SurveyGeometry, SurveyTargets, Any]],
                 policy_keys: Sequence[str], survey: SurveyConfig) -> int:
    """Makes every decision that the rows of a group of surveys will make, and (live) renders every
    view they will fly, one launch per decision step.

    Each contacted target of each survey and row is a chain of decisions: the row's policy picks
    slot 0, then, from the views captured so far, the next slot or STOP (``SurveyFlight.choose_slots``;
    the policy never sees the route, so the choices are those of the flight). A round asks every
    chain to go as far as it can: a chain that needs a view not rendered yet, or a V-QF decision
    not made yet, stops there and the view or decision is noted as due (:attr:`ViewBank.collecting`).
    Due decisions are made first, all chains' together (``ViewBank.decide_due``: forwards of
    ``decision_batch`` states), and the chains that waited for them asked again; chains waiting for
    views wait for the next launch. Once every waiting chain waits for views, every due view of every
    survey and row is rendered in one launch (at most ``LiveOptions.views_per_launch`` views a
    launch) over the group's scenes and encoded: a decision step (replayed views are always at hand:
    there are none). Chains are asked again from their start (decisions already made are cached,
    and a policy's draws come from the target's own generator, so asking again draws the same). A
    finished chain also asks for the views its row's classifier will see. Afterwards the flights and
    classifications of these surveys render nothing and make no V-QF forward: they find every view
    and decision cached.

    Args:
        bank: the bank whose surveys these are (``draw_targets`` made their targets).
        surveys: per survey, (its layout's ``planning.survey.survey_geometry``, its targets, its
            policy seed sequence).
        policy_keys: the rows' policies (``planning.evaluation.tables.POLICY_KEYS``).
        survey: the survey configuration.

    Returns:
        The decision steps that rendered views.
    """
    view_count = bank.view_count
    chains = []
    for geometry, targets, policy_seed in surveys:
        for key in policy_keys:
            if key == "single-pass" and bank.survey_views is not None:
                continue  # classified from the survey line's own crop, no OID view
            flight = SurveyFlight(geometry, make_view_policy(key, bank, targets), survey, policy_seed)
            chains.extend((flight, targets.keys[index], index) for index in flight.rings)
    bank.begin_group([targets for _, targets, _ in surveys])
    steps = 0
    parked = []  # chains waiting for views: asked again only after the next launch
    try:
        while chains or parked:
            deciding = []
            bank.collecting = True
            try:
                for chain in chains:
                    flight, key, index = chain
                    try:
                        slots = flight.choose_slots(index) or [0]  # no leg flown: slot 0 stands for the survey view
                        first = flight.rings[index][1]
                        bank.ensure_views(key, [(first + slot) % view_count for slot in slots])
                    except DecisionsPending:
                        deciding.append(chain)
                    except Pending:
                        parked.append(chain)
            finally:
                bank.collecting = False
            if deciding:
                bank.decide_due()  # these chains go on with their decisions before anything is rendered
                chains = deciding
            elif bank.render_due():
                steps += 1
                chains, parked = parked, []
            elif parked:
                raise RuntimeError("decide_ahead: chains wait for views, yet none is due")
            else:
                chains = []
    finally:
        bank.end_group()
    bank.decision_steps += steps
    return steps
