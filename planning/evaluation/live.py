"""Closed loop through the simulator: every view rendered when the planner asks for it.

The paper replayed a fixed dataset; here (``--views live``) each survey's N targets are new random
scenes, and a view exists only once a policy asks for the leg that images it:

1. *Targets*: target i of a survey draws its class (by the class weights of the data the
   classifiers were trained on) and its scene (``sonarsim.sample_scene``: size, pose, burial,
   Perlin terrain, materials) from ``default_rng(SeedSequence(entropy, spawn_key=(*survey_key,
   LIVE_STREAM, i)))``, the survey's seed sequence extended by a tag. The dataset draws target n
   from ``default_rng([dataset_seed, 0, n])``: another stream, so these scenes (and their terrains)
   were never seen in training.
2. *Views*: ring leg r of a target is the pass at heading ``oid_heading0_rad + 2 pi r / K`` (the
   planner's leg), rendered with ``sonarsim.SideScanRenderer`` at the sonar settings of the
   training data (the classifier sidecar's dataset config; optionally cheapened for CPU runs)
   with speckle seed ``SeedSequence(entropy, spawn_key=(*survey_key, LIVE_STREAM, i, r))`` and,
   where that data drew each view's noise level (``SceneRanges.view_noise_level``), a noise level
   drawn from ``SeedSequence(entropy, spawn_key=(*survey_key, LIVE_STREAM, i, r, NOISE_TAG))``.
   Surveys are taken in groups (``LiveOptions.batch_scenes`` scenes resident at once), and
   ``planning.evaluation.classified.decide_ahead`` asks every row's policy of every target of the group ahead of the
   flights: at each decision step the views due in all surveys and rows are rendered in one launch
   (a view depends only on its scene, heading and seeds, not on what shares its launch), and the
   flights then find every view cached. With ``batch_scenes=None`` each survey's views are
   rendered one request at a time instead (the same tables). When a row flies every leg (EXH),
   the first request for a target renders its whole ring. Views are stored as the dataset
   stores them (float16 by default) and encoded by every classifier's encoder
   (``FrozenClassifier.encode``) in zero-padded batches of ``LiveOptions.encode_batch`` views, so
   that a view's features do not depend on the views beside it; the images are then dropped, the
   features kept per (target, leg) for the rest of the run. V-QF's decisions are made in forwards
   of one fixed size (``ViewBank.decision_batch`` states, padded), in the replayed runs too, so that
   ``decide_ahead`` can make the decisions due in all surveys and rows together while a
   decision's Q-values stay the bits it has when made alone.
3. *Decisions and classification* are those of replayed views (``planning.evaluation.classified``), on these
   features: V-QF and IMVP on the fly, classifiers on the captured views in capture order;
   order-free classifiers run their model instead of a ``subset_probs`` look-up.

On a CPU keep runs small (``--seeds 1 --surveys 2``, or a cheap sonar with ``--live-rays-per-bin
1 --live-along-track-rays 1``); the full protocol wants ``--device cuda``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from planning.config import SurveyConfig
from sonarsim.core.errors import ConfigError
from planning.evaluation.assets import Assets
from planning.evaluation.classified import Item, Pending, SurveyTargets, ViewBank, model_probs

LIVE_STREAM = 0x4C495645
"""Tag ("LIVE") that separates live scenes' seed streams from every other use of a survey's seed."""
NOISE_TAG = 1
"""Last spawn-key word of a live view's noise-level stream (its speckle seed's key has none)."""

LIVE_NOTES: tuple[str, ...] = (
    "Live views: each survey's targets are new random scenes (class by the training data's class weights, "
    "sonarsim.sample_scene), drawn from the survey's seed sequence extended by the tag LIVE_STREAM, never "
    "from the dataset's streams, so neither targets nor terrains were seen in training.",
    "Live views: a view is rendered (sonarsim.SideScanRenderer, the training data's sonar unless overridden) when "
    "a policy first asks for its leg, at the leg's heading; with an EXH row in the run, a target's whole ring "
    "is rendered at its first request (identical pixels). The views due at one decision step in all surveys "
    "and rows are rendered in one launch (a view depends only on its scene, heading and seeds).",
    "Live views: features from each classifier's own encoder; order-free classifiers run their model "
    "(no subset_probs look-up); everything else as for replayed views.",
)


@dataclass(frozen=True)
class LiveOptions:
    """Live views: overrides of the sonar the checkpoints were trained with (for cheap CPU runs)."""

    image_size: int | None = None
    """Pixels per side of a rendered view (None: the training data's)."""
    rays_per_bin: int | None = None
    """Fan rays per range bin (None: the training data's)."""
    along_track_rays: int | None = None
    """Along-track rays per ping (None: the training data's)."""
    batch_scenes: int | None = 1024
    """Scenes resident on the device at once (a memory cap): surveys are taken in groups of
    ``batch_scenes // N`` and at each decision step the views due in all of a group's surveys and
    rows are rendered in one launch (``planning.evaluation.classified.decide_ahead``). None: one
    survey at a time, each view rendered when a policy first asks for it (the same tables)."""
    views_per_launch: int = 4096
    """Most views one render launch holds (a memory cap on its output buffers)."""
    encode_batch: int = 256
    """Views per encoder batch: every batch is zero-padded to this size, so that a view's features
    do not depend on how views were grouped (they do depend on this size, at float rounding)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return dataclasses.asdict(self)

    def __post_init__(self) -> None:
        if self.batch_scenes is not None and (isinstance(self.batch_scenes, bool) or self.batch_scenes < 1):
            raise ConfigError(f"live batch_scenes must be >= 1 or None (got {self.batch_scenes!r})")
        if isinstance(self.views_per_launch, bool) or self.views_per_launch < 1:
            raise ConfigError(f"live views_per_launch must be >= 1 (got {self.views_per_launch!r})")
        if isinstance(self.encode_batch, bool) or self.encode_batch < 1:
            raise ConfigError(f"live encode_batch must be >= 1 (got {self.encode_batch!r})")


class ViewsPending(Pending):
    """Raised by a collecting :class:`LiveBank` when a decision needs views not rendered yet; the
    views are noted as due (``planning.evaluation.classified.decide_ahead`` renders them and asks again)."""


def _dataset_config(assets: Assets):
    """The sonarsim dataset config the classifiers were trained on, and where it came from."""
    from sonarsim import DatasetConfig

    for kind, sidecar in assets.classifier_sidecars.items():
        config = (sidecar.get("dataset") or {}).get("config")
        if isinstance(config, dict):
            try:
                return DatasetConfig.from_dict(config), f"the dataset config in the {kind} checkpoint's sidecar"
            except (ConfigError, TypeError, ValueError):
                continue
    return DatasetConfig(), "sonarsim's defaults (the checkpoints record no sonarsim dataset config)"


class LiveBank(ViewBank):
    """Views rendered on demand for new random targets (see the module docstring).

    Keys are ``(survey serial, layout index)``.

    Args:
        assets: loaded classifiers and policies (no feature tables needed).
        survey: the survey configuration (ring headings, K).
        options: ``planning.evaluation.experiment.LiveOptions``, sonar overrides.
        device: torch device of the models and Warp device of the renderer (``cpu``, ``cuda``).
        prefetch_ring: render a target's whole ring at its first request.
    """

    def __init__(self, assets: Assets, survey: SurveyConfig, options, *, device: str = "cpu",
                 prefetch_ring: bool = False) -> None:
        from sonarsim import CLASS_NAMES, SideScanRenderer

        dataset, source = _dataset_config(assets)
        changes = {name: value for name, value in (("image_size", options.image_size),
                                                   ("rays_per_bin", options.rays_per_bin),
                                                   ("along_track_rays", options.along_track_rays))
                   if value is not None}
        try:
            self.sonar = dataset.sonar.replace(**changes)
        except ConfigError as error:
            raise ConfigError(f"live sonar: {error}") from None
        self.dataset = dataset
        self.sonar_source = source + (f", with {changes}" if changes else "")
        self.class_names = list(CLASS_NAMES)
        for kind, sidecar in assets.classifier_sidecars.items():
            names = (sidecar.get("dataset") or {}).get("class_names")
            if names and list(names) != self.class_names:
                raise ConfigError(f"the {kind} classifier was trained on classes {names}, the simulator renders "
                                  f"{self.class_names}")
        imvp = assets.classifiers.get("imvp")
        super().__init__(view_count=survey.view_count, class_count=len(self.class_names),
                         policies=assets.policies, imvp_net=None if imvp is None else imvp.model.bayes_net(),
                         device=device)
        self.classifiers = assets.classifiers
        weights = np.asarray(dataset.class_weights, np.float64)
        self._class_cumulative = np.cumsum(weights)
        self._last_class = int(np.flatnonzero(weights > 0)[-1])
        self.survey_config = survey
        self.options = options
        self.prefetch_ring = prefetch_ring
        warp_device = "cuda:0" if str(device) == "cuda" else str(device)
        self.renderer = SideScanRenderer(self.sonar, device=warp_device)
        self.warp_device = warp_device
        self._serial = 0
        self._surveys: dict[int, dict] = {}
        self._features: dict[tuple[str, Hashable, int], np.ndarray] = {}
        self._sv: dict[tuple[Hashable, int], np.ndarray] = {}
        self._obs: dict[tuple[Hashable, int], tuple[int, int]] = {}
        self.collecting = False
        """While True, :meth:`ensure_views` notes missing views as due and raises ViewsPending."""
        self._due: dict[Hashable, list[int]] = {}
        self._group: tuple | None = None  # (SceneBatch, {survey serial: its first scene}) of decide_ahead
        self.views_rendered = 0
        self.launches = 0
        self.render_s = 0.0
        self.encode_s = 0.0

    # -- targets --------------------------------------------------------------------------------
    def draw_targets(self, rng: np.random.Generator, count: int) -> SurveyTargets:
        """N new random scenes for one survey, from the survey generator's seed sequence."""
        from sonarsim import sample_scene

        root = rng.bit_generator.seed_seq
        serial = self._serial
        self._serial += 1
        specs, classes = [], []
        for index in range(count):
            child = np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, LIVE_STREAM, index))
            target_rng = np.random.default_rng(child)
            drawn = int(np.searchsorted(self._class_cumulative, target_rng.random() * self._class_cumulative[-1],
                                        side="right"))
            class_index = min(drawn, self._last_class)
            specs.append(sample_scene(target_rng, self.class_names[class_index],
                                      materials=self.sonar.materials, terrain_kind=self.dataset.terrain,
                                      ranges=self.dataset.scene))
            classes.append(class_index)
        self._surveys[serial] = {"specs": specs, "root": root, "scenes": None}
        return SurveyTargets(tuple((serial, i) for i in range(count)), np.asarray(classes, np.int64))

    def end_survey(self) -> None:
        """Frees the finished surveys' scenes on the device (their features stay cached)."""
        super().end_survey()
        for survey in self._surveys.values():
            survey["scenes"] = None

    # -- rendering and encoding -----------------------------------------------------------------
    def _speckle_seed(self, root: np.random.SeedSequence, index: int, ring: int) -> int:
        child = np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, LIVE_STREAM, index, ring))
        return int(child.generate_state(1)[0]) & 0x7FFFFFFF

    def _noise_levels(self, root: np.random.SeedSequence, index: int, rings: Sequence[int]):
        """Each leg's noise level where the training data drew one per view, else None."""
        from sonarsim import draw_view_noise_levels

        if self.dataset.scene.view_noise_level is None:
            return None
        levels = []
        for ring in rings:
            child = np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, LIVE_STREAM, index, ring, NOISE_TAG))
            levels.append(draw_view_noise_levels(np.random.default_rng(child), self.dataset.scene, 1)[0])
        return np.asarray(levels, np.float32)

    def ensure_views(self, key: Hashable, ring: Sequence[int]) -> None:
        """Makes sure the views ``ring`` of target ``key`` are rendered and encoded (the whole ring
        if prefetching): at once, or, while :attr:`collecting`, by noting them as due and raising
        :class:`ViewsPending`."""
        anchor = next(iter(self.classifiers))
        wanted = range(self.view_count) if self.prefetch_ring else ring
        missing = [r for r in dict.fromkeys(wanted) if (anchor, key, r) not in self._features]
        if not missing:
            return
        if self.collecting:
            due = self._due.setdefault(key, [])
            due.extend(r for r in missing if r not in due)
            raise ViewsPending(key)
        self._render({key: missing})

    def render_due(self) -> int:
        """Renders and encodes every view noted as due; returns how many."""
        due, self._due = self._due, {}
        if due:
            self._render(due)
        return sum(len(rings) for rings in due.values())

    def begin_group(self, surveys: Sequence[SurveyTargets]) -> None:
        """Builds the scenes of these surveys' targets on the device in one batch, for :meth:`render_due`."""
        specs, first = [], {}
        for serial in dict.fromkeys(targets.keys[0][0] for targets in surveys):
            first[serial] = len(specs)
            specs.extend(self._surveys[serial]["specs"])
        started = time.perf_counter()
        self._group = (self.renderer.build_scenes(specs), first)
        self.render_s += time.perf_counter() - started

    def end_group(self) -> None:
        """Frees the group's scenes (the features stay cached) and forgets what was due."""
        super().end_group()
        self._group = None
        self._due.clear()

    def _scenes(self, keys: Sequence[Hashable]):
        """The resident scenes holding targets ``keys`` and each one's index among them."""
        if self._group is not None and all(serial in self._group[1] for serial, _ in keys):
            scenes, first = self._group
            return scenes, [first[serial] + index for serial, index in keys]
        serials = {serial for serial, _ in keys}
        if len(serials) != 1:
            raise ValueError("views of several surveys are rendered from a group's scenes (begin_group)")
        survey = self._surveys[keys[0][0]]
        if survey["scenes"] is None:
            survey["scenes"] = self.renderer.build_scenes(survey["specs"])
        return survey["scenes"], [index for _, index in keys]

    def _render(self, requests: dict[Hashable, list[int]]) -> None:
        """Renders ``requests`` (target key -> ring indices), at most ``views_per_launch`` views a
        launch, and encodes them with every classifier."""
        views = [(key, r) for key, rings in requests.items() for r in rings]
        step = self.options.views_per_launch
        for start in range(0, len(views), step):
            self._render_chunk(views[start:start + step])

    def _render_chunk(self, views: list[tuple[Hashable, int]]) -> None:
        started = time.perf_counter()
        scenes, scene_index = self._scenes([key for key, _ in views])
        heading0 = self.survey_config.oid_heading0_rad
        headings = [math.fmod(heading0 + 2.0 * math.pi * r / self.view_count, 2.0 * math.pi) for _, r in views]
        roots = [self._surveys[serial]["root"] for (serial, _), _ in views]
        seeds = [self._speckle_seed(root, index, r) for root, ((_, index), r) in zip(roots, views)]
        levels = [self._noise_levels(root, index, [r]) for root, ((_, index), r) in zip(roots, views)]
        rendered = self.renderer.render(scenes, scene_index=scene_index, heading_rad=headings, seeds=seeds,
                                        noise_level=None if levels[0] is None else np.concatenate(levels))
        # Stored as the dataset stores views (float16 by default), so the encoders see the same values.
        images = np.array(rendered.image.numpy(), dtype=self.dataset.dtype, copy=True).astype(np.float32)
        self.views_rendered += len(views)
        self.launches += 1
        self.render_s += time.perf_counter() - started
        started = time.perf_counter()
        block = self.options.encode_batch
        for start in range(0, len(views), block):
            self._encode(views[start:start + block], images[start:start + block])
        self.encode_s += time.perf_counter() - started

    @torch.no_grad()
    def _encode(self, views: list[tuple[Hashable, int]], images: np.ndarray) -> None:
        """Every classifier's features (and SV's probabilities, IMVP's observations) of at most
        ``encode_batch`` views, computed as one zero-padded batch of exactly ``encode_batch``: a
        view's values then do not depend on which views share its batch (a batch's size changes
        the float sums of convolutions and matrix products, its other members do not)."""
        block = self.options.encode_batch
        padded = np.zeros((block, *images.shape[1:]), np.float32)
        padded[:len(views)] = images
        for kind, classifier in self.classifiers.items():
            features = classifier.encode(padded)
            for (key, r), row in zip(views, features):
                self._features[kind, key, r] = row
            tensor = torch.as_tensor(features, dtype=torch.float32, device=classifier.device)
            if kind == "sv":
                probs = torch.softmax(classifier.model.view_logits(tensor), dim=-1).cpu().numpy()
                for (key, r), row in zip(views, probs):
                    self._sv[key, r] = row
            elif kind == "imvp":
                shape, volume = classifier.model.observations(tensor)
                for (key, r), s, v in zip(views, shape.cpu().tolist(), volume.cpu().tolist()):
                    self._obs[key, r] = (int(s), int(v))

    def view_seconds(self) -> float:
        return self.render_s + self.encode_s + getattr(self.survey_views, "render_s", 0.0)

    # -- the bank's views -----------------------------------------------------------------------
    def ring_features(self, kind: str, key: Hashable, ring: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        if kind not in self.classifiers:
            raise ConfigError(f"the {kind} classifier was not loaded")
        self.ensure_views(key, ring)
        features = np.stack([self._features[kind, key, r] for r in ring]).astype(np.float32)
        first = ring[0]
        angles = np.array([2.0 * math.pi * ((r - first) % self.view_count) / self.view_count for r in ring])
        return features, angles.astype(np.float32)

    def sv_view_probs(self, key: Hashable, ring: Sequence[int]) -> np.ndarray:
        if "sv" not in self.classifiers:
            raise ConfigError("the sv classifier was not loaded")
        self.ensure_views(key, ring)
        return np.stack([self._sv[key, r] for r in ring])

    def imvp_observations(self, key: Hashable, ring: Sequence[int]) -> list:
        from learn.classifiers.imvp import Observation

        if "imvp" not in self.classifiers:
            raise ConfigError("the imvp classifier was not loaded")
        self.ensure_views(key, ring)
        return [Observation(int(r), *self._obs[key, r]) for r in ring]

    def _compute_probs(self, kind: str, items: Sequence[Item]) -> np.ndarray:
        return model_probs(self.classifiers[kind], [self.ring_features(kind, key, ring) for key, ring in items])

    def describe(self) -> dict:
        """What the live run rendered, how, and how long it took (for the result JSON)."""
        sonar = self.sonar
        return {
            "sonar": sonar.to_dict(),
            "sonar_source": self.sonar_source,
            "sonar_summary": (f"{sonar.image_size} px, {sonar.rays_per_bin} x {sonar.along_track_rays} rays per "
                              f"pixel, {sonar.physics} physics"),
            "class_weights": list(self.dataset.class_weights),
            "terrain": self.dataset.terrain,
            "scene_ranges": self.dataset.scene.to_dict(),
            "image_dtype": self.dataset.dtype,
            "renderer_device": self.warp_device,
            "prefetch_ring": self.prefetch_ring,
            "encode_batch": self.options.encode_batch,
            "views_rendered": self.views_rendered,
            "render_launches": self.launches,
            "batching": {"batch_scenes": self.options.batch_scenes, "views_per_launch": self.options.views_per_launch,
                         "decision_steps": self.decision_steps, "decision_batch": self.decision_batch,
                         "vqf_forwards": self.vqf_forwards},
            "render_s": round(self.render_s, 3),
            "encode_s": round(self.encode_s, 3),
            "survey_crops_s": round(getattr(self.survey_views, "render_s", 0.0), 3),
            "decision_s": {kind: round(seconds, 3) for kind, seconds in self.decision_seconds.items()},
            "stage_s": {name: round(seconds, 3) for name, seconds in self.stage_seconds.items()},
            "decisions": dict(self.decision_counts),
            "seed_streams": "target i: SeedSequence(survey entropy, spawn_key=(*survey key, LIVE_STREAM, i)); "
                            "view r: spawn_key=(..., LIVE_STREAM, i, r); LIVE_STREAM = 0x4C495645; "
                            "view r's noise level, where drawn: spawn_key=(..., LIVE_STREAM, i, r, 1)",
        }

