"""The Single Pass LM row from the survey's own view: each contact's crop of the survey line's swath.

The single pass classifies the one image the lawnmower took of a contact: its survey line's swath
where the line passed the target, at the real across-track distance (anywhere from near nadir to
the 50 m edge), the survey's height from bottom (10 m) and the swath's resolution
(``sonarsim.survey.views``). Two sources of those crops, as for the OID views:

- **live** (``--views live``): :class:`LiveSurveyViews` renders the crop of each contact of each
  survey for the live scene, at the line's heading and the target's signed across-track distance
  (contact record and lawnmower), and the SV classifier classifies it;
- **replay**: :class:`ReplaySurveyViews` reads a bank (``assets/features/sv.survey-views.npz``,
  :func:`build_survey_view_bank`) that holds, for every test-split target, the SV classifier's
  probabilities on its crop at each across-track range bin (0-5 m, ..., 45-50 m; crop at the bin's
  centre, to port of a line along the target's first stored heading, so at the stored view 0's
  aspect); a contact reads its target's row at the bin of its across-track distance. Made by::

      python -m planning survey-views --out assets/features/sv.survey-views.npz \\
          --report results/performance/survey_views_cpu.md [--rows 200] [--device cuda]

  which also writes the accuracy by range bin beside the OID views' (:func:`accuracy_report`).

Without a bank in the assets, a replayed Single Pass LM row falls back to the closest OID leg's
view and the result's provenance says so (``single_pass_views``).
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from planning.config import SurveyConfig
from sonarsim.core.errors import ConfigError

BANK_FORMAT = "planning.survey-views/2"
"""Format tag of the bank; 2: the crops rendered in the training data's physics version (version 1
rendered every line in 'legacy' physics whatever the views')."""
RANGE_BIN_EDGES_M = tuple(float(v) for v in np.arange(0.0, 50.0 + 1e-9, 5.0))
"""Across-track range bins of the bank [m]: [0, 5), [5, 10), ..., [45, 50]."""
SURVEY_VIEW_TAG = 0x53565657
"""Tag ("SVVW") of the survey crops' seed streams."""


def bank_path(assets_dir: str | os.PathLike) -> Path:
    """Where an assets folder keeps the survey-view bank."""
    return Path(assets_dir) / "features" / "sv.survey-views.npz"


def contact_geometry(record, plan) -> tuple[float, float]:
    """(heading of the contact's survey line [rad], target's signed across-track distance from it,
    positive to port [m]) of a contacted target."""
    leg = plan.legs[record.contact.leg_index]
    _, across = leg.track_coordinates(np.asarray([record.xy_m], np.float64))
    return float(leg.heading_rad), float(across[0])


def range_bin(across_m: float, edges: Sequence[float] = RANGE_BIN_EDGES_M) -> int:
    """Index of the bank's range bin holding an across-track distance (the last bin takes the edge)."""
    return int(np.clip(np.searchsorted(edges, abs(across_m), side="right") - 1, 0, len(edges) - 2))


def crop_across_m(across_m: float, range_m: float, patch_size_m: float) -> float:
    """Where a live crop is rendered: the contact's signed across-track distance, moved in to the
    last whole patch of the swath where the target lies within half a patch of its far edge (a
    contact detected at 49.9 m of a 50 m swath is rendered 1.5 m nearer, at 48.5 m, centred in its
    crop; the bank's bins sit at 2.5 m steps, so this is finer than the replayed row)."""
    limit = range_m - patch_size_m / 2 - 1e-3
    return float(np.clip(across_m, -limit, limit))


def crop_swath_config(dataset, survey: SurveyConfig):
    """The survey sonar of the Single Pass crops: the training data's physics (``dataset.sonar``,
    its physics version included) at the survey's range, height from bottom and speed. (The
    lawnmower's own swath, ``survey_plan.swath_config_for``, keeps the renderer's defaults.)"""
    from sonarsim.survey.spec import SwathConfig

    return SwathConfig.from_sonar(dataset.sonar, range_m=survey.sensor_range_m, altitude_m=survey.survey_altitude_m,
                                  speed_mps=survey.speed_mps)


def _crop_images(requests, swath, sonar, dtype: str, device: str) -> np.ndarray:
    """Crops as the classifiers see views: the dataset's patch and image size, stored as the dataset
    stores views (float16 by default), float32 [n, H, W]."""
    from sonarsim.survey.views import render_survey_views

    views = render_survey_views(requests, swath, patch_size_m=sonar.patch_size_m, image_size=sonar.image_size,
                                device=device)
    return np.array(np.stack([v.image for v in views]), dtype=dtype).astype(np.float32)


def sv_probs(classifier, images: np.ndarray) -> np.ndarray:
    """The SV classifier's class probabilities of single views, float32 [n, C]."""
    import torch

    features = classifier.encode(images)
    with torch.no_grad():
        tensor = torch.as_tensor(features, dtype=torch.float32, device=classifier.device)
        return torch.softmax(classifier.model.view_logits(tensor), dim=-1).cpu().numpy().astype(np.float32)


class ReplaySurveyViews:
    """Single-pass probabilities from the bank: the contact's target row at its range bin."""

    source = "survey-geometry bank"

    def __init__(self, path: Path, assets, plan, *, table_rows: np.ndarray):
        with np.load(path, allow_pickle=False) as data:
            bank = {key: data[key] for key in data.files}
        from planning.evaluation.assets import AssetError, display_path

        shown = display_path(path)
        if str(bank.get("format")) != BANK_FORMAT:
            raise AssetError(f"{shown} is not a survey-view bank ({BANK_FORMAT}; got {str(bank.get('format'))!r}): "
                             "make it again with python -m planning survey-views")
        expected = assets.classifier_sidecars["sv"]["weights_sha256"]
        if str(bank["checkpoint_sha256"]) != expected:
            raise AssetError(f"{shown} was made with another sv checkpoint than the shipped one: make it again with "
                             "python -m planning survey-views")
        rows = {int(n): i for i, n in enumerate(bank["target_index"])}
        missing = [int(n) for n in table_rows if int(n) not in rows]
        if missing:
            raise AssetError(f"{shown} lacks {len(missing)} test targets (e.g. target {missing[0]}): make it for "
                             "every row (python -m planning survey-views without --rows)")
        self.path, self.plan = path, plan
        self.bank_row = np.array([rows[int(n)] for n in table_rows], np.int64)  # feature-table row -> bank row
        self.edges = tuple(float(v) for v in bank["range_bin_edges_m"])
        self.probs = np.asarray(bank["view_probs"], np.float32)

    def predict(self, keys: Sequence, records: Sequence) -> np.ndarray:
        out = []
        for key, record in zip(keys, records):
            _, across = contact_geometry(record, self.plan)
            out.append(int(np.argmax(self.probs[self.bank_row[key], range_bin(across, self.edges)])))
        return np.asarray(out, np.int64)


class LiveSurveyViews:
    """Single-pass probabilities of crops rendered for the live scenes (``planning.live.LiveBank``)."""

    source = "survey-geometry crops rendered live"

    def __init__(self, bank, survey: SurveyConfig, plan):
        self.bank, self.plan = bank, plan
        self.swath = crop_swath_config(bank.dataset, survey)
        self.rendered = 0
        self.render_s = 0.0
        """Seconds spent rendering and classifying crops (for the live run's record)."""
        self._predicted: dict = {}  # key -> class: SR and ASR rows of a survey share the contact's crop

    def predict(self, keys: Sequence, records: Sequence) -> np.ndarray:
        import time

        missing = [(key, record) for key, record in zip(keys, records) if key not in self._predicted]
        if missing:
            started = time.perf_counter()
            found = self._classify([k for k, _ in missing], [r for _, r in missing])
            self._predicted.update(zip([k for k, _ in missing], found.tolist()))
            self.render_s += time.perf_counter() - started
        return np.asarray([self._predicted[key] for key in keys], np.int64)

    def _classify(self, keys: Sequence, records: Sequence) -> np.ndarray:
        from sonarsim import draw_view_noise_levels
        from sonarsim.survey.views import SurveyViewRequest

        from planning.evaluation.live import LIVE_STREAM

        bank = self.bank
        requests = []
        for (serial, index), record in zip(keys, records):
            survey = bank._surveys[serial]
            root = survey["root"]
            heading, across = contact_geometry(record, self.plan)
            across = crop_across_m(across, self.swath.range_m, bank.sonar.patch_size_m)
            stream = np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, LIVE_STREAM, index, SURVEY_VIEW_TAG))
            seed = int(stream.generate_state(1)[0]) & 0x7FFFFFFF
            levels = draw_view_noise_levels(np.random.default_rng(stream.spawn(1)[0]), bank.dataset.scene, 1)
            requests.append(SurveyViewRequest(survey["specs"][index], heading, across, seed,
                                              None if levels is None else float(levels[0])))
        if not requests:
            return np.zeros(0, np.int64)
        images = _crop_images(requests, self.swath, bank.sonar, bank.dataset.dtype, bank.warp_device)
        self.rendered += len(requests)
        return np.argmax(sv_probs(bank.classifiers["sv"], images), axis=1).astype(np.int64)


def attach_survey_views(evaluator) -> str:
    """Gives the evaluator's bank its single-pass source (``bank.survey_views``); returns a line for
    the provenance saying which views the Single Pass LM row classifies."""
    bank, config = evaluator.bank, evaluator.config
    if not any(m.policy == "single-pass" for m in evaluator.methods) or "sv" not in evaluator.assets.classifiers:
        return "not run"
    if evaluator.live:
        bank.survey_views = LiveSurveyViews(bank, config.survey, evaluator.plan)
        return bank.survey_views.source
    path = bank_path(config.assets_dir)
    if not path.is_file():
        return (f"closest OID leg's view (no survey-view bank at {path}; make one with python -m planning survey-views)")
    from learn.classifiers.checkpoint import file_sha256

    assets = evaluator.assets
    table_rows = np.asarray(assets.tables["sv"]["target_index"], np.int64)
    bank.survey_views = ReplaySurveyViews(path, assets, evaluator.plan, table_rows=table_rows)
    assets.files[assets.layout.relative(path)] = {"sha256": file_sha256(path), "bytes": path.stat().st_size}
    return f"{ReplaySurveyViews.source} ({path.name})"


# -- making the bank ---------------------------------------------------------------------------
def build_survey_view_bank(assets, survey: SurveyConfig, *, rows: int | None = None, device: str = "cpu",
                           progress: bool = False, chunk: int = 64) -> dict[str, Any]:
    """SV probabilities of every (or the first ``rows``) test target's survey crop in every range bin.

    Returns:
        The bank's arrays: ``view_probs`` float16 [rows, bins, C], ``target_index``, ``classes``,
        ``oid_view_probs`` (the SV table's view 0, for comparison), ``range_bin_edges_m``,
        ``range_m`` (crop centres), ``slant_range_m``, ``grazing_deg`` and provenance.
    """
    import json

    from sonarsim.dataset import draw_target
    from sonarsim.core.provenance import provenance_record
    from sonarsim.survey.views import SurveyViewRequest

    from planning.evaluation.live import _dataset_config

    # the code that renders the bank, whatever is committed meanwhile
    provenance = provenance_record(device=str(device), argv=sys.argv)
    dataset, source = _dataset_config(assets)
    table = assets.tables["sv"]
    target_index = np.asarray(table["target_index"], np.int64)[: rows or None]
    swath = crop_swath_config(dataset, survey)
    edges = np.asarray(RANGE_BIN_EDGES_M)
    centres = 0.5 * (edges[:-1] + edges[1:])
    classifier = assets.classifiers["sv"]
    jobs = [(i, j) for i in range(len(target_index)) for j in range(len(centres))]
    probs = np.zeros((len(target_index), len(centres), classifier.class_count), np.float32)
    draws = {}
    for start in range(0, len(jobs), chunk):
        requests = []
        for i, j in jobs[start:start + chunk]:
            n = int(target_index[i])
            draw = draws.get(n) or draws.setdefault(n, draw_target(dataset, n))
            seed = int(np.random.SeedSequence([dataset.seed, SURVEY_VIEW_TAG, n, j]).generate_state(1)[0]) & 0x7FFFFFFF
            noise = None if draw.noise_levels is None else float(draw.noise_levels[0])
            requests.append(SurveyViewRequest(draw.scene, math.radians(float(draw.thetas_deg[0])), float(centres[j]),
                                              seed, noise))
        images = _crop_images(requests, swath, dataset.sonar, dataset.dtype, device)
        for (i, j), p in zip(jobs[start:start + chunk], sv_probs(classifier, images)):
            probs[i, j] = p
        if progress:
            print(f"survey views: {min(start + chunk, len(jobs))}/{len(jobs)}", file=sys.stderr)
    h = swath.altitude_m
    return {
        "format": np.array(BANK_FORMAT),
        "view_probs": probs.astype(np.float16),
        "target_index": target_index,
        "classes": np.asarray(table["classes"], np.int64)[: len(target_index)],
        "oid_view_probs": np.asarray(table["view_probs"], np.float32)[: len(target_index), 0].astype(np.float16),
        "range_bin_edges_m": edges,
        "range_m": centres,
        "slant_range_m": np.hypot(centres, h),
        "grazing_deg": np.degrees(np.arctan2(h, centres)),
        "altitude_m": np.array(h),
        "checkpoint_sha256": np.array(assets.classifier_sidecars["sv"]["weights_sha256"]),
        "swath_config": np.array(json.dumps(swath.to_dict())),
        "dataset_config_source": np.array(source),
        "commit": np.array(provenance["commit"]),
        "device": np.array(str(device)),
        "provenance_json": np.array(json.dumps(provenance)),
    }


def accuracy_report(bank: dict[str, Any]) -> str:
    """Markdown: the SV classifier's accuracy on survey crops per across-track range bin, beside its
    accuracy on the same targets' OID views (view 0: HFB 3 m, 12 m range, 2.5 cm pixels)."""
    classes = np.asarray(bank["classes"])
    survey = np.argmax(np.asarray(bank["view_probs"], np.float32), axis=2) == classes[:, None]
    oid = float(np.mean(np.argmax(np.asarray(bank["oid_view_probs"], np.float32), axis=1) == classes))
    edges, slant, grazing = bank["range_bin_edges_m"], bank["slant_range_m"], bank["grazing_deg"]
    n = len(classes)
    sd = lambda p: math.sqrt(max(p * (1 - p), 0.0) / max(n, 1))  # noqa: E731
    lines = [f"## Single Pass LM views: SV accuracy on survey-geometry crops by range ({bank['device']})", "",
             f"SV accuracy on {n} test targets: survey-geometry crops (HFB {float(bank['altitude_m']):g} m) by "
             f"across-track range, beside the same targets' OID view (view 0) accuracy {oid:.3f} +- {sd(oid):.3f}.",
             "", "| across-track range [m] | slant range [m] | grazing [deg] | survey crop accuracy | OID view accuracy |",
             "|---|---|---|---|---|"]
    for j in range(survey.shape[1]):
        acc = float(survey[:, j].mean())
        lines.append(f"| {edges[j]:g}-{edges[j + 1]:g} | {slant[j]:.1f} | {grazing[j]:.1f} | {acc:.3f} +- {sd(acc):.3f} "
                     f"| {oid:.3f} |")
    overall = float(survey.mean())
    lines += ["", f"Over all bins (a uniformly placed target's expected single-pass accuracy): {overall:.3f}; "
              f"OID view: {oid:.3f}. +- is the binomial standard error.",
              f"Commit {bank['commit']}, device {bank['device']}, swath config: {bank['swath_config']}."]
    return "\n".join(lines) + "\n"
