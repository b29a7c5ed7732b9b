"""The trained files a survey evaluation needs, and the checks made before any survey runs.

An assets folder (``--assets DIR``; by default the shipped ``assets/``, found through
``importlib.resources`` by :func:`sonarsim.core.shipped.assets_dir` in a checkout and in an installed
wheel alike, never from the working directory) holds::

    classifiers/{kind}.pt + {kind}.json       learn checkpoints (learn.classifiers.checkpoint), kind in
                                              gmvatr-avg, gmvatr, view-gcn, sv, imvp
    features/{kind}.test-features.npz         python -m learn export-features --split test
    policies/vqf-{kind}.pt + vqf-{kind}.json  V-QF checkpoints (learn.classifiers.checkpoint), kind in gmvatr-avg, gmvatr,
                                              view-gcn (its own V-QF, ``--view-gcn-policy own-vqf``)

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
- feature tables of different test targets (``target_index`` differs): both files;
- a file that does not match the folder's ``MANIFEST.json`` (the SHA-256 of every file, sidecars
  included, written by :func:`write_manifest` when the assets are shipped): the file, edited or
  replaced since.

The manifest is not signed: it guards against accidents (a file edited by hand, replaced by
another run's, truncated by a copy), not against someone who edits the folder on purpose, who can
write a matching manifest too (:data:`MANIFEST_GUARDS`, said in every ``evaluation.json``; see
``docs/security.md``). What binds the shipped assets to a commit is the commit itself: results
record it, and whether tracked files (the shipped assets among them) had local changes.

Figures quoted from sidecars (a classifier's test accuracy, a policy's validation metrics) reach
results only when the folder has a manifest that covers them; without one they are left out
(:attr:`Assets.verified`), never taken on trust.

torch, torch_geometric and pgmpy are imported by :func:`load_assets`, not by this module.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planning.errors import PlanningError
from learn.core.errors import LearnError
from sonarsim.core.atomic import atomic_write, atomic_write_json
from sonarsim.core.shipped import assets_dir

CLASSIFIER_KINDS: tuple[str, ...] = ("gmvatr-avg", "gmvatr", "view-gcn", "sv", "imvp")
"""Classifiers of the paper's Tables I and II, by ``learn.core.config.ModelKind`` value."""
POLICY_KINDS: tuple[str, ...] = ("gmvatr-avg", "gmvatr")
"""Classifiers that have a V-QF policy (trained on their frozen features)."""


class AssetError(PlanningError):
    """A shipped checkpoint or feature table is missing, corrupted or does not match another."""


MANIFEST_NAME = "MANIFEST.json"
"""The assets folder's list of files with their SHA-256 and size."""
MANIFEST_FORMAT = "planning.assets-manifest/1"
"""Format tag of the manifest."""
MANIFEST_GUARDS = ("integrity against accidents (files edited, replaced or truncated since the assets were shipped), "
                   "not authenticity: the manifest is not signed, and whoever can edit the folder can rewrite it")
"""What a manifest check vouches for, as ``evaluation.json`` states it beside ``verified_by_manifest``."""


def write_manifest(root: str | os.PathLike) -> Path:
    """Record the SHA-256 and size of every file under ``classifiers/``, ``features/`` and
    ``policies/`` in ``MANIFEST.json`` (``scripts/ship_assets.sh`` calls it after copying them)."""
    from learn.classifiers.checkpoint import file_sha256

    root = Path(root)
    files = {path.relative_to(root).as_posix(): {"sha256": file_sha256(path), "bytes": path.stat().st_size}
             for folder in ("classifiers", "features", "policies") for path in sorted((root / folder).glob("*"))
             if path.is_file()}
    return atomic_write_json(root / MANIFEST_NAME, {"format": MANIFEST_FORMAT, "files": files})


def unread_table_arrays(kind: str, *, has_policy: bool) -> tuple[str, ...]:
    """Arrays of a classifier's test table that no survey row reads (``ship_assets.sh`` leaves them
    out): the per-view ``features`` of a classifier whose rows read its probabilities alone and that
    has no V-QF policy shipped (which reads them)."""
    return () if has_policy or "features" in _TABLE_KEYS.get(kind, ("features",)) else ("features",)


def compact_npz(path: str | os.PathLike, *, drop: tuple[str, ...] = ()) -> int:
    """Rewrite an ``.npz`` with LZMA instead of deflate, arrays unchanged (``scripts/ship_assets.sh``
    calls it on every feature table before :func:`write_manifest`), less the arrays named in ``drop``.

    The archive keeps ``numpy.savez``'s layout (one ``NAME.npy`` member per array, in the same
    order) and ``numpy.load`` reads it as before; only the compression of the members changes, which
    makes the shipped feature tables smaller without moving a single value. The file is replaced
    atomically, and only after the rewritten archive has been read back array for array.

    Args:
        path: the ``.npz`` to rewrite in place.
        drop: arrays left out of the copy (absent ones are ignored): ``ship_assets.sh`` drops
            :func:`unread_table_arrays`.

    Returns:
        Bytes saved (0 when the file was already LZMA-compressed, held none of ``drop``, and is left
        as it was).

    Raises:
        AssetError: the rewritten archive does not read back to the same arrays.
    """
    path = Path(path)
    with zipfile.ZipFile(path) as archive:
        members = archive.infolist()
        if (all(info.compress_type == zipfile.ZIP_LZMA for info in members)
                and not {f"{name}.npy" for name in drop} & {info.filename for info in members}):
            return 0
    with np.load(path, allow_pickle=False) as archive:
        arrays = {name: archive[name] for name in archive.files if name not in drop}
    before = path.stat().st_size

    def write(tmp: str) -> None:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_LZMA) as out:
            for name, array in arrays.items():
                with out.open(f"{name}.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, array, allow_pickle=False)
        with np.load(tmp, allow_pickle=False) as again:
            same = list(again.files) == list(arrays) and all(
                again[name].dtype == array.dtype and np.array_equal(again[name], array, equal_nan=array.dtype.kind == "f")
                for name, array in arrays.items())
        if not same:
            raise AssetError(f"{display_path(path)}: the LZMA copy does not read back to the same arrays; left as it was")

    atomic_write(path, write, suffix=".npz")
    return before - path.stat().st_size


def read_manifest(root: Path) -> dict[str, dict] | None:
    """The manifest's ``files`` (relative name -> sha256, bytes), or None when the folder has none.

    Raises:
        AssetError: the manifest is not valid JSON or not a manifest.
    """
    import json

    path = root / MANIFEST_NAME
    if not path.is_file():
        return None
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise AssetError(f"{display_path(path)} cannot be read ({error})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT \
            or not isinstance(manifest.get("files"), dict):
        raise AssetError(f"{display_path(path)} is not a {MANIFEST_FORMAT} manifest")
    return manifest["files"]


def check_manifest(layout: AssetLayout, manifest: dict[str, dict], paths: Iterable[Path]) -> None:
    """Every file in ``paths`` is listed in the manifest with its current SHA-256.

    Raises:
        AssetError: a file is not listed, or was edited or replaced since the manifest was written.
    """
    from learn.classifiers.checkpoint import file_sha256

    for path in paths:
        name = layout.relative(path)
        entry = manifest.get(name)
        if not isinstance(entry, dict):
            raise AssetError(f"{display_path(path)} is not in {MANIFEST_NAME}: ship the assets with scripts/ship_assets.sh")
        if file_sha256(path) != entry.get("sha256"):
            raise AssetError(f"{display_path(path)} does not match {MANIFEST_NAME} (edited or replaced since the "
                             "assets were shipped): restore it, or ship the assets again with scripts/ship_assets.sh")


def default_assets_dir() -> Path:
    """The shipped ``assets/`` folder (:func:`sonarsim.core.shipped.assets_dir`)."""
    return assets_dir()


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
    """kind -> ``learn.classifiers.frozen.FrozenClassifier`` (eval mode, on the requested device)."""
    classifier_sidecars: dict[str, dict] = field(default_factory=dict)
    """kind -> the checkpoint's sidecar (provenance)."""
    tables: dict[str, dict] = field(default_factory=dict)
    """kind -> feature table (``learn.classifiers.export_features.load_feature_table``)."""
    policies: dict[str, Any] = field(default_factory=dict)
    """kind -> ``learn.rl.vqf.ViewQNetwork`` (eval mode)."""
    policy_sidecars: dict[str, dict] = field(default_factory=dict)
    """kind -> the V-QF checkpoint's sidecar."""
    files: dict[str, dict] = field(default_factory=dict)
    """File name relative to the assets folder -> ``{"sha256", "bytes"}``."""
    verified: bool = False
    """Every file read (sidecars included) matched the folder's ``MANIFEST.json``; figures quoted
    from the sidecars are reported only then."""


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
    def require_with_sidecar(weights: Path, hint: str) -> None:
        if not weights.is_file():
            raise _missing(weights, hint)
        sidecar = weights.with_suffix(".json")
        if not sidecar.is_file():
            raise _missing(sidecar, f"the sidecar of {display_path(weights)}; {hint}")

    for kind in classifier_kinds:
        require_with_sidecar(layout.classifier(kind), _train_hint(layout, kind))
    for kind in table_kinds:
        table = layout.features(kind)
        if not table.is_file():
            raise _missing(table, _export_hint(layout, kind))
    for kind in policy_kinds:
        require_with_sidecar(layout.policy(kind), _policy_hint(layout, kind))


_TABLE_KEYS: dict[str, tuple[str, ...]] = {
    # What each classifier's rows read from its table (learn.classifiers.export_features's layout).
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
        raise AssetError(f"assets folder {display_path(layout.root)} does not exist: pass assets_path DIR", fields=('assets_path',))
    # A policy's features and a table's rows come from the classifier of the same kind, so both
    # need that classifier's checkpoint to be checked against.
    classifier_kinds = list(dict.fromkeys([*classifier_kinds, *table_kinds, *policy_kinds]))
    check_files_exist(layout, classifier_kinds=classifier_kinds, table_kinds=table_kinds, policy_kinds=policy_kinds)
    manifest = read_manifest(layout.root)
    if manifest is not None:  # before anything is loaded: an edited sidecar never reaches a result
        weights = ([layout.classifier(kind) for kind in classifier_kinds]
                   + [layout.policy(kind) for kind in policy_kinds])
        check_manifest(layout, manifest, [*weights, *(path.with_suffix(".json") for path in weights),
                                          *(layout.features(kind) for kind in table_kinds)])

    assets = Assets(layout, verified=manifest is not None)
    _load_classifiers(assets, classifier_kinds, device)
    _load_tables(assets, table_kinds)
    _load_policies(assets, policy_kinds, device)
    return assets


def _load_classifiers(assets: Assets, kinds: list[str], device: str) -> None:
    """Load each classifier of ``kinds`` into ``assets``, checking it is of its kind."""
    from learn.classifiers.checkpoint import read_sidecar
    from learn.classifiers.frozen import FrozenClassifier

    layout = assets.layout
    for kind in kinds:
        path = layout.classifier(kind)
        try:
            frozen = FrozenClassifier.from_checkpoint(path, device=device)
        except LearnError as error:
            raise AssetError(str(error)) from None
        found = frozen.model.config.kind.value
        if found != kind:
            raise AssetError(f"{display_path(path)} holds a {found} classifier, expected {kind}")
        sidecar = read_sidecar(path)
        assets.classifiers[kind] = frozen
        assets.classifier_sidecars[kind] = sidecar
        assets.files[layout.relative(path)] = {"sha256": sidecar["weights_sha256"], "bytes": path.stat().st_size}


def _load_tables(assets: Assets, kinds: list[str]) -> None:
    """Load each test feature table of ``kinds``, checked against its classifier and each other."""
    from learn.classifiers.checkpoint import file_sha256
    from learn.classifiers.export_features import load_feature_table

    layout = assets.layout
    reference: tuple[Path, Any] | None = None
    for kind in kinds:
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
            raise AssetError(f"{display_path(path)} lacks {', '.join(absent)}: export it with `python -m learn export-features` without "
                             "--no-features or --no-subset-probs")
        if reference is None:
            reference = (path, table["target_index"])
        elif table["target_index"].shape != reference[1].shape or (table["target_index"] != reference[1]).any():
            raise AssetError(
                f"{display_path(path)} and {display_path(reference[0])} hold different test targets: "
                "export every table from the same store and split"
            )
        assets.tables[kind] = table
        assets.files[layout.relative(path)] = {"sha256": file_sha256(path), "bytes": path.stat().st_size}


def _load_policies(assets: Assets, kinds: list[str], device: str) -> None:
    """Load each V-QF policy of ``kinds``, checked against the classifier it was trained on."""
    from learn.rl.policy_checkpoint import load_policy_checkpoint

    layout = assets.layout
    for kind in kinds:
        path = layout.policy(kind)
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


def _figure(value: Any, verified: bool) -> float | None:
    """A figure quoted from a sidecar: only from a manifest-verified folder, and only a finite number."""
    import math

    if not verified or isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return value


def _dict(value: Any) -> dict:
    return value if isinstance(value, dict) else {}


def classifier_summary(sidecar: dict, *, verified: bool = False) -> dict:
    """The provenance of a classifier checkpoint that results quote (accuracies, data, encoder);
    the accuracies only when ``verified`` (:attr:`Assets.verified`)."""
    dataset = _dict(sidecar.get("dataset"))
    model = _dict(sidecar.get("model_config"))
    return {
        "val_accuracy": _figure(sidecar.get("val_accuracy"), verified),
        "test_accuracy": _figure(sidecar.get("test_accuracy"), verified),
        "metric": sidecar.get("metric"),
        "epochs": sidecar.get("epochs"),
        "device": sidecar.get("device"),
        "commit": sidecar.get("commit"),
        "encoder": model.get("encoder"),
        "parameter_count": sidecar.get("parameter_count"),
        "dataset": {key: dataset.get(key) for key in ("target_count", "view_count", "split_sizes", "seed",
                                                        "version", "image_shape")},
    }


def policy_summary(sidecar: dict, *, verified: bool = False) -> dict:
    """The provenance of a V-QF checkpoint that results quote (steps, validation metrics); the
    figures only when ``verified`` (:attr:`Assets.verified`)."""
    return {
        "environment_steps": _figure(sidecar.get("environment_steps"), verified),
        "selected_step": _figure(sidecar.get("selected_step"), verified),
        "val_metrics": {key: _figure(_dict(sidecar.get("val_metrics")).get(key), verified)
                        for key in ("accuracy", "macro_recall", "average_views", "mean_reward")},
        "device": sidecar.get("device"),
        "commit": sidecar.get("commit"),
    }
