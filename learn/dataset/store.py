"""Reading the multi-view dataset store (a Zarr v3 group written by ``sonarsim dataset``).

The store is read with ``zarr`` (opened as Zarr v3 only, after ``sonarsim.dataset.zarr_v3`` has
checked that every array names only codecs that run no code; that module loads no Warp). Layout used here
(N targets, K views per target, H x W pixels):

- ``images``: float16/float32 [N, K, H, W], linear sonar intensity, one chunk per target.
- ``classes``: int64 [N]; ``attrs["class_names"]`` names them.
- ``thetas_deg``: float32 [N, K], absolute heading of each view's pass [deg].
- ``split``: uint8 [N], 0 train, 1 val, 2 test.
- ``volume_m3``: float32 [N] (IMVP's volume bins); ``yaw_deg``: float32 [N] (IMVP's aspect),
  both optional for the other models.
- ``attrs``: ``config``, ``seed``, ``version``, ``commit``, ``class_names``, ``complete``.

Every reader opens the store through :func:`open_store`, which refuses, in one line naming the
targets, a store that is not whole: not marked complete, of an older sonarsim format, or with a
shard or chunk file of ``images`` (and in a sonarsim store of ``labels``) missing or with an index
that fails its check, or a completion record missing (``sonarsim.dataset.integrity.incomplete_targets``:
shard indexes and records only, no image decoded). Zarr would read a missing chunk as NaN and
train or evaluate on it silently.

Angles given to the models are offsets from the target's first contact (slot 0):
``(thetas_deg[n, k] - thetas_deg[n, 0]) mod 360``, in radians.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch.utils.data import Dataset

from sonarsim.core.errors import ConfigError
from learn.core.errors import DatasetError

__all__ = [
    "SPLITS",
    "StoreInfo",
    "ViewStack",
    "ViewStackDataset",
    "aspect_bins_of",
    "open_store",
    "read_rows",
    "read_store_info",
    "split_indices",
    "view_angles_rad",
    "volume_bins_of",
]

SPLITS: dict[str, int | None] = {"train": 0, "val": 1, "test": 2, "all": None, "train-fit": 0, "train-policy": 0}
"""Split names and their code in the store's ``split`` array (``all``: every target); ``train-fit``
and ``train-policy`` are the two parts of the train split (:mod:`learn.dataset.holdout`)."""

_REQUIRED_ARRAYS = ("images", "classes", "thetas_deg", "split")


class StoreInfo(NamedTuple):
    """What the models need to know about a store."""

    path: str
    """store location as given"""
    target_count: int
    """N"""
    view_count: int
    """K"""
    image_shape: tuple[int, int]
    """(H, W) [px]"""
    class_names: tuple[str, ...]
    """class names in label order"""
    has_volume: bool
    """``volume_m3`` is present (needed by IMVP)"""
    has_yaw: bool
    """``yaw_deg`` is present (IMVP's aspect variable)"""
    attrs: dict[str, Any]
    """store attributes (config, seed, version, commit, ...), JSON-ready"""


class ViewStack(NamedTuple):
    """One target with all its views, as yielded by :class:`ViewStackDataset`."""

    images: torch.Tensor
    """float32 [K, 1, H, W], linear intensity"""
    label: torch.Tensor
    """int64 [], class index"""
    angles_rad: torch.Tensor
    """float32 [K], offset of each view from the first contact [rad], in [0, 2*pi)"""
    volume_bin: torch.Tensor
    """int64 [], IMVP volume bin (-1 when the store has no volume)"""
    aspect_bins: torch.Tensor
    """int64 [K], IMVP aspect bin of each view (0 when the store has no yaw)"""
    index: torch.Tensor
    """int64 [], the target's index in the store"""


def open_store(path: str | Path) -> Any:
    """Open a dataset store read-only and check its layout.

    Args:
        path: directory of the Zarr group.

    Returns:
        The ``zarr.Group``.

    Raises:
        DatasetError: the store is missing, not a Zarr group, lacks a required array, is not
            complete, is of an older sonarsim format, or some target's files are missing or
            unreadable (one line naming the targets).
    """
    from sonarsim.dataset.layout import unfinished_creation
    from sonarsim.dataset.zarr_v3 import open_v3_group
    from sonarsim.core.errors import DatasetError as StoreError

    path = Path(path)
    if not path.exists():
        raise DatasetError(f"dataset store {path} does not exist; pass data_path DIR of a "
                           "store written by `python -m sonarsim dataset`", fields=('data_path',))
    if unfinished_creation(path):
        raise DatasetError(f"dataset store {path}: its creation did not finish (the job was stopped while it made "
                           "the store); run the same `python -m sonarsim dataset` command again")
    try:
        group = open_v3_group(path, mode="r")
    except StoreError as exc:  # not Zarr v3, an unsafe codec, or unreadable: one line
        raise DatasetError(f"dataset store {path}: {exc}") from None
    names = set(group.array_keys())
    missing = [name for name in _REQUIRED_ARRAYS if name not in names]
    if missing:
        raise DatasetError(f"dataset store {path} lacks arrays {missing}")
    attrs = dict(group.attrs)
    if not bool(attrs.get("complete", False)):
        raise DatasetError(f"dataset store {path} is incomplete (attrs.complete is not true); "
                           "resume writing it before training or evaluating")
    _check_whole(path, group, attrs)
    return group


def _check_whole(path: Path, group: Any, attrs: dict) -> None:
    """Refuse (one line naming the targets) a store whose per-target files are not all there and
    readable: see the module's docstring. A store without ``attrs["format"]`` (made with zarr by
    other tools) is checked for its images only."""
    from sonarsim.dataset.integrity import describe_indices, incomplete_targets
    from sonarsim.dataset.layout import StoreLayout, check_format
    from sonarsim.core.errors import DatasetError as StoreError

    ours = "format" in attrs
    try:
        if ours:
            check_format(path, attrs)
        layout = StoreLayout.from_attrs(attrs.get("layout"))
    except StoreError as exc:
        raise DatasetError(f"dataset store {path}: {exc}") from None
    names = set(group.array_keys())
    arrays = {"images": 4, **({"labels": 4} if ours and "labels" in names else {})}
    target_count = int(group["images"].shape[0])
    problems = incomplete_targets(path, layout, target_count, arrays, records=ours and "checksum" in names)
    if problems:
        targets = sorted({p.index for p in problems})
        raise DatasetError(f"dataset store {path} is incomplete: target{'s' if len(targets) > 1 else ''} "
                           f"{describe_indices(targets)} cannot be read whole ({problems[0].chunk} {problems[0].reason}); "
                           "run the same `python -m sonarsim dataset` command again to finish it "
                           f"(`python -m sonarsim verify {path}` lists every problem)")


def read_store_info(path: str | Path, group: Any | None = None) -> StoreInfo:
    """Summarise a store: sizes, class names, optional arrays and attributes.

    Args:
        path: directory of the Zarr group.
        group: an already opened group (skips reopening).

    Returns:
        The store's :class:`StoreInfo`.
    """
    group = open_store(path) if group is None else group
    images = group["images"]
    if images.ndim != 4:
        raise DatasetError(f"dataset store {path}: images must be [N, K, H, W] (got shape "
                           f"{tuple(images.shape)})")
    target_count, view_count, height, width = (int(s) for s in images.shape)
    attrs = _json_ready(dict(group.attrs))
    class_names = tuple(str(c) for c in attrs.get("class_names", ()))
    if not class_names:
        class_count = int(np.asarray(group["classes"][:]).max()) + 1
        class_names = tuple(f"class{c}" for c in range(class_count))
    names = set(group.array_keys())
    return StoreInfo(
        path=str(path),
        target_count=target_count,
        view_count=view_count,
        image_shape=(height, width),
        class_names=class_names,
        has_volume="volume_m3" in names,
        has_yaw="yaw_deg" in names,
        attrs=attrs,
    )


def split_indices(group: Any, split: str) -> np.ndarray:
    """Store indices of the targets of one split.

    Args:
        group: the opened store.
        split: ``train``, ``val``, ``test``, ``all``, ``train-fit`` or ``train-policy``.

    Returns:
        int64 [n], ascending.
    """
    if split not in SPLITS:
        raise ConfigError(f"split must be one of {', '.join(SPLITS)} (got {split!r})")
    code = SPLITS[split]
    split_codes = np.asarray(group["split"][:])
    if code is None:
        return np.arange(split_codes.shape[0], dtype=np.int64)
    indices = np.flatnonzero(split_codes == code).astype(np.int64)
    if split in ("train-fit", "train-policy"):
        from learn.dataset.holdout import policy_holdout_mask

        held_out = policy_holdout_mask(np.asarray(group["classes"][:], dtype=np.int64)[indices])
        indices = indices[held_out] if split == "train-policy" else indices[~held_out]
    return indices


def view_angles_rad(thetas_deg: np.ndarray) -> np.ndarray:
    """Angle of every view from its target's first contact.

    Args:
        thetas_deg: [..., K] absolute pass headings [deg].

    Returns:
        float32 [..., K] offsets (theta_k - theta_0) mod 360 converted to [rad], in [0, 2*pi).
    """
    thetas = np.asarray(thetas_deg, dtype=np.float64)
    offsets_deg = np.mod(thetas - thetas[..., :1], 360.0)
    # A heading a hair below the first one would wrap to ~360 deg; snap it back to 0.
    offsets_deg = np.where(offsets_deg > 360.0 - 1e-6, 0.0, offsets_deg)
    return np.deg2rad(offsets_deg).astype(np.float32)


def volume_bins_of(volume_m3: np.ndarray, edges_m3: tuple[float, ...]) -> np.ndarray:
    """IMVP volume bin of each target.

    Args:
        volume_m3: [N] target volumes [m^3].
        edges_m3: increasing bin edges [m^3]; bin b holds edges[b-1] <= v < edges[b].

    Returns:
        int64 [N] in [0, len(edges_m3)].
    """
    return np.digitize(np.asarray(volume_m3, dtype=np.float64), np.asarray(edges_m3)).astype(np.int64)


def aspect_bins_of(yaw_deg: np.ndarray, thetas_deg: np.ndarray, bin_count: int) -> np.ndarray:
    """IMVP aspect bin of each view: the target's yaw relative to the pass heading.

    With the K views 360/K deg apart and ``bin_count == K``, view k's bin is
    ``(bin of view 0 - k) mod K``, the relation :mod:`learn.classifiers.imvp` relies on.

    Args:
        yaw_deg: [N] target yaw [deg].
        thetas_deg: [N, K] pass headings [deg].
        bin_count: aspect bins over 360 deg.

    Returns:
        int64 [N, K] in [0, bin_count).
    """
    relative_deg = np.mod(np.asarray(yaw_deg, np.float64)[:, None] - np.asarray(thetas_deg, np.float64),
                          360.0)
    bins = np.floor(relative_deg / (360.0 / bin_count) + 1e-6).astype(np.int64)
    return np.mod(bins, bin_count)


class ViewStackDataset(Dataset):
    """Targets of one split, each with all its views.

    Images are read lazily, one chunk per target, unless ``preload`` reads the split once.
    Small per-target arrays (labels, angles, bins) are read at construction.

    Args:
        path: directory of the Zarr store.
        split: ``train``, ``val``, ``test`` or ``all``.
        preload: read the split's images into memory at construction (store dtype).
        volume_bin_edges_m3: IMVP volume bin edges [m^3].
        aspect_bin_count: IMVP aspect bins (used only when the store has ``yaw_deg``).
        max_targets: keep only the first this many targets of the split.
        subset_targets: keep a seeded subset of this many targets (after ``max_targets``): the
            first ones of a permutation of the split drawn with ``subset_seed``, in store order.
        subset_seed: seed of that permutation.

    Items are :class:`ViewStack` records; ``images`` is float32 [K, 1, H, W].
    """

    def __init__(
        self,
        path: str | Path,
        split: str = "train",
        *,
        preload: bool = False,
        volume_bin_edges_m3: tuple[float, ...] = (0.02, 0.035, 0.05),
        aspect_bin_count: int = 6,
        max_targets: int | None = None,
        subset_targets: int | None = None,
        subset_seed: int = 0,
    ) -> None:
        self.path = str(path)
        self.split = split
        group = open_store(path)
        self.info = read_store_info(path, group)
        indices = split_indices(group, split)
        if max_targets is not None:
            indices = indices[:max_targets]
        if subset_targets is not None:
            if subset_targets > indices.size:
                raise DatasetError(f"dataset store {path}: train_targets {subset_targets} exceeds the "
                                   f"{indices.size} targets of split {split!r}")
            keep = np.random.default_rng(subset_seed).permutation(indices.size)[:subset_targets]
            indices = indices[np.sort(keep)]
        if indices.size == 0:
            raise DatasetError(f"dataset store {path} has no targets in split {split!r}")
        self.indices = indices
        self.labels = np.asarray(group["classes"][:], dtype=np.int64)[indices]
        thetas_deg = np.asarray(group["thetas_deg"][:], dtype=np.float64)[indices]
        if thetas_deg.shape[1] != self.info.view_count:
            raise DatasetError(f"dataset store {path}: thetas_deg has {thetas_deg.shape[1]} views, "
                               f"images have {self.info.view_count}")
        self.angles_rad = view_angles_rad(thetas_deg)
        if self.info.has_volume:
            self.volume_m3 = np.asarray(group["volume_m3"][:], dtype=np.float64)[indices]
            self.volume_bins = volume_bins_of(self.volume_m3, volume_bin_edges_m3)
        else:
            self.volume_m3 = None
            self.volume_bins = np.full(indices.shape, -1, dtype=np.int64)
        self.aspect_deg: np.ndarray | None = None
        """float64 [n, K], the target's yaw relative to each view's pass heading [deg] (None without yaw)"""
        if self.info.has_yaw:
            yaw_deg = np.asarray(group["yaw_deg"][:], dtype=np.float64)[indices]
            self.aspect_bins = aspect_bins_of(yaw_deg, thetas_deg, aspect_bin_count)
            self.aspect_deg = np.mod(yaw_deg[:, None] - thetas_deg, 360.0)
        else:
            self.aspect_bins = np.zeros(thetas_deg.shape, dtype=np.int64)
        self._preloaded: np.ndarray | None = None
        if preload:
            self._preloaded = read_rows(group["images"], indices, self.path)
        self._images = None  # opened lazily, also in each DataLoader worker
        self._rows = None  # sonarsim.dataset.rows.TargetRows, or False where Zarr reads the images

    def __len__(self) -> int:
        return int(self.indices.shape[0])

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_images"] = state["_rows"] = None  # worker processes reopen the store
        return state

    def all_images(self) -> np.ndarray:
        """Every target's raw views: [n, K, H, W] in the store's dtype (the preloaded array, or one read)."""
        if self._preloaded is not None:
            return self._preloaded
        return read_rows(open_store(self.path)["images"], self.indices, self.path)

    def view_images(self, item: int) -> np.ndarray:
        """Raw views of the item-th target of the split: [K, H, W] in the store's dtype."""
        if self._preloaded is not None:
            return self._preloaded[item]
        index = int(self.indices[item])
        if self._rows is None:
            from sonarsim.dataset.rows import target_rows

            self._rows = target_rows(self.path, "images") or False
        if self._rows:
            try:
                return self._rows.row(index)
            except (OSError, ValueError) as exc:  # a file damaged after the check
                raise _unreadable(self.path, [index], exc) from None
        if self._images is None:
            from sonarsim.dataset.zarr_v3 import open_v3_group

            # opened (and checked whole) by open_store in __init__; a DataLoader worker reopens it
            self._images = open_v3_group(self.path, mode="r")["images"]
        try:
            return np.asarray(self._images[index])
        except Exception as exc:  # a chunk damaged after the check: zarr raises codec errors
            raise _unreadable(self.path, [index], exc) from None

    def __getitem__(self, item: int) -> ViewStack:
        views = self.view_images(item).astype(np.float32)
        return ViewStack(
            images=torch.from_numpy(views).unsqueeze(1),
            label=torch.tensor(self.labels[item], dtype=torch.int64),
            angles_rad=torch.from_numpy(self.angles_rad[item]),
            volume_bin=torch.tensor(self.volume_bins[item], dtype=torch.int64),
            aspect_bins=torch.from_numpy(self.aspect_bins[item]),
            index=torch.tensor(self.indices[item], dtype=torch.int64),
        )


def read_rows(array: Any, indices: np.ndarray, path: str = "") -> np.ndarray:
    """Rows ``indices`` of a Zarr array (of the store at ``path``, named in errors): straight from
    the store's files where its layout is sonarsim's (``sonarsim.dataset.rows``), else through Zarr
    in contiguous runs (one request per run)."""
    if path:
        from sonarsim.dataset.rows import target_rows

        rows = target_rows(path, array.basename)
        if rows is not None and rows.shape == tuple(array.shape) and rows.dtype == array.dtype:
            try:
                return rows.read(indices)
            except (OSError, ValueError) as exc:  # a file damaged after the check
                raise _unreadable(path, np.asarray(indices).tolist(), exc) from None
    out = np.empty((indices.shape[0], *array.shape[1:]), dtype=array.dtype)
    start = 0
    while start < indices.shape[0]:
        stop = start + 1
        while stop < indices.shape[0] and indices[stop] == indices[stop - 1] + 1 and stop - start < 512:
            stop += 1
        try:
            out[start:stop] = array[int(indices[start]):int(indices[stop - 1]) + 1]
        except Exception as exc:  # a chunk damaged after the check: zarr raises codec errors
            raise _unreadable(path, indices[start:stop].tolist(), exc) from None
        start = stop
    return out


def _unreadable(path: str, targets: list[int], exc: Exception) -> DatasetError:
    from sonarsim.dataset.integrity import describe_indices

    detail = " ".join(str(exc).split())[:200]
    return DatasetError(f"dataset store {path}: images of target{'s' if len(targets) > 1 else ''} "
                        f"{describe_indices(targets)} cannot be read ({type(exc).__name__}: {detail}); "
                        f"`python -m sonarsim verify {path}` names the damaged chunks")


def _json_ready(value: Any) -> Any:
    """Store attributes as plain JSON values (numpy scalars become Python numbers)."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value
