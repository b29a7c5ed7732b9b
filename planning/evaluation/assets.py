"""The trained files a survey evaluation needs, and the checks made before any survey runs.

An assets folder (``--assets DIR``; by default the repository's ``assets/``, found from this
package's location, never from the working directory) holds::

    classifiers/{kind}.pt + {kind}.json       learn checkpoints (learn.checkpoint), kind in
                                              gmvatr-avg, gmvatr, view-gcn, sv, imvp
    features/{kind}.test-features.npz         python -m learn export-features --split test
    policies/vqf-{kind}.pt + vqf-{kind}.json  V-QF checkpoints (learn.checkpoint), kind in gmvatr-avg, gmvatr

Only the files of the methods asked for are needed; replayed views need the feature tables, live
views (rendered on demand) only the checkpoints. Every check fails with one line
(:class:`AssetError`), which the CLI prints as ``error: ...`` with exit status 2:

- a missing file: the file, and the command that makes it;
- a checkpoint whose weights do not match its sidecar's hash, or that holds another model kind
  than its name says (learn's own checks, reworded to one line);
- a feature table exported from another checkpoint (its ``checkpoint_sha256`` is not the
  checkpoint sidecar's ``weights_sha256``): both files;
- a V-QF policy trained on another classifier's features (its sidecar's
  ``data.train.checkpoint_sha256``): both files;
- feature tables of different test targets (``target_index`` differs): both files.

torch, torch_geometric and pgmpy are imported by :func:`load_assets`, not by this module.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import PlanningError

CLASSIFIER_KINDS: tuple[str, ...] = ("gmvatr-avg", "gmvatr", "view-gcn", "sv", "imvp")
"""Classifiers of the paper's Tables I and II, by ``learn.config.ModelKind`` value."""
POLICY_KINDS: tuple[str, ...] = ("gmvatr-avg", "gmvatr")
"""Classifiers that have a V-QF policy (trained on their frozen features)."""


class AssetError(PlanningError):
    """A shipped checkpoint or feature table is missing, corrupted or does not match another."""


def default_assets_dir() -> Path:
    """The repository's ``assets/`` folder, beside the ``planning`` package."""
    return Path(__file__).resolve().parents[2] / "assets"


def display_path(path: str | os.PathLike) -> str:
    """A path as a user would type it: relative to the working directory when inside it."""
    path = Path(path)
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


@dataclass(frozen=True)
class AssetLayout:
    """Where each file lives inside an assets folder."""

    root: Path
    """The assets folder."""

    def classifier(self, kind: str) -> Path:
        """Checkpoint weights of a classifier, ``classifiers/{kind}.pt``."""
        return self.root / "classifiers" / f"{kind}.pt"

    def features(self, kind: str) -> Path:
        """Test-split feature table of a classifier, ``features/{kind}.test-features.npz``."""
        return self.root / "features" / f"{kind}.test-features.npz"

    def policy(self, kind: str) -> Path:
        """V-QF checkpoint trained on a classifier's features, ``policies/vqf-{kind}.pt``."""
        return self.root / "policies" / f"vqf-{kind}.pt"

    def relative(self, path: Path) -> str:
        """``path`` relative to the assets folder (how files are named in results)."""
        try:
            return path.relative_to(self.root).as_posix()
        except ValueError:
            return str(path)


@dataclass
class Assets:
    """Loaded and cross-checked assets."""

    layout: AssetLayout
    """Where they came from."""
    classifiers: dict[str, Any] = field(default_factory=dict)
    """kind -> ``learn.frozen.FrozenClassifier`` (eval mode, on the requested device)."""
    classifier_sidecars: dict[str, dict] = field(default_factory=dict)
    """kind -> the checkpoint's sidecar (provenance)."""
    tables: dict[str, dict] = field(default_factory=dict)
    """kind -> feature table (``learn.export_features.load_feature_table``)."""
    policies: dict[str, Any] = field(default_factory=dict)
    """kind -> ``learn.vqf.ViewQNetwork`` (eval mode)."""
    policy_sidecars: dict[str, dict] = field(default_factory=dict)
    """kind -> the V-QF checkpoint's sidecar."""
    files: dict[str, dict] = field(default_factory=dict)
    """File name relative to the assets folder -> ``{"sha256", "bytes"}``."""


def _missing(path: Path, hint: str) -> AssetError:
    return AssetError(f"missing {display_path(path)} ({hint})")


def _train_hint(layout: AssetLayout, kind: str) -> str:
    return (f"train it with: python -m learn train --model {kind} --data DATA "
            f"--out {display_path(layout.classifier(kind))}")


def _export_hint(layout: AssetLayout, kind: str) -> str:
    return (f"export it with: python -m learn export-features --checkpoint "
            f"{display_path(layout.classifier(kind))} --data DATA --split test "
            f"--out {display_path(layout.features(kind))}")


def _policy_hint(layout: AssetLayout, kind: str) -> str:
    return (f"train it with: python -m learn train-policy --classifier {display_path(layout.classifier(kind))} "
            f"--data DATA --out {display_path(layout.policy(kind))}")


def check_files_exist(
    layout: AssetLayout, *, classifier_kinds: Iterable[str], table_kinds: Iterable[str],
    policy_kinds: Iterable[str],
) -> None:
    """Fails on the first file that is not there, before anything heavy is loaded.

    Raises:
        AssetError: ``missing PATH (how to make it)``.
    """
    for kind in classifier_kinds:
        weights = layout.classifier(kind)
        if not weights.is_file():
            raise _missing(weights, _train_hint(layout, kind))
        sidecar = weights.with_suffix(".json")
        if not sidecar.is_file():
            raise _missing(sidecar, f"the sidecar of {display_path(weights)}; {_train_hint(layout, kind)}")
    for kind in table_kinds:
        table = layout.features(kind)
        if not table.is_file():
            raise _missing(table, _export_hint(layout, kind))
    for kind in policy_kinds:
        weights = layout.policy(kind)
        if not weights.is_file():
            raise _missing(weights, _policy_hint(layout, kind))
        sidecar = weights.with_suffix(".json")
        if not sidecar.is_file():
            raise _missing(sidecar, f"the sidecar of {display_path(weights)}; {_policy_hint(layout, kind)}")


_TABLE_KEYS: dict[str, tuple[str, ...]] = {
    # What each classifier's rows read from its table (learn.export_features's layout).
    "gmvatr-avg": ("features", "angles_rad", "classes", "target_index"),
    "gmvatr": ("features", "subset_probs", "angles_rad", "classes", "target_index"),
    "view-gcn": ("subset_probs", "classes", "target_index"),
    "sv": ("view_probs", "classes", "target_index"),
    "imvp": ("shape_obs", "volume_obs", "class_prior", "volume_given_class", "shape_cpt", "volume_obs_cpt",
             "classes", "target_index"),
}


def load_assets(
    root: str | os.PathLike,
    *,
    classifier_kinds: Iterable[str],
    table_kinds: Iterable[str] = (),
    policy_kinds: Iterable[str] = (),
    device: str = "cpu",
) -> Assets:
    """Finds, loads and cross-checks the files of some classifiers, tables and V-QF policies.

    Args:
        root: the assets folder.
        classifier_kinds: classifiers to load (each also verified against its sidecar's hash).
        table_kinds: test feature tables to load (replayed views).
        policy_kinds: V-QF policies to load, by the classifier they were trained on.
        device: torch device of the loaded models.

    Returns:
        The loaded assets with the hash of every file.

    Raises:
        AssetError: one line naming the file (or the two files) and the problem.
    """
    layout = AssetLayout(Path(root))
    classifier_kinds = list(dict.fromkeys(classifier_kinds))
    table_kinds = list(dict.fromkeys(table_kinds))
    policy_kinds = list(dict.fromkeys(policy_kinds))
    for kind in [*classifier_kinds, *table_kinds, *policy_kinds]:
        if kind not in CLASSIFIER_KINDS:
            raise AssetError(f"unknown classifier kind {kind!r}: choose from {', '.join(CLASSIFIER_KINDS)}")
    if not layout.root.is_dir():
        raise AssetError(f"assets folder {display_path(layout.root)} does not exist: pass --assets DIR")
    # A policy's features and a table's rows come from the classifier of the same kind, so both
    # need that classifier's checkpoint to be checked against.
    classifier_kinds = list(dict.fromkeys([*classifier_kinds, *table_kinds, *policy_kinds]))
    check_files_exist(layout, classifier_kinds=classifier_kinds, table_kinds=table_kinds, policy_kinds=policy_kinds)

    from learn.checkpoint import file_sha256
    from learn.errors import LearnError
    from learn.export_features import load_feature_table
    from learn.frozen import FrozenClassifier

    assets = Assets(layout)
    for kind in classifier_kinds:
        path = layout.classifier(kind)
        try:
            frozen = FrozenClassifier.from_checkpoint(path, device=device)
        except LearnError as error:
            raise AssetError(str(error)) from None
        found = frozen.model.config.kind.value
        if found != kind:
            raise AssetError(f"{display_path(path)} holds a {found} classifier, expected {kind}")
        from learn.checkpoint import read_sidecar

        sidecar = read_sidecar(path)
        assets.classifiers[kind] = frozen
        assets.classifier_sidecars[kind] = sidecar
        assets.files[layout.relative(path)] = {"sha256": sidecar["weights_sha256"], "bytes": path.stat().st_size}

    reference: tuple[Path, Any] | None = None
    for kind in table_kinds:
        path = layout.features(kind)
        try:
            table = load_feature_table(path)
        except LearnError as error:
            raise AssetError(str(error)) from None
        checkpoint = layout.classifier(kind)
        expected = assets.classifier_sidecars[kind]["weights_sha256"]
        if str(table.get("checkpoint_sha256")) != expected:
            raise AssetError(
                f"{display_path(path)} was exported from another checkpoint than {display_path(checkpoint)} "
                f"(table checkpoint_sha256 {str(table.get('checkpoint_sha256'))[:12]}..., checkpoint "
                f"{expected[:12]}...): export it again from that checkpoint"
            )
        if table.get("model_kind") != kind:
            raise AssetError(f"{display_path(path)} holds {table.get('model_kind')} features, expected {kind}")
        absent = [key for key in _TABLE_KEYS[kind] if key not in table]
        if absent:
            raise AssetError(f"{display_path(path)} lacks {', '.join(absent)}: export it without --no-features "
                             "or --no-subset-probs")
        if reference is None:
            reference = (path, table["target_index"])
        elif table["target_index"].shape != reference[1].shape or (table["target_index"] != reference[1]).any():
            raise AssetError(
                f"{display_path(path)} and {display_path(reference[0])} hold different test targets: "
                "export every table from the same store and split"
            )
        assets.tables[kind] = table
        assets.files[layout.relative(path)] = {"sha256": file_sha256(path), "bytes": path.stat().st_size}

    for kind in policy_kinds:
        path = layout.policy(kind)
        from learn.checkpoint import load_policy_checkpoint

        try:
            loaded = load_policy_checkpoint(path, device=device)
        except LearnError as error:
            raise AssetError(str(error)) from None
        trained_on = (loaded.sidecar.get("data") or {}).get("train", {}).get("checkpoint_sha256")
        expected = assets.classifier_sidecars[kind]["weights_sha256"]
        if trained_on is not None and str(trained_on) != expected:
            raise AssetError(
                f"{display_path(path)} was trained on the features of another checkpoint than "
                f"{display_path(layout.classifier(kind))} (policy {str(trained_on)[:12]}..., checkpoint "
                f"{expected[:12]}...): train it again on that classifier's features"
            )
        classifier = assets.classifiers[kind]
        network_config = loaded.network.config
        if (network_config.feature_dim != classifier.feature_dim
                or network_config.class_count != classifier.class_count):
            raise AssetError(
                f"{display_path(path)} expects {network_config.feature_dim} features and "
                f"{network_config.class_count} classes, {display_path(layout.classifier(kind))} gives "
                f"{classifier.feature_dim} and {classifier.class_count}"
            )
        assets.policies[kind] = loaded.network
        assets.policy_sidecars[kind] = loaded.sidecar
        assets.files[layout.relative(path)] = {"sha256": loaded.sidecar["weights_sha256"],
                                               "bytes": path.stat().st_size}
    return assets


def classifier_summary(sidecar: dict) -> dict:
    """The provenance of a classifier checkpoint that results quote (accuracies, data, encoder)."""
    dataset = sidecar.get("dataset") or {}
    model = sidecar.get("model_config") or {}
    return {
        "val_accuracy": sidecar.get("val_accuracy"),
        "test_accuracy": sidecar.get("test_accuracy"),
        "metric": sidecar.get("metric"),
        "epochs": sidecar.get("epochs"),
        "device": sidecar.get("device"),
        "commit": sidecar.get("commit"),
        "encoder": model.get("encoder"),
        "parameter_count": sidecar.get("parameter_count"),
        "dataset": {key: dataset.get(key) for key in ("target_count", "view_count", "split_sizes", "seed",
                                                        "version", "image_shape")},
    }


def policy_summary(sidecar: dict) -> dict:
    """The provenance of a V-QF checkpoint that results quote (steps, validation metrics)."""
    return {
        "environment_steps": sidecar.get("environment_steps"),
        "selected_step": sidecar.get("selected_step"),
        "val_metrics": {key: (sidecar.get("val_metrics") or {}).get(key)
                        for key in ("accuracy", "macro_recall", "average_views", "mean_reward")},
        "device": sidecar.get("device"),
        "commit": sidecar.get("commit"),
    }
