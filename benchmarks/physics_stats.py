"""Signal-to-noise statistics of a dataset store: is difficulty a noise lottery, are shadows seen?

    python benchmarks/physics_stats.py --data /tmp/store --json RUN/stats.json --max-targets 2000

For every view of (a seeded sample of) the store's targets:
  - the target highlight's signal-to-noise ratio, 10 log10(highlight / noise floor) [dB], with the
    highlight taken as the median of the highlight pixels (``highlight_snr_db``, the typical lit
    pixel; a glint of a few pixels does not move it) and as their mean (``highlight_mean_snr_db``);
  - the noise floor at the window's centre, 10 log10 of its mean intensity [dB image units]: the part
    of the SNR's spread that comes from the noise (the pass's range and height), not the target;
  - the shadow/seabed contrast, 10 log10(mean seabed / mean shadow) [dB], over the shadow's core
    (shadow pixels whose four neighbours are shadow: the edge pixels are partly lit, by the seabed
    and by the highlight's range blur; all shadow pixels where the core has fewer than
    ``MIN_PIXELS``). Views with fewer than ``MIN_PIXELS`` shadow pixels count as failing.
The noise floor of a view is recomputed from the store's sonar config and the view's speckle seed
(the pass's motion stream, ``sonarsim.physics.pass_geometry``); stores of the legacy model use the view's
additive noise level (``noise_level``, or the config's). Reports the 5, 50 and 95 % quantiles and
their spread (wanted: highlight SNR spread <= 10 dB), and the share of views with contrast >= 6 dB
(wanted: >= 95 %). The highlight SNR's spread is also split into its between-target part (the spread
of each target's mean over its views: material, size, burial, seabed) and its within-target part (the
spread of each view's deviation from its target's mean: aspect, the pass's motion, speckle), overall
and by class. Writes one JSON file with the store's config, commit and date.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

LABEL_SEABED, LABEL_HIGHLIGHT, LABEL_SHADOW = 0, 1, 2
MIN_PIXELS = 10
CONTRAST_FLOOR_DB = 6.0
SNR_SPREAD_CEILING_DB = 10.0


def view_noise_floor(config, seeds: np.ndarray, noise_level: np.ndarray | None) -> np.ndarray:
    """Mean noise intensity of every view's range bins, float64 [view, bins]."""
    sonar = config.sonar
    if sonar.is_physical:
        from sonarsim.physics.pass_geometry import noise_floor_per_bin, view_geometry

        geometry, _, _ = view_geometry(sonar, seeds)
        floor = noise_floor_per_bin(sonar, geometry).astype(np.float64)
        if noise_level is not None:
            floor = floor + noise_level[:, None]
        return floor
    level = noise_level if noise_level is not None else np.full(len(seeds), sonar.noise_level)
    return np.repeat(np.asarray(level, np.float64)[:, None], sonar.image_size, axis=1)


def view_statistics(image: np.ndarray, labels: np.ndarray, floor: np.ndarray) -> tuple[float, float, float]:
    """(median-highlight SNR, mean-highlight SNR, shadow/seabed contrast) of one view [dB]; NaN where undefined."""
    noise = np.broadcast_to(floor[None, :], image.shape)
    lit = labels == LABEL_HIGHLIGHT
    shadow = labels == LABEL_SHADOW
    seabed = labels == LABEL_SEABED
    snr_median = snr_mean = contrast = float("nan")
    if lit.sum() >= 1:
        snr_median = 10 * np.log10(np.median(image[lit]) / np.median(noise[lit]))
        snr_mean = 10 * np.log10(image[lit].mean() / noise[lit].mean())
    core = shadow.copy()  # shadow pixels whose four neighbours are shadow too: edge pixels are partly lit
    for axis in (0, 1):
        core &= np.roll(shadow, 1, axis=axis) & np.roll(shadow, -1, axis=axis)
    if core.sum() < MIN_PIXELS:
        core = shadow
    if core.sum() >= MIN_PIXELS and seabed.sum() >= MIN_PIXELS:
        contrast = 10 * np.log10(image[seabed].mean() / max(image[core].mean(), 1e-30))
    return float(snr_median), float(snr_mean), float(contrast)


def quantiles(values: np.ndarray) -> dict:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"count": 0}
    q5, q50, q95 = np.percentile(values, [5, 50, 95])
    return {"count": int(values.size), "p5": float(q5), "p50": float(q50), "p95": float(q95), "spread_5_95": float(q95 - q5)}


def spread_decomposition(snr: np.ndarray) -> dict:
    """Between- and within-target 5-95 % spreads of a [target, view] SNR table [dB]; targets with a NaN are left out."""
    snr = snr[np.isfinite(snr).all(axis=1)]
    if snr.shape[0] == 0:
        return {"targets": 0}
    target_mean = snr.mean(axis=1)
    return {"targets": int(snr.shape[0]),
            "between_target_spread_5_95": quantiles(target_mean)["spread_5_95"],
            "within_target_spread_5_95": quantiles((snr - target_mean[:, None]).ravel())["spread_5_95"]}


def store_statistics(path: Path, *, max_targets: int | None, seed: int) -> dict:
    from sonarsim.dataset.zarr_v3 import open_v3_group

    from sonarsim import DatasetConfig

    group = open_v3_group(path, mode="r")
    config = DatasetConfig.from_dict(dict(group.attrs["config"]))
    n = config.target_count
    chosen = np.arange(n)
    if max_targets is not None and max_targets < n:
        chosen = np.sort(np.random.default_rng(seed).choice(n, size=max_targets, replace=False))
    seeds_all = np.asarray(group["speckle_seed"][:])
    noise_all = np.asarray(group["noise_level"][:]) if "noise_level" in group else None
    classes = np.asarray(group["classes"][:])
    rows = []
    views = int(group["images"].shape[1])
    for t in chosen:
        images = np.asarray(group["images"][int(t)], dtype=np.float64)
        labels = np.asarray(group["labels"][int(t)])
        floor = view_noise_floor(config, seeds_all[t], None if noise_all is None else noise_all[t].astype(np.float64))
        for k in range(images.shape[0]):
            centre_floor_db = 10 * np.log10(floor[k][len(floor[k]) // 2])
            rows.append((int(classes[t]), *view_statistics(images[k], labels[k], floor[k]), centre_floor_db))
    table = np.array(rows, dtype=np.float64)
    snr, snr_mean, contrast, floor_db = table[:, 1], table[:, 2], table[:, 3], table[:, 4]
    contrast_ok = np.nan_to_num(contrast, nan=-np.inf) >= CONTRAST_FLOOR_DB
    snr_by_target = snr.reshape(len(chosen), views)
    target_class = table[::views, 0]
    by_class = {}
    from sonarsim.world.targets import CLASS_NAMES

    for c, name in enumerate(CLASS_NAMES):
        mask = table[:, 0] == c
        by_class[name] = {"highlight_snr_db": quantiles(snr[mask]), "contrast_db": quantiles(contrast[mask]),
                          "contrast_ok_share": float(contrast_ok[mask].mean()) if mask.any() else None,
                          "highlight_snr_decomposition": spread_decomposition(snr_by_target[target_class == c])}
    result = {
        "data": str(path),
        "targets": int(len(chosen)),
        "views": int(len(table)),
        "highlight_snr_db": quantiles(snr),
        "highlight_mean_snr_db": quantiles(snr_mean),
        "highlight_snr_decomposition": spread_decomposition(snr_by_target),
        "contrast_db": quantiles(contrast),
        "noise_floor_db": quantiles(floor_db),
        "contrast_ok_share": float(contrast_ok.mean()),
        "views_without_shadow": int(np.isnan(contrast).sum()),
        "views_without_highlight": int(np.isnan(snr).sum()),
        "wanted": {"highlight_snr_spread_db_at_most": SNR_SPREAD_CEILING_DB, "contrast_db_at_least": CONTRAST_FLOOR_DB,
                   "contrast_ok_share_at_least": 0.95},
        "by_class": by_class,
        "config": config.to_dict(),
    }
    spread = result["highlight_snr_db"].get("spread_5_95")
    result["meets"] = {"snr_spread": spread is not None and spread <= SNR_SPREAD_CEILING_DB,
                       "contrast": result["contrast_ok_share"] >= 0.95}
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="dataset store")
    p.add_argument("--json", type=Path, required=True, help="output JSON")
    p.add_argument("--max-targets", type=int, default=None, help="a seeded sample of this many targets (default: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sample")
    args = p.parse_args(argv)
    from sonarsim.core.atomic import atomic_write_json, check_output_path
    from sonarsim.core.errors import ProjectError
    from sonarsim.core.provenance import provenance_record

    try:
        out = check_output_path(args.json, what="--json")
        if not (args.data / "zarr.json").is_file():
            raise ProjectError(f"--data {args.data} is not a dataset store (no zarr.json); make one with python -m sonarsim dataset")
        result = store_statistics(args.data, max_targets=args.max_targets, seed=args.seed)
    except ProjectError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    result.update(provenance_record(device="cpu", argv=sys.argv))
    atomic_write_json(out, result)
    s, c = result["highlight_snr_db"], result["contrast_db"]
    print(f"highlight SNR (median pixel) p5 {s.get('p5', float('nan')):.1f}, p95 {s.get('p95', float('nan')):.1f} dB: spread "
          f"{s.get('spread_5_95', float('nan')):.1f} dB; contrast p5 {c.get('p5', float('nan')):.1f} dB, "
          f"{result['contrast_ok_share']:.1%} of views >= {CONTRAST_FLOOR_DB:g} dB; wrote {out}")
    d = result["highlight_snr_decomposition"]
    if d.get("targets"):
        print(f"highlight SNR spread between targets {d['between_target_spread_5_95']:.1f} dB, within a target "
              f"{d['within_target_spread_5_95']:.1f} dB")
    print(json.dumps(result["meets"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
